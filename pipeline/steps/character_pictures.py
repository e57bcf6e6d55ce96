"""The pictures of ``tidal apply``, and the words its log says about the breath.

- ``character_breath.png`` (:func:`plot_breath`): the whole character, every mesh, in its
  materials' base colours, at the full inhale of the deepest breath of the schedule, beside the
  same view and a side view coloured by how far the breath moved the skin. The title names that
  breath's style, rate and depth.
- ``breath_schedule.png`` (:func:`plot_schedule`): exertion, demand, the styles' weights, rate and
  depth over the motion, with the frame the first picture shows marked.
- ``preview.gif`` (:func:`write_preview`): the character playing its motion while it breathes, its
  offsets at their real size unless ``scale`` says otherwise (and then the picture says so).
- :func:`describe_schedule`: what the schedule chose, for the log.

Colours. glTF: each primitive's material, ``pbrMetallicRoughness.baseColorFactor``, times its base
colour texture sampled at each vertex's UV (nearest texel; the texture's sRGB values decoded to
linear first), read from the character's source file. USD: the mesh's ``displayColor`` primvar
(constant, or per vertex), else the ``diffuseColor`` of the UsdPreviewSurface bound to it when it is
a plain value. Anything else, or a file whose colours cannot be read, is drawn in
:data:`SKIN_GREY`: a picture never fails the command.

Views are of the bind pose plus the breath's offsets at that frame, not of the motion's pose there:
the offsets are defined on the bind pose, and a bind pose shows the whole body whatever the motion
does (a death animation lies on the floor).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: linear-light albedo of a mesh without readable colours: a neutral, slightly warm grey
SKIN_GREY = (0.50, 0.46, 0.43)
#: the still picture's views: a three-quarter view from the front-left, and the side from the left [deg]
THREE_QUARTER_DEG, SIDE_DEG = 30.0, 90.0
PANEL_HEIGHT = 640           #: pixels of one rendered view in character_breath.png
PANEL_MIN_WIDTH = 160        #: pixels: the narrowest view (a side view of a slim character)
#: pixels of character_breath.png around its views: the colour bar and margins across, the titles down
FIGURE_MARGIN_PX, FIGURE_TITLES_PX = 190, 150
FIGURE_MIN_WIDTH_PX, FIGURE_MAX_WIDTH_PX = 1000, 1800   #: its width's range [pixels]
#: a style whose weight is below this at a frame is not named there
NAMED_WEIGHT = 0.005
PREVIEW_SECONDS = 4.0      #: of the animation shown in preview.gif [s]
PREVIEW_FPS = 10.0         #: its frame rate [frames/s]


# ----------------------------------------------------------------------------------------------------
# Which breath, and the words for it

def offset_energy(animated) -> np.ndarray:
    """Per frame, the sum over every vertex of the squared breath offset [m^2], shape (F,).

    ``sum_v |sum_k w_fk B_kv|^2 = w_f^T G w_f`` with the blend shapes' Gram matrix ``G`` (K, K): exact,
    and it never holds a frame's offsets for every vertex, so a long take costs F x K, not F x V.
    """
    weights = np.asarray(animated.weights, dtype=np.float64)
    gram = np.zeros((weights.shape[1], weights.shape[1]))
    for b in animated.breath:
        flat = np.asarray(b.offsets, dtype=np.float64).reshape(b.offsets.shape[0], -1)
        gram += flat @ flat.T
    return np.einsum("fk,kl,fl->f", weights, gram, weights)


def deepest_inhale(schedule, energy: np.ndarray) -> int:
    """The frame of full inhale of the deepest breath in a schedule.

    The breaths are the spans between the wraps of the breath phase (of the style with the largest
    mean weight; with a shared phase, every style's). A breath's full inhale is its frame where the
    offsets are largest (``energy``), and its depth the scheduled tidal volume there. The deepest
    breath is the one of largest depth (the first of equals); where the volumes are unknown, of
    largest ``energy`` at its inhale.

    Parameters
    ----------
    schedule : characters.schedule.BreathSchedule
        T frames.
    energy : (T,) float64
        How far the skin is from its rest at each frame (:func:`offset_energy`).

    Returns
    -------
    int
        A frame index in [0, T).
    """
    energy = np.asarray(energy, dtype=np.float64)
    count = schedule.frame_count
    if energy.shape != (count,):
        raise ValueError(f"energy must have one value per frame of the schedule ({count},), got {energy.shape}")
    phase = np.asarray(schedule.phases)[:, int(np.argmax(np.asarray(schedule.weights).mean(axis=0)))]
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(phase) < 0) + 1, [count]])
    inhales = np.array([a + int(np.argmax(energy[a:b])) for a, b in zip(bounds[:-1], bounds[1:]) if b > a])
    depth = np.asarray(schedule.tidal_volume_l, dtype=np.float64)[inhales]
    if not np.isfinite(depth).all():
        depth = energy[inhales]
    return int(inhales[int(np.argmax(depth))])


def style_words(schedule, frame: int) -> str:
    """The styles breathing at ``frame``: ``run``, or ``walk 70 % + run 30 %`` in a blend."""
    weights = np.asarray(schedule.weights[frame], dtype=np.float64)
    order = [int(s) for s in np.argsort(-weights, kind="stable") if weights[s] >= NAMED_WEIGHT]
    if len(order) == 1:
        return schedule.style_names[order[0]]
    return " + ".join(f"{schedule.style_names[s]} {100 * weights[s]:.0f} %" for s in order)


def _volume(litres: float) -> str:
    return f"tidal volume {litres:.2f} L" if math.isfinite(litres) else "tidal volume unknown"


def breath_label(schedule, frame: int) -> str:
    """The breath at ``frame`` in words: its style(s), rate [breaths/min] and depth [L]."""
    return (f"{style_words(schedule, frame)}, {float(schedule.rate_bpm[frame]):.1f} breaths/min, "
            f"{_volume(float(schedule.tidal_volume_l[frame]))}")


def _span(values: np.ndarray, digits: int) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    return f"{lo:.{digits}f}" if f"{lo:.{digits}f}" == f"{hi:.{digits}f}" else f"{lo:.{digits}f}-{hi:.{digits}f}"


def describe_schedule(schedule) -> str:
    """What a schedule chose, for the log: each style's share of the motion, the range of rates and depths.

    For example ``casual 100 %, 15.0 breaths/min, tidal volume 0.50 L``, or ``casual 62 %, walk 38 %
    of the motion, 15.0-17.1 breaths/min, tidal volume 0.50-0.63 L``. A style's share is its mean
    weight over the frames; styles with none are left out.
    """
    share = np.asarray(schedule.weights, dtype=np.float64).mean(axis=0)
    order = [int(s) for s in np.argsort(-share, kind="stable") if share[s] >= NAMED_WEIGHT]
    styles = ", ".join(f"{schedule.style_names[s]} {100 * share[s]:.0f} %" for s in order)
    if len(order) > 1:
        styles += " of the motion"
    volume = np.asarray(schedule.tidal_volume_l, dtype=np.float64)
    known = volume[np.isfinite(volume)]
    depth = f"tidal volume {_span(known, 2)} L" if known.size == volume.size else (
        "tidal volume unknown" if known.size == 0 else f"tidal volume {_span(known, 2)} L where known")
    return f"{styles}, {_span(schedule.rate_bpm, 1)} breaths/min, {depth}"


# ----------------------------------------------------------------------------------------------------
# Colours

def _gltf_document(path: Path) -> tuple[dict, bytes | None]:
    """A glTF's JSON and, for a .glb, its binary chunk. Read with ``json`` and ``struct`` alone: a
    character with many animations has a JSON that pygltflib's dataclasses take seconds to decode,
    and the pictures need a few of its fields."""
    import json
    import struct

    data = path.read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data.decode("utf-8")), None
    document, binary, at = None, None, 12
    while at + 8 <= len(data):
        length, kind = struct.unpack_from("<I4s", data, at)
        chunk = data[at + 8:at + 8 + length]
        if kind == b"JSON":
            document = json.loads(chunk.decode("utf-8"))
        elif kind == b"BIN\0" and binary is None:
            binary = chunk
        at += 8 + length
    if document is None:
        raise ValueError(f"{path.name} has no JSON chunk")
    return document, binary


def _buffer(document: dict, binary: bytes | None, source: Path, index: int) -> bytes:
    """The bytes of glTF buffer ``index``: the .glb's binary chunk, a data URI or a file beside the source."""
    import base64
    from urllib.parse import unquote

    uri = document["buffers"][index].get("uri")
    if uri is None:
        if binary is None:
            raise ValueError(f"buffer {index} has no data")
        return binary
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    return (source.parent / unquote(uri)).read_bytes()


def _texture_pixels(document: dict, binary: bytes | None, source: Path, index: int) -> np.ndarray | None:
    """(H, W, 3) sRGB values in [0, 1] of glTF texture ``index``'s image: embedded, a data URI or a file."""
    import base64
    import io
    from urllib.parse import unquote

    from PIL import Image

    textures, images = document.get("textures", []), document.get("images", [])
    image_index = textures[index].get("source") if 0 <= index < len(textures) else None
    if image_index is None or not 0 <= image_index < len(images):
        return None
    image = images[image_index]
    if image.get("bufferView") is not None:
        view = document["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        data = _buffer(document, binary, source, view["buffer"])[start:start + view["byteLength"]]
    elif image.get("uri", "").startswith("data:"):
        data = base64.b64decode(image["uri"].split(",", 1)[1])
    elif image.get("uri"):
        data = (source.parent / unquote(image["uri"])).read_bytes()
    else:
        return None
    with Image.open(io.BytesIO(data)) as picture:
        return np.asarray(picture.convert("RGB"), dtype=np.float64) / 255.0


def _gltf_albedo(character) -> list[np.ndarray | None]:
    """Per mesh, (M, 3, 3) linear RGB at each face corner from the source glTF's materials (None: no parts)."""
    from tidal.pipeline.preview import srgb_decode

    source = Path(character.source)
    document, binary = _gltf_document(source)
    materials = document.get("materials", [])
    textures: dict[int, np.ndarray | None] = {}

    def texture(index: int) -> np.ndarray | None:
        """(H, W, 3) linear RGB of a texture's image, or None when it cannot be read."""
        if index not in textures:
            try:
                pixels = _texture_pixels(document, binary, source, index)
            except Exception:  # an image Pillow cannot read: its material's factor alone
                pixels = None
            textures[index] = None if pixels is None else srgb_decode(pixels)
        return textures[index]

    out: list[np.ndarray | None] = []
    for mesh in character.meshes:
        if not mesh.parts:
            out.append(None)
            continue
        corners = np.broadcast_to(np.array(SKIN_GREY), (len(mesh.faces), 3, 3)).copy()
        for part in mesh.parts:
            if part.material is None or not 0 <= part.material < len(materials):
                continue
            pbr = materials[part.material].get("pbrMetallicRoughness", {})
            factor = np.array(pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])[:3], dtype=np.float64)
            faces = mesh.faces[part.first_face:part.first_face + part.face_count]
            colour = np.broadcast_to(factor, (len(faces), 3, 3))
            info = pbr.get("baseColorTexture")
            image = texture(int(info["index"])) if info and "index" in info else None
            if image is not None and mesh.uv is not None and info.get("texCoord", 0) == 0:
                # glTF's v runs down the image; tidal's uv is (u, 1 - v)
                u, v = np.mod(mesh.uv[:, 0], 1.0), np.mod(1.0 - mesh.uv[:, 1], 1.0)
                rows = np.minimum((v * image.shape[0]).astype(np.int64), image.shape[0] - 1)
                cols = np.minimum((u * image.shape[1]).astype(np.int64), image.shape[1] - 1)
                colour = colour * image[rows, cols][faces]
            corners[part.first_face:part.first_face + part.face_count] = colour
        out.append(corners)
    return out


