"""USD export of a breath clip: UsdSkel blend shapes, a point cache, and a static mesh helper.

Three writers, all on one frame convention (Y up, +Z forward, right-handed, counter-clockwise
faces seen from outside, which is USD's default ``orientation``) and one unit option:

- :func:`write_usd` — ``breath.usda`` (or ``.usdc``): a SkelRoot holding a one-joint Skeleton whose
  SkelAnimation time-samples ``blendShapeWeights`` (the clip's weights), and the rest mesh with one
  BlendShape per basis shape (``offsets`` = basis, least-squares ``normalOffsets``, ``pointIndices``
  always written, no in-betweens). ``UsdSkel.BakeSkinning`` rebuilds rest + weights @ basis.
- :func:`write_point_cache` — ``breath_points.usdc``: a plain Mesh with time-sampled ``points`` and
  ``normals`` (the exact frames, not the basis) for tools without blend shapes.
- :func:`write_static_mesh` — one static mesh with any number of texCoord2f UV sets.

Time: time code f is frame f (``timeCodesPerSecond`` = ``framesPerSecond`` = clip fps); the stage
spans time codes 0 .. F-1. The clip loops: frame F would equal frame 0, so it is not written and a
player looping [start, end] wraps from F-1 back to 0 without a repeated frame.

Units: the clip is in metres. ``units="cm"`` scales every length written (points, offsets, extents)
by 100 and sets ``metersPerUnit`` 0.01; weights and normal offsets are unitless in the file's sense
and unchanged. customData keeps ``basis_max_error_m`` in metres, as its name says.

Output is deterministic: the same clip gives the same bytes (no dates, fixed layer doc, USD's own
float formatting). Files are written under a temporary name and renamed, so a failed export never
leaves a half-written file under the final name.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

from exporters import shape_normal_offsets
from sim.validate import ConfigError
from skinning.clip import BreathClip

#: Stage units accepted by the writers, and how many of them make a metre.
UNITS_PER_METRE = {"m": 1.0, "cm": 100.0}

#: File names written when the writers are given a directory.
SKEL_FILE_STEM = "breath"
POINT_CACHE_FILE_NAME = "breath_points.usdc"

#: Suffixes a file path may end in; USD picks the encoding (text or crate) from the suffix.
USD_SUFFIXES = (".usda", ".usdc", ".usd")

#: Prim names of the blend-shape stage; the root is the default prim.
ROOT_NAME = "Breath"
SKELETON_NAME = "Skel"
ANIMATION_NAME = "Anim"
MESH_NAME = "Skin"
JOINT_NAME = "root"

#: Constant layer documentation: fixed text (no date, no counts) keeps the bytes stable.
LAYER_DOC = ("Breath clip exported by tidal: one loop, time code f = frame f. The clip loops: "
             "frame F would equal frame 0, so endTimeCode is F-1 and playback wraps to startTimeCode.")

#: [m] Slack on the clip's stated basis error when checking it against its arrays: the bound is
#: recomputed in float64 from the same arrays, so only summation-order rounding may differ.
BASIS_ERROR_SLACK_M = 1e-9

#: Identifies files written by this module in their root prim's customData.
GENERATOR = "tidal"


# --------------------------------------------------------------------------------------------
# Boundary checks


@dataclass(frozen=True)
class _CheckedClip:
    """The clip's arrays as float64 / int32, shapes checked against each other (units: metres)."""

    rest_points: np.ndarray      # (V, 3) [m]
    faces: np.ndarray            # (M, 3) int32
    uv: np.ndarray               # (V, 2)
    rest_normals: np.ndarray     # (V, 3) unit
    offsets: np.ndarray          # (F, V, 3) [m]
    normal_offsets: np.ndarray   # (F, V, 3)
    basis: np.ndarray            # (K, V, 3)
    weights: np.ndarray          # (F, K)
    basis_max_error_m: float
    fps: float
    period_s: float
    loop_seam_mm: float
    style_name: str

    @property
    def frame_count(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def shape_count(self) -> int:
        return int(self.basis.shape[0])


def _finite_array(value, field: str, shape: tuple, shape_text: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None entries match any size >= 1)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(field, "be a numeric array", type(value).__name__) from None
    if array.ndim != len(shape) or any(
            (want is None and got < 1) or (want is not None and got != want)
            for want, got in zip(shape, array.shape)):
        raise ConfigError(field, f"have shape {shape_text}", tuple(array.shape))
    if not np.all(np.isfinite(array)):
        raise ConfigError(field, "be finite", float(array[~np.isfinite(array)][0]))
    return array


def _faces_array(value, field: str, vertex_count: int) -> np.ndarray:
    """Triangle indices (M, 3) as int32, each in [0, vertex_count)."""
    array = np.asarray(value)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1:
        raise ConfigError(field, "have shape (M, 3) with M >= 1", tuple(array.shape))
    if not np.issubdtype(array.dtype, np.integer):
        raise ConfigError(field, "hold integer vertex indices", str(array.dtype))
    outside = (array < 0) | (array >= vertex_count)
    if np.any(outside):
        raise ConfigError(field, f"index vertices in [0, {vertex_count - 1}]", int(array[outside][0]))
    return array.astype(np.int32)


def _positive_scalar(value, field: str, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)):
        raise ConfigError(field, "be a finite number", value)
    if float(value) < 0.0 or (float(value) == 0.0 and not allow_zero):
        raise ConfigError(field, "be non-negative" if allow_zero else "be positive", value)
    return float(value)


