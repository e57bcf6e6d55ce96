"""The coupled step and the run loop.

Each step: MuJoCo computes the skeleton's kinematics (``mj_step1``, or with the default integrator
the part of it that step needs, ``sim.skeleton.skeleton_begin``); one numba kernel reads the
anchor points and velocities, computes every element force and the gut pressure, turns forces on
anchors into force + torque about each body's centre of mass (``xfrc_applied``) and advances the
soft vertices; the skeleton is then integrated with the same dt, by ``sim.skeleton``'s implicit step
with the default integrator (every stiffness implicit, so the step is not bounded by the stiffest
spring), else by MuJoCo (``mj_step2``). The steps
between recorded frames run in one compiled loop (:func:`run_steps`) that calls MuJoCo's C
functions itself, so Python runs once a frame, not once a step; a frame's measurements are one
compiled call too (:func:`record_frame`); everything per element or per vertex is in the kernels.
"""
from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from tidal.core.kernel_cache import drop_stale_kernels
from tidal.core.rotations import rotation_angle_about

from .control import CHANNEL_COUNT, BreathStyle, first_order_activation
from .kernel_arrays import (
    CoupledArrays,
    Elements,
    FrameArrays,
    Gut,
    Integration,
    Measures,
    MujocoFunctions,
    Nodes,
    Signals,
    SkeletonArrays,
    mujoco_views,
)
from .model import TorsoModel
from .muscles import anchor_forces_to_bodies, anchor_kinematics, element_forces, element_vector
from .recording import Recording
from .score import BreathScore, with_lead_in
from .skeleton import SkeletonStep, mujoco_functions, skeleton_begin, skeleton_step
from .soft import integrate_gut, integrate_vertices, mesh_volume_indexed, pressure_forces

drop_stale_kernels(__name__)   # numba's cache misses edits to other files (core.kernel_cache)

#: An element stretched beyond this fraction of its rest length (or an attachment spring longer
#: than ATTACHMENT_LIMIT) means the simulation has blown up; no breathing motion comes near it.
STRAIN_LIMIT = 1.0
ATTACHMENT_LIMIT = 0.05  # m
#: Warm-up lasts at least this long [s] (rounded up to whole breaths) so every style starts recording
#: from a steady cycle: the gut and the cage settle under gravity within about two breaths.
MIN_WARMUP_S = 12.0
STRAIN_CHECK_PERIOD_S = 0.25  #: s between full strain checks (non-finite values are checked every frame)
#: s of steps whose control signals are made at a time (rounded to whole frames' steps), as the run
#: reaches them: rows for every step of the run (t, a and r: 72 B a step, 32 MB for 600 s) held next to
#: the frames would make a run's memory grow 7 % faster than the recording it writes.
SIGNAL_BLOCK_S = 1.0
RIB_BLOCK_FRAMES = 256   #: frames whose rib angles are computed at once (from their joints' quaternions)


def _keep_mujoco_warning(message: str) -> None:
    """MuJoCo's warning hook. By default MuJoCo prints warnings to the terminal and appends them to
    MUJOCO_LOG.TXT in the working folder; tidal detects instability itself (``check_finite``) and
    reports it in one line, so the text is only kept for that report."""
    LAST_MUJOCO_WARNING[:] = [" ".join(message.split())]


LAST_MUJOCO_WARNING: list[str] = []
mujoco.set_mju_user_warning(_keep_mujoco_warning)


def _mujoco_library() -> ctypes.CDLL | None:
    """The MuJoCo library the Python bindings load, or None when its file is not where the bindings
    keep it. Loading the same file again returns the library already loaded (one copy, one set of
    MuJoCo's global callbacks)."""
    folder = Path(mujoco.__file__).parent
    found = sorted(folder.glob("libmujoco.so*")) + sorted(folder.glob("libmujoco*.dylib")) + \
        sorted(folder.glob("mujoco.dll"))
    if not found:
        return None
    try:
        return ctypes.CDLL(str(found[0]))
    except OSError:
        return None


def _mujoco_step_functions(library: ctypes.CDLL | None) -> MujocoFunctions | None:
    """``mj_step1`` and ``mj_step2`` of ``library`` as ctypes functions a numba kernel can call
    (model and data passed as their addresses), and the skeleton step's seven
    (:func:`tidal.sim.skeleton.mujoco_functions`); None without the library. ``size_t`` stands for the
    pointers: the same width and calling convention."""
    if library is None:
        return None
    try:
        prototype = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t)
        return MujocoFunctions(prototype(("mj_step1", library)), prototype(("mj_step2", library)),
                               *mujoco_functions(library))
    except AttributeError:
        return None


MUJOCO_STEPS = _mujoco_step_functions(_mujoco_library())


def compiled_addresses(mj: mujoco.MjModel, data: mujoco.MjData | None = None) -> tuple[int, int] | None:
    """The model's and data's addresses for the compiled loops that call MuJoCo's C functions, or None
    when those loops cannot run (``MUJOCO_STEPS`` not loaded, or bindings without ``_address``); the
    steps then run from Python, with the same arithmetic. Without ``data``, the data's address is
    not asked for (0 in its place)."""
    model_address = getattr(mj, "_address", None)
    data_address = 0 if data is None else getattr(data, "_address", None)
    if MUJOCO_STEPS is None or model_address is None or data_address is None:
        return None
    return model_address, data_address


class SimulationDiverged(RuntimeError):
    """Numerical blow-up, with the simulated time and the element group or body that diverged.

    Parameters
    ----------
    time_s : float [s]
        Simulated time of the blow-up.
    group : str
        What diverged (``group diaphragm``, ``rigid body rib_l3``, ``the gut``).
    detail : str
        How, when known.
    """

    def __init__(self, time_s: float, group: str, detail: str = ""):
        self.time_s, self.group, self.detail = time_s, group, detail
        msg = f"simulation diverged at t = {time_s:.3f} s in {group}"
        super().__init__(msg + (f" ({detail})" if detail else ""))


