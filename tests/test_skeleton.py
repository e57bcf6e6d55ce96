"""The skeleton: rod inertia of the bones (sim/rigid.py) and the skeleton's implicit step
(sim/skeleton.py), checked against closed forms, MuJoCo's own integration and dense linear algebra.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.config import load_anatomy, load_style
from sim.anatomy import build_torso
from sim.rigid import RigidBodySpec
from sim.simulate import MUJOCO_STEPS, SimulationDiverged, Simulator, simulate
from sim.skeleton import applied_force, implicit_accel, skeleton_step


# ---- rod inertia ---------------------------------------------------------------------------------
@pytest.mark.parametrize("mass", [0.7, 2.0])
def test_a_straight_rod_has_its_centre_of_mass_in_the_middle_and_m_l2_over_12(mass):
    """A uniform rod of length L along x: com at its middle, inertia m L^2 / 12 across it (the
    polyline's midpoint sum gives m L^2 / 12 (1 - 1/n^2) for n segments) plus the thickness term
    m r^2 / 2 on every axis."""
    start, length, n, radius = np.array([0.2, 0.5, -0.1]), 0.3, 40, 0.01
    line = start + np.linspace(0.0, length, n + 1)[:, None] * np.array([1.0, 0.0, 0.0])
    body = RigidBodySpec(name="rod", parent=0, origin=start, mass=mass, com=None, inertia=None, joint="free",
                         polyline=line, radius=radius).with_rod_inertia()
    np.testing.assert_allclose(body.com, start + [length / 2, 0.0, 0.0], rtol=0, atol=1e-15)
    across = mass * length ** 2 / 12 * (1 - 1 / n ** 2)
    thickness = 0.5 * mass * radius ** 2
    np.testing.assert_allclose(body.inertia, np.diag([thickness, across + thickness, across + thickness]),
                               rtol=1e-12, atol=1e-15)


def test_every_bone_has_its_centre_of_mass_on_its_own_centre_line():
    model = build_torso(load_anatomy())
    mj = mujoco.MjModel.from_xml_string(model.mjcf)
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    anchors = np.asarray(model.anchor_rest)
    for body in range(2, mj.nbody):  # ribs and sternum (the spine's com is given in the config)
        points = anchors[model.anchor_body == body]
        low, high = points.min(axis=0) - 0.02, points.max(axis=0) + 0.02
        assert ((data.xipos[body] > low) & (data.xipos[body] < high)).all(), model.body_names[body]


# ---- the implicit step ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model():
    return build_torso(load_anatomy())


def running(model, steps=200):
    """A Simulator and its state after ``steps`` casual steps, and the signals."""
    style = load_style("casual")
    sim = Simulator(model)
    state = sim.initial_state()
    t = np.arange(steps + 10) * model.timestep
    chan_a, chan_r = style.signals_with_activation_dynamics(t, model.activation_rise_s, model.activation_fall_s)
    for n in range(steps):
        sim.step(state, chan_a, chan_r, n)
    return sim, state, chan_a, chan_r


def test_the_default_integrator_steps_the_skeleton_implicitly(model):
    sim = Simulator(model)
    assert model.implicit_stiffness and sim.implicit_dt == model.timestep and sim.skeleton is not None
    factor = sim.skeleton.factor
    assert np.array_equal(factor, np.tril(factor)) and (np.diag(factor) > 0).all()


def test_mujoco_takes_exactly_the_implicit_acceleration(model):
    """After the skeleton step, MuJoCo's own Euler step changes qvel by dt times the acceleration
    solved for, (M + dt D + dt C) qacc = f - h K_joint qvel (checked with a dense solve)."""
    sim, state, chan_a, chan_r = running(model)
    m, d = sim.mj, state.data
    mujoco.mj_step1(m, d)
    sim.forces_and_soft_step(state, chan_a, chan_r, 200)
    qacc = sim.skeleton.accel.copy()
    f = d.qfrc_smooth.copy()  # the force with qfrc_applied zero (computed by the skeleton step)
    matrix = sim.skeleton.factor @ sim.skeleton.factor.T
    np.testing.assert_allclose(matrix @ qacc, f - sim.skeleton.stiffness_dt * d.qvel, rtol=1e-9,
                               atol=1e-9 * np.abs(f).max())
    qvel = d.qvel.copy()
    mujoco.mj_step2(m, d)
    np.testing.assert_allclose((d.qvel - qvel) / model.timestep, qacc, rtol=1e-7, atol=1e-7 * np.abs(qacc).max())


def test_compiled_and_python_skeleton_steps_agree_to_the_bit(model):
    if MUJOCO_STEPS is None:
        pytest.skip("MuJoCo's library file is not beside the bindings: only the Python path runs")
    sim, state, chan_a, chan_r = running(model, steps=50)
    m, d = sim.mj, state.data
    mujoco.mj_step1(m, d)
    sim.forces_and_soft_step(state, chan_a, chan_r, 50)  # compiled
    compiled = d.qfrc_applied.copy()
    sim.skeleton.apply(m, d)                               # the bindings, same inputs
    assert np.array_equal(d.qfrc_applied, compiled)
    assert np.abs(compiled).max() > 0.0


def test_implicit_accel_is_a_cholesky_solve():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(9, 9))
    matrix = a @ a.T + 9 * np.eye(9)
    factor = np.linalg.cholesky(matrix)
    f, qvel, k = rng.normal(size=9), rng.normal(size=9), rng.uniform(size=9)
    out = np.zeros(9)
    implicit_accel(f, qvel, factor, k, out)
    np.testing.assert_allclose(out, np.linalg.solve(matrix, f - k * qvel), rtol=1e-12)
    product, applied = rng.normal(size=9), np.zeros(9)
    applied_force(product, k, out, f, applied)
    np.testing.assert_allclose(applied, product + k * out - f, rtol=1e-15)
    assert skeleton_step is not None


@pytest.mark.slow
def test_the_semi_implicit_step_diverges_where_the_implicit_one_holds():
    """At the default 1/360 s step, damping-only implicit integration blows up within a second; the
    default integrator runs the same breath (and 1/1440 s, semi-implicit, gives the same volume)."""
    style = load_style("casual")
    semi = build_torso(load_anatomy(overrides=['integrator="semi_implicit_euler"']))
    with pytest.raises(SimulationDiverged):
        simulate(semi, style, seconds=1.0, fps=60.0, warmup_s=1.0)
    implicit = build_torso(load_anatomy())
    fine = build_torso(load_anatomy(overrides=['integrator="semi_implicit_euler"', f"timestep={1 / 1440!r}"]))
    from sim.measure import compute_metrics

    volumes = [compute_metrics(simulate(m, style, seconds=2 * style.period_s, fps=30.0, warmup_s=12.0), m,
                               style)["tidal_volume_l"] for m in (implicit, fine)]
    assert volumes[0] == pytest.approx(volumes[1], rel=0.01)
