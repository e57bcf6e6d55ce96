"""The breath score (``tidal.sim.score``) and what makes it (``tidal.characters.score``).

A score of one style's breaths drives the torso exactly as the style does; a score's breaths change
only at their boundaries and stand still through holds; the activity reproduces each preset at its
level; events and speech land where they are asked; bad events and subtitles are one line naming
the event or the cue.
"""
from __future__ import annotations

import numpy as np
import pytest

from tidal.characters.score import (
    SPEECH_MAX_INHALE_S,
    Cue,
    Event,
    build_score,
    read_events,
    read_speech,
)
from tidal.core.errors import InputError
from tidal.pipeline.config import load_style
from tidal.sim.score import BreathScore, ScoreBreath, score_of_style

FPS = 30.0


@pytest.fixture(scope="module")
def presets():
    return [(load_style(name), level) for name, level in (("casual", 0.0), ("walk", 1.0), ("run", 2.0))]


def test_a_score_of_one_styles_breaths_gives_that_styles_signals(presets):
    for style, _ in presets:
        score = score_of_style(style, 40.0)
        t = np.arange(0.0, 40.0, 1.0 / 360.0)
        for mine, theirs in zip(score.signals(t), style.signals(t)):
            np.testing.assert_allclose(mine, theirs, atol=1e-12)


def test_a_hold_stands_the_signals_still_and_the_breath_goes_on_after_it(presets):
    casual = presets[0][0]
    first = ScoreBreath.of_style(casual, 0.0)
    held = ScoreBreath(**{**first.to_mapping(), "hold_phase": 0.25, "hold_s": 3.0})
    score = BreathScore(breaths=(held, ScoreBreath.of_style(casual, held.end_s)))
    start = 0.25 * first.duration_s
    t = np.linspace(start, start + 3.0, 50)
    a, r = score.signals(t)
    assert np.ptp(a, axis=0).max() == 0.0 and np.ptp(r, axis=0).max() == 0.0
    # after the hold the breath takes up where it stopped
    after = score.signals(np.array([start + 3.0 + 0.5]))[1]
    np.testing.assert_allclose(after, casual.signals(np.array([start + 0.5]))[1], atol=1e-12)


def test_a_score_is_checked_and_round_trips_through_its_json(presets):
    casual = presets[0][0]
    a = ScoreBreath.of_style(casual, 0.0)
    with pytest.raises(InputError, match="start where the breath before it ends"):
        BreathScore(breaths=(a, ScoreBreath.of_style(casual, a.end_s + 0.5)))
    with pytest.raises(InputError, match="contraction ratios"):
        BreathScore(breaths=(ScoreBreath(**{**a.to_mapping(), "diaphragm_r": 0.0}),))
    score = score_of_style(casual, 12.0)
    assert BreathScore.from_mapping(score.to_mapping()) == score
    with pytest.raises(InputError, match="hold exactly the fields"):
        BreathScore.from_mapping({**score.to_mapping(), "breaths": [{"start_s": 0.0}]})


@pytest.mark.parametrize("level", [0.0, 1.0, 2.0])
def test_a_steady_level_breathes_its_preset(presets, level):
    style = {lv: s for s, lv in presets}[level]
    score = build_score(np.full(int(60 * FPS), level), FPS, presets)
    for b in score.breaths:
        assert b.rate_bpm == pytest.approx(style.rate_bpm, rel=1e-12)
        assert b.diaphragm_r == pytest.approx(style.diaphragm_r)
        assert b.intercostal_r_amplitude == pytest.approx(style.intercostal_r_amplitude)
        assert b.rectus_drive == (0.0 if style.rectus_r is None else 1.0)
    assert score.duration_s >= 60.0


def test_the_rate_changes_breath_by_breath_and_the_phase_never_jumps(presets):
    level = np.concatenate([np.zeros(int(10 * FPS)), np.linspace(0, 2, int(20 * FPS)), np.full(int(20 * FPS), 2.0)])
    score = build_score(level, FPS, presets)
    rates = np.array([b.rate_bpm for b in score.breaths])
    assert rates[0] == pytest.approx(15.0) and rates[-1] == pytest.approx(30.0)
    assert np.all(np.diff(rates) >= -1e-9)          # rising with the level
    t = np.arange(0.0, score.duration_s, 0.01)
    phase = score.breath_phase(t)
    wraps = np.flatnonzero(np.diff(phase) < 0) + 1   # the phase falls back only where a breath starts
    starts = score.starts
    assert all(np.min(np.abs(t[w] - starts)) < 0.011 for w in wraps)
    assert len(wraps) == len(score.breaths) - 1