def _check_clip(clip: BreathClip) -> _CheckedClip:
    """Check a BreathClip's arrays agree in shape and range; raise ConfigError naming the field."""
    rest = _finite_array(clip.rest_points, "clip.rest_points", (None, 3), "(V, 3) with V >= 1")
    vertex_count = rest.shape[0]
    offsets = _finite_array(clip.offsets, "clip.offsets", (None, vertex_count, 3),
                            f"(F, {vertex_count}, 3) to match clip.rest_points")
    frame_count = offsets.shape[0]
    basis = _finite_array(clip.basis, "clip.basis", (None, vertex_count, 3),
                          f"(K, {vertex_count}, 3) to match clip.rest_points")
    shape_count = basis.shape[0]
    checked = _CheckedClip(
        rest_points=rest,
        faces=_faces_array(clip.faces, "clip.faces", vertex_count),
        uv=_finite_array(clip.uv, "clip.uv", (vertex_count, 2),
                         f"({vertex_count}, 2) to match clip.rest_points"),
        rest_normals=_finite_array(clip.rest_normals, "clip.rest_normals", (vertex_count, 3),
                                   f"({vertex_count}, 3) to match clip.rest_points"),
        offsets=offsets,
        normal_offsets=_finite_array(clip.normal_offsets, "clip.normal_offsets",
                                     (frame_count, vertex_count, 3),
                                     f"({frame_count}, {vertex_count}, 3) to match clip.offsets"),
        basis=basis,
        weights=_finite_array(clip.weights, "clip.weights", (frame_count, shape_count),
                              f"({frame_count}, {shape_count}) = (clip.offsets frames, clip.basis shapes)"),
        basis_max_error_m=_positive_scalar(clip.basis_max_error_m, "clip.basis_max_error_m", allow_zero=True),
        fps=_positive_scalar(clip.fps, "clip.fps"),
        period_s=_positive_scalar(clip.period_s, "clip.period_s"),
        loop_seam_mm=_positive_scalar(clip.loop_seam_mm, "clip.loop_seam_mm", allow_zero=True),
        style_name=_style_name(clip.meta),
    )
    # The stated bound goes into customData and is what a user trusts the blend shapes to; a clip
    # whose basis does not meet it is inconsistent, however well its shapes match.
    residual = offsets - np.einsum("fk,kvc->fvc", checked.weights, basis)
    achieved = float(np.sqrt(np.max(np.sum(residual * residual, axis=2))))
    if achieved > checked.basis_max_error_m + BASIS_ERROR_SLACK_M:
        raise ConfigError("clip.basis_max_error_m",
                          f"bound |clip.weights @ clip.basis - clip.offsets| (which is {achieved:.3g} m)",
                          checked.basis_max_error_m)
    return checked


