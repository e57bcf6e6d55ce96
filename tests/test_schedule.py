"""The breath schedule of ``--breath auto`` (characters.schedule) and the walk/run exertion presets.

Checked on synthetic motions (a root and four children, moving at set speeds): the exertion level
follows the speed; the breath rate rises after a walk starts with a quick part then a slow one, and
falls back more slowly after it stops; every style's phase advances by exactly dt / period each frame;
blended clip weights change by no more than the clips' own steps and the blend's allow; a run breathes
faster and deeper than a walk. On CMU motion capture (when ../shared/data is there): walking reads
higher than standing, a jog higher than a walk.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tidal.characters.breathing import fixed_style_weights
from tidal.characters.model import Motion
from tidal.characters.schedule import (
    FAST_FRACTION,
    FAST_TAU_S,
    SLOW_TAU_DOWN_S,
    SLOW_TAU_UP_S,
    ScheduleStyle,
    activity,
    blended_shape_names,
    blended_weights,
    breath_schedule,
    clip_weights_at_phase,
    schedule,
    style_weights,
    ventilation_demand,
)
from tidal.pipeline.config import load_style, preset_names

FPS = 30.0
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap" / "cmu"
#: tidal volumes measured with `tidal simulate --style NAME --seconds 30` (README; walk.toml, run.toml)
MEASURED_TIDAL_VOLUME_L = {"casual": 0.501, "walk": 0.982, "run": 1.960}


def preset_styles() -> list[ScheduleStyle]:
    """Rest, walk and run at the presets' own periods and measured volumes."""
    return [ScheduleStyle(name, level, load_style(name).period_s, MEASURED_TIDAL_VOLUME_L[name])
            for name, level in (("casual", 0.0), ("walk", 1.0), ("run", 2.0))]


def moving_motion(segments: list[tuple[float, float]], fps: float = 60.0) -> Motion:
    """A root (1 m up) and four children that never rotate, moving along +Z: (seconds, speed [m/s]) each."""
    speed = np.concatenate([np.full(int(round(seconds * fps)), v) for seconds, v in segments])
    z = np.concatenate([[0.0], np.cumsum(speed[:-1]) / fps])
    frames = speed.size
    rotations = np.zeros((frames, 5, 4))
    rotations[..., 0] = 1.0
    return Motion(joint_names=("Hips", "Spine", "LeftLeg", "RightLeg", "Head"),
                  parents=np.array([-1, 0, 0, 0, 1]),
                  offsets=np.array([[0, 1, 0], [0, 0.3, 0], [0.1, -0.5, 0], [-0.1, -0.5, 0], [0, 0.4, 0]], float),
                  fps=fps, rotations=rotations,
                  root_positions=np.stack([np.zeros(frames), np.ones(frames), z], axis=1))


def at(seconds: float) -> int:
    return int(round(seconds * FPS))


@pytest.fixture(scope="module")
def walk_bout():
    """20 s standing, 60 s walking at 1.5 m/s, 40 s standing, scheduled over rest/walk/run."""
    motion = moving_motion([(20.0, 0.0), (60.0, 1.5), (40.0, 0.0)])
    return motion, breath_schedule(motion, FPS, preset_styles())


# ----------------------------------------------------------------------------------------------------
# exertion and its time course

def test_level_follows_standing_walking_standing(walk_bout):
    _, s = walk_bout
    assert s.frame_count == at(120.0)
    np.testing.assert_allclose(s.levels[at(1):at(19)], 0.0, atol=0.02)
    np.testing.assert_allclose(s.levels[at(21):at(79)], 1.0, atol=0.02)
    np.testing.assert_allclose(s.levels[at(81):], 0.0, atol=0.02)


def test_rate_rises_quickly_then_slowly_and_recovers_more_slowly(walk_bout):
    _, s = walk_bout
    rest = s.rate_bpm[at(15)]
    end_of_walk = s.rate_bpm[at(80) - 1]
    rise = end_of_walk - rest
    assert rest == pytest.approx(load_style("casual").rate_bpm)
    assert rise > 3.0                                   # breaths/min above standing
    early = (s.rate_bpm[at(25)] - rest) / rise          # 5 s after the onset
    assert 0.2 < early < 0.8                            # the fast component, but not all of the rise
    # the rise goes on to the end of the walk (the slow component), it has not levelled off by 5 s
    assert s.rate_bpm[at(50)] > s.rate_bpm[at(25)] + 0.1 * rise
    up = s.rate_bpm[at(20):at(80)] - rest
    down = end_of_walk - s.rate_bpm[at(80):]
    t_up = np.argmax(up >= 0.5 * rise) / FPS
    t_down = np.argmax(down >= 0.5 * rise) / FPS
    assert up.max() >= 0.5 * rise and down.max() >= 0.5 * rise
    assert t_down > t_up, (t_up, t_down)
    # and it really comes back: 40 s after stopping, most of the way to rest
    assert s.rate_bpm[-1] - rest < 0.5 * rise