@njit(cache=True, fastmath=False, error_model="numpy")
def coupled_step(arrays, signals, step):
    """One coupled force evaluation and soft-body step (see module docstring).

    Parameters
    ----------
    arrays : CoupledArrays
        MuJoCo's kinematics (``xfrc`` overwritten), the nodes (advanced in place; the anchors that
        carry elements moved first), the elements, the gut (its ``out`` receives the gut's volume
        [m^3] and pressure [Pa] before the step) and the integration
        (:mod:`tidal.sim.kernel_arrays`).
    signals : Signals
        The control signals of a block of steps, (S, 4) each.
    step : int
        This step's row of ``signals``.
    """
    mj, nodes, elements, gut, integration = arrays.mujoco, arrays.nodes, arrays.elements, arrays.gut, \
        arrays.integration
    n_anchor = nodes.anchor_body.shape[0]
    anchor_kinematics(mj.xpos, mj.xmat, mj.cvel, mj.subtree_com, mj.body_rootid, nodes.anchor_body,
                      nodes.anchor_local, nodes.pos, nodes.vel, nodes.active_anchors)
    nodes.force[:, :] = 0.0
    nodes.damp_jac[:, :, :] = 0.0
    element_forces(nodes.pos, nodes.vel, elements.i, elements.j, elements.rest_length, elements.kac, elements.kpe,
                   elements.damping, elements.channel, elements.tension_only, signals.activation[step],
                   signals.contraction[step], nodes.force, n_anchor, nodes.damp_jac, integration.stiff_dt)
    gut_pos = nodes.pos[n_anchor:]
    gut_vel = nodes.vel[n_anchor:]
    gut_force = nodes.force[n_anchor:]
    gut_force += gut.external_force
    volume, pressure, stiffness = pressure_forces(gut_pos, gut.faces, gut.rest_volume, gut.kappa, gut_force,
                                                  gut.grad6)
    anchor_forces_to_bodies(nodes.pos, nodes.force, nodes.anchor_body, mj.xipos, mj.xfrc, nodes.active_anchors)
    if integration.explicit:
        integrate_vertices(gut_pos, gut_vel, gut_force, nodes.damp_jac, gut.free, gut.mass, gut.viscosity,
                           gut.gravity, integration.dt, True)
    else:
        integrate_gut(gut_pos, gut_vel, gut_force, nodes.damp_jac, gut.free, gut.mass, gut.viscosity, gut.gravity,
                      integration.dt, gut.grad6, stiffness, integration.stiff_dt, gut.solved)
    gut.out[0] = volume
    gut.out[1] = pressure


@njit(cache=True, inline="always", error_model="numpy")
def _begin_step(functions, arrays):
    """Begin a step: the part of ``mj_step1`` the skeleton's implicit step needs, or ``mj_step1``."""
    mj = arrays.mujoco
    if arrays.skeleton.enabled:
        skeleton_begin(functions.check_pos, functions.check_vel, functions.kinematics, functions.com_pos,
                       functions.fwd_velocity, mj.model_address, mj.data_address)
    else:
        functions.step1(mj.model_address, mj.data_address)


@njit(cache=True, inline="always", error_model="numpy")
def _end_step(functions, arrays):
    """Finish a step after its forces: the skeleton's implicit step, or ``mj_step2`` without it.
    Returns False when the skeleton step found the acceleration unstable (MuJoCo then reset its data)."""
    mj, sk = arrays.mujoco, arrays.skeleton
    if sk.enabled:
        return skeleton_step(functions.check_acc, functions.integrate_pos, mj.model_address, mj.data_address, mj.xfrc,
                             mj.xipos, mj.subtree_com, mj.body_rootid, mj.qfrc_passive, mj.qfrc_bias,
                             mj.qfrc_applied, mj.cdof, sk.dof_bodyid, sk.body_parentid, sk.spatial, mj.qfrc_smooth,
                             mj.qvel, mj.qacc, mj.qpos, sk.inverse, sk.stiffness_dt, arrays.integration.dt)
    functions.step2(mj.model_address, mj.data_address)
    return True


@njit(cache=True, fastmath=False, error_model="numpy")
def run_steps(functions, arrays, signals, first, stop):
    """Steps ``first`` .. ``stop - 1``, each ``mj_step1``, :func:`coupled_step`, ``mj_step2`` (or the
    skeleton's implicit step, begun and finished by :mod:`tidal.sim.skeleton`), in one compiled loop: no
    Python between them.

    Parameters
    ----------
    functions : MujocoFunctions
        MuJoCo's functions (``MUJOCO_STEPS``), called on the model and data at ``arrays.mujoco``'s
        addresses; its arrays are views of that data, so they hold what the step's begin has just
        computed. With ``arrays.skeleton.enabled``, :func:`tidal.sim.skeleton.skeleton_begin` begins
        each step instead of ``step1`` and :func:`tidal.sim.skeleton.skeleton_step` finishes it
        instead of ``step2``.
    arrays : CoupledArrays
    signals : Signals
        (S, 4) each; step n reads row n.
    first, stop : int
        Rows of ``signals``.

    Returns
    -------
    reached : int
        ``stop``, or the step where the loop stopped early.
    code : int
        0 when it reached ``stop``; 1 when the gut's pressure after step ``reached``'s forces is not
        finite (its surface turned inside out; that step is not finished); 2 when MuJoCo found step
        ``reached - 1``'s acceleration unstable (and reset its data, as ``mj_step2`` does).
    """
    out = arrays.gut.out
    for n in range(first, stop):
        _begin_step(functions, arrays)
        coupled_step(arrays, signals, n)
        if not np.isfinite(out[1]):
            return n, 1
        if not _end_step(functions, arrays):
            return n + 1, 2
    return stop, 0