def _usd_albedo(character) -> list[np.ndarray | None]:
    """Per mesh, (M, 3, 3) linear RGB from the USD mesh's displayColor or its bound preview surface."""
    from pxr import Usd, UsdGeom, UsdShade

    stage = Usd.Stage.Open(str(character.source))
    out: list[np.ndarray | None] = []
    for mesh in character.meshes:
        prim = stage.GetPrimAtPath(mesh.origin) if mesh.origin.startswith("/") else None
        if prim is None or not prim.IsValid():
            out.append(None)
            continue
        colour = None
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        values = primvar.ComputeFlattened() if primvar and primvar.HasAuthoredValue() else None
        if values is not None and len(values):
            values = np.asarray(values, dtype=np.float64).reshape(-1, 3)
            if primvar.GetInterpolation() == UsdGeom.Tokens.vertex and len(values) == mesh.vertex_count:
                colour = values[mesh.faces]
            else:   # constant, or per face or corner of the file's polygons: their mean
                colour = np.broadcast_to(values.mean(axis=0), (len(mesh.faces), 3, 3))
        if colour is None:
            material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            shader = material.ComputeSurfaceSource()[0] if material else None
            diffuse = shader.GetInput("diffuseColor") if shader else None
            if diffuse and not diffuse.HasConnectedSource() and diffuse.Get() is not None:
                colour = np.broadcast_to(np.asarray(diffuse.Get(), dtype=np.float64), (len(mesh.faces), 3, 3))
        out.append(None if colour is None else np.array(colour))
    return out