def test_demand_step_follows_the_two_exponentials():
    """A step 0 -> 2 and back: the sum of a fast and a slow first-order response, exactly, frame by frame."""
    level = np.concatenate([np.zeros(at(10)), np.full(at(200), 2.0), np.zeros(at(300))])
    d = ventilation_demand(level, FPS)
    on, off = d[at(10):at(210)], d[at(210):]
    assert np.all(np.diff(on) >= 0) and np.all(np.diff(off) <= 0)
    assert d.min() >= 0.0 and d.max() <= 2.0
    t_on = np.arange(1, on.size + 1) / FPS          # the first frame of the step already moves
    fast_on = 2.0 * (1.0 - np.exp(-t_on / FAST_TAU_S))
    slow_on = 2.0 * (1.0 - np.exp(-t_on / SLOW_TAU_UP_S))
    np.testing.assert_allclose(on, FAST_FRACTION * fast_on + (1 - FAST_FRACTION) * slow_on, atol=1e-9)
    t_off = np.arange(1, off.size + 1) / FPS
    expected_off = (FAST_FRACTION * fast_on[-1] * np.exp(-t_off / FAST_TAU_S)
                    + (1 - FAST_FRACTION) * slow_on[-1] * np.exp(-t_off / SLOW_TAU_DOWN_S))
    np.testing.assert_allclose(off, expected_off, atol=1e-9)
    assert SLOW_TAU_DOWN_S > SLOW_TAU_UP_S > 10 * FAST_TAU_S


def test_limbs_moving_in_place_count_as_exertion():
    """No root motion, feet swinging 40 degrees at 1 Hz under the hips: exertion from the limbs alone."""
    frames, fps = 600, 60.0
    t = np.arange(frames) / fps
    angle = np.radians(20.0) * np.sin(2 * np.pi * t)
    rotations = np.zeros((frames, 5, 4))
    rotations[..., 0] = 1.0
    for j, sign in ((1, 1.0), (2, -1.0)):     # the two thighs swing in antiphase about X
        rotations[:, j, 0] = np.cos(sign * angle / 2)
        rotations[:, j, 1] = np.sin(sign * angle / 2)
    motion = Motion(joint_names=("Hips", "LeftUpLeg", "RightUpLeg", "LeftFoot", "RightFoot"),
                    parents=np.array([-1, 0, 0, 1, 2]),
                    offsets=np.array([[0, 1, 0], [0.1, 0, 0], [-0.1, 0, 0], [0, -0.9, 0], [0, -0.9, 0]], float),
                    fps=fps, rotations=rotations, root_positions=np.tile([0.0, 1.0, 0.0], (frames, 1)))
    in_place = activity(motion, FPS, limbs=(3, 4))
    root_only = activity(motion, FPS, limbs=())
    np.testing.assert_allclose(root_only, 0.0)
    assert np.median(in_place) > 0.5


# ----------------------------------------------------------------------------------------------------
# the blend: weights, phases, clip weights

def test_style_weights_are_piecewise_linear_and_sum_to_one():
    w = style_weights(np.array([-1.0, 0.0, 0.25, 1.0, 1.5, 2.0, 3.0]), [0.0, 1.0, 2.0])
    np.testing.assert_allclose(w, [[1, 0, 0], [1, 0, 0], [0.75, 0.25, 0], [0, 1, 0], [0, 0.5, 0.5], [0, 0, 1],
                                   [0, 0, 1]], atol=1e-15)
    # any order of the styles
    np.testing.assert_allclose(style_weights(np.array([0.25]), [1.0, 0.0, 2.0]), [[0.25, 0.75, 0.0]])


def test_each_style_on_its_own_phase_advances_by_dt_over_its_period(walk_bout):
    motion, _ = walk_bout
    s = breath_schedule(motion, FPS, preset_styles(), shared_phase=False)
    assert s.to_json()["phase_mode"] == "per_style"
    assert np.all((s.phases >= 0.0) & (s.phases < 1.0))
    np.testing.assert_allclose(s.weights.sum(axis=1), 1.0, atol=1e-12)
    step = np.mod(np.diff(s.phases, axis=0), 1.0)
    for i, period in enumerate(s.style_periods_s):
        np.testing.assert_allclose(step[:, i], (1.0 / FPS) / period, rtol=0, atol=1e-9)


