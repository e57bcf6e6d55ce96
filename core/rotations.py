"""Rotations as unit quaternions ``(w, x, y, z)`` (MuJoCo's and USD's order), in numpy."""
from __future__ import annotations

import numpy as np


def rotation_angle_about(q: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Signed rotation angle of each quaternion about an axis: its rotation vector projected on it.

    Parameters
    ----------
    q : (N, 4) float64
        Unit quaternions (w, x, y, z).
    axes : (N, 3) float64
        Unit axes, one per quaternion.

    Returns
    -------
    (N,) float64 [rad]
    """
    s = np.linalg.norm(q[:, 1:], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 0])
    return angle * (np.einsum("ij,ij->i", q[:, 1:], axes) / np.maximum(s, 1e-15))


def nlerp(a: np.ndarray, b: np.ndarray, fraction) -> np.ndarray:
    """Normalised linear blend from ``a`` to ``b`` along the shorter arc (accurate for small steps).

    Parameters
    ----------
    a, b : (..., 4) float64
        Unit quaternions (w, x, y, z), of one shape.
    fraction : float or ndarray
        0 gives ``a``, 1 gives ``b`` (or ``-b``, the same rotation); an array broadcasts against the
        quaternions' leading axes (shape (S, 1, ..., 1) gives S blends of every pair).

    Returns
    -------
    (..., 4) float64 unit quaternions (with the fractions' leading axes)
    """
    b = np.where((np.einsum("...i,...i->...", a, b) < 0)[..., None], -b, b)
    out = (1 - fraction) * a + fraction * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` (rotate by ``b``, then by ``a``).

    Parameters
    ----------
    a, b : (..., 4) float64
        Quaternions (w, x, y, z); broadcast against each other.

    Returns
    -------
    (..., 4) float64
    """
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions of rotations by ``angle`` about ``axis``.

    Parameters
    ----------
    axis : (..., 3) float64
        Unit axes.
    angle : (...) float64 [rad]

    Returns
    -------
    (..., 4) float64
    """
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    return np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * np.asarray(axis, dtype=np.float64)],
                          axis=-1)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Parameters
    ----------
    q : (..., 4) float64
        (w, x, y, z), normalised here.

    Returns
    -------
    (..., 3, 3) float64
        Acting on column vectors.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (w >= 0) of rotation matrices (Shepperd's method, stable for every angle).

    Parameters
    ----------
    m : (..., 3, 3) float64
        Rotation matrices acting on column vectors.

    Returns
    -------
    (..., 4) float64
    """
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    pick = np.argmax(np.concatenate([trace[:, None], diag], axis=1), axis=1)
    for k in range(m.shape[0]):
        r = m[k]
        if pick[k] == 0:
            s = 2.0 * np.sqrt(max(1.0 + trace[k], 1e-300))
            out[k] = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif pick[k] == 1:
            s = 2.0 * np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-300))
            out[k] = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif pick[k] == 2:
            s = 2.0 * np.sqrt(max(1.0 - r[0, 0] + r[1, 1] - r[2, 2], 1e-300))
            out[k] = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 - r[0, 0] - r[1, 1] + r[2, 2], 1e-300))
            out[k] = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(shape + (4,))


def transform(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4 x 4 rigid transforms ``T(t) R(q)``.

    Parameters
    ----------
    q : (..., 4) float64
        Rotations (w, x, y, z).
    t : (..., 3) float64 [m]
        Translations; broadcast against ``q``.

    Returns
    -------
    (..., 4, 4) float64
    """
    r = to_matrix(q)
    t = np.broadcast_to(np.asarray(t, dtype=np.float64), r.shape[:-2] + (3,))
    out = np.zeros(r.shape[:-2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions over time with each frame's sign chosen nearer the previous frame's (q and -q are
    one rotation), so interpolating between frames never swings the long way round.

    Parameters
    ----------
    q : (F, ..., 4) float64
        Frames along the first axis.

    Returns
    -------
    (F, ..., 4) float64
        A copy.
    """
    out = np.array(q, dtype=np.float64)
    for f in range(1, out.shape[0]):
        flip = np.sum(out[f] * out[f - 1], axis=-1) < 0.0
        out[f][flip] *= -1.0
    return out