def _style_name(meta) -> str:
    style = meta.get("style") if isinstance(meta, Mapping) else None
    name = style.get("name") if isinstance(style, Mapping) else None
    if not isinstance(name, str) or not name:
        raise ConfigError("clip.meta.style.name", "be a non-empty string", name)
    return name


def _units_scale(units) -> float:
    if units not in UNITS_PER_METRE:
        raise ConfigError("units", f"be one of {', '.join(map(repr, UNITS_PER_METRE))}", units)
    return UNITS_PER_METRE[units]


def _output_file(path, default_name: str) -> Path:
    """The file to write: ``path`` itself when it ends in a USD suffix, else ``path/default_name``.

    A path that exists as a directory, or has no suffix, is a directory (created when missing).
    """
    path = Path(path)
    if path.is_dir() or (not path.suffix and not path.exists()):
        return path / default_name
    if path.suffix.lower() not in USD_SUFFIXES:
        raise ConfigError("path", f"be a directory or end in {', '.join(USD_SUFFIXES)}", str(path))
    return path


# --------------------------------------------------------------------------------------------
# Authoring helpers


def _new_stage(units_scale: float, frame_count: int | None = None, fps: float | None = None) -> Usd.Stage:
    """An in-memory stage with upAxis Y, metersPerUnit 1 / units_scale and, for a clip of
    ``frame_count`` frames at ``fps`` [1/s], its time codes. The default prim is set by _set_root."""
    stage = Usd.Stage.CreateInMemory()
    layer = stage.GetRootLayer()
    layer.documentation = LAYER_DOC
    layer.comment = ""
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0 / units_scale)
    if frame_count is not None:
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(0.0)
        # Frame F would repeat frame 0 (the clip loops), so the last written frame is F-1.
        stage.SetEndTimeCode(float(frame_count - 1))
    return stage


def _vec3f(array: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(array, dtype=np.float32))


def _extent(points: np.ndarray) -> Vt.Vec3fArray:
    """[min, max] corners (2, 3) of points (..., 3), in the points' units."""
    flat = points.reshape(-1, 3)
    return _vec3f(np.stack([flat.min(axis=0), flat.max(axis=0)]))


def _unit_normals(normals: np.ndarray) -> np.ndarray:
    """normals (..., 3) scaled to unit length; a zero vector (no direction to keep) stays zero."""
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0.0)


