"""``tidal simulate`` end to end with a stand-in simulation: what it writes, prints and returns.

The torso builder, the step loop and the measurements are replaced by small fakes so this file
tests the command line and its outputs alone, in a fraction of a second.
"""
from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.plots import plot_ribs, plot_volume
from sim.recording import Recording

FRAMES = 120
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def fake_recording(frames: int = FRAMES, fps: float = 60.0) -> Recording:
    """A small, valid Recording: a 4 s sine breath of 0.5 L and ribs rotating a few degrees."""
    t = np.arange(frames) / fps
    breath = np.sin(2 * np.pi * t / 4.0)
    ribs = np.outer(breath, np.linspace(1.0, 5.0, 20))
    return Recording(
        fps=fps, time=t, lung_volume_l=2.5 + 0.25 * breath, gut_volume_l=np.full(frames, 3.0),
        thorax_vertices=np.zeros((frames, 4, 3)), thorax_faces=np.array([[0, 1, 2], [0, 2, 3]]),
        gut_vertices=np.zeros((frames, 4, 3)), gut_faces=np.array([[0, 1, 2], [0, 2, 3]]),
        rib_angles_deg=ribs, body_names=("spine",), body_positions=np.zeros((frames, 1, 3)),
        body_quaternions=np.tile([1.0, 0, 0, 0], (frames, 1, 1)), landmark_names=("navel",),
        landmarks=np.zeros((frames, 1, 3)), activation=np.zeros((frames, 4)),
        contraction=np.ones((frames, 4)), meta={"style": "casual"})


class FakeDiverged(Exception):
    def __init__(self, time_s: float, group: str, message: str):
        super().__init__(message)
        self.time_s, self.group = time_s, group


@pytest.fixture
def fake_sim(monkeypatch):
    """Install fake sim.simulate and sim.measure; returns a dict recording the calls."""
    calls: dict = {}

    def simulate(model, style, seconds, fps=60.0, warmup_s=None, progress=False):
        calls["simulate"] = dict(style=style.name, seconds=seconds, fps=fps, warmup_s=warmup_s,
                                 progress=progress)
        if calls.get("diverge"):
            raise FakeDiverged(1.25, "intercostals", calls["diverge"])
        return fake_recording()

    def compute_metrics(recording, model, style, wall_seconds):
        return {"style": style.name, "sim_seconds": 2.0, "wall_seconds": float(wall_seconds),
                "real_time_factor": np.float64(4.0), "tidal_volume_l": np.float32(0.5),
                "rib_rotation_deg": np.linspace(1, 5, 20), "element_counts": {"rectus": np.int64(8)}}

    def target_rows(metrics, baseline=None):
        return [("tidal volume", "0.50 L", "0.4-0.6 L", True),
                ("breath rate", "15.0 b/min", "12-20 b/min", False),
                ("element count", "8", "", None)]

    simulate_module = types.ModuleType("sim.simulate")
    simulate_module.simulate, simulate_module.SimulationDiverged = simulate, FakeDiverged
    measure_module = types.ModuleType("sim.measure")
    measure_module.compute_metrics, measure_module.target_rows = compute_metrics, target_rows
    anatomy_module = types.ModuleType("sim.anatomy")
    anatomy_module.AnatomyConfig = types.SimpleNamespace(from_mapping=lambda data: data)
    anatomy_module.build_torso = lambda cfg: object()
    monkeypatch.setitem(sys.modules, "sim.simulate", simulate_module)
    monkeypatch.setitem(sys.modules, "sim.measure", measure_module)
    monkeypatch.setitem(sys.modules, "sim.anatomy", anatomy_module)
    return calls


def test_simulate_writes_recording_metrics_and_plots(tmp_path, capsys, fake_sim):
    out = tmp_path / "casual"
    status = main(["simulate", "--style", "casual", "--seconds", "2", "--fps", "30",
                   "--warmup", "0.5", "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "recording.npz", "ribs.png",
                                                     "volume.png"]
    assert fake_sim["simulate"] == dict(style="casual", seconds=2.0, fps=30.0, warmup_s=0.5,
                                        progress=True)
    text = (out / "metrics.json").read_text()
    metrics = json.loads(text)
    assert list(metrics) == sorted(metrics) and text.startswith('{\n  "element_counts"')
    assert metrics["tidal_volume_l"] == 0.5 and metrics["element_counts"] == {"rectus": 8}
    assert len(metrics["rib_rotation_deg"]) == 20
    assert Recording.load_npz(out / "recording.npz").frame_count == FRAMES
    for name in ("volume.png", "ribs.png"):
        assert (out / name).read_bytes().startswith(PNG_SIGNATURE)
    lines = captured.out.splitlines()
    assert any(line.startswith("tidal volume") and line.endswith(" met") for line in lines)
    assert any(line.startswith("breath rate") and line.endswith("NOT met") for line in lines)


def test_default_output_folder_is_named_after_the_style(tmp_path, monkeypatch, capsys, fake_sim):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--seconds", "2", "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert fake_sim["simulate"]["progress"] is False
    assert (tmp_path / "out" / "casual" / "metrics.json").is_file()


@pytest.mark.parametrize("message", [
    "simulation diverged at t = 1.250 s in intercostals (stretch > 10x)",  # already says when, where
    "stretch > 10x",                                                       # says neither
])
def test_divergence_is_one_line_exit_3_and_writes_nothing(tmp_path, capsys, fake_sim, message):
    fake_sim["diverge"] = message
    out = tmp_path / "casual"
    status = main(["simulate", "--seconds", "2", "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 3
    lines = captured.err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("tidal: error: simulation diverged at t = 1.250 s in intercostals")
    assert lines[0].count("diverged") == 1 and "stretch > 10x" in lines[0]
    assert not out.exists()


def test_styles_lists_every_preset_with_its_values(capsys):
    assert main(["styles"]) == 0
    out = capsys.readouterr().out
    for name, values in {"casual": ("15", "0.85", "0.92 ± 0.08"), "slow_deep": ("12", "0.80", "0.80 ± 0.20"),
                         "panting": ("60", "0.80", "0.88 ± 0.12"),
                         "forced_exhale": ("0.80", "0.80 ± 0.20", "0.50")}.items():
        row = next(line for line in out.splitlines() if line.startswith(name + " "))
        for value in values:
            assert value in row


def test_plots_are_deterministic_png_without_software_stamp(tmp_path):
    recording = fake_recording()
    first, second = tmp_path / "a.png", tmp_path / "b.png"
    for path in (first, second):
        plot_volume({"casual": recording, "slow": recording}, path)
    assert first.read_bytes() == second.read_bytes()
    plot_ribs(recording, first)
    plot_ribs(recording, second)
    data = first.read_bytes()
    assert data == second.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (800, 450)
    assert b"matplotlib" not in data.lower()
