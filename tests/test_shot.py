"""The shot's own breath: a breath score simulated on the torso, skinned over the whole shot, checked.

The physiology checks of ``characters.shot_checks`` on simulated shots: steady activity levels
breathe their presets once the ventilation demand has settled, and recover more slowly than they
rose; a hold keeps the lungs' volume; a sigh holds at least twice the breaths before it; speech
inhales only in the gaps, quickly, and exhales through each phrase at a steadier flow than calm
breathing; nothing jumps. Through the command line: the shot's stages are cached by the score
(another format re-uses them, an edited event does not), the vertex textures say they do not loop,
and bad events and subtitles are one line naming the event or the cue, with nothing written.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import make_cylinder_character

from tidal.bench.shot_motion import write_stand_run_stand
from tidal.characters.schedule import ventilation_demand
from tidal.characters.score import Cue, Event, build_score, motion_activity
from tidal.characters.shot_checks import shot_checks
from tidal.characters.skeletons import recognise_motion
from tidal.pipeline.cli import main
from tidal.pipeline.config import load_anatomy, load_skin_config, load_style
from tidal.sim.anatomy import build_torso
from tidal.sim.measure import breath_rate_bpm, breath_volumes, compute_metrics
from tidal.sim.simulate import simulate

FPS = 30.0
PRESETS = (("casual", 0.0), ("walk", 1.0), ("run", 2.0))
#: five phrases of 2-5 s with gaps of 0.4-1 s (the issue's speech check)
CUES = (Cue(1, 6.0, 9.0, "a"), Cue(2, 9.6, 13.5, "b"), Cue(3, 14.4, 16.4, "c"), Cue(4, 17.0, 22.0, "d"),
        Cue(5, 22.5, 25.0, "e"))


@pytest.fixture(scope="module")
def presets():
    return [(load_style(name), level) for name, level in PRESETS]


@pytest.fixture(scope="module")
def torso():
    return build_torso(load_anatomy())


def _rows(rows, word):
    return [r for r in rows if word in r["check"]]


@pytest.fixture(scope="module")
def calm_shot(presets, torso):
    """45 s at rest: five phrases, then a sigh, then a 4-s hold half way up an inhale, through every
    stage (simulate, secondary, skin, offsets): (score, clip, checks)."""
    from tidal.sim.secondary import secondary_for_recording
    from tidal.skinning.skin_stage import make_clip, make_surface

    demand = np.zeros(int(45 * FPS))
    first = build_score(demand, FPS, presets, (Event("sigh", 27.0),), CUES)
    after = next(b for b in first.breaths if b.start_s > 31.0 and b.kind == "breath")
    hold_at = after.start_s + 0.5 * after.duration_s * after.inhale_fraction
    events = (Event("sigh", 27.0), Event("hold", hold_at, duration_s=4.0))
    score = build_score(demand, FPS, presets, events, CUES)
    recording = simulate(torso, score, score.duration_s + 1.0, fps=60.0)
    cfg = load_skin_config()
    clip = make_clip(make_surface(recording, secondary_for_recording(recording), cfg).skin, cfg)
    gut = float(np.max(np.abs(recording.gut_volume_l / recording.meta["gut_rest_volume_l"] - 1.0)))
    rows = shot_checks(score, clip, CUES, [(n, lv, load_style(n).rate_bpm) for n, lv in PRESETS],
                       gut_volume_error_max=gut, events=events)
    return score, clip, rows


def test_a_shot_starting_between_levels_is_skinned(presets, torso):
    """A first breath whose period is no whole number of simulation steps (a walk begun at half
    pace: 3.84 s): the warm-up, whole breaths of it, rounds to steps, and frame 0 lies within a step
    of the shot's start (it once was refused as not covering its score)."""
    from tidal.sim.score import BreathScore
    from tidal.sim.simulate import default_warmup
    from tidal.skinning.skin_stage import check_recording

    def late(score) -> float:   # how far past 0 s the first frame falls, the warm-up rounded to steps
        warmup = default_warmup(score)
        return round(warmup / torso.timestep) * torso.timestep - warmup

    score = next(s for s in (build_score(np.full(int(12 * FPS), d), FPS, presets) for d in np.arange(0.3, 1.0, 0.05))
                 if late(s) > 1e-6)
    recording = simulate(torso, score, score.duration_s, fps=60.0)
    assert recording.time[0] > 1e-6
    assert isinstance(check_recording(recording, load_skin_config()), BreathScore)