def base_colours(character) -> list[np.ndarray]:
    """Each mesh's albedo at its face corners, linear RGB in [0, 1]: one (M, 3, 3) array per mesh.

    From the source file's materials (the module docstring says how); :data:`SKIN_GREY` where there
    are none or they cannot be read.
    """
    found: list[np.ndarray | None] = [None] * len(character.meshes)
    readers = {"gltf": _gltf_albedo, "usd": _usd_albedo}
    if character.format in readers and character.source and Path(character.source).is_file():
        try:
            found = readers[character.format](character)
        except Exception:  # a file the readers accepted but whose colours are odd: grey, not a failed command
            found = [None] * len(character.meshes)
    return [np.broadcast_to(np.array(SKIN_GREY), (len(m.faces), 3, 3)).copy() if c is None
            else np.clip(c, 0.0, 1.0) for m, c in zip(character.meshes, found)]


# ----------------------------------------------------------------------------------------------------
# The pictures

def _frame_offsets(animated, frame: int) -> list[np.ndarray]:
    """Each mesh's bind-space breath offsets at one frame, (V, 3) float64 [m] per mesh."""
    out = [np.zeros((m.vertex_count, 3)) for m in animated.character.meshes]
    for b in animated.breath:
        out[b.mesh][b.vertices] += np.einsum("k,knc->nc", animated.weights[frame], b.offsets)
    return out