@njit(cache=True, fastmath=False, error_model="numpy")
def record_frame(arrays, measures, frames, frame, rib_row, signals, row):
    """A recorded frame's measurements, between the step's begin (:meth:`Simulator.begin_step`) and its
    forces, in one compiled call.

    Moves every anchor (``anchor_kinematics``), then writes row ``frame`` of each recording array:
    the thorax, gut and landmark points (float32 where the recording keeps float32), the lung volume
    (``mesh_volume_indexed``), the rib joints' quaternions, the bodies' poses after the world's
    (body 0), and the step's control signals.

    Parameters
    ----------
    arrays : CoupledArrays
        MuJoCo's state and the nodes (only these are read; the anchors are moved).
    measures : Measures
    frames : FrameArrays
        Row ``frame`` of each is written (row ``rib_row`` of ``rib_quats``; ``gut_volume`` is not).
    frame : int
    rib_row : int
        The row of ``frames.rib_quats`` to write (a block of frames' quaternions, turned into angles
        a block at a time).
    signals : Signals
    row : int
        This step's row of ``signals``.

    Returns
    -------
    bool
        Whether the nodes and ``qpos`` are finite (else the caller's check names what blew up).
    """
    mj, nodes = arrays.mujoco, arrays.nodes
    node_pos = nodes.pos
    n_anchor = nodes.anchor_body.shape[0]
    anchor_kinematics(mj.xpos, mj.xmat, mj.cvel, mj.subtree_com, mj.body_rootid, nodes.anchor_body,
                      nodes.anchor_local, node_pos, nodes.vel, n_anchor)
    thorax_nodes, landmark_nodes, rib_quat_index = measures.thorax_nodes, measures.landmark_nodes, \
        measures.rib_quat_index
    thorax, gut, marks, rib_quats = frames.thorax, frames.gut, frames.marks, frames.rib_quats
    for k in range(thorax_nodes.shape[0]):
        for c in range(3):
            thorax[frame, k, c] = node_pos[thorax_nodes[k], c]
    for g in range(gut.shape[1]):
        for c in range(3):
            gut[frame, g, c] = node_pos[n_anchor + g, c]
    for k in range(landmark_nodes.shape[0]):
        for c in range(3):
            marks[frame, k, c] = node_pos[landmark_nodes[k], c]
    frames.lung[frame] = mesh_volume_indexed(node_pos, thorax_nodes, measures.thorax_faces)
    qpos = mj.qpos
    for r in range(rib_quat_index.shape[0]):
        for c in range(4):
            rib_quats[rib_row, r, c] = qpos[rib_quat_index[r, c]]
    body_pos, body_quat, xpos, xquat = frames.body_pos, frames.body_quat, mj.xpos, mj.xquat
    for b in range(body_pos.shape[1]):
        for c in range(3):
            body_pos[frame, b, c] = xpos[b + 1, c]
        for c in range(4):
            body_quat[frame, b, c] = xquat[b + 1, c]
    for c in range(frames.activation.shape[1]):
        frames.activation[frame, c] = signals.activation[row, c]
        frames.contraction[frame, c] = signals.contraction[row, c]
    return bool(np.all(np.isfinite(node_pos)) and np.all(np.isfinite(qpos)))


@njit(cache=True, fastmath=False, error_model="numpy")
def strain_exceeded(node_pos, ei, ej, rest_length):
    """Whether any element is stretched or squeezed by more than STRAIN_LIMIT of its rest length (an
    attachment spring, rest length 0: longer than ATTACHMENT_LIMIT), or has a non-finite length:
    :meth:`Simulator.check_finite`'s test, in the same arithmetic, for the compiled frame loop."""
    for e in range(ei.shape[0]):
        length = element_vector(node_pos, ei[e], ej[e])[3]
        rest = rest_length[e]
        if rest > 0.0:
            if not abs(length / rest - 1.0) <= STRAIN_LIMIT:   # also true for NaN
                return True
        elif not length <= ATTACHMENT_LIMIT:
            return True
    return False


@njit(cache=True, fastmath=False, error_model="numpy")
def run_frames(functions, arrays, measures, frames, signals, frame_steps, frame, last_frame, n, block_start,
               rib_base, strain_every):
    """Frames ``frame`` .. ``last_frame - 1`` in one compiled loop: each frame's steps from step ``n``
    (:func:`run_steps`), then its own step, recorded between its begin and its forces
    (:func:`record_frame`, into row ``frame - rib_base`` of ``frames.rib_quats``), its gut volume
    kept in ``frames.gut_volume``.

    Parameters
    ----------
    functions, arrays
        As for :func:`run_steps`.
    measures : Measures
    frames : FrameArrays
    signals : Signals
        The block of steps that starts at step ``block_start`` and holds all these steps.
    frame_steps : (F,) int64
        Every frame's step.
    frame, last_frame : int
    n : int
        The next step.
    block_start : int
    rib_base : int
        The frame of ``frames.rib_quats``'s first row.
    strain_every : int
        At every ``strain_every``-th frame the elements' strains are checked (:func:`strain_exceeded`).

    Returns
    -------
    frame : int
        The next frame to record (``last_frame`` when done).
    n : int
        The next step (a stopped step's own, when it was not finished).
    code : int
        0 done; 1 and 2 as :func:`run_steps` (at step ``n``, or before it); 3 when the frame's nodes
        or joint state are not finite, 4 when an element's strain is beyond its limit (the frame's
        forces not yet computed).
    at_frame : bool
        Whether the loop stopped in frame ``frame``'s own step.
    """
    elements, out = arrays.elements, arrays.gut.out
    while frame < last_frame:
        target = frame_steps[frame]
        if n < target:
            reached, code = run_steps(functions, arrays, signals, n - block_start, target - block_start)
            if code != 0:
                return frame, reached + block_start, code, False
            n = target
        _begin_step(functions, arrays)
        row = n - block_start
        if not record_frame(arrays, measures, frames, frame, frame - rib_base, signals, row):
            return frame, n, 3, True
        if frame % strain_every == 0 and strain_exceeded(arrays.nodes.pos, elements.i, elements.j,
                                                         elements.rest_length):
            return frame, n, 4, True
        coupled_step(arrays, signals, row)
        frames.gut_volume[frame] = out[0]
        if not np.isfinite(out[1]):
            return frame, n, 1, True
        if not _end_step(functions, arrays):
            return frame + 1, n + 1, 2, True
        n += 1
        frame += 1
    return frame, n, 0, False


def rib_angles_from_quaternions(quaternions: np.ndarray, lift_axes: np.ndarray) -> np.ndarray:
    """Signed rotation of each rib about its lift axis, from its ball joint's quaternion.

    Elementwise per quaternion, so any number of frames at once gives the bits of one at a time.

    Parameters
    ----------
    quaternions : (F, 20, 4) float64
        The rib joints' (w, x, y, z), in the spine frame.
    lift_axes : (20, 3) float64
        ``TorsoModel.rib_lift_axes``.

    Returns
    -------
    (F, 20) float64 [deg]
        Left ribs 1..10, then right ribs 1..10.
    """
    frames = len(quaternions)
    angles = rotation_angle_about(quaternions.reshape(-1, 4), np.tile(lift_axes, (frames, 1)))
    return np.degrees(angles).reshape(frames, -1)