def _define_mesh(stage: Usd.Stage, path: str, points: np.ndarray, normals: np.ndarray,
                 faces: np.ndarray, uv_sets: Mapping[str, np.ndarray]) -> UsdGeom.Mesh:
    """A triangle mesh with rest points (V, 3) [stage units], vertex normals (V, 3), faces (M, 3)
    and texCoord2f UV sets (V, 2) each, all with vertex interpolation."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(_vec3f(points))
    mesh.CreateExtentAttr(_extent(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.ravel(), dtype=np.int32)))
    # A polygonal skin: subdivision would ignore the authored normals and smooth the shape away
    # from the simulated one.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateNormalsAttr(_vec3f(normals))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    for uv_name, uv in uv_sets.items():
        primvar = primvars.CreatePrimvar(uv_name, Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        primvar.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv, dtype=np.float32)))
    return mesh


def _set_root(stage: Usd.Stage, root: Usd.Prim, custom_data: Mapping | None) -> None:
    stage.SetDefaultPrim(root)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    if custom_data:
        root.SetCustomData(dict(custom_data))


def _clip_custom_data(checked: _CheckedClip, units: str, kind: str) -> dict:
    """What a user needs to play the clip right, in plain Python scalars (sorted by USD on write)."""
    return {
        "generator": GENERATOR,
        "content": kind,
        "style": checked.style_name,
        "period_s": checked.period_s,
        "rate_bpm": 60.0 / checked.period_s,
        "fps": checked.fps,
        "loop": True,
        "frame_count": checked.frame_count,
        "basis_max_error_m": checked.basis_max_error_m,
        "basis_shape_count": checked.shape_count,
        "loop_seam_mm": checked.loop_seam_mm,
        "units": units,
    }


def _export(stage: Usd.Stage, target: Path) -> Path:
    """Write the stage's root layer to ``target`` via a temporary sibling, then rename into place."""
    target.parent.mkdir(parents=True, exist_ok=True)
    # Keep the real suffix last: USD chooses text or crate encoding from it.
    partial = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        if not stage.GetRootLayer().Export(str(partial)):
            raise OSError(f"USD could not write {partial}")
        os.replace(partial, target)
    finally:
        if partial.exists():
            partial.unlink()
    return target


def blend_shape_names(shape_count: int) -> list[str]:
    """``breath_00`` .. ``breath_{K-1}``, zero-padded to at least two digits so they sort in order."""
    width = max(2, len(str(shape_count - 1)))
    return [f"breath_{k:0{width}d}" for k in range(shape_count)]


#: kept under its old name for callers of this module
normal_offsets_per_shape = shape_normal_offsets


# --------------------------------------------------------------------------------------------
# Writers


