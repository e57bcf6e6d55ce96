"""The skeleton's side of the implicit step: MuJoCo's bodies take the stiffness of what pulls on them
implicitly, as the gut's points do (``sim.muscles.element_forces``, ``sim.soft.integrate_gut``).

MuJoCo's Euler step is semi-implicit. Its joint damping is implicit (``eulerdamp``), but the element
forces tidal hands it (``xfrc_applied``) and its own joint springs are explicit, so the stiffest of
them bound the step: the rib joints' springs on a rib's inertia about its head, and the costal
cartilage (20 kN/m springs) on the sternum's. With the default integrator tidal therefore finishes
each step itself, from MuJoCo's dynamics, by the linearised backward Euler step of the skeleton's
velocities:

    (M + dt D + dt C) qacc = f - h K_joint qvel,      qvel' = qvel + dt qacc,   qpos' = qpos (+) dt qvel'

f is MuJoCo's smooth force (``qfrc_smooth``, from ``mj_fwdActuation`` and ``mj_fwdAcceleration``:
springs, damping, gravity, Coriolis and the element forces, which already carry their part of the
backward Euler step, a damping of h times their stiffness), D the joints' damping, h the implicit
step (``implicit_dt``, normally dt) and

    C = sum over elements with a rigid end of J_e^T (b_e + c_e h k_e) u u^T J_e  +  h K_joint,

J_e the Jacobian of the element's length vector by the joint velocities (a zero-length attachment
resists in every direction: J_e^T J_e instead of the u u^T projection), k_e its stiffness at full
activation, b_e its damping and c_e 1 between two bones, 2 from a bone to a soft point (the soft
point and the bone each take the element with the other end held, and that split is stable for any
two masses only with the stiffness counted twice; see sim.muscles); M the mass matrix. The matrix is
built and inverted once, in the rest pose: breathing turns a rib by a degree or two, and C only has
to bound the stiffness, not equal it.
A step then costs MuJoCo's smooth force, one product with the inverse, ``mj_checkAcc`` (MuJoCo's own
blow-up check and reset, as in ``mj_step2``) and ``mj_integratePos``, which is what ``mj_step2`` would
do after the same force with a different matrix. MuJoCo's clock (``data.time``) is not advanced;
tidal keeps its own (``TorsoState.time``).
"""
from __future__ import annotations

import ctypes

import mujoco
import numpy as np
from numba import njit

from .model import TorsoModel

#: MuJoCo joint type -> number of velocity degrees of freedom (free, ball, slide, hinge)
_JOINT_DOFS = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3,
               int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
ZERO_LENGTH = 1e-9  #: m; a rest length below this is a zero-length attachment (isotropic stiffness)


def mujoco_functions(library: ctypes.CDLL):
    """``mj_fwdActuation``, ``mj_fwdAcceleration``, ``mj_checkAcc`` (model, data) and
    ``mj_integratePos`` (model, qpos, qvel, dt) of a loaded MuJoCo library as ctypes functions a numba
    kernel can call, pointers passed as ``size_t``."""
    two = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t)
    integrate = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_double)
    return (two(("mj_fwdActuation", library)), two(("mj_fwdAcceleration", library)),
            two(("mj_checkAcc", library)), integrate(("mj_integratePos", library)))


class SkeletonStep:
    """The inverted matrix of the skeleton's implicit step (see the module docstring).

    Parameters
    ----------
    model : TorsoModel
    mj : mujoco.MjModel
        The compiled skeleton: tidal's Euler model, without constraints or sensors (what the step
        leaves out of ``mj_step2``).
    implicit_dt : float [s]
        h.

    Attributes
    ----------
    inverse : (V, V) float64
        (M + dt D + dt C)^-1, V = ``mj.nv`` (symmetric).
    stiffness_dt : (V,) float64 [N s/m or N m s/rad]
        h times each joint velocity's spring stiffness (K_joint, diagonal).
    timestep : float [s]
    """

    def __init__(self, model: TorsoModel, mj: mujoco.MjModel, implicit_dt: float):
        if (mj.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or mj.nsensor or mj.nu
                or not mj.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
            raise ValueError("the skeleton step needs an Euler model without constraints, sensors or actuators")
        self.timestep = float(mj.opt.timestep)
        data = mujoco.MjData(mj)
        mujoco.mj_forward(mj, data)
        rest = np.vstack([model.anchor_rest, model.gut_rest])
        stiffness = model.element_kpe + np.where(model.element_channel >= 0, model.element_kac, 0.0)
        stiff = _element_matrix(mj, data, implicit_dt, model.anchor_body, rest, model.element_i.astype(np.int64),
                                model.element_j.astype(np.int64), stiffness, model.element_b,
                                model.element_rest_length, model.anchor_count)
        joint_k = np.zeros(mj.nv)
        for jnt in range(mj.njnt):
            start = int(mj.jnt_dofadr[jnt])
            joint_k[start:start + _JOINT_DOFS[int(mj.jnt_type[jnt])]] = mj.jnt_stiffness[jnt]
        mass = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, data, mass)
        self.stiffness_dt = implicit_dt * joint_k
        dt = self.timestep
        matrix = mass + dt * np.diag(mj.dof_damping) + dt * (stiff + np.diag(self.stiffness_dt))
        inverse = np.linalg.inv(matrix)
        self.inverse = np.ascontiguousarray(0.5 * (inverse + inverse.T))

    def finish(self, mj: mujoco.MjModel, data: mujoco.MjData) -> None:
        """The step's second half in place of ``mj_step2`` (after the element forces are in
        ``xfrc_applied``), through the Python bindings; :func:`skeleton_step` is the same in a
        compiled loop, to the bit."""
        mujoco.mj_fwdActuation(mj, data)
        mujoco.mj_fwdAcceleration(mj, data)
        implicit_accel(data.qfrc_smooth, data.qvel, self.inverse, self.stiffness_dt, data.qacc)
        mujoco.mj_checkAcc(mj, data)
        advance_velocity(data.qvel, data.qacc, self.timestep)
        mujoco.mj_integratePos(mj, data.qpos, data.qvel, self.timestep)


