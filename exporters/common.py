"""What every exporter shares: one check of a breath clip, and the per-shape normal offsets.

Each writer calls :func:`check_clip` once at its boundary, so a clip read from a user's file that
is inconsistent is refused with one :class:`~core.errors.InputError` naming the clip field, before
any file is written.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from core import validate as val
from core.errors import InputError
from skinning.clip import BreathClip

#: [m] Slack on the clip's stated basis error when checking it against its arrays: the bound is
#: recomputed in float64 from the same arrays, so only summation-order rounding may differ.
BASIS_ERROR_SLACK_M = 1e-9


class CheckedClip(BreathClip):
    """A ``skinning.clip.BreathClip`` whose arrays agree with each other, as float64 / int64.

    Made only by :func:`check_clip`; the same fields (units: metres), plus the counts below.
    """

    @property
    def style_name(self) -> str:
        """The style's name (``meta["style"]["name"]``, checked to be a non-empty string)."""
        return self.meta["style"]["name"]

    @property
    def shape_count(self) -> int:
        """K, the number of blend shapes."""
        return int(self.basis.shape[0])

    @property
    def vertex_count(self) -> int:
        """V, the number of vertices."""
        return int(self.rest_points.shape[0])


def check_clip(clip: Any) -> CheckedClip:
    """The clip's arrays checked against each other; a :class:`CheckedClip` is returned as it is.

    Parameters
    ----------
    clip : skinning.clip.BreathClip or CheckedClip

    Returns
    -------
    CheckedClip

    Raises
    ------
    InputError
        Naming the clip field (``clip.weights``, ...) whose shape, values or range is wrong, or
        ``clip.basis_max_error_m`` when the basis does not meet the bound the clip states.
    """
    if isinstance(clip, CheckedClip):
        return clip
    rest = val.float_array("clip.rest_points", clip.rest_points, (None, 3), "(V, 3) with V >= 3")
    count = rest.shape[0]
    if count < 3:
        raise InputError("clip.rest_points", "hold at least 3 vertices", count)
    v_rule = f"to match clip.rest_points (V = {count})"
    offsets = val.float_array("clip.offsets", clip.offsets, (None, count, 3), f"(F, {count}, 3) {v_rule}")
    frames = offsets.shape[0]
    f_rule = f"({frames}, {count}, 3) to match clip.offsets"
    basis = val.float_array("clip.basis", clip.basis, (None, count, 3), f"(K, {count}, 3) {v_rule}")
    shapes = basis.shape[0]
    meta = clip.meta if isinstance(clip.meta, Mapping) else {}
    style = meta.get("style")
    name = style.get("name") if isinstance(style, Mapping) else None
    if not isinstance(name, str) or not name:
        raise InputError("clip.meta.style.name", "be a non-empty string", name)
    checked = CheckedClip(
        rest_points=rest,
        faces=val.faces_array("clip.faces", clip.faces, count),
        uv=val.float_array("clip.uv", clip.uv, (count, 2), f"({count}, 2) {v_rule}"),
        rest_normals=val.float_array("clip.rest_normals", clip.rest_normals, (count, 3), f"({count}, 3) {v_rule}"),
        offsets=offsets,
        normal_offsets=val.float_array("clip.normal_offsets", clip.normal_offsets, (frames, count, 3), f_rule),
        tangent_frames=val.float_array("clip.tangent_frames", clip.tangent_frames, (count, 3, 3),
                                       f"({count}, 3, 3) {v_rule}"),
        tangent_offsets=val.float_array("clip.tangent_offsets", clip.tangent_offsets, (frames, count, 3), f_rule),
        basis=basis,
        weights=val.float_array("clip.weights", clip.weights, (frames, shapes),
                                f"({frames}, {shapes}) = (clip.offsets frames, clip.basis shapes)"),
        lung_volume_l=val.float_array("clip.lung_volume_l", clip.lung_volume_l, (frames,),
                                      f"({frames},) to match clip.offsets"),
        basis_max_error_m=val.non_negative("clip.basis_max_error_m", clip.basis_max_error_m),
        fps=val.positive("clip.fps", clip.fps),
        period_s=val.positive("clip.period_s", clip.period_s),
        loop_seam_mm=val.non_negative("clip.loop_seam_mm", clip.loop_seam_mm),
        meta=dict(meta),
    )
    # The stated bound goes into every export and is what a user trusts the blend shapes to; a clip
    # whose basis does not meet it is inconsistent, however well its shapes match.
    residual = offsets - np.einsum("fk,kvc->fvc", checked.weights, basis)
    achieved = float(np.sqrt(np.max(np.sum(residual * residual, axis=2))))
    if achieved > checked.basis_max_error_m + BASIS_ERROR_SLACK_M:
        raise InputError("clip.basis_max_error_m",
                         f"bound |clip.weights @ clip.basis - clip.offsets| (which is {achieved:.3g} m)",
                         checked.basis_max_error_m)
    return checked


def shape_normal_offsets(weights: np.ndarray, normal_offsets: np.ndarray) -> np.ndarray:
    """Per-shape normal offsets: the least-squares solution N of ``weights @ N = normal_offsets``.

    A renderer adds ``sum_k w_k N_k`` to the rest normal and renormalises (USD ``normalOffsets``,
    glTF NORMAL morph-target deltas). Directions the weights never excite get the minimum-norm
    (zero) solution.

    Parameters
    ----------
    weights : (F, K) float64
        Blend-shape weights (each shape's weights peak at 1).
    normal_offsets : (F, V, 3) float64
        Per frame, the unit normal minus the rest normal.

    Returns
    -------
    (K, V, 3) float64
    """
    weights = np.asarray(weights, dtype=np.float64)
    frames, vertices, _ = normal_offsets.shape
    solution, *_ = np.linalg.lstsq(weights, np.asarray(normal_offsets, dtype=np.float64).reshape(frames, -1),
                                   rcond=None)
    return solution.reshape(weights.shape[1], vertices, 3)


def clip_ranges(clips, frame_count: int) -> list[tuple[int, int]]:
    """(first_frame, frame_count) of each clip of a library clip, checked to lie within its frames.

    Parameters
    ----------
    clips : list of dict
        ``name``, ``first_frame`` and ``frame_count`` each (``library_clip.meta["clips"]``).
    frame_count : int
        The library clip's frames.

    Raises
    ------
    InputError
        Field ``library clip <name>``: a range outside the frames, or empty.
    """
    ranges = []
    for clip in clips:
        first, count = int(clip["first_frame"]), int(clip["frame_count"])
        if first < 0 or count < 1 or first + count > frame_count:
            raise InputError(f"library clip {clip['name']}", f"lie within the {frame_count} frames", (first, count))
        ranges.append((first, count))
    return ranges
