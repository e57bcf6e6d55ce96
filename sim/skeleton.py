"""The skeleton's side of the implicit step: MuJoCo's bodies take the stiffness of what pulls on them
implicitly, as the gut's points do (``sim.muscles.element_forces``, ``sim.soft.integrate_gut``).

MuJoCo integrates the skeleton by semi-implicit Euler. Its joint damping is implicit (``eulerdamp``),
but the element forces tidal hands it (``xfrc_applied``) and its own joint springs are explicit, so
the stiffest of them bound the step: the rib joints' springs on a rib's inertia about its head and
the costal cartilage (20 kN/m springs) on the sternum's. This module takes them implicitly: the
linearised backward Euler step of the skeleton's velocities,

    (M + dt D + dt C) qacc = f - h K_joint qvel,

where f is MuJoCo's smooth force (``qfrc_smooth``: springs, gravity, Coriolis, and the element forces,
which already carry their part of the backward Euler step, a damping of h times their stiffness),
D is the joints' damping (MuJoCo's own implicit part), h is the implicit step
(``implicit_dt``, normally dt), and

    C = sum over elements with a rigid end of J_e^T (b_e + h k_e) u u^T J_e  +  h K_joint,

J_e the Jacobian of the element's length vector by the joint velocities (a zero-length attachment
resists in every direction: J_e^T J_e instead of the u u^T projection), k_e its stiffness at full
activation and b_e its damping. C is built once, in the rest pose (breathing turns a rib by a
degree or two, and C only has to bound the stiffness, not equal it), and factored once; each step
costs one solve with the factor, MuJoCo's smooth force computed once more, and one product with M.

MuJoCo is handed the result through ``qfrc_applied``: with qfrc_applied = (M + dt D) qacc - f, its
own Euler step (which solves (M + dt D) qacc = f + qfrc_applied) takes exactly this qacc. So
``qfrc_applied`` is tidal's, rewritten every step.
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
    """``mj_fwdActuation``, ``mj_fwdAcceleration`` (model, data) and ``mj_mulM`` (model, data, res,
    vec) of a loaded MuJoCo library as ctypes functions a numba kernel can call, pointers passed as
    ``size_t``."""
    two = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t)
    four = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t)
    return (two(("mj_fwdActuation", library)), two(("mj_fwdAcceleration", library)),
            four(("mj_mulM", library)))


class SkeletonStep:
    """The factored matrix of the skeleton's implicit step and its scratch (see the module docstring).

    Parameters
    ----------
    model : TorsoModel
    mj : mujoco.MjModel
        The compiled skeleton (a scenario's may have more bodies after the torso's).
    implicit_dt : float [s]
        h.

    Attributes
    ----------
    factor : (V, V) float64
        Lower Cholesky factor L of M + dt D + dt C (V = ``mj.nv``), L L^T = that matrix.
    stiffness_dt : (V,) float64 [N s/m or N m s/rad]
        h times each joint velocity's spring stiffness (K_joint, diagonal).
    damping_dt : (V,) float64 [kg or kg m^2]
        dt times MuJoCo's joint damping (D).
    accel, product : (V,) float64
        Scratch: qacc, and M qacc.
    """

    def __init__(self, model: TorsoModel, mj: mujoco.MjModel, implicit_dt: float):
        dt = float(mj.opt.timestep)
        data = mujoco.MjData(mj)
        mujoco.mj_forward(mj, data)
        stiff = _element_matrix(model, mj, data, implicit_dt)
        joint_k = np.zeros(mj.nv)
        for jnt in range(mj.njnt):
            start = int(mj.jnt_dofadr[jnt])
            joint_k[start:start + _JOINT_DOFS[int(mj.jnt_type[jnt])]] = mj.jnt_stiffness[jnt]
        mass = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, data, mass)
        self.stiffness_dt = implicit_dt * joint_k
        self.damping_dt = dt * np.asarray(mj.dof_damping, dtype=np.float64)
        matrix = mass + np.diag(self.damping_dt) + dt * (stiff + np.diag(self.stiffness_dt))
        self.factor = np.ascontiguousarray(np.linalg.cholesky(matrix))
        self.accel = np.zeros(mj.nv)
        self.product = np.zeros(mj.nv)

    def apply(self, mj: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Set ``data.qfrc_applied`` for this step (after the element forces are in ``xfrc_applied``,
        before ``mj_step2``), through the Python bindings; :func:`skeleton_step` is the same in a
        compiled loop, to the bit."""
        data.qfrc_applied[:] = 0.0
        mujoco.mj_fwdActuation(mj, data)
        mujoco.mj_fwdAcceleration(mj, data)
        implicit_accel(data.qfrc_smooth, data.qvel, self.factor, self.stiffness_dt, self.accel)
        mujoco.mj_mulM(mj, data, self.product, self.accel)
        applied_force(self.product, self.damping_dt, self.accel, data.qfrc_smooth, data.qfrc_applied)