def _whole(character, per_mesh: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Every mesh's points (bind pose plus ``per_mesh`` offsets) and faces as one mesh."""
    points, faces, base = [], [], 0
    for mesh, offsets in zip(character.meshes, per_mesh):
        points.append(mesh.points + offsets)
        faces.append(mesh.faces + base)
        base += mesh.vertex_count
    return np.concatenate(points), np.concatenate(faces)


def _framing(points: np.ndarray, views, height_px: int) -> tuple[np.ndarray, float, list[tuple[int, int]]]:
    """The centre and height [m] that show ``points`` at one scale in every view, and each view's
    (width, height) [pixels]: as wide as the character is seen there, so a T-pose is not drawn small."""
    from tidal.pipeline.preview import view_axes

    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    extent = 1.06 * float(hi[1] - lo[1]) or 1.0
    sizes = []
    for view in views:
        across = points @ view_axes(view)[0]
        # centred on the box's middle: as wide as its farther side, twice, plus the same margin
        half = float(np.max(np.abs(across - centre @ view_axes(view)[0])))
        sizes.append((max(PANEL_MIN_WIDTH, int(np.ceil(1.06 * 2 * half / extent * height_px))), height_px))
    return centre, extent, sizes


def plot_breath(applied, path: Path) -> int:
    """character_breath.png: the character at full inhale of its deepest breath, in its colours and
    coloured by offset, labelled with that breath's style, rate and depth.

    Parameters
    ----------
    applied : characters.animate.Applied
        ``applied.animated`` (the character and its breath) and ``applied.schedule``.
    path : Path
        The PNG to write.

    Returns
    -------
    int
        The frame shown (:func:`deepest_inhale`).
    """
    import matplotlib
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tidal.pipeline.plots import FIGURE_DPI, PNG_METADATA
    from tidal.pipeline.preview import render_view

    animated, schedule = applied.animated, applied.schedule
    character = animated.character
    frame = deepest_inhale(schedule, offset_energy(animated))
    offsets = _frame_offsets(animated, frame)
    points, faces = _whole(character, offsets)
    magnitude_mm = np.linalg.norm(np.concatenate(offsets), axis=1) * 1e3
    top_mm = float(magnitude_mm.max()) or 1.0
    cmap = matplotlib.colormaps["YlOrRd"]   # rest is pale, so the body's shape still reads where it is still
    from tidal.pipeline.preview import srgb_decode

    by_offset = srgb_decode(cmap(magnitude_mm / top_mm)[:, :3])[faces]
    albedo = np.concatenate(base_colours(character))
    views = (THREE_QUARTER_DEG, THREE_QUARTER_DEG, SIDE_DEG)
    centre, extent, sizes = _framing(points, views, PANEL_HEIGHT)
    room = FIGURE_MAX_WIDTH_PX - FIGURE_MARGIN_PX
    if sum(w for w, _ in sizes) > room:   # a wide pose: shorter views, so they fit at their own size
        centre, extent, sizes = _framing(points, views, int(PANEL_HEIGHT * room / sum(w for w, _ in sizes)))
    height = sizes[0][1]
    panels = [render_view(points, faces, v, centre, extent, size, colours=c)
              for v, size, c in zip(views, sizes, (albedo, by_offset, by_offset))]
    titles = ("in its materials' colours", "offset from rest [mm]", "offset from rest, from the left")
    widths = [w for w, _ in sizes]
    with matplotlib.style.context("default"):
        # the figure is as wide as its views at their own size, and no narrower than the title needs
        inches = max(FIGURE_MIN_WIDTH_PX, sum(widths) + FIGURE_MARGIN_PX) / FIGURE_DPI
        figure = Figure(figsize=(inches, (height + FIGURE_TITLES_PX) / FIGURE_DPI), dpi=FIGURE_DPI,
                        layout="constrained")
        FigureCanvasAgg(figure)
        axes = figure.subplots(1, 3, width_ratios=widths)
        for ax, image, title in zip(axes, panels, titles):
            ax.imshow(image, interpolation="nearest")
            ax.set_axis_off()
            ax.set_title(title)
        mappable = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0.0, top_mm), cmap=cmap)
        figure.colorbar(mappable, ax=list(axes[1:]), shrink=0.6, label="offset from rest [mm]")
        figure.suptitle(f"{character.name} at full inhale of its deepest breath: {breath_label(schedule, frame)}\n"
                        f"t = {float(schedule.times[frame]):.2f} s (frame {frame}), bind pose, every mesh "
                        f"({len(character.meshes)}), breath at its real size")
        figure.savefig(path, format="png", dpi=FIGURE_DPI, metadata=PNG_METADATA)
    return frame


