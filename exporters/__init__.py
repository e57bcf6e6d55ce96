"""Exporters: a BreathClip becomes USD blend shapes (``usd``), EXR vertex-animation textures (``vat``)
and glTF morph targets (``gltf``). ``check_clip`` validates a clip once for all of them."""
from __future__ import annotations

import numpy as np

from sim.validate import ConfigError


def shape_normal_offsets(weights: np.ndarray, normal_offsets: np.ndarray) -> np.ndarray:
    """Per-shape normal offsets N (K, V, 3): the least-squares solution of weights @ N = normal_offsets.

    weights (F, K), dimensionless (each shape's weights peak at 1); normal_offsets (F, V, 3): per
    frame, unit normal minus rest normal. A renderer adds sum_k w_k N_k to the rest normal and
    renormalises. Directions the weights never excite get the minimum-norm (zero) solution.
    """
    weights = np.asarray(weights, dtype=np.float64)
    frames, vertices, _ = normal_offsets.shape
    solution, *_ = np.linalg.lstsq(weights, np.asarray(normal_offsets, dtype=np.float64).reshape(frames, -1),
                                   rcond=None)
    return solution.reshape(weights.shape[1], vertices, 3)


def check_clip(clip) -> None:
    """Raise ConfigError (field, rule, value) unless the clip's arrays agree with each other."""
    V = clip.rest_points.shape[0]
    F = clip.offsets.shape[0]
    shapes = {
        "rest_points": (clip.rest_points.shape, (V, 3)),
        "rest_normals": (clip.rest_normals.shape, (V, 3)),
        "uv": (clip.uv.shape, (V, 2)),
        "offsets": (clip.offsets.shape, (F, V, 3)),
        "normal_offsets": (clip.normal_offsets.shape, (F, V, 3)),
        "tangent_offsets": (clip.tangent_offsets.shape, (F, V, 3)),
        "tangent_frames": (clip.tangent_frames.shape, (V, 3, 3)),
        "basis": (clip.basis.shape, (clip.basis.shape[0], V, 3)),
        "weights": (clip.weights.shape, (F, clip.basis.shape[0])),
        "lung_volume_l": (clip.lung_volume_l.shape, (F,)),
    }
    for name, (found, wanted) in shapes.items():
        if tuple(found) != tuple(wanted):
            raise ConfigError(f"clip.{name}", f"have shape {tuple(wanted)} to match the clip", tuple(found))
    faces = np.asarray(clip.faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0 or faces.min() < 0 or faces.max() >= V:
        raise ConfigError("clip.faces", f"be triangles (M, 3) indexing the {V} vertices", faces.shape)
    for name in ("rest_points", "offsets", "basis", "weights", "rest_normals", "normal_offsets"):
        if not np.all(np.isfinite(getattr(clip, name))):
            raise ConfigError(f"clip.{name}", "be finite", "NaN or infinity")
    if not (clip.fps > 0 and F >= 1):
        raise ConfigError("clip.fps", "be positive with at least one frame", clip.fps)