@pytest.mark.slow
def test_a_shot_is_one_clip_that_plays_once_on_one_basis(calm_shot):
    from tidal.skinning.skin_stage import shot_bind_time

    score, clip, _ = calm_shot
    assert clip.meta["looping"] is False and clip.basis_max_error_m <= 1e-4
    assert clip.meta["bind_s"] == pytest.approx(shot_bind_time(score)) == pytest.approx(score.breaths[0].duration_s)
    bind_frame = int(round(clip.meta["bind_s"] * clip.fps))
    assert np.abs(clip.offsets[bind_frame]).max() < 1e-9            # the bind shape is that frame's
    assert clip.period_s == pytest.approx(clip.frame_count / clip.fps) and clip.period_s >= score.duration_s


@pytest.mark.slow
def test_a_calm_shot_holds_sighs_and_speaks_as_asked(calm_shot):
    """The hold keeps the lungs within 2 % and its ends do not jump; the sigh holds at least twice
    the three breaths before it; speech inhales only in the gaps, in at most 20 % of each phrase's
    breath, and exhales at a steadier flow than calm breathing; the gut keeps its volume."""
    _, _, rows = calm_shot
    for word in ("hold at", "sigh at", "speech:", "gut volume"):
        found = _rows(rows, word)
        assert found, (word, [r["check"] for r in rows])
        for row in found:
            assert row["met"] is True, row
    assert len(_rows(rows, "hold at")) == 2          # the event's hold only (the speech's waits are not judged)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="not reached: at the sigh's full diaphragm drive the front of the gut under "
                                       "the costal margin moves 0.79 mm in a frame, against the calm breaths' "
                                       "0.40 mm x the peak-flow ratio 1.84 = 0.73 mm")
def test_a_calm_shot_never_moves_faster_than_its_flow_allows(calm_shot):
    _, _, rows = calm_shot
    assert _rows(rows, "continuity")[0]["met"] is True, _rows(rows, "continuity")


def _steady_run(presets, torso, run_s: float, rest_s: float = 30.0):
    """A synthesized take (20 s standing, ``run_s`` running, ``rest_s`` standing) through its
    activity, score and simulation."""
    import tempfile

    from tidal.characters.read import read_motion

    with tempfile.TemporaryDirectory() as folder:
        path = write_stand_run_stand(Path(folder) / "take.bvh", (("stand", 20.0), ("run", run_s), ("stand", rest_s)))
        motion = read_motion(path)
    level = motion_activity(motion, recognise_motion(motion), FPS)
    score = build_score(ventilation_demand(level, FPS), FPS, presets)
    return level, score, simulate(torso, score, score.duration_s, fps=60.0)


def _own_volume(torso, style) -> float:
    recording = simulate(torso, style, 4 * style.period_s, fps=60.0)
    return compute_metrics(recording, torso, style)["tidal_volume_l"]