def _element_matrix(model: TorsoModel, mj: mujoco.MjModel, data: mujoco.MjData, implicit_dt: float) -> np.ndarray:
    """sum_e J_e^T (b_e + h k_e) u u^T J_e over the elements with a rigid end, in the rest pose
    ``data`` (after ``mj_forward``). Returns (V, V) float64."""
    n_anchor = model.anchor_count
    ei, ej = model.element_i.astype(np.int64), model.element_j.astype(np.int64)
    rigid = (ei < n_anchor) | (ej < n_anchor)
    anchors = np.unique(np.concatenate([ei[rigid & (ei < n_anchor)], ej[rigid & (ej < n_anchor)]]))
    jac = np.zeros((n_anchor, 3, mj.nv))
    rotational = np.zeros((3, mj.nv))
    for p in anchors:
        mujoco.mj_jac(mj, data, jac[p], rotational, model.anchor_rest[p], int(model.anchor_body[p]))
    rest = np.vstack([model.anchor_rest, model.gut_rest])
    total = np.zeros((mj.nv, mj.nv))
    for e in np.flatnonzero(rigid):
        i, j = ei[e], ej[e]
        stretch = (jac[j] if j < n_anchor else 0.0) - (jac[i] if i < n_anchor else 0.0)  # (3, V)
        k = model.element_kpe[e] + (model.element_kac[e] if model.element_channel[e] >= 0 else 0.0)
        weight = model.element_b[e] + implicit_dt * k
        if model.element_rest_length[e] < ZERO_LENGTH:
            total += weight * stretch.T @ stretch
            continue
        u = rest[j] - rest[i]
        row = (u / np.linalg.norm(u)) @ stretch
        total += weight * np.outer(row, row)
    return total


@njit(cache=True, fastmath=False, error_model="numpy")
def implicit_accel(qfrc_smooth, qvel, factor, stiffness_dt, accel):
    """accel = (L L^T)^-1 (qfrc_smooth - stiffness_dt * qvel), by forward and back substitution.

    Parameters
    ----------
    qfrc_smooth, qvel : (V,) float64
    factor : (V, V) float64
        Lower triangular L.
    stiffness_dt : (V,) float64
    accel : (V,) float64
        Written.
    """
    n = accel.shape[0]
    for r in range(n):
        s = qfrc_smooth[r] - stiffness_dt[r] * qvel[r]
        for c in range(r):
            s -= factor[r, c] * accel[c]
        accel[r] = s / factor[r, r]
    for r in range(n - 1, -1, -1):
        s = accel[r]
        for c in range(r + 1, n):
            s -= factor[c, r] * accel[c]
        accel[r] = s / factor[r, r]


@njit(cache=True, fastmath=False, error_model="numpy")
def applied_force(product, damping_dt, accel, qfrc_smooth, qfrc_applied):
    """qfrc_applied = M qacc + dt D qacc - qfrc_smooth (``product`` = M qacc), so MuJoCo's Euler
    step takes qacc. All (V,) float64; ``qfrc_applied`` written."""
    for r in range(accel.shape[0]):
        qfrc_applied[r] = product[r] + damping_dt[r] * accel[r] - qfrc_smooth[r]


@njit(cache=True, fastmath=False, error_model="numpy")
def skeleton_step(fwd_actuation, fwd_acceleration, mul_m, model_address, data_address, qfrc_applied,
                  qfrc_smooth, qvel, factor, stiffness_dt, damping_dt, accel, product):
    """:meth:`SkeletonStep.apply` in a compiled loop: MuJoCo's functions (:func:`mujoco_functions`)
    called on the model and data at those addresses, whose arrays ``qfrc_applied``, ``qfrc_smooth``
    and ``qvel`` are views; the rest are the step's (:class:`SkeletonStep`)."""
    qfrc_applied[:] = 0.0
    fwd_actuation(model_address, data_address)
    fwd_acceleration(model_address, data_address)
    implicit_accel(qfrc_smooth, qvel, factor, stiffness_dt, accel)
    mul_m(model_address, data_address, product.ctypes.data, accel.ctypes.data)
    applied_force(product, damping_dt, accel, qfrc_smooth, qfrc_applied)
