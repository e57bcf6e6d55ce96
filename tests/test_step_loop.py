"""The compiled step loop (``sim.simulate.run_steps``, MuJoCo's C functions called from numba) gives
exactly what the same calls made one by one from Python give: every recorded array, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

import sim.simulate as simulate_module
from pipeline.config import load_style
from sim.simulate import simulate


def test_mujoco_is_called_from_the_compiled_loop():
    assert simulate_module.MUJOCO_STEPS is not None, "libmujoco was not found beside the mujoco package"


@pytest.mark.parametrize("style", ["casual", "panting"])
def test_the_compiled_loop_records_the_same_bits_as_python_steps(model, monkeypatch, style):
    breath = load_style(style)
    compiled = simulate(model, breath, seconds=1.0, fps=60.0, warmup_s=0.5)
    monkeypatch.setattr(simulate_module, "MUJOCO_STEPS", None)
    stepped = simulate(model, breath, seconds=1.0, fps=60.0, warmup_s=0.5)
    for name in ("time", "lung_volume_l", "gut_volume_l", "thorax_vertices", "gut_vertices", "rib_angles_deg",
                 "body_positions", "body_quaternions", "landmarks"):
        a, b = getattr(compiled, name), getattr(stepped, name)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), name
    assert np.ptp(compiled.lung_volume_l) > 0.0   # it breathed
