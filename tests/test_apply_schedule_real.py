"""``tidal apply --breath loops`` on real motion capture: the blend of loops follows the activity.

131_01.bvh stands, walks about five seconds and stands again: the rate starts at the calm one and
climbs while walking, the climb lagging the onset; a jog (16_35) breathes faster and deeper than a
walk (02_01); the phase advances steadily at every frame. Skips when ``../shared/data`` is absent.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tidal.pipeline.cli import main

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
MAKEHUMAN = SHARED / "characters" / "makehuman" / "base.obj"
CMU = SHARED / "mocap" / "cmu"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not (MAKEHUMAN.is_file() and CMU.is_dir()),
                                 reason=f"real characters and mocap are in {SHARED}, absent here")]


@pytest.fixture(scope="module")
def schedules(tmp_path_factory, auto_breath):
    """Each motion applied with --breath loops into one folder (the three breath clips simulated once
    a session, ``auto_breath``)."""
    out = {}
    root = tmp_path_factory.mktemp("auto")
    for name in ("131_01", "02_01", "16_35"):
        folder = root / name
        auto_breath(folder)
        assert main(["apply", "--character", str(MAKEHUMAN), "--motion", str(CMU / f"{name}.bvh"), "--breath", "loops",
                     "--out", str(folder), "--formats", "vat", "--quiet"]) == 0
        out[name] = json.loads((folder / "vat" / "breath_schedule.json").read_text())
    return out


def _series(schedule, key) -> np.ndarray:
    return np.asarray([frame[key] for frame in schedule["frames"]], dtype=np.float64)


def _rate(schedule) -> np.ndarray:
    return _series(schedule, "rate_bpm")


def test_standing_breathes_calmly_and_walking_faster_with_a_lag(schedules):
    entry = schedules["131_01"]
    rate = _rate(entry)
    fps = entry["fps"]
    assert [st["name"] for st in entry["styles"]] == ["casual", "walk", "run"]
    calm = 15.0                                           # the casual preset's rate
    assert abs(rate[: int(fps)].mean() - calm) < 1.5      # the first second: standing, at rest rate
    assert rate.max() > rate[0] + 1.5                      # walking: faster
    peak = int(np.argmax(rate))
    assert peak > 3 * fps                                  # the climb lags: highest after seconds of walking


def test_a_jog_breathes_faster_and_deeper_than_a_walk(schedules):
    walk, jog = schedules["02_01"], schedules["16_35"]
    assert _rate(jog).mean() > _rate(walk).mean() + 1.0
    assert _series(jog, "tidal_volume_l").mean() > _series(walk, "tidal_volume_l").mean() + 0.1


def test_the_phase_advances_steadily(schedules):
    for entry in schedules.values():
        assert entry["phase_mode"] == "shared"
        phase = np.asarray([frame["styles"][0]["phase"] for frame in entry["frames"]])
        step = np.mod(np.diff(phase), 1.0)
        rate = _rate(entry)
        # one frame's advance is the rate of that frame or the next (the phase integrates the rate)
        low = np.minimum(rate[:-1], rate[1:]) / 60.0 / entry["fps"]
        high = np.maximum(rate[:-1], rate[1:]) / 60.0 / entry["fps"]
        assert np.all(step >= low * (1 - 1e-9)) and np.all(step <= high * (1 + 1e-9))