def _element_matrix(mj, data, implicit_dt, anchor_body, rest, ei, ej, stiffness, damping, rest_length,
                    n_anchor) -> np.ndarray:
    """sum_e J_e^T (b_e + h k_e) u u^T J_e over the elements with a rigid end, in the rest pose
    ``data`` (after ``mj_forward``; ``rest`` (N, 3) is every node there). Returns (V, V) float64."""
    rigid = (ei < n_anchor) | (ej < n_anchor)
    anchors = np.unique(np.concatenate([ei[rigid & (ei < n_anchor)], ej[rigid & (ej < n_anchor)]]))
    jac = np.zeros((n_anchor, 3, mj.nv))
    rotational = np.zeros((3, mj.nv))
    for p in anchors:
        mujoco.mj_jac(mj, data, jac[p], rotational, rest[p], int(anchor_body[p]))
    total = np.zeros((mj.nv, mj.nv))
    for e in np.flatnonzero(rigid):
        i, j = ei[e], ej[e]
        stretch = (jac[j] if j < n_anchor else 0.0) - (jac[i] if i < n_anchor else 0.0)  # (3, V)
        # an element with a soft end counts twice, as on the soft side (sim.muscles.element_forces):
        # each side takes it implicitly with the other end held, a Jacobi split of the pair
        weight = damping[e] + (1.0 if i < n_anchor and j < n_anchor else 2.0) * implicit_dt * stiffness[e]
        if rest_length[e] < ZERO_LENGTH:
            total += weight * stretch.T @ stretch
            continue
        u = rest[j] - rest[i]
        row = (u / np.linalg.norm(u)) @ stretch
        total += weight * np.outer(row, row)
    return total


@njit(cache=True, fastmath=False, error_model="numpy")
def implicit_accel(qfrc_smooth, qvel, inverse, stiffness_dt, qacc):
    """qacc = inverse (qfrc_smooth - stiffness_dt * qvel), a column at a time (the inner loop runs
    along a row of the symmetric inverse, so it vectorises; each entry sums in column order).

    Parameters
    ----------
    qfrc_smooth, qvel : (V,) float64
    inverse : (V, V) float64
        Symmetric.
    stiffness_dt : (V,) float64
    qacc : (V,) float64
        Written.
    """
    n = qacc.shape[0]
    qacc[:] = 0.0
    for c in range(n):
        x = qfrc_smooth[c] - stiffness_dt[c] * qvel[c]
        for r in range(n):
            qacc[r] += inverse[c, r] * x


@njit(cache=True, fastmath=False, error_model="numpy")
def advance_velocity(qvel, qacc, dt):
    """qvel += dt qacc (MuJoCo's Euler velocity update). Both (V,) float64."""
    for r in range(qvel.shape[0]):
        qvel[r] += dt * qacc[r]


@njit(cache=True, fastmath=False, error_model="numpy")
def skeleton_step(fwd_actuation, fwd_acceleration, check_acc, integrate_pos, model_address, data_address,
                  qfrc_smooth, qvel, qacc, qpos, inverse, stiffness_dt, dt):
    """:meth:`SkeletonStep.finish` in a compiled loop: MuJoCo's functions (:func:`mujoco_functions`)
    called on the model and data at those addresses, whose arrays ``qfrc_smooth``, ``qvel``, ``qacc``
    and ``qpos`` are views; ``inverse``, ``stiffness_dt`` and ``dt`` are a :class:`SkeletonStep`'s.

    Returns
    -------
    bool
        False when the acceleration was unstable (``mj_checkAcc`` then warned and reset the data).
    """
    fwd_actuation(model_address, data_address)
    fwd_acceleration(model_address, data_address)
    implicit_accel(qfrc_smooth, qvel, inverse, stiffness_dt, qacc)
    ok = stable_accel(qacc)
    check_acc(model_address, data_address)
    advance_velocity(qvel, qacc, dt)
    integrate_pos(model_address, qpos.ctypes.data, qvel.ctypes.data, dt)
    return ok


#: MuJoCo's bound on a sane value (``mjMAXVAL``): ``mj_checkAcc`` resets the data beyond it
MAX_VALUE = 1e10


@njit(cache=True, fastmath=False, error_model="numpy")
def stable_accel(qacc):
    """Whether every entry is finite and within MAX_VALUE (what ``mj_checkAcc`` accepts). (V,)."""
    for r in range(qacc.shape[0]):
        if not abs(qacc[r]) <= MAX_VALUE:   # also false for NaN
            return False
    return True