class StepSignals:
    """The control signals of a run's steps, made one block of steps at a time as the run reaches them.

    Row n of the blocks is bit for bit row n of ``style.signals_with_activation_dynamics(np.arange(steps)
    * dt, rise_s, fall_s)``: ``style.signals`` is elementwise in time, the times are the same products
    ``n * dt``, and the activation filter (``first_order_activation``) carries its state from one block
    to the next. A run then holds
    one block of rows, not one row per step of the whole run.

    Parameters
    ----------
    style : BreathStyle
    dt : float [s]
        The step.
    steps : int
        Steps of the whole run.
    rise_s, fall_s : float [s]
        The activation's time constants, as for ``signals_with_activation_dynamics``.
    block : int
        Steps per block (the last may be shorter).
    """

    def __init__(self, style: BreathStyle, dt: float, steps: int, rise_s: float, fall_s: float, block: int):
        self.style, self.dt, self.steps, self.block = style, dt, steps, max(1, int(block))
        # as signals_with_activation_dynamics: no filter for a single step or without time constants
        self.filtered = steps >= 2 and (rise_s > 0 or fall_s > 0)
        self.rise_s, self.fall_s = rise_s, fall_s
        self._state = np.zeros(CHANNEL_COUNT)
        self.start = self.stop = 0
        self._block = Signals(np.zeros((0, CHANNEL_COUNT)), np.zeros((0, CHANNEL_COUNT)))

    def rows(self, n: int) -> tuple[Signals, int]:
        """The block holding step ``n``: steps are asked for in order (a block once left is gone).

        Parameters
        ----------
        n : int
            A step, not before the current block's first.

        Returns
        -------
        signals : Signals
            Activation and contraction ratio of the block's S steps (``block``; the last block may
            have fewer), (S, CHANNEL_COUNT) float64 each.
        start : int
            The step of the block's first row (step n is row ``n - start``).

        Raises
        ------
        ValueError
            ``n`` is before the current block or not a step of the run.
        """
        if not self.start <= n < self.steps:
            raise ValueError(f"step must be in [{self.start}, {self.steps}), got {n}")
        while n >= self.stop:   # the blocks in order: each filter starts where the last one ended
            self.start, self.stop = self.stop, min(self.stop + self.block, self.steps)
            times = np.arange(self.start, self.stop) * self.dt
            # a score's controlled exhales start from the activation its inhale reached (the rise's own)
            u, contraction = (self.style.signals(times, activation_rise_s=self.rise_s, activation_fall_s=self.fall_s)
                              if isinstance(self.style, BreathScore) else self.style.signals(times))
            activation = (first_order_activation(u, self.dt, self.rise_s, self.fall_s, state=self._state)
                          if self.filtered else u)
            self._block = Signals(activation, contraction)
        return self._block, self.start


@dataclass
class TorsoState:
    """Mutable simulation state: MuJoCo's data plus the soft vertices (inside the node arrays)."""

    data: mujoco.MjData
    node_pos: np.ndarray   #: (A + G, 3) [m]
    node_vel: np.ndarray   #: (A + G, 3) [m/s]
    time: float = 0.0      #: s since the start of the run (warm-up included)