def write_usd(clip: BreathClip, path, *, units: str = "m", binary: bool = False) -> Path:
    """Write the clip as UsdSkel blend shapes; return the file written.

    ``path``: a directory (``breath.usda``, or ``breath.usdc`` with ``binary``, is written in it) or
    a file ending in .usda / .usdc / .usd (``binary`` must then agree with a .usda/.usdc suffix).
    ``units``: "m" (metersPerUnit 1) or "cm" (metersPerUnit 0.01, lengths x100).

    Stage: /Breath (SkelRoot, default prim, customData) with Skel (Skeleton, one identity joint
    "root", ``skel:animationSource`` → Skel/Anim), Skel/Anim (SkelAnimation: ``blendShapes``
    names, ``blendShapeWeights`` (K,) sampled at time codes 0..F-1 from clip.weights, and static
    joint transforms), and Skin (Mesh: rest points (V, 3), triangles, vertex normals, ``st`` UVs,
    SkelBindingAPI with every vertex bound rigidly to joint 0, identity geomBindTransform), whose
    children Skin/breath_kk are BlendShapes: ``offsets`` = clip.basis[k] (V, 3) [stage units],
    ``normalOffsets`` (V, 3) from :func:`normal_offsets_per_shape`, ``pointIndices`` 0..V-1.

    Raises ConfigError for inconsistent clip arrays, unknown units or an unusable path.
    """
    if not isinstance(binary, bool):
        raise ConfigError("binary", "be True or False", binary)
    scale = _units_scale(units)
    checked = _check_clip(clip)
    target = _output_file(path, SKEL_FILE_STEM + (".usdc" if binary else ".usda"))
    if target.suffix.lower() in (".usda", ".usdc") and (target.suffix.lower() == ".usdc") != binary:
        raise ConfigError("path", f"end in {'.usdc' if binary else '.usda'} when binary={binary}", str(target))

    stage = _new_stage(scale, checked.frame_count, checked.fps)
    root_path = Sdf.Path.absoluteRootPath.AppendChild(ROOT_NAME)
    skel_root = UsdSkel.Root.Define(stage, root_path)
    rest = checked.rest_points * scale
    frames = rest[None] + checked.offsets * scale
    # The root's extent bounds every frame, so culling never clips the inhale.
    skel_root.CreateExtentAttr(_extent(frames))
    _set_root(stage, skel_root.GetPrim(), _clip_custom_data(checked, units, "blend_shapes"))

    identity = Gf.Matrix4d(1.0)
    skeleton = UsdSkel.Skeleton.Define(stage, root_path.AppendChild(SKELETON_NAME))
    # UsdSkel needs a skeleton to drive blend shapes; one joint with identity transforms moves
    # nothing, so the skin is rest + weights @ basis.
    skeleton.CreateJointsAttr(Vt.TokenArray([JOINT_NAME]))
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([identity]))
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([identity]))

    shape_names = blend_shape_names(checked.shape_count)
    animation = UsdSkel.Animation.Define(stage, skeleton.GetPath().AppendChild(ANIMATION_NAME))
    animation.CreateJointsAttr(Vt.TokenArray([JOINT_NAME]))
    animation.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0.0)]))
    animation.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1.0)]))
    animation.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0)]))
    animation.CreateBlendShapesAttr(Vt.TokenArray(shape_names))
    weights_attr = animation.CreateBlendShapeWeightsAttr()
    weights32 = checked.weights.astype(np.float32)
    for frame in range(checked.frame_count):
        weights_attr.Set(Vt.FloatArray.FromNumpy(weights32[frame]), Usd.TimeCode(frame))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])

    mesh_path = root_path.AppendChild(MESH_NAME)
    mesh = _define_mesh(stage, mesh_path, rest, _unit_normals(checked.rest_normals), checked.faces,
                        {"st": checked.uv})
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    vertex_count = rest.shape[0]
    binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray.FromNumpy(np.zeros(vertex_count, dtype=np.int32)))
    binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray.FromNumpy(np.ones(vertex_count, dtype=np.float32)))
    binding.CreateGeomBindTransformAttr(identity)
    binding.CreateBlendShapesAttr(Vt.TokenArray(shape_names))

    shape_normals = normal_offsets_per_shape(checked.weights, checked.normal_offsets)
    # Houdini needs explicit indices; writing all of them also keeps importers on one code path.
    all_points = Vt.IntArray.FromNumpy(np.arange(vertex_count, dtype=np.int32))
    targets = []
    for k, name in enumerate(shape_names):
        shape = UsdSkel.BlendShape.Define(stage, mesh_path.AppendChild(name))
        shape.CreateOffsetsAttr(_vec3f(checked.basis[k] * scale))
        shape.CreateNormalOffsetsAttr(_vec3f(shape_normals[k]))
        shape.CreatePointIndicesAttr(all_points)
        targets.append(shape.GetPath())
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    return _export(stage, target)


def write_point_cache(clip: BreathClip, path, *, units: str = "m") -> Path:
    """Write the clip's exact frames as a time-sampled mesh; return the file written.

    ``path``: a directory (``breath_points.usdc`` is written in it) or a file ending in a USD
    suffix. Stage: /Breath (Xform, default prim, customData) with Skin (Mesh): ``points`` (V, 3)
    [stage units] = rest + offsets[f] at time code f, ``normals`` (V, 3) = unit(rest_normals +
    normal_offsets[f]), ``extent`` per frame; rest points and normals as the default (untimed)
    values; faces and ``st`` UVs static. Same stage metadata as :func:`write_usd`.

    Raises ConfigError for inconsistent clip arrays, unknown units or an unusable path.
    """
    scale = _units_scale(units)
    checked = _check_clip(clip)
    target = _output_file(path, POINT_CACHE_FILE_NAME)

    stage = _new_stage(scale, checked.frame_count, checked.fps)
    root_path = Sdf.Path.absoluteRootPath.AppendChild(ROOT_NAME)
    root = UsdGeom.Xform.Define(stage, root_path)
    _set_root(stage, root.GetPrim(), _clip_custom_data(checked, units, "point_cache"))

    rest = checked.rest_points * scale
    frames = rest[None] + checked.offsets * scale
    frame_normals = _unit_normals(checked.rest_normals[None] + checked.normal_offsets)
    mesh = _define_mesh(stage, root_path.AppendChild(MESH_NAME), rest, _unit_normals(checked.rest_normals),
                        checked.faces, {"st": checked.uv})
    points_attr, normals_attr, extent_attr = mesh.GetPointsAttr(), mesh.GetNormalsAttr(), mesh.GetExtentAttr()
    for frame in range(checked.frame_count):
        time = Usd.TimeCode(frame)
        points_attr.Set(_vec3f(frames[frame]), time)
        normals_attr.Set(_vec3f(frame_normals[frame]), time)
        extent_attr.Set(_extent(frames[frame]), time)
    return _export(stage, target)