def test_events_land_where_they_are_asked(presets):
    demand = np.zeros(int(60 * FPS))
    events = (Event("sigh", 12.0), Event("hold", 25.0, duration_s=4.0), Event("exhale_hold", 40.0, duration_s=2.0),
              Event("keys", 45.0, end_s=58.0, rate_bpm=10.0))
    score = build_score(demand, FPS, presets, events)
    calm = presets[0][0]
    sigh = next(b for b in score.breaths if b.kind == "sigh")
    assert sigh.start_s >= 12.0 and sigh.start_s - 12.0 < calm.period_s
    assert sigh.diaphragm_r < calm.diaphragm_r and sigh.duration_s > calm.period_s
    held = [b for b in score.breaths if b.hold_s > 0]
    assert [round(b.hold_s, 9) for b in held] == [4.0, 2.0]
    assert held[0].start_s + held[0].hold_phase * held[0].duration_s == pytest.approx(25.0)
    assert held[1].hold_phase == 1.0 and held[1].start_s <= 40.0 < held[1].end_s
    keyed = [b for b in score.breaths if 45.0 <= b.start_s < 58.0]
    assert keyed and all(b.rate_bpm == pytest.approx(10.0) for b in keyed)


def test_speech_inhales_quickly_in_the_gaps_and_exhales_through_each_phrase(presets):
    cues = (Cue(1, 6.0, 9.0, "a"), Cue(2, 9.6, 13.5, "b"), Cue(3, 14.4, 16.4, "c"), Cue(4, 17.0, 22.0, "d"),
            Cue(5, 22.5, 25.0, "e"))
    score = build_score(np.zeros(int(40 * FPS)), FPS, presets, cues=cues)
    speech = [b for b in score.breaths if b.kind == "speech"]
    assert len(speech) == len(cues)
    gaps = [(0.0, cues[0].start_s)] + [(a.end_s, b.start_s) for a, b in zip(cues, cues[1:])]
    for breath, (gap_start, gap_end), cue in zip(speech, gaps, cues):
        inhale_end = breath.start_s + breath.duration_s * breath.inhale_fraction
        assert gap_start - 1e-9 <= breath.start_s and inhale_end <= gap_end + 1e-9, (cue, breath)
        assert breath.duration_s * breath.inhale_fraction <= SPEECH_MAX_INHALE_S + 1e-9
        assert breath.inhale_fraction <= 0.20 + 1e-9
        assert breath.end_s >= cue.end_s - 1e-9               # the phrase is spoken on this exhale
    deeper = sorted(speech, key=lambda b: b.diaphragm_r)      # longer phrases, deeper inhales
    assert deeper[0].duration_s > deeper[-1].duration_s
    assert score.breaths[-1].kind == "breath"                 # back to the activity's breathing


@pytest.mark.parametrize("first", [0.7, 2.4, 3.0, 4.5])
def test_a_phrase_early_in_the_shot_still_inhales_before_it(presets, first):
    cues = (Cue(1, first, first + 3.0, "a"), Cue(2, first + 3.6, first + 7.0, "b"))
    score = build_score(np.zeros(int(20 * FPS)), FPS, presets, cues=cues)
    for cue in cues:
        inside = [b for b in score.breaths if cue.start_s - 1e-9 < b.start_s < cue.end_s - 1e-9]
        assert not inside, (cue, inside)          # no breath starts (inhales) inside a phrase
        speech = next(b for b in score.breaths if b.kind == "speech" and b.end_s >= cue.end_s - 1e-9)
        assert speech.start_s + speech.duration_s * speech.inhale_fraction <= cue.start_s + 1e-9