def plot_schedule(plan, path: Path, shown: int | None = None) -> None:
    """breath_schedule.png: exertion level and demand, each style's weight, breath rate and depth over
    the motion; ``shown``, a frame, is marked (the one character_breath.png shows)."""
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tidal.pipeline.plots import FIGURE_DPI, PNG_METADATA

    with matplotlib.style.context("default"):
        figure = Figure(figsize=(8.0, 7.5), dpi=FIGURE_DPI, layout="constrained")
        FigureCanvasAgg(figure)
        ax = figure.subplots(4, 1, sharex=True)
        ax[0].plot(plan.times, plan.levels, label="activity")
        ax[0].plot(plan.times, plan.demand, label="ventilation demand")
        ax[0].set_ylabel("level\n(0 rest, 1 walk, 2 run)")
        ax[0].legend(loc="upper right")
        for s, name in enumerate(plan.style_names):
            ax[1].plot(plan.times, plan.weights[:, s], label=name)
        ax[1].set_ylabel("style weight")
        ax[1].set_ylim(-0.05, 1.05)
        ax[1].legend(loc="upper right")
        ax[2].plot(plan.times, plan.rate_bpm)
        ax[2].set_ylabel("breaths per minute")
        ax[3].plot(plan.times, plan.tidal_volume_l)
        ax[3].set_ylabel("tidal volume [L]")
        ax[3].set_xlabel("time [s]")
        if shown is not None:
            for a in ax:
                a.axvline(float(plan.times[shown]), color="0.4", linestyle="--", linewidth=0.8)
            ax[3].annotate("character_breath.png", (float(plan.times[shown]), 0.02), xycoords=("data", "axes fraction"),
                           xytext=(3, 0), textcoords="offset points", fontsize=8, color="0.3")
        figure.savefig(path, format="png", dpi=FIGURE_DPI, metadata=PNG_METADATA)