def write_static_mesh(path, points: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                      uv_sets: dict[str, np.ndarray], *, units: str = "m", name: str = "Mesh",
                      tangents: np.ndarray | None = None) -> Path:
    """Write one static triangle mesh with several UV sets; return ``path``.

    ``path``: a file ending in .usda / .usdc / .usd. points (V, 3) [m] (scaled by ``units``);
    normals (V, 3) (renormalised); faces (M, 3) vertex indices; uv_sets: primvar name → (V, 2),
    each written as a texCoord2f primvar with vertex interpolation in the dict's order (e.g.
    {"st": uv, "st1": lookup_uv}). ``name``: the mesh prim, /name, which is the default prim.
    Stage metadata: upAxis Y, metersPerUnit, defaultPrim; no time codes. tangents (V, 3), optional:
    unit tangents as ``primvars:tangents`` (vertex), bitangent = normal x tangent.

    Raises ConfigError naming the argument for a bad shape, index, name, unit or path.
    """
    scale = _units_scale(units)
    target = Path(path)
    if target.suffix.lower() not in USD_SUFFIXES:
        raise ConfigError("path", f"end in {', '.join(USD_SUFFIXES)}", str(path))
    if not isinstance(name, str) or not Sdf.Path.IsValidIdentifier(name):
        raise ConfigError("name", "be a valid USD prim name (letters, digits, _; not starting with a digit)", name)
    points = _finite_array(points, "points", (None, 3), "(V, 3) with V >= 1")
    vertex_count = points.shape[0]
    normals = _finite_array(normals, "normals", (vertex_count, 3), f"({vertex_count}, 3) to match points")
    faces = _faces_array(faces, "faces", vertex_count)
    if not isinstance(uv_sets, Mapping) or not uv_sets:
        raise ConfigError("uv_sets", "be a non-empty mapping of primvar name to (V, 2) array", type(uv_sets).__name__)
    checked_uvs = {}
    for uv_name, uv in uv_sets.items():
        if not isinstance(uv_name, str) or not Sdf.Path.IsValidNamespacedIdentifier(uv_name):
            raise ConfigError("uv_sets", "have valid USD primvar names as keys", uv_name)
        checked_uvs[uv_name] = _finite_array(uv, f"uv_sets[{uv_name!r}]", (vertex_count, 2),
                                             f"({vertex_count}, 2) to match points")

    stage = _new_stage(scale)
    mesh = _define_mesh(stage, Sdf.Path.absoluteRootPath.AppendChild(name), points * scale,
                        _unit_normals(normals), faces, checked_uvs)
    if tangents is not None:
        tangents = _finite_array(tangents, "tangents", (vertex_count, 3), f"({vertex_count}, 3) to match points")
        primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("tangents", Sdf.ValueTypeNames.Float3Array,
                                                          UsdGeom.Tokens.vertex)
        primvar.Set(_vec3f(_unit_normals(tangents)))
    _set_root(stage, mesh.GetPrim(), None)
    return _export(stage, target)
