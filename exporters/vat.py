"""EXR vertex-animation textures (VAT) of a breath clip, in SideFX Labs VAT 3.0 "soft body" layout.

The clip's per-frame vertex offsets (and normals) are baked into two half-float RGBA textures so that
a vertex shader can play the breath on the rest mesh with no blend-shape support at all:

- ``vat/offsets.exr``: RGB = the vertex's offset from the rest shape [m], in the rest (object) frame
  or along the vertex's rest tangent frame (T, B, N); A = 1 (0 in the unused texels of a frame's
  last row).
- ``vat/normals.exr``: RGB = the frame's unit normal, in the same space; A = 1 (0 where unused).
- ``vat/vat.json``: SideFX's legacy real-time data keys and ours (see :func:`vat_metadata`).
- ``vat/mesh.glb`` and ``vat/mesh.usda``: the rest mesh with the lookup UVs in its second UV set.

Layout (SideFX Labs VAT 3.0 soft body; frame 0 at the top of the image):

- one texel per vertex; width ``W = min(max_width, V)``; rows per frame ``R = ceil(V / W)``;
  height ``H = R * F``; vertex ``i`` of frame ``f`` is at image row ``f * R + i // W`` (row 0 is
  the top scanline of the EXR) and column ``i % W``;
- lookup UV of vertex ``i`` (the mesh's second UV set): ``u = (i mod W + 0.5) / W`` and
  ``v = 1 - (floor(i / W) + 0.5) / H`` for a bottom-left UV origin (Houdini, USD ``st``, OpenGL,
  Unity); a top-left origin (glTF, Direct3D, Unreal) stores ``v = (floor(i / W) + 0.5) / H``;
- the shader adds the frame: texel row ``f * R + floor(i / W)``, recomputed from the lookup v.

Textures: half-float RGBA, ZIP compression, scanline, linear data. Engines must sample them with
point (nearest) filtering, no mipmaps, no sRGB conversion, clamp in u (repeat in v is not needed:
every frame is addressed explicitly). The reference shaders are ``exporters/shaders/tidal_vat.glsl``
and ``tidal_vat.hlsl``; :func:`decode_vat` is a numpy copy of their arithmetic.

The JSON is a single object (SideFX writes a list holding one object) whose keys are SideFX's legacy
real-time data keys -- ``"Name"``, ``"Frame Count"``, ``"Houdini FPS"`` (the clip's rate: SideFX has
no separate speed key; its shaders take a playback speed multiplier, 1 here), ``"Bound Min X"`` ...
``"Bound Max Z"`` (the per-axis range of the offsets texture's RGB over all frames, in the texture's
space [m]: what SideFX records for soft bodies, needed only for LDR decoding, which half-float
textures do not use), ``"Two Position Textures"`` (0) and ``"Axis System"`` -- followed by ours.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.core.geometry import rotate_each, unit_vectors
from tidal.core.limits import MAX_TEXTURE_SIZE  # texels a side: the largest texture every target engine loads
from tidal.exporters import VAT_FILES
from tidal.exporters.common import check_clip

VAT_FORMAT = "tidal.vat/1"
DEFAULT_MAX_WIDTH = 4096           #: texels; a power of two that leaves room for 2 rows per frame
SPACES = ("object", "tangent")
ORIGINS = ("bottom-left", "top-left")
REST_POSE = "end of exhale, bind pose"
FILTERING = "point, no mipmaps, no sRGB (linear)"
#: the clip's axes (sim.anatomy): +Y up, +Z forward, +X the body's left; right-handed, like glTF
AXIS_SYSTEM = "Right-Handed Y-Up"


@dataclass(frozen=True)
class VatLayout:
    """Where each vertex of each frame lives in the textures (all sizes in texels).

    Attributes
    ----------
    width : int
        W = min(max_width, vertex_count).
    rows_per_frame : int
        R = ceil(vertex_count / W).
    height : int
        H = R * frame_count.
    vertex_count, frame_count : int
    frame0 : str
        "top": frame f fills image rows [f R, (f + 1) R).
    """

    width: int
    rows_per_frame: int
    height: int
    vertex_count: int
    frame_count: int
    frame0: str = "top"

    def as_dict(self) -> dict:
        """The layout as a plain dict (vat.json's ``"layout"``)."""
        return asdict(self)

    @classmethod
    def from_mapping(cls, layout: "VatLayout | Mapping") -> "VatLayout":
        """A VatLayout from itself or from a mapping like vat.json's ``"layout"``.

        Raises
        ------
        InputError
            Field ``layout``: keys missing, or sizes that are not a consistent layout.
        """
        if isinstance(layout, VatLayout):
            return layout
        try:
            made = cls(**{k: layout[k] for k in ("width", "rows_per_frame", "height", "vertex_count",
                                                 "frame_count")}, frame0=layout.get("frame0", "top"))
        except (KeyError, TypeError) as err:
            raise InputError("layout", "hold width, rows_per_frame, height, vertex_count and frame_count",
                              str(err)) from None
        expected = vat_layout(made.vertex_count, made.frame_count, max_width=made.width)
        if made != expected or made.frame0 != "top":
            raise InputError("layout", f"be consistent ({expected.as_dict()})", made.as_dict())
        return made


def vat_layout(vertex_count: int, frame_count: int, *, max_width: int = DEFAULT_MAX_WIDTH) -> VatLayout:
    """The texture layout of ``vertex_count`` vertices over ``frame_count`` frames.

    Parameters
    ----------
    vertex_count, frame_count : int
        >= 1.
    max_width : int [texels]
        In [1, 8192].

    Returns
    -------
    VatLayout

    Raises
    ------
    InputError
        The height R * F would pass MAX_TEXTURE_SIZE, naming the option that fixes it
        (``vat_max_width`` or the skin's ``offsets.fps``), or an argument is out of range.
    """
    max_width = val.check_integer("vat_max_width", max_width, lo=1, hi=MAX_TEXTURE_SIZE)
    vertex_count = val.check_integer("vertex_count", vertex_count, lo=1)
    frame_count = val.check_integer("frame_count", frame_count, lo=1)
    width = min(max_width, vertex_count)
    rows = -(-vertex_count // width)
    height = rows * frame_count
    if height > MAX_TEXTURE_SIZE:
        if width < MAX_TEXTURE_SIZE and rows > 1:
            fix = f"raise vat_max_width (now {width}) or make the clip at a lower frame rate (skin offsets.fps)"
        else:
            fix = "make the clip at a lower frame rate (skin offsets.fps): fewer frames per loop"
        raise InputError("vat texture height",
                          f"be at most {MAX_TEXTURE_SIZE} texels (frames x rows per frame = "
                          f"{frame_count} x {rows}); {fix}", height)
    return VatLayout(width=width, rows_per_frame=rows, height=height, vertex_count=vertex_count,
                     frame_count=frame_count)


def vat_lookup_uv(vertex_count: int, width: int, rows_per_frame: int, frame_count: int,
                  origin: str = "bottom-left") -> np.ndarray:
    """The lookup UVs that address each vertex's texel in frame 0.

    u = (i mod W + 0.5) / W; v = 1 - (floor(i / W) + 0.5) / (R F) for origin "bottom-left"
    (Houdini, USD st, OpenGL, Unity), v = (floor(i / W) + 0.5) / (R F) for "top-left" (glTF).

    Parameters
    ----------
    vertex_count : int
    width : int [texels]
        W.
    rows_per_frame : int
        R.
    frame_count : int
        F.
    origin : str
        "bottom-left" or "top-left".

    Returns
    -------
    (vertex_count, 2) float64

    Raises
    ------
    InputError
        An argument out of range, W R too small for the vertices, or an unknown origin.
    """
    vertex_count = val.check_integer("vertex_count", vertex_count, lo=1)
    width = val.check_integer("width", width, lo=1, hi=MAX_TEXTURE_SIZE)
    rows_per_frame = val.check_integer("rows_per_frame", rows_per_frame, lo=1)
    frame_count = val.check_integer("frame_count", frame_count, lo=1)
    if width * rows_per_frame < vertex_count:
        raise InputError("width x rows_per_frame", f"hold the {vertex_count} vertices",
                          width * rows_per_frame)
    if origin not in ORIGINS:
        raise InputError("origin", "be bottom-left or top-left", origin)
    i = np.arange(vertex_count)
    height = rows_per_frame * frame_count
    u = (i % width + 0.5) / width
    v = (i // width + 0.5) / height
    if origin == "bottom-left":
        v = 1.0 - v
    return np.stack([u, v], axis=-1)


def _pack(values: np.ndarray, layout: VatLayout) -> np.ndarray:
    """(F, V, 3) values → (H, W, 4) float16 texture: RGB = values, A = 1 (0 in unused texels)."""
    F, V = values.shape[:2]
    W, R = layout.width, layout.rows_per_frame
    texels = np.zeros((F, R * W, 4), dtype=np.float16)
    texels[:, :V, :3] = values.astype(np.float16)
    texels[:, :V, 3] = 1.0
    return texels.reshape(F * R, W, 4)


def frame_normals(clip, space: str = "object") -> np.ndarray:
    """Unit normals of every frame: rest_normals + normal_offsets, renormalised.

    Parameters
    ----------
    clip : skinning.clip.BreathClip or CheckedClip
    space : str
        "object": rest-frame axes; "tangent": components along each vertex's rest tangent frame rows
        (T, B, N).

    Returns
    -------
    (F, V, 3) float64
    """
    normals = unit_vectors(np.asarray(clip.rest_normals, dtype=np.float64)[None] + np.asarray(clip.normal_offsets))
    if space == "tangent":
        normals = rotate_each(np.asarray(clip.tangent_frames, dtype=np.float64), normals)
    return normals


def vat_textures(clip, *, space: str = "object", max_width: int = DEFAULT_MAX_WIDTH):
    """The offsets and normals textures of a clip, and their layout; no files.

    Offsets RGB [m]: ``clip.offsets`` for space "object", ``clip.tangent_offsets`` for "tangent";
    normals RGB: :func:`frame_normals`. Image row 0 is frame 0's first row.

    Parameters
    ----------
    clip : skinning.clip.BreathClip or CheckedClip
    space : str
        "object" or "tangent".
    max_width : int [texels]

    Returns
    -------
    offsets : (H, W, 4) float16
    normals : (H, W, 4) float16
    layout : VatLayout

    Raises
    ------
    InputError
        An unknown space, an inconsistent clip, or a texture too tall (:func:`vat_layout`).
    """
    if space not in SPACES:
        raise InputError("vat_space", "be object or tangent", space)
    clip = check_clip(clip)
    F, V = clip.offsets.shape[:2]
    layout = vat_layout(V, F, max_width=max_width)
    offsets = clip.offsets if space == "object" else clip.tangent_offsets
    return _pack(np.asarray(offsets), layout), _pack(frame_normals(clip, space), layout), layout


def _bounds(texture: np.ndarray, layout: VatLayout) -> tuple[list[float], list[float]]:
    used = texture.reshape(layout.frame_count, -1, 4)[:, :layout.vertex_count, :3]   # half floats: exact extremes
    return (used.min(axis=(0, 1)).astype(np.float64).tolist(), used.max(axis=(0, 1)).astype(np.float64).tolist())


def vat_metadata(clip, layout: VatLayout, space: str, offsets_texture: np.ndarray) -> dict:
    """vat.json's content: SideFX Labs VAT 3.0 legacy keys, then tidal's.

    Bounds [m] are of the offsets texture's stored (half-float) RGB over all used texels;
    ``position_bounds_m`` are of rest + offset over the loop, in object space (culling bounds).
    A library's texture (a clip whose ``meta["clips"]`` lists its clips' frame ranges) adds
    ``"clips"`` (name, style, first_frame, frame_count, first_row, row_count, fps, period_s each)
    and is not one loop (``"loop": false``).

    Parameters
    ----------
    clip : CheckedClip
    layout : VatLayout
    space : str
        "object" or "tangent".
    offsets_texture : (H, W, 4) float16

    Returns
    -------
    dict
    """
    lo, hi = _bounds(offsets_texture, layout)
    positions = np.asarray(clip.rest_points)[None] + np.asarray(clip.offsets)
    name = str((clip.meta.get("style") or {}).get("name", "breath")) if isinstance(clip.meta, Mapping) else "breath"
    ranges = _clip_ranges(clip, layout)
    return {
        "Name": name,
        "Frame Count": layout.frame_count,
        "Houdini FPS": float(clip.fps),
        "Bound Min X": lo[0], "Bound Min Y": lo[1], "Bound Min Z": lo[2],
        "Bound Max X": hi[0], "Bound Max Y": hi[1], "Bound Max Z": hi[2],
        "Two Position Textures": 0,
        "Axis System": AXIS_SYSTEM,
        "format": VAT_FORMAT,
        "space": space,
        "rest": REST_POSE,
        # a library's texture is several loops; a shot's clip plays once
        "loop": not ranges and not (isinstance(clip.meta, Mapping) and clip.meta.get("looping", True) is False),
        "fps": float(clip.fps),
        "period_s": float(clip.period_s),
        "units": "m",
        "layout": layout.as_dict(),
        "filtering_required": FILTERING,
        "lookup_uv": {
            "bottom-left": "u = (i mod W + 0.5) / W, v = 1 - (floor(i / W) + 0.5) / H",
            "top-left": "u = (i mod W + 0.5) / W, v = (floor(i / W) + 0.5) / H",
            "frame": "texel row = f * rows_per_frame + floor(i / W), frame 0 at the top",
            "uv_sets": {"mesh.glb": "TEXCOORD_1 (top-left)", "mesh.usda": "primvars:st1 (bottom-left)"},
        },
        "textures": {
            "offsets.exr": f"RGB offset from the rest shape [m] ({_space_text(space)}), A = 1 (0 unused)",
            "normals.exr": f"RGB unit normal ({_space_text(space)}), A = 1 (0 unused)",
        },
        "position_bounds_m": {"min": np.round(positions.min(axis=(0, 1)), 9).tolist(),
                              "max": np.round(positions.max(axis=(0, 1)), 9).tolist()},
        **ranges,
    }


def _clip_ranges(clip, layout: VatLayout) -> dict:
    """A library's texture holds several clips one after another (``clip.meta["clips"]``, from
    ``skinning.shared_basis.shared_basis``): each one's frame range, image rows and own rate, as
    ``{"clips": [...]}``; {} for a single clip."""
    clips = clip.meta.get("clips") if isinstance(clip.meta, Mapping) else None
    if not clips:
        return {}
    rows = layout.rows_per_frame
    return {"clips": [{"name": str(c["name"]), "style": str(c["style"]), "first_frame": int(c["first_frame"]),
                       "frame_count": int(c["frame_count"]), "first_row": int(c["first_frame"]) * rows,
                       "row_count": int(c["frame_count"]) * rows, "fps": float(c["fps"]),
                       "period_s": float(c["period_s"]), "loop": True} for c in clips],
            "clip_playback": "frame = first_frame + (floor(t * fps) mod frame_count) for clip time t [s]; "
                             "the whole texture is not one loop"}


def _space_text(space: str) -> str:
    return ("rest-frame axes" if space == "object"
            else "along the vertex's rest tangent frame (T, B, N), B = N x T")


def _write_exr(path: Path, texture: np.ndarray, attributes: Mapping[str, str]) -> None:
    """Write (H, W, 4) float16 as an RGBA half, ZIP, scanline EXR with string attributes."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "lineOrder": OpenEXR.INCREASING_Y}
    header.update({k: str(v) for k, v in attributes.items()})
    with OpenEXR.File(header, {"RGBA": np.ascontiguousarray(texture, dtype=np.float16)}) as exr:
        exr.write(str(path))


def _exr_attributes(meta: dict, content: str) -> dict[str, str]:
    return {
        "tidal.format": VAT_FORMAT,
        "tidal.content": content,
        "tidal.channels": meta["textures"][f"{content}.exr"],
        "tidal.space": meta["space"],
        "tidal.rest": meta["rest"],
        "tidal.loop": "true" if meta["loop"] else "false",
        "tidal.units": "m",
        "tidal.fps": repr(meta["fps"]),
        "tidal.frameCount": str(meta["Frame Count"]),
        "tidal.layout": json.dumps(meta["layout"], sort_keys=True),
        "tidal.filtering": FILTERING,
    }


def write_vat(clip, folder: str | Path, *, space: str = "object",
              max_width: int = DEFAULT_MAX_WIDTH) -> dict[str, Path]:
    """Write ``folder/vat/``: offsets.exr, normals.exr, vat.json, mesh.glb and mesh.usda.

    The same clip and options give the same bytes.

    Parameters
    ----------
    clip : skinning.clip.BreathClip or CheckedClip
    folder : str or Path
    space : str
        "object" (offsets in the rest frame) or "tangent" (along each vertex's rest tangent frame, for
        meshes skinned before the offsets are added).
    max_width : int [texels]
        In [1, 8192].

    Returns
    -------
    dict of str to Path
        {"offsets", "normals", "json", "mesh_glb", "mesh_usda"} → path.

    Raises
    ------
    InputError
        An inconsistent clip, an unknown space or a texture too tall (:func:`vat_layout`).
    """
    clip = check_clip(clip)
    offsets_tex, normals_tex, layout = vat_textures(clip, space=space, max_width=max_width)
    meta = vat_metadata(clip, layout, space, offsets_tex)
    paths = {key: Path(folder) / name for key, name in zip(("offsets", "normals", "json", "mesh_glb", "mesh_usda"),
                                                            VAT_FILES)}
    paths["offsets"].parent.mkdir(parents=True, exist_ok=True)
    _write_exr(paths["offsets"], offsets_tex, _exr_attributes(meta, "offsets"))
    _write_exr(paths["normals"], normals_tex, _exr_attributes(meta, "normals"))
    paths["json"].write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    _write_meshes(clip, layout, paths)
    return paths


def _write_meshes(clip, layout: VatLayout, paths: Mapping[str, Path]) -> None:
    """The rest mesh with the lookup UVs as its second UV set: glTF TEXCOORD_1 (stored top-left) and
    USD primvars:st1 (bottom-left), and the rest tangents (glTF TANGENT, USD primvars:tangents)."""
    from tidal.exporters.gltf import write_static_mesh_glb
    from tidal.exporters.usd import write_static_mesh

    args = (layout.vertex_count, layout.width, layout.rows_per_frame, layout.frame_count)
    uv = np.asarray(clip.uv, dtype=np.float64)
    points = np.asarray(clip.rest_points, dtype=np.float64)
    normals = np.asarray(clip.rest_normals, dtype=np.float64)
    faces = np.asarray(clip.faces)
    lookup = vat_lookup_uv(*args, origin="bottom-left")
    # the glTF writer takes bottom-left UVs and stores glTF's top-left (u, 1 - v) itself, so
    # TEXCOORD_1 holds v = (floor(i / W) + 0.5) / H
    # the rest tangent frames the tangent-space offsets are expressed in (row 0: the tangent)
    tangents = np.asarray(clip.tangent_frames, dtype=np.float64)[:, 0]
    write_static_mesh_glb(paths["mesh_glb"], points, normals, faces, uv, lookup, tangents=tangents)
    write_static_mesh(paths["mesh_usda"], points, normals, faces, {"st": uv, "st1": lookup}, tangents=tangents)


# --------------------------------------------------------------------------------------------
# The decoder: the reference shaders' arithmetic in numpy (float32, like the GPU)
# --------------------------------------------------------------------------------------------

def _glsl_mod(x: np.float32, y: np.float32) -> np.float32:
    """GLSL mod: x - y floor(x / y) (non-negative for positive y, unlike HLSL fmod)."""
    return np.float32(x - y * np.floor(x / y))


def _texel_uv(lookup_uv: np.ndarray, frame: np.float32, rows_per_frame: np.float32,
              frame_count: np.float32, origin: str) -> np.ndarray:
    """tidal_vat_texel_uv: the lookup UV moved to ``frame`` (an integer-valued float), re-centred."""
    height = np.float32(rows_per_frame * frame_count)
    u, v = lookup_uv[:, 0], lookup_uv[:, 1]
    if origin == "top-left":
        row = np.floor(v * height) + frame * rows_per_frame
        v = (row + np.float32(0.5)) / height
    else:
        row = np.floor((np.float32(1.0) - v) * height) + frame * rows_per_frame
        v = np.float32(1.0) - (row + np.float32(0.5)) / height
    return np.stack([u, v], axis=-1).astype(np.float32)


def _sample_point(texture: np.ndarray, uv: np.ndarray, origin: str) -> np.ndarray:
    """Nearest-texel sample (clamp to edge) at ``uv`` (N, 2) → (N, 4) float32.

    Bottom-left origin: the image's top row (row 0) is at v = 1, as engines that use that origin
    load it; top-left origin: row 0 is at v = 0.
    """
    H, W = texture.shape[:2]
    column = np.clip(np.floor(uv[:, 0] * np.float32(W)), 0, W - 1).astype(np.int64)
    j = np.clip(np.floor(uv[:, 1] * np.float32(H)), 0, H - 1).astype(np.int64)
    row = j if origin == "top-left" else H - 1 - j
    return texture[row, column].astype(np.float32)


def decode_vat(texture_rgba: np.ndarray, layout: VatLayout | Mapping, frame: float, *,
               origin: str = "bottom-left", normalize: bool = False,
               lookup_uv: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex values at ``frame`` (any real; the loop wraps), as the shader computes.

    Steps, in float32: frame = mod(frame, F); f0 = floor(frame); f1 = mod(f0 + 1, F); t = frame - f0;
    each vertex's lookup UV is moved to f0 and f1 (row = floor of the lookup row + f R, re-centred),
    point-sampled, and mixed: a (1 - t) + b t.

    Parameters
    ----------
    texture_rgba : (H, W, 4) ndarray
        As read from offsets.exr or normals.exr (image row 0 = top).
    layout : VatLayout or mapping
        A VatLayout or vat.json's "layout".
    frame : float
    origin : str
        Of the lookup UVs (the mesh's UV set): "bottom-left" or "top-left".
    normalize : bool
        Renormalise the mixed RGB (the normals texture).
    lookup_uv : (V, 2) float32, optional
        With that origin, e.g. read from a mesh's second UV set; by default :func:`vat_lookup_uv`.

    Returns
    -------
    (V, 3) float32

    Raises
    ------
    InputError
        An inconsistent layout, an unknown origin, a texture or lookup UVs of the wrong shape, or a
        non-finite frame.
    """
    layout = VatLayout.from_mapping(layout)
    if origin not in ORIGINS:
        raise InputError("origin", "be bottom-left or top-left", origin)
    texture = np.asarray(texture_rgba)
    if texture.shape != (layout.height, layout.width, 4):
        raise InputError("texture_rgba", f"have shape {(layout.height, layout.width, 4)} (the layout)",
                          texture.shape)
    if not math.isfinite(float(frame)):
        raise InputError("frame", "be finite", frame)
    if lookup_uv is None:
        lookup_uv = vat_lookup_uv(layout.vertex_count, layout.width, layout.rows_per_frame,
                                  layout.frame_count, origin=origin)
    lookup = np.asarray(lookup_uv, dtype=np.float32)
    if lookup.shape != (layout.vertex_count, 2):
        raise InputError("lookup_uv", f"have shape {(layout.vertex_count, 2)} (the layout)", lookup.shape)
    frame_count = np.float32(layout.frame_count)
    rows = np.float32(layout.rows_per_frame)
    f = _glsl_mod(np.float32(frame), frame_count)
    f0 = np.float32(np.floor(f))
    f1 = _glsl_mod(np.float32(f0 + np.float32(1.0)), frame_count)
    t = np.float32(f - f0)
    a = _sample_point(texture, _texel_uv(lookup, f0, rows, frame_count, origin), origin)[:, :3]
    b = _sample_point(texture, _texel_uv(lookup, f1, rows, frame_count, origin), origin)[:, :3]
    mixed = a * (np.float32(1.0) - t) + b * t
    if normalize:
        mixed = mixed / np.linalg.norm(mixed, axis=-1, keepdims=True).astype(np.float32)
    return mixed.astype(np.float32)