#: the colours of a shot's marked spans, by what made them
SPAN_COLOURS = {"hold": "tab:red", "exhale_hold": "tab:purple", "sigh": "tab:green", "gasp": "tab:orange",
                "keys": "tab:olive", "speech": "tab:blue"}


def plot_shot(score, clip, levels: np.ndarray, demand: np.ndarray, fps: float, events, cues, path: Path,
              shown: float | None = None) -> None:
    """breath_schedule.png for a shot: activity and demand; the simulated lung volume; each breath's
    rate and depth (its tidal volume measured on the lung volume); the events and the speech cues
    as marked spans over all three. ``shown`` [s] marks the time character_breath.png shows."""
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from tidal.pipeline.plots import FIGURE_DPI, PNG_METADATA
    from tidal.sim.measure import breath_volumes

    times = np.arange(len(levels)) / fps
    lung = np.asarray(clip.lung_volume_l)
    lung_t = np.arange(lung.size) / float(clip.fps)
    keep = lung_t <= times[-1] + 1e-9
    measured = breath_volumes(lung_t, lung, score)
    with matplotlib.style.context("default"):
        figure = Figure(figsize=(9.0, 7.5), dpi=FIGURE_DPI, layout="constrained")
        FigureCanvasAgg(figure)
        ax = figure.subplots(4, 1, sharex=True)
        ax[0].plot(times, levels, label="activity")
        ax[0].plot(times, demand, label="ventilation demand")
        ax[0].set_ylabel("level\n(0 rest, 1 walk, 2 run)")
        ax[1].plot(lung_t[keep], lung[keep], color="k", linewidth=1.0)
        ax[1].set_ylabel("lung volume [L]\n(simulated)")
        # each breath's value over its own span, the last one's to its end
        edges = [m["start_s"] for m in measured] + ([measured[-1]["start_s"] + 60.0 / measured[-1]["rate_bpm"]
                                                    + measured[-1]["hold_s"]] if measured else [])
        for axis, key in ((ax[2], "rate_bpm"), (ax[3], "tidal_volume_l")):
            values = [m[key] for m in measured]
            axis.step(edges, values + values[-1:], where="post")
        ax[2].set_ylabel("breaths per minute")
        ax[3].set_ylabel("tidal volume [L]")
        ax[3].set_xlabel("time [s]")
        spans = [(e.kind, e.time_s, e.time_s + (e.duration_s or 0.0) if e.kind != "keys" else e.end_s) for e in events]
        for b in score.breaths:   # a sigh or gasp lasts its breath
            if b.kind in ("sigh", "gasp"):
                spans.append((b.kind, b.start_s, b.start_s + b.duration_s))
        spans = [sp for sp in spans if sp[0] not in ("sigh", "gasp") or sp[2] > sp[1]]
        spans += [("speech", c.start_s, c.end_s) for c in cues]
        for kind, a, b in spans:
            for axis in ax:
                axis.axvspan(a, max(b, a + 0.1), color=SPAN_COLOURS[kind], alpha=0.18, linewidth=0)
        kinds = sorted({kind for kind, _, _ in spans}, key=list(SPAN_COLOURS).index)
        handles = [Patch(color=SPAN_COLOURS[k], alpha=0.35, label=k.replace("_", " ")) for k in kinds]
        ax[0].legend(handles=ax[0].get_legend_handles_labels()[0] + handles, loc="upper right", fontsize=8,
                     ncol=2)
        if shown is not None:
            for a in ax:
                a.axvline(float(shown), color="0.4", linestyle="--", linewidth=0.8)
            ax[3].annotate("character_breath.png", (float(shown), 0.02), xycoords=("data", "axes fraction"),
                           xytext=(3, 0), textcoords="offset points", fontsize=8, color="0.3")
        ax[0].set_xlim(0.0, float(times[-1]))
        figure.savefig(path, format="png", dpi=FIGURE_DPI, metadata=PNG_METADATA)