@pytest.mark.slow
def test_steady_levels_breathe_their_presets_and_recover_more_slowly(presets, torso):
    """Standing breathes casual's rate within 10 % and its own tidal volume within 15 %; a run long
    enough for the demand to settle (the phase-2 lag has a time constant of 45 s) breathes run's;
    after it the rate returns more slowly than it rose (10 % to 90 % of the way each). (A 30-s run
    does not settle: measured demand 1.3 of 2 at its end, 22.9 breaths/min against run's 30;
    apply.json says so.)"""
    casual, run = presets[0][0], presets[2][0]
    level, score, recording = _steady_run(presets, torso, 150.0, rest_s=200.0)
    t, lung = recording.time, recording.lung_volume_l
    measured = breath_volumes(t, lung, score)
    for style, lo, hi, demand in ((casual, 4.0, 19.0, 0.0), (run, 150.0, 168.0, 2.0)):
        inside = (t >= lo) & (t < hi)
        rate = breath_rate_bpm(t[inside], lung[inside])
        assert rate == pytest.approx(style.rate_bpm, rel=0.10), (style.name, rate)
        steady = [m for m, b in zip(measured, score.breaths) if lo <= b.start_s < hi - b.duration_s]
        assert steady and all(abs(b.demand - demand) < 0.1 for b in score.breaths if lo <= b.start_s < hi - 4)
        volume = float(np.mean([m["tidal_volume_l"] for m in steady]))
        assert volume == pytest.approx(_own_volume(torso, style), rel=0.15), (style.name, volume)
    rows = shot_checks(score, type("Clip", (), {"lung_volume_l": lung[::2], "fps": 30.0,
                                                 "offsets": np.zeros((lung[::2].size, 1, 3))})(),
                       presets=[(s.name, lv, s.rate_bpm) for s, lv in presets], activity_level=level, fps=FPS)
    assert _rows(rows, "recovery")[0]["met"] is True, _rows(rows, "recovery")


@pytest.mark.slow
def test_a_thirty_second_run_is_reported_as_not_settled(presets, torso):
    level, score, recording = _steady_run(presets, torso, 30.0)
    lung = recording.lung_volume_l[::2]
    clip = type("Clip", (), {"lung_volume_l": lung, "fps": 30.0, "offsets": np.zeros((lung.size, 1, 3))})()
    rows = shot_checks(score, clip, presets=[(s.name, lv, s.rate_bpm) for s, lv in presets], activity_level=level,
                       fps=FPS)
    run = [r for r in _rows(rows, "rate at the run level")]
    assert len(run) == 1 and run[0]["met"] is False and "not settled" in run[0]["measured"], run
    assert max(b.demand for b in score.breaths) < 1.6


# ---- through the command line ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def tube_and_take(tmp_path_factory):
    """The test tube character and a synthesized 15-s take (standing, running, standing)."""
    from tidal.characters.animated import AnimatedCharacter
    from tidal.exporters.character_gltf import write_character_gltf

    root = tmp_path_factory.mktemp("shot_cli")
    character = make_cylinder_character()
    still = AnimatedCharacter(character=character, fps=30.0, local=character.skeleton.rest_local[None],
                              shape_names=(), weights=np.zeros((1, 0)), breath=())
    tube = write_character_gltf(still, root / "tube.glb")
    take = write_stand_run_stand(root / "take.bvh", (("stand", 5.0), ("run", 5.0), ("stand", 5.0)))
    return tube, take