EVENTS_BAD = [
    ('[[event]]\nkind = "yawn"\ntime_s = 1.0\n', "event[0]", "yawn"),
    ('[[event]]\nkind = "sigh"\ntime_s = -1.0\n', "event[0] (sigh at -1.0 s) time_s", "-1"),
    ('[[event]]\nkind = "sigh"\ntime_s = 99.0\n', "within the shot", "99"),
    ('[[event]]\nkind = "sigh"\ntime_s = 9.0\n[[event]]\nkind = "sigh"\ntime_s = 3.0\n', "event[1]", "after the event"),
    ('[[event]]\nkind = "hold"\ntime_s = 5.0\nduration_s = 4.0\n[[event]]\nkind = "hold"\ntime_s = 7.0\n'
     'duration_s = 1.0\n', "event[1] (hold at 7.0 s)", "after the hold above it ends"),
    ('[[event]]\nkind = "hold"\ntime_s = 5.0\n', "event[0] (hold at 5.0 s)", "duration_s"),
    ('[[event]]\nkind = "keys"\ntime_s = 5.0\nend_s = 4.0\nrate_bpm = 10.0\n', "event[0]", "end after it starts"),
    ('[[event]]\nkind = "sigh"\ntime_s = 5.0\nduration_s = 1.0\n', "event[0]", "only the keys"),
]


@pytest.mark.parametrize("text, field, words", EVENTS_BAD)
def test_a_bad_events_file_is_one_line_naming_the_event(tmp_path, text, field, words):
    path = tmp_path / "events.toml"
    path.write_text(text)
    with pytest.raises(InputError) as refused:
        read_events(path, shot_s=30.0)
    line = str(refused.value)
    assert "\n" not in line and field in line and words in line, line


SRT = "1\n00:00:01,000 --> 00:00:03,500\nHello there.\n\n2\n00:00:04,100 --> 00:00:06,000\nHow are you?\n"


def test_a_subrip_file_reads_as_cues_with_a_bom_and_crlf(tmp_path):
    path = tmp_path / "lines.srt"
    path.write_bytes(b"\xef\xbb\xbf" + SRT.replace("\n", "\r\n").encode())
    cues = read_speech(path, shot_s=10.0)
    assert [(c.index, c.start_s, c.end_s, c.text) for c in cues] == [(1, 1.0, 3.5, "Hello there."),
                                                                      (2, 4.1, 6.0, "How are you?")]


@pytest.mark.parametrize("text, words", [
    (SRT.replace("00:00:01,000 --> 00:00:03,500", "00:00:01,000 -> 00:00:03,500"), "cue 1"),
    (SRT.replace("00:00:04,100 --> 00:00:06,000", "00:00:04,100 --> 00:00:04,000"), "cue 2 (00:00:04,100)"),
    (SRT.replace("00:00:04,100", "00:00:03,000"), "start after the cue above it ends"),
    (SRT.replace("00:00:06,000", "00:00:16,000"), "end within the shot"),
    ("", "at least one cue"),
])
def test_a_bad_subrip_file_is_one_line_naming_the_cue(tmp_path, text, words):
    path = tmp_path / "lines.srt"
    path.write_text(text)
    with pytest.raises(InputError) as refused:
        read_speech(path, shot_s=10.0)
    assert "\n" not in str(refused.value) and words in str(refused.value), str(refused.value)


@pytest.mark.slow
def test_a_simulated_sigh_holds_at_least_twice_the_breaths_before_it(presets):
    """The torso driven by a score (``simulate`` takes a score as it takes a style): the sigh's
    tidal volume, measured on the simulated lung volume, is at least twice each of the three
    breaths before it (measured 2.8 times)."""
    from tidal.pipeline.config import load_anatomy
    from tidal.sim.anatomy import build_torso
    from tidal.sim.simulate import simulate

    score = build_score(np.zeros(int(24 * FPS)), FPS, presets, (Event("sigh", 12.0),))
    recording = simulate(build_torso(load_anatomy()), score, seconds=score.duration_s, fps=FPS)
    t = recording.time - recording.time[0]

    def tidal_volume(b: ScoreBreath) -> float:
        inside = (t >= b.start_s) & (t < b.start_s + b.duration_s)
        return float(np.ptp(recording.lung_volume_l[inside]))

    k = next(i for i, b in enumerate(score.breaths) if b.kind == "sigh")
    before = [tidal_volume(b) for b in score.breaths[k - 3:k]]
    assert min(before) > 0.3
    assert tidal_volume(score.breaths[k]) >= 2.0 * max(before)