class Simulator:
    """Steps a TorsoModel. Holds the compiled MuJoCo model and scratch buffers; no scene data of its own.

    A state (:meth:`initial_state`) is advanced in place: one step at a time (:meth:`step`, or its
    three parts :meth:`begin_step`, :meth:`forces_and_soft_step` and :meth:`finish_step`), a span of
    steps (:meth:`run_steps`, :meth:`advance`) or a span of recorded frames (:meth:`run_frames`,
    :meth:`record_frame`).

    Parameters
    ----------
    model : TorsoModel
    explicit_euler : bool or None
        Overrides the model's integrator choice for the soft points (None: the model's).
    mjcf : str or None
        Replaces the model's MJCF (a scenario may add bodies after the torso's, which keeps the
        torso's body ids).

    Attributes
    ----------
    external_force : (G, 3) float64 [N]
        Added to the gut's points every step.
    measures : Measures
        What a recorded frame measures (:func:`record_frame`).
    """

    def __init__(self, model: TorsoModel, explicit_euler: bool | None = None, mjcf: str | None = None):
        self.model = model
        self.mj = mujoco.MjModel.from_xml_string(mjcf or model.mjcf)
        self.explicit = model.explicit_euler if explicit_euler is None else explicit_euler
        #: s; the step over which stiffness is taken implicitly (0: explicit, the semi-implicit and
        #: explicit integrators)
        self.implicit_dt = model.timestep if model.implicit_stiffness and not self.explicit else 0.0
        self.skeleton = SkeletonStep(model, self.mj, self.implicit_dt) if self.implicit_dt > 0.0 else None
        self.external_force = np.zeros((model.gut_vertex_count, 3))
        rib_qadr = np.array([self.mj.jnt_qposadr[self.mj.body_jntadr[b]] for b in model.rib_body_ids])
        self.measures = Measures(
            thorax_nodes=np.ascontiguousarray(model.thorax_nodes, dtype=np.int64),
            thorax_faces=np.ascontiguousarray(model.thorax_faces, dtype=np.int64),
            landmark_nodes=np.ascontiguousarray(model.landmark_nodes, dtype=np.int64),
            rib_quat_index=np.ascontiguousarray(rib_qadr[:, None] + np.arange(4)[None, :], dtype=np.int64))
        g = model.gut_vertex_count
        # the state-independent bundles, and the scratch every state shares
        self._elements = Elements(model.element_i, model.element_j, model.element_rest_length, model.element_kac,
                                  model.element_kpe, model.element_b, model.element_channel,
                                  model.element_tension_only)
        self._gut = Gut(faces=np.ascontiguousarray(model.gut_faces, dtype=np.int64), grad6=np.zeros((g, 3)),
                        solved=np.zeros((g, 6)), rest_volume=model.gut_rest_volume, kappa=model.kappa,
                        free=model.gut_free.astype(np.bool_), mass=model.gut_vertex_mass,
                        viscosity=model.gut_viscosity, gravity=model.gut_gravity,
                        external_force=self.external_force, out=np.zeros(2))
        self._integration = Integration(model.timestep, self.explicit, self.implicit_dt)
        self._force = np.zeros((model.anchor_count + g, 3))
        self._damp = np.zeros((g, 3, 3))
        self._rootid = self.mj.body_rootid.astype(np.int64)
        self._bound: TorsoState | None = None

    def initial_state(self) -> TorsoState:
        """The rest state: MuJoCo's data after ``mj_forward``, the nodes at their rest positions, at rest."""
        data = mujoco.MjData(self.mj)
        mujoco.mj_forward(self.mj, data)
        n_anchor = self.model.anchor_count
        node_pos = np.zeros((n_anchor + self.model.gut_vertex_count, 3))
        node_pos[:n_anchor] = self.model.anchor_rest
        node_pos[n_anchor:] = self.model.gut_rest
        return TorsoState(data=data, node_pos=node_pos, node_vel=np.zeros_like(node_pos))

    def new_frames(self, frames: int, rib_rows: int) -> FrameArrays:
        """Empty recording arrays for ``frames`` frames, ``rib_rows`` rows of rib quaternions (a block)."""
        tm, bodies = self.model, self.mj.nbody - 1
        return FrameArrays(
            thorax=np.empty((frames, len(tm.thorax_nodes), 3), dtype=np.float32),
            gut=np.empty((frames, tm.gut_vertex_count, 3), dtype=np.float32), lung=np.empty(frames),
            rib_quats=np.empty((rib_rows, 20, 4)), body_pos=np.empty((frames, bodies, 3)),
            body_quat=np.empty((frames, bodies, 4)), marks=np.empty((frames, len(tm.landmark_nodes), 3)),
            activation=np.empty((frames, CHANNEL_COUNT)), contraction=np.empty((frames, CHANNEL_COUNT)),
            gut_volume=np.empty(frames))

    @property
    def compiled(self) -> bool:
        """Whether the steps run in compiled loops that call MuJoCo's C functions
        (:func:`compiled_addresses`); else from Python, with the same arithmetic and so the same
        results."""
        return compiled_addresses(self.mj) is not None

    @property
    def gut_volume(self) -> float:
        """The gut's volume [m^3] before the last step's soft step (after its forces)."""
        return float(self._gut.out[0])

    @property
    def gut_pressure(self) -> float:
        """The gut's pressure [Pa] before the last step's soft step."""
        return float(self._gut.out[1])

    def kernel_arrays(self, state: TorsoState) -> CoupledArrays:
        """The compiled kernels' arrays for ``state`` (views of its data and nodes, this simulator's
        model and scratch), collected once per state: MjData hands out a new view object on every
        attribute access, and a step cannot afford three dozen of them."""
        if self._bound is not state:
            self._bind(state)
        return self._arrays

    def skeleton_kernel_arguments(self, state: TorsoState) -> tuple | None:
        """:func:`tidal.sim.skeleton.skeleton_step`'s arguments for ``state``, as :meth:`finish_step`
        passes them to the compiled kernel; None without the skeleton step or compiled MuJoCo calls."""
        if self._bound is not state:
            self._bind(state)
        return self._skeleton_args

    def _bind(self, state: TorsoState) -> None:
        d, tm, sk = state.data, self.model, self.skeleton
        addresses = compiled_addresses(self.mj, d)
        views = mujoco_views(d, self._rootid, addresses)
        nodes = Nodes(tm.anchor_body, tm.anchor_local, tm.active_anchor_count, state.node_pos, state.node_vel,
                      self._force, self._damp)
        skeleton = (SkeletonArrays(True, sk.inverse, sk.stiffness_dt, sk.dof_bodyid, sk.body_parentid, sk.spatial)
                    if sk is not None else
                    SkeletonArrays(False, np.zeros((0, 0)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64),
                                   np.zeros((0, 6))))
        self._arrays = CoupledArrays(views, nodes, self._elements, self._gut, self._integration, skeleton)
        self._addresses = addresses
        self._skeleton_args = None if sk is None or addresses is None else (
            MUJOCO_STEPS.check_acc, MUJOCO_STEPS.integrate_pos, *addresses, d.xfrc_applied, d.xipos, d.subtree_com,
            sk.body_rootid, *sk.tree_arrays(d), d.qfrc_smooth, d.qvel, d.qacc, d.qpos, sk.inverse, sk.stiffness_dt,
            sk.timestep)
        self._bound = state

    def anchor_positions(self, state: TorsoState) -> None:
        """Refresh the anchor rows of node_pos/node_vel from MuJoCo's current kinematics."""
        d = state.data
        anchor_kinematics(d.xpos, d.xmat, d.cvel, d.subtree_com, self._rootid, self.model.anchor_body,
                          self.model.anchor_local, state.node_pos, state.node_vel, self.model.anchor_count)

    def begin_step(self, state: TorsoState) -> None:
        """The start of a step (before :meth:`forces_and_soft_step`): ``mj_step1``, or with the implicit
        integrator the part of it the skeleton's step needs (:mod:`tidal.sim.skeleton`) in its place. Always
        through the bindings: the compiled loops call the same C functions (``skeleton_begin``), and
        from Python five binding calls cost less than one kernel call taking them as arguments."""
        if self.skeleton is None:
            mujoco.mj_step1(self.mj, state.data)
        else:
            self.skeleton.begin(self.mj, state.data)

    def forces_and_soft_step(self, state: TorsoState, activation: np.ndarray, contraction: np.ndarray,
                             n: int) -> None:
        """The middle of a step (after :meth:`begin_step`): all forces, ``xfrc_applied``, the soft step.

        Parameters
        ----------
        state : TorsoState
            Advanced in place.
        activation, contraction : (S, 4) float64
            Control signals per step and channel.
        n : int
            This step's row.
        """
        coupled_step(self.kernel_arrays(state), Signals(activation, contraction), n)

    def finish_step(self, state: TorsoState) -> None:
        """The end of a step (after :meth:`forces_and_soft_step`): ``mj_step2``, or with the implicit
        integrator the skeleton's implicit step (:mod:`tidal.sim.skeleton`) in its place."""
        if self.skeleton is None:
            mujoco.mj_step2(self.mj, state.data)
            return
        arguments = self.skeleton_kernel_arguments(state)
        if arguments is None:
            self.skeleton.finish(self.mj, state.data)
        else:
            skeleton_step(*arguments)

    def step(self, state: TorsoState, activation: np.ndarray, contraction: np.ndarray, n: int) -> tuple[float, float]:
        """Advance the state by one timestep, in place.

        Parameters
        ----------
        state : TorsoState
            Advanced in place (its time too).
        activation, contraction : (S, 4) float64
            Control signals per step and channel.
        n : int
            This step's row.

        Returns
        -------
        volume : float [m^3]
            The gut's volume before the step.
        pressure : float [Pa]
            The gut's pressure before the step.
        """
        self.begin_step(state)
        self.forces_and_soft_step(state, activation, contraction, n)
        self.finish_step(state)
        state.time += self.model.timestep
        return self.gut_volume, self.gut_pressure

    def advance(self, state: TorsoState, signals: Signals, first: int, stop: int) -> tuple[int, int]:
        """Steps ``first`` .. ``stop - 1`` (rows of ``signals``; each :meth:`begin_step`, forces and soft
        step, :meth:`finish_step`), in place; ``state.time`` is left to the caller.

        One compiled loop (:func:`run_steps`) when MuJoCo's library could be loaded and the bindings
        give the model's and data's addresses, else the same calls from Python; the arithmetic, and so
        every result, is the same either way.

        Returns
        -------
        reached : int
            ``stop``, or the step where the steps stopped early.
        code : int
            0 when they reached ``stop``; 1 when step ``reached``'s gut pressure is not finite
            (before its :meth:`finish_step`); 2 when the compiled skeleton step found step
            ``reached - 1``'s acceleration unstable (from Python, MuJoCo's warning says so).
        """
        arrays = self.kernel_arrays(state)
        if self._addresses is None:
            for n in range(first, stop):
                self.begin_step(state)
                coupled_step(arrays, signals, n)
                if not math.isfinite(self._gut.out[1]):
                    return n, 1
                self.finish_step(state)
            return stop, 0
        reached, code = run_steps(MUJOCO_STEPS, arrays, signals, first, stop)
        return reached, code

    def run_steps(self, state: TorsoState, activation: np.ndarray, contraction: np.ndarray, first: int,
                  stop: int) -> int:
        """:meth:`advance` with the signals as two (S, 4) arrays; returns ``stop``, or the first step
        whose gut pressure is not finite (before its :meth:`finish_step`)."""
        return self.advance(state, Signals(activation, contraction), first, stop)[0]

    def record_frame(self, state: TorsoState, frames: FrameArrays, frame: int, rib_row: int, signals: Signals,
                     row: int) -> bool:
        """Record ``state`` as frame ``frame`` of ``frames`` (:func:`record_frame`: between the step's
        :meth:`begin_step` and its forces; the anchors are moved). Returns whether the nodes and
        ``qpos`` are finite."""
        return record_frame(self.kernel_arrays(state), self.measures, frames, frame, rib_row, signals, row)

    def run_frames(self, state: TorsoState, frames: FrameArrays, signals: Signals, frame_steps: np.ndarray,
                   frame: int, last_frame: int, n: int, block_start: int, rib_base: int,
                   strain_every: int) -> tuple[int, int, int, bool]:
        """Frames ``frame`` .. ``last_frame - 1`` and the steps before each, in one compiled loop
        (:func:`run_frames`, whose arguments and results these are), in place. Only when
        :attr:`compiled`.

        Raises
        ------
        RuntimeError
            MuJoCo's functions cannot be called from compiled code here.
        """
        arrays = self.kernel_arrays(state)
        if self._addresses is None:
            raise RuntimeError("the compiled frame loop needs MuJoCo's library (Simulator.compiled)")
        frame, n, code, at_frame = run_frames(MUJOCO_STEPS, arrays, self.measures, frames, signals, frame_steps,
                                              frame, last_frame, n, block_start, rib_base, strain_every)
        return frame, n, code, at_frame

    def load_kernels(self, signals: Signals, frames: FrameArrays | None = None) -> None:
        """Compile (or load from numba's cache) every kernel a run calls, on a throwaway state, so a
        timed loop measures simulation, not compilation. ``signals`` holds at least two steps' rows;
        ``frames`` (if given) gets its row 0 written."""
        warm = self.initial_state()
        self.step(warm, signals.activation, signals.contraction, 0)
        self.advance(warm, signals, 1, 2)
        self.lung_volume(warm)
        if frames is not None:
            self.record_frame(warm, frames, 0, 0, signals, 0)
            if self.compiled:   # and the frame loop, over no frames
                self.run_frames(warm, frames, signals, np.zeros(0, np.int64), 0, 0, 0, 0, 0, 1)

    # ---- measurements on the current state -----------------------------------------------------
    def lung_volume(self, state: TorsoState) -> float:
        """Lung-cavity volume [m^3] from the thorax surface (anchors must be fresh)."""
        return mesh_volume_indexed(state.node_pos, self.measures.thorax_nodes, self.measures.thorax_faces)

    def rib_angles_deg(self, state: TorsoState) -> np.ndarray:
        """Signed rotation of each rib relative to the spine about its lift axis.

        The ball joint's quaternion (w, x, y, z) is the rib's rotation in the spine frame; its rotation
        vector projected on the lift axis is the rib's elevation.

        Returns
        -------
        (20,) float64 [deg]
            Left ribs 1..10, then right ribs 1..10.
        """
        return rib_angles_from_quaternions(state.data.qpos[self.measures.rib_quat_index][None],
                                           self.model.rib_lift_axes)[0]

    def check_finite(self, state: TorsoState, strains: bool = True, finite: bool | None = None) -> None:
        """Check the state for a blow-up.

        Non-finite values and MuJoCo's own instability warning are always checked; element strains
        only when ``strains`` (it costs more).

        Parameters
        ----------
        state : TorsoState
        strains : bool
            Also check every element's strain.
        finite : bool, optional
            Whether the nodes and ``qpos`` are known to be finite (``record_frame`` says so), so
            they are not scanned again; None scans them.

        Raises
        ------
        SimulationDiverged
            Naming the group whose elements blew up (or the rigid body).
        """
        tm, t = self.model, state.time
        d = state.data
        bad_qacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        if bad_qacc.number > 0:
            dof = int(bad_qacc.lastinfo)
            body = int(self.mj.dof_bodyid[dof]) if 0 <= dof < self.mj.nv else 0
            raise SimulationDiverged(t, f"rigid body {self.mj.body(body).name}",
                                     "MuJoCo reported an unstable acceleration")
        if finite is None:
            finite = bool(np.isfinite(state.node_pos).all()) and bool(np.isfinite(d.qpos).all())
        if finite and not strains:
            self._check_gut(t)
            return
        if not np.all(np.isfinite(d.qpos)) or not np.all(np.isfinite(d.qvel)):
            bad = np.flatnonzero(~np.isfinite(d.xpos).all(axis=1))
            name = tm.body_names[int(bad[0])] if bad.size else "the rigid skeleton"
            raise SimulationDiverged(t, f"rigid body {name}", "non-finite joint state")
        p = state.node_pos
        length = np.linalg.norm(p[tm.element_j] - p[tm.element_i], axis=1)
        finite = np.isfinite(length)
        rest = tm.element_rest_length
        over = np.where(rest > 0, np.abs(length / np.where(rest > 0, rest, 1.0) - 1.0) > STRAIN_LIMIT,
                        length > ATTACHMENT_LIMIT)
        bad = ~finite | over
        if bad.any():
            e = int(np.flatnonzero(bad)[0])
            group = tm.group_names[tm.element_group[e]]
            detail = ("non-finite positions" if not finite[e]
                      else f"element {e} at {length[e] / max(rest[e], 1e-9):.2f} x rest length")
            raise SimulationDiverged(t, f"group {group}", detail)
        self._check_gut(t)

    def _check_gut(self, t: float) -> None:
        """An inside-out gut, checked after the elements: a group that blew up turns it inside out,
        and the group is the one to name."""
        if self._gut.out[0] < 0.0:  # volume of the last step
            raise SimulationDiverged(t, "the gut", "its surface turned inside out")