def _events(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.slow
def test_the_shot_is_cached_by_its_score_and_its_textures_do_not_loop(tube_and_take, tmp_path, capsys):
    tube, take = tube_and_take
    out = tmp_path / "out"
    events = _events(tmp_path / "events.toml", '[[event]]\nkind = "sigh"\ntime_s = 6.0\n')
    base = ["apply", "--character", str(tube), "--motion", str(take), "--events", str(events), "--out", str(out)]
    assert main(base + ["--formats", "gltf"]) == 0
    shots = sorted((out / "breath").iterdir())
    assert len(shots) == 1 and shots[0].name.startswith("shot-")
    score = json.loads((out / "breath_score.json").read_text())
    assert score["events"] == [{"kind": "sigh", "time_s": 6.0}] and any(b["kind"] == "sigh" for b in score["breaths"])
    applied = json.loads((out / "apply.json").read_text())
    assert applied["breath"]["style"] == "shot" and applied["checks"]
    capsys.readouterr()

    assert main(base + ["--formats", "vat"]) == 0          # other formats: the simulation is re-used
    log = capsys.readouterr().out
    for stage in ("simulate", "secondary", "skin", "offsets"):
        assert f"{stage}: up to date (skipped)" in log, log
    vat = json.loads((out / "vat" / "vat.json").read_text())
    clip_frames = int(np.load(shots[0] / "clip.npz")["offsets"].shape[0])
    assert vat["loop"] is False and clip_frames >= vat["Frame Count"] >= int(15.0 * 30)

    _events(events, '[[event]]\nkind = "sigh"\ntime_s = 9.0\n')   # an edited event: a new simulation
    assert main(base + ["--formats", "gltf", "--quiet"]) == 0
    assert len(list((out / "breath").iterdir())) == 2


BAD_EVENTS = [
    ('[[event]]\nkind = "sigh"\ntime_s = 9.0\n[[event]]\nkind = "sigh"\ntime_s = 3.0\n', ["event[1]", "after"]),
    ('[[event]]\nkind = "sigh"\ntime_s = -2.0\n', ["event[0]", "-2"]),
    ('[[event]]\nkind = "sigh"\ntime_s = 40.0\n', ["event[0]", "within the shot", "40"]),
    ('[[event]]\nkind = "yawn"\ntime_s = 1.0\n', ["event[0]", "yawn"]),
    ('[[event]]\nkind = "hold"\ntime_s = 2.0\nduration_s = 3.0\n[[event]]\nkind = "hold"\ntime_s = 4.0\n'
     'duration_s = 1.0\n', ["event[1] (hold at 4.0 s)", "after the hold above it ends"]),
    ('event = 3\n', ["events.event"]),
]
BAD_SPEECH = [
    ("1\n00:00:02,000 --> 00:00:01,000\nHi.\n", ["cue 1 (00:00:02,000)", "end after it starts"]),
    ("1\n00:00:01,000 --> 00:00:03,000\nHi.\n\n2\n00:00:02,500 --> 00:00:04,000\nYou.\n", ["cue 2", "after the cue"]),
    ("1\n00:00:10,000 --> 00:00:30,000\nHi.\n", ["cue 1", "within the shot"]),
    ("1\n00:00:01 --> 00:00:02\nHi.\n", ["cue 1", "HH:MM:SS,mmm"]),
]


@pytest.mark.parametrize("text, words", BAD_EVENTS)
def test_a_bad_events_file_is_one_line_and_writes_nothing(tube_and_take, tmp_path, capsys, text, words):
    _refused(tube_and_take, tmp_path, capsys, ["--events", str(_events(tmp_path / "events.toml", text))], words)


@pytest.mark.parametrize("text, words", BAD_SPEECH)
def test_bad_subtitles_are_one_line_and_write_nothing(tube_and_take, tmp_path, capsys, text, words):
    _refused(tube_and_take, tmp_path, capsys, ["--speech", str(_events(tmp_path / "lines.srt", text))],
             ["--speech", *words])


def test_keys_deeper_than_the_torso_was_checked_for_are_refused(presets):
    from tidal.core.errors import InputError

    with pytest.raises(InputError) as refused:   # running, three times deeper: past the ratios checked
        build_score(np.full(int(20 * FPS), 2.0), FPS, presets, (Event("keys", 4.0, end_s=12.0, depth=3.0),))
    line = str(refused.value)
    assert "\n" not in line and "keys at 4 s depth" in line and "at most" in line and "3" in line, line


def test_events_need_the_shots_own_breath(tube_and_take, tmp_path, capsys):
    events = _events(tmp_path / "events.toml", '[[event]]\nkind = "sigh"\ntime_s = 1.0\n')
    _refused(tube_and_take, tmp_path, capsys, ["--events", str(events), "--breath", "loops"],
             ["--events", "--breath auto", "loops"])


def _refused(tube_and_take, tmp_path, capsys, extra, words):
    tube, take = tube_and_take
    out = tmp_path / "out"
    assert main(["apply", "--character", str(tube), "--motion", str(take), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tidal: error: "), err
    for word in words:
        assert word in err[0], (word, err[0])
    assert not out.exists() or not any(p.is_file() for p in out.rglob("*")), sorted(out.rglob("*"))