def write_preview(applied, path: Path, scale: float = 1.0) -> None:
    """preview.gif: the character front and side in its colours, every mesh, playing its motion while it
    breathes, the first few seconds at a few frames per second.

    Parameters
    ----------
    applied : characters.animate.Applied
    path : Path
    scale : float
        The breath's offsets are drawn this many times their size (1: as they are); each frame names
        the breath playing, and says "breath drawn xK" when ``scale`` is not 1.
    """
    from tidal.characters.lbs import skin_mesh, skinning_matrices
    from tidal.pipeline.preview import write_preview_gif

    animated, schedule = applied.animated, applied.schedule
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be > 0, got {scale}")
    step = max(1, int(round(animated.fps / PREVIEW_FPS)))
    frames = np.arange(0, min(animated.frame_count, int(PREVIEW_SECONDS * animated.fps) + 1), step)
    world = animated.world()[frames]
    matrices = skinning_matrices(world, animated.character.skeleton.bind_world)
    points, faces, base = [], [], 0
    for m, mesh in enumerate(animated.character.meshes):
        offsets = scale * animated.bind_offsets(m)[frames]
        points.append(skin_mesh(mesh, matrices, offsets))
        faces.append(mesh.faces + base)
        base += mesh.vertex_count
    drawn = "" if scale == 1.0 else f", breath drawn x{scale:g}"
    captions = [f"{style_words(schedule, int(f))}, {float(schedule.rate_bpm[f]):.0f} breaths/min{drawn}"
                for f in frames]
    write_preview_gif(np.concatenate(points, axis=1), np.concatenate(faces), path, animated.fps / step, captions,
                      colours=np.concatenate(base_colours(animated.character)))