def synthetic_clip(frames: int, shapes: int, period_s: float, seed: int) -> SimpleNamespace:
    """A looping clip: smooth periodic weights in [0, 1] (a few harmonics), F frames over one period."""
    rng = np.random.default_rng(seed)
    phase = np.arange(frames)[:, None] / frames
    amp, shift = rng.uniform(0.2, 1.0, (3, shapes)), rng.uniform(0, 2 * np.pi, (3, shapes))
    raw = sum(amp[h] * np.cos(2 * np.pi * (h + 1) * phase + shift[h]) for h in range(3))
    weights = (raw - raw.min(axis=0)) / np.ptp(raw, axis=0)
    return SimpleNamespace(weights=weights, period_s=period_s, fps=frames / period_s)


@pytest.mark.parametrize("shared", [False, True])
def test_blended_weights_never_jump(walk_bout, shared):
    """Bound, per style i and shape k, frame to frame:

    |Δ(w_i c_ik(φ_i))| <= |Δw_i| max|c_ik| + w_i |Δc_ik(φ_i)|, and the clip, linear between frames, moves
    by at most (its frames per step) x (its largest step between neighbouring frames, the wrap
    included): F_i Δφ_i max_f |c_ik[f+1] - c_ik[f]|, with Δφ_i = dt / period_i (or the shared phase's
    step, dt x rate / 60). The blend weights themselves change by at most |Δdemand| / (level gap).
    """
    motion, _ = walk_bout
    styles = preset_styles()
    s = breath_schedule(motion, FPS, styles, shared_phase=shared)
    clips = [synthetic_clip(120, 3, styles[0].period_s, 1), synthetic_clip(90, 2, styles[1].period_s, 2),
             synthetic_clip(56, 4, styles[2].period_s, 3)]
    w = blended_weights(clips, s)
    assert w.shape == (s.frame_count, 9)
    assert len(blended_shape_names(clips, s)) == 9
    change = np.abs(np.diff(w, axis=0))
    dw = np.abs(np.diff(s.weights, axis=0))
    assert dw.max() <= np.abs(np.diff(s.demand)).max() / 1.0 + 1e-12       # level gaps are 1
    step = np.mod(np.diff(s.phases, axis=0), 1.0)
    column = 0
    for i, clip in enumerate(clips):
        c = clip.weights
        frames, shapes = c.shape
        own_step = np.abs(np.diff(np.concatenate([c, c[:1]]), axis=0)).max(axis=0)     # (K,)
        bound = (dw[:, i:i + 1] * np.abs(c).max(axis=0)
                 + np.maximum(s.weights[1:, i:i + 1], s.weights[:-1, i:i + 1]) * frames * step[:, i:i + 1] * own_step)
        assert np.all(change[:, column:column + shapes] <= bound + 1e-12)
        column += shapes
    # in all: no more than the largest step of any clip between its frames plus the largest blend step
    # (every clip here has about one frame per output frame; 0.07 measured against a bound of 0.155)
    largest_clip_step = max(np.abs(np.diff(np.concatenate([c.weights, c.weights[:1]]), axis=0)).max()
                            for c in clips)
    assert change.max() <= largest_clip_step * 1.01 + dw.max() + 1e-12
    assert change.max() < 0.2


def test_a_single_style_plays_like_the_fixed_style():
    clip = synthetic_clip(120, 3, 4.0, 7)
    s = schedule(np.zeros(at(20)), [(0.0, 4.0)], FPS)
    np.testing.assert_allclose(blended_weights([clip], s), fixed_style_weights(clip, s.times), atol=1e-12)
    np.testing.assert_allclose(clip_weights_at_phase(clip.weights, np.array([0.0, 0.5, 1.0])),
                               clip.weights[[0, 60, 0]], atol=1e-15)


def test_shared_phase_follows_the_blended_rate(walk_bout):
    motion, _ = walk_bout
    s = breath_schedule(motion, FPS, preset_styles(), shared_phase=True)
    assert np.all(s.phases == s.phases[:, :1])
    step = np.mod(np.diff(s.phases[:, 0]), 1.0)
    np.testing.assert_allclose(step, s.rate_bpm[:-1] / 60.0 / FPS, rtol=0, atol=1e-9)