def steps_per_frame(timestep: float, fps: float) -> int | None:
    """Whole number of steps between frames at ``fps``.

    Parameters
    ----------
    timestep : float [s]
    fps : float [1/s]

    Returns
    -------
    int or None
        None when frames would not land on steps.
    """
    ratio = 1.0 / (fps * timestep)
    steps = int(round(ratio))
    return steps if steps >= 1 and abs(ratio - steps) < 1e-6 * ratio else None


def default_warmup(style: BreathStyle) -> float:
    """Whole breaths lasting at least MIN_WARMUP_S.

    Parameters
    ----------
    style : BreathStyle

    Returns
    -------
    float [s]
    """
    return math.ceil(MIN_WARMUP_S / style.period_s - 1e-9) * style.period_s


def simulate(model: TorsoModel, style: BreathStyle, seconds: float, fps: float = 60.0,
             warmup_s: float | None = None, progress: bool = False,
             explicit_euler: bool | None = None) -> Recording:
    """Warm up, then simulate ``seconds`` of ``style`` and record at ``fps`` frames per second.

    Recording starts at the start of an inhale.

    Parameters
    ----------
    model : TorsoModel
    style : BreathStyle or sim.score.BreathScore
        A score's time 0 is the recording's: its warm-up is whole breaths of its first breath
        (``warmup_s`` rounded up to them) before it.
    seconds : float [s]
        Recorded time, after the warm-up.
    fps : float [1/s]
        Must divide the step rate 1 / timestep.
    warmup_s : float [s] or None
        None: :func:`default_warmup`.
    progress : bool
        Show a progress bar on a terminal.
    explicit_euler : bool or None
        Overrides the model's integrator choice for the soft points.

    Returns
    -------
    Recording

    Raises
    ------
    SimulationDiverged
        On numerical blow-up.
    ValueError
        ``seconds`` or ``fps`` is not positive, or ``fps`` does not divide the step rate.
    """
    if seconds <= 0 or fps <= 0:
        raise ValueError("seconds and fps must be positive")
    if steps_per_frame(model.timestep, fps) is None:
        raise ValueError(f"fps must divide the step rate {1.0 / model.timestep:g} Hz, got {fps:g}")
    sim = Simulator(model, explicit_euler=explicit_euler)
    explicit_euler = sim.explicit
    state = sim.initial_state()
    dt = model.timestep
    warmup = default_warmup(style) if warmup_s is None else float(warmup_s)
    driving = style
    if isinstance(style, BreathScore):
        # a score's time starts at the shot: the warm-up is whole breaths of its first breath before it
        count = math.ceil(warmup / style.period_s - 1e-9) if warmup > 0 else 0
        warmup = count * style.period_s
        driving = with_lead_in(style, warmup)
    n_warm = int(round(warmup / dt))
    n_rec = int(round(seconds / dt))
    n_total = n_warm + n_rec
    frame_every = 1.0 / fps
    frame_steps = np.unique(np.round(n_warm + np.arange(0.0, seconds - 1e-12, frame_every) / dt).astype(np.int64))
    frame_steps = frame_steps[frame_steps < n_total]
    n_frames = len(frame_steps)

    frames = sim.new_frames(n_frames, min(n_frames, RIB_BLOCK_FRAMES))   # rib quaternions: the current block's
    rib_rows = len(frames.rib_quats)
    ribs = np.empty((n_frames, 20))
    check_every = max(1, int(round(1.0 / (fps * dt))))  # cheap non-finite check between frames
    strain_every = max(1, int(round(fps * STRAIN_CHECK_PERIOD_S)))
    # Blocks of whole spans of check_every steps: a span (below) never crosses a block's end.
    signals = StepSignals(driving, dt, n_total, model.activation_rise_s, model.activation_fall_s,
                          check_every * max(1, int(round(SIGNAL_BLOCK_S / (check_every * dt)))))
    # the timed loop below measures simulation, not compilation (row 0 is written again at the first frame)
    sim.load_kernels(signals.rows(0)[0], frames if n_frames else None)

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_total, unit="step", desc=f"simulate {style.name}", leave=False, mininterval=0.5,
                   disable=None)  # None: only on a terminal, so logs and errors stay clean
    started = time.perf_counter()
    bad_qacc = state.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]  # MuJoCo resets itself when it blows up
    n = 0

    def stopped(n_at: int, code: int) -> None:
        """A compiled loop stopped early at step ``n_at``: name what blew up (always, but for a gut
        whose pressure is not finite while nothing else is: that step is then finished here)."""
        state.time = n_at * dt
        sim.check_finite(state, strains=True)
        if code != 1:
            raise SimulationDiverged(state.time, "the simulation", "non-finite state")
        sim.finish_step(state)

    def rib_block(first: int, stop: int) -> None:
        """Frames ``first`` .. ``stop - 1``'s rib angles at once, from the block's quaternions."""
        ribs[first:stop] = rib_angles_from_quaternions(frames.rib_quats[:stop - first], model.rib_lift_axes)

    def python_frame_loop() -> None:
        """The frame loop from Python (without MuJoCo's library in compiled code): steps in spans of
        check_every, a frame's step here; the same arithmetic as :func:`compiled_frame_loop`."""
        nonlocal n
        # The steps between frames run in spans of at most check_every steps; after each span
        # Python checks for a blow-up (an inside-out gut stops the span early; MuJoCo counts its own
        # unstable accelerations). A frame's step is run here: its state is recorded between begin_step
        # and the forces, as the anchors, volumes and rib angles are measured there. The kernels index
        # the signals of the current block, so steps are passed to them counted from its start.
        for frame, frame_step in enumerate([*frame_steps.tolist(), n_total]):
            while n < frame_step:
                stop = min(frame_step, (n // check_every + 1) * check_every)
                block, start = signals.rows(n)
                reached = start + sim.advance(state, block, n - start, stop - start)[0]
                if reached < stop or bad_qacc.number:
                    state.time = reached * dt
                    sim.check_finite(state, strains=True)
                    if reached < stop:   # not refused after all: finish that step
                        sim.finish_step(state)
                        stop = reached + 1
                n = stop
                if bar is not None:
                    bar.update(stop - bar.n)
            if frame == n_frames:
                break
            sim.begin_step(state)
            state.time = n * dt
            block, start = signals.rows(n)
            rib_row = frame % rib_rows
            finite = sim.record_frame(state, frames, frame, rib_row, block, n - start)
            if rib_row == rib_rows - 1 or frame == n_frames - 1:   # a block's rib angles at once
                rib_block(frame - rib_row, frame + 1)
            sim.check_finite(state, strains=frame % strain_every == 0, finite=finite)
            sim.forces_and_soft_step(state, block.activation, block.contraction, n - start)
            frames.gut_volume[frame] = sim.gut_volume
            sim.finish_step(state)
            n += 1

    def compiled_frame_loop() -> None:
        """Compiled spans of frames (of steps alone in the warm-up), each inside one block of signals
        and one block of rib quaternions."""
        nonlocal n
        # The loop stops itself at a non-finite state, an unstable acceleration (the skeleton step's)
        # or, every STRAIN_CHECK_PERIOD_S, an element strained beyond its limit; Python then names
        # what blew up. With MuJoCo's own step (no skeleton step) a span is one frame, since MuJoCo's
        # blow-up warning is only seen between spans.
        frame_cap = n_frames + 1 if sim.skeleton is not None else 1
        step_span = n_total if sim.skeleton is not None else check_every
        frame, rib_base = 0, 0
        while n < n_total:
            block, start = signals.rows(n)
            block_end = start + len(block.activation)
            last = min(int(np.searchsorted(frame_steps, block_end)), (frame // frame_cap + 1) * frame_cap,
                       rib_base + rib_rows if n_frames else 0, n_frames)
            if last <= frame:   # no frame in this block: steps alone, to its end or the next frame's step
                target = min(block_end, n_total, int(frame_steps[frame]) if frame < n_frames else n_total,
                             (n // step_span + 1) * step_span)
                reached, code = sim.advance(state, block, n - start, target - start)
                n = reached + start
                if code:
                    stopped(n, code)
                    n += 1
            else:
                frame, n, code, at_frame = sim.run_frames(state, frames, block, frame_steps, frame, last, n, start,
                                                          rib_base, strain_every)
                if code:
                    stopped(n, code)
                    n += 1
                    frame += at_frame
                if frame - rib_base == rib_rows or frame == n_frames:   # a block's rib angles at once
                    rib_block(rib_base, frame)
                    rib_base = frame
            state.time = n * dt
            if bad_qacc.number or n == block_end:
                sim.check_finite(state, strains=True)
            if bar is not None:
                bar.update(n - bar.n)

    if sim.compiled:
        compiled_frame_loop()
    else:
        python_frame_loop()
    state.time = n_total * dt
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - started
    sim.anchor_positions(state)
    sim.check_finite(state)

    frame_t = frame_steps * dt
    return Recording(
        fps=float(fps), time=frame_t - warmup, lung_volume_l=frames.lung * 1e3,
        gut_volume_l=frames.gut_volume * 1e3, thorax_vertices=frames.thorax,
        thorax_faces=model.thorax_faces.astype(np.int32), gut_vertices=frames.gut,
        gut_faces=model.gut_faces.astype(np.int32), rib_angles_deg=ribs, **model.face_labels(),
        body_names=tuple(model.body_names[1:]), body_positions=frames.body_pos, body_quaternions=frames.body_quat,
        landmark_names=model.landmark_names, landmarks=frames.marks,
        activation=frames.activation, contraction=frames.contraction,
        meta={"style": style.to_mapping(), "anatomy": model.config, "warmup_s": warmup, "timestep": dt,
              "seconds": seconds,
              "steps": n_total, "gut_rest_volume_l": model.gut_rest_volume * 1e3,
              "integrator": ("explicit_euler" if explicit_euler else
                             "implicit_euler" if sim.implicit_dt > 0.0 else "semi_implicit_euler")},
        timing={"loop_wall_seconds": wall})
