"""What every exporter shares: one check of a breath clip, and the per-shape normal offsets.

Each writer calls :func:`check_clip` once at its boundary, so a clip read from a user's file that
is inconsistent is refused with one :class:`~tidal.core.errors.InputError` naming the clip field, before
any file is written.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.skinning.basis import reconstruct, shape_normal_offsets
from tidal.skinning.clip import BreathClip

#: [m] Slack on the clip's stated basis error when checking it against its arrays: the bound is
#: recomputed in float64 from the same arrays, so only summation-order rounding may differ.
BASIS_ERROR_SLACK_M = 1e-9

#: [m] The largest |value| of a clip's points, offsets and blend shapes, and of its weights: the
#: largest half float, the type of the VAT textures' texels, so no writer's float16 or float32 copy
#: of them overflows to infinity (a value of 1e300 is finite in the clip, ``inf`` in offsets.exr and
#: ``Infinity`` in vat.json). A body spans a metre or two; even a clip in millimetres fits.
MAX_CLIP_MAGNITUDE = float(np.finfo(np.float16).max)

#: Largest error of a unit vector's length (the rest normals) and of a tangent
#: frame's ``frame @ frame.T - I``: tidal's are unit and orthonormal to 1e-15. Vectors of any length
#: would scale the normals and tangent-space values the writers store past their half and single floats.
UNIT_TOLERANCE = 1e-6

#: [1/s] The playback rates a clip may state: the skin config's 10-240 frames/s with room on both
#: sides. Bounded because the writers divide by it (glTF keyframe times k / fps are float32, USD's
#: rate_bpm is 60 / period_s) and must not overflow.
CLIP_FPS_RANGE = (1.0, 1000.0)

#: Relative slack on ``frames / fps = period_s``, which every clip tidal makes meets to rounding.
PERIOD_RTOL = 1e-6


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
        Naming the clip field (``clip.weights``, ...) whose shape, values or range is wrong: every
        float array must be finite, and fit the half and single floats the writers store
        (:func:`_check_storable`); ``fps`` in ``CLIP_FPS_RANGE`` and ``frames / fps = period_s``; a
        library's ``meta.clips`` within the frames. Or ``clip.basis_max_error_m`` when the basis
        does not meet the bound the clip states.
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
        fps=val.check_number("clip.fps", clip.fps, lo=CLIP_FPS_RANGE[0], hi=CLIP_FPS_RANGE[1]),
        period_s=val.positive("clip.period_s", clip.period_s),
        loop_seam_mm=val.non_negative("clip.loop_seam_mm", clip.loop_seam_mm),
        meta=dict(meta),
    )
    _check_storable(checked)
    if abs(frames / checked.fps - checked.period_s) > PERIOD_RTOL * checked.period_s:
        raise InputError("clip.period_s", f"equal the frames / clip.fps ({frames} / {checked.fps:g} = "
                                          f"{frames / checked.fps:g} s)", checked.period_s)
    if meta.get("clips"):
        _check_library_ranges(meta["clips"], frames)
    # The stated bound goes into every export and is what a user trusts the blend shapes to; a clip
    # whose basis does not meet it is inconsistent, however well its shapes match.
    residual = offsets - reconstruct(basis, checked.weights)
    achieved = float(np.sqrt(np.max(np.sum(residual * residual, axis=2))))
    if achieved > checked.basis_max_error_m + BASIS_ERROR_SLACK_M:
        raise InputError("clip.basis_max_error_m",
                         f"bound |clip.weights @ clip.basis - clip.offsets| (which is {achieved:.3g} m)",
                         checked.basis_max_error_m)
    return checked


def _check_storable(clip: CheckedClip) -> None:
    """What finite float64 values still break in a writer: the VAT textures are half floats, USD and
    glTF single floats, so a clip's values must fit them after every step a writer takes (normals
    renormalised and turned into tangent space, per-shape normal offsets solved from the weights).

    Raises
    ------
    InputError
        Coordinates, normal offsets or weights past ``MAX_CLIP_MAGNITUDE``, UVs outside [0, 1], rest
        normals not of unit length, tangent frames not orthonormal, or weights that give per-shape
        normal offsets past ``MAX_CLIP_MAGNITUDE``.
    """
    for name in ("rest_points", "offsets", "tangent_offsets", "basis", "weights", "normal_offsets"):
        _within(f"clip.{name}", getattr(clip, name), MAX_CLIP_MAGNITUDE)
    outside = (clip.uv < 0.0) | (clip.uv > 1.0)
    if np.any(outside):
        raise InputError("clip.uv", "lie in [0, 1]", float(clip.uv[outside][0]))
    _unit("clip.rest_normals", clip.rest_normals)
    frames = clip.tangent_frames
    # entries of unit rows are at most 1, checked first so the product below cannot overflow
    error = (float(np.max(np.abs(np.einsum("vij,vkj->vik", frames, frames) - np.eye(3))))
             if np.max(np.abs(frames)) <= 1.0 + UNIT_TOLERANCE else float(np.max(np.abs(frames))))
    if error > UNIT_TOLERANCE:
        raise InputError("clip.tangent_frames", f"hold orthonormal rows (within {UNIT_TOLERANCE:g})",
                         f"frame @ frame.T off the identity by {error:.3g}")
    # tiny weights with moving normals would make the solved per-shape normal offsets huge
    peak = float(np.max(np.abs(shape_normal_offsets(clip.weights, clip.normal_offsets))))
    if not peak <= MAX_CLIP_MAGNITUDE:
        raise InputError("clip.weights", f"give per-shape normal offsets within ±{MAX_CLIP_MAGNITUDE:g} (weights too "
                                         "small for how far clip.normal_offsets move)", f"{peak:.3g}")


def _within(field: str, values: np.ndarray, limit: float) -> None:
    """InputError unless every |value| of the finite ``values`` is at most ``limit``."""
    # the two extremes, not |values| (a temporary of the array's size: a shot's clip is hundreds of MB)
    peak = max(float(np.max(values)), -float(np.min(values))) if values.size else 0.0
    if peak > limit:
        raise InputError(field, f"lie within ±{limit:g} (the largest half float, as the VAT textures store it)", peak)


def _unit(field: str, vectors: np.ndarray) -> None:
    """InputError unless every (..., 3) vector of ``vectors`` has length 1 within ``UNIT_TOLERANCE``."""
    # the largest component first: a length of huge components would overflow (and warn) in the norm
    peak = float(np.max(np.abs(vectors))) if vectors.size else 0.0
    error = float(np.max(np.abs(np.linalg.norm(vectors, axis=-1) - 1.0))) if peak <= 2.0 else peak
    if error > UNIT_TOLERANCE:
        raise InputError(field, f"be unit vectors (within {UNIT_TOLERANCE:g})", f"off by {error:.3g}")


def _check_library_ranges(clips: Any, frames: int) -> None:
    """A library clip's ``meta.clips`` (the vat and USD writers read each entry's keys): a list of
    objects, each with a name and style (str), fps and period_s (as the clip's own) and a frame
    range within the ``frames``."""
    if not isinstance(clips, list) or not all(isinstance(c, Mapping) for c in clips):
        raise InputError("clip.meta.clips", "be a list of objects (name, style, first_frame, frame_count, fps, "
                                            "period_s)", type(clips).__name__)
    for i, entry in enumerate(clips):
        where = f"clip.meta.clips[{i}]"
        for key in ("name", "style"):
            if not isinstance(entry.get(key), str):
                raise InputError(f"{where}.{key}", "be a string", entry.get(key))
        for key in ("first_frame", "frame_count"):
            val.check_integer(f"{where}.{key}", entry.get(key), lo=0 if key == "first_frame" else 1)
        val.check_number(f"{where}.fps", entry.get("fps"), lo=CLIP_FPS_RANGE[0], hi=CLIP_FPS_RANGE[1])
        val.positive(f"{where}.period_s", entry.get("period_s"))
    clip_ranges(clips, frames)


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