def test_a_run_is_faster_and_deeper_than_a_walk():
    walk = breath_schedule(moving_motion([(10.0, 0.0), (400.0, 1.5)]), FPS, preset_styles())
    run = breath_schedule(moving_motion([(10.0, 0.0), (400.0, 3.0)]), FPS, preset_styles())
    assert walk.levels[-1] == pytest.approx(1.0, abs=0.02) and run.levels[-1] == pytest.approx(2.0, abs=0.02)
    # steady state: close to the walk's and the run's own rates and volumes
    assert walk.rate_bpm[-1] == pytest.approx(load_style("walk").rate_bpm, abs=0.2)
    assert run.rate_bpm[-1] == pytest.approx(load_style("run").rate_bpm, abs=0.3)
    assert run.rate_bpm[-1] > walk.rate_bpm[-1] + 5.0
    assert run.tidal_volume_l[-1] > walk.tidal_volume_l[-1] + 0.5
    assert walk.tidal_volume_l[-1] == pytest.approx(MEASURED_TIDAL_VOLUME_L["walk"], abs=0.02)


def test_to_json_lists_each_frames_styles(walk_bout):
    _, s = walk_bout
    data = json.loads(json.dumps(s.to_json(), allow_nan=False))
    assert data["frame_count"] == s.frame_count == len(data["frames"])
    assert [st["name"] for st in data["styles"]] == ["casual", "walk", "run"]
    frame = data["frames"][at(50)]
    assert [e["style"] for e in frame["styles"]] == ["casual", "walk", "run"]
    assert sum(e["weight"] for e in frame["styles"]) == pytest.approx(1.0)
    assert frame["dominant"] == "walk" and frame["rate_bpm"] == pytest.approx(s.rate_bpm[at(50)])
    assert all(0.0 <= e["phase"] < 1.0 for e in frame["styles"])
    # a style of unknown volume: null where it has weight, never NaN in the file
    unknown = schedule(np.array([0.0, 0.5, 1.0]), [(0.0, 4.0, 0.5), (1.0, 3.0)], FPS).to_json()
    assert [f["tidal_volume_l"] for f in unknown["frames"]] == [0.5, None, None]


def test_bad_styles_are_refused():
    with pytest.raises(ValueError, match="levels must differ"):
        schedule(np.zeros(3), [(0.0, 4.0), (0.0, 3.0)], FPS)
    with pytest.raises(ValueError, match="period_s"):
        schedule(np.zeros(3), [(0.0, 0.0)], FPS)
    with pytest.raises(ValueError, match="one clip per style"):
        blended_weights([], schedule(np.zeros(3), [(0.0, 4.0)], FPS))


# ----------------------------------------------------------------------------------------------------
# real motion capture

def cmu(name: str):
    if not DATA.is_dir():
        pytest.skip(f"CMU motion capture not found at {DATA} (the shared data folder is absent)")
    from tidal.characters.bvh import read_bvh

    return read_bvh(DATA / f"{name}.bvh")


def test_cmu_walking_reads_higher_than_standing():
    """131_01: standing about 1 s, walking (the root moves about 2.6 m), standing again."""
    motion = cmu("131_01")
    level = activity(motion, FPS)
    standing_start, walking, standing_end = level[:at(0.8)], level[at(3.0):at(6.0)], level[-at(1.0):]
    assert np.mean(walking) > 0.6
    assert np.mean(walking) > np.mean(standing_start) + 0.5
    assert np.mean(walking) > np.mean(standing_end) + 0.5


def test_cmu_jog_reads_higher_than_walk():
    jog, walk = activity(cmu("16_35"), FPS), activity(cmu("02_01"), FPS)
    assert np.median(jog) > np.median(walk) + 0.5
    assert 0.6 < np.median(walk) < 1.3 and np.median(jog) > 1.5


# ----------------------------------------------------------------------------------------------------
# the exertion presets

def test_walk_and_run_presets_load():
    assert {"walk", "run"} <= set(preset_names())
    casual, walk, run = load_style("casual"), load_style("walk"), load_style("run")
    assert 18.0 <= walk.rate_bpm <= 22.0 and 30.0 <= run.rate_bpm <= 40.0
    assert casual.rate_bpm < walk.rate_bpm < run.rate_bpm
    assert walk.rectus_r is None and run.rectus_r is not None     # active expiration when running
    assert math.isclose(walk.period_s, 3.0) and run.name == "run"
