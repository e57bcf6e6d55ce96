"""From a torso Recording to the skin over it (SkinFrames) and one looping breath (BreathClip).

Stages, each a function whose output is saved whole so ``tidal run`` caches them separately:
``sim.secondary.secondary_for_recording`` (step 1, a simulation) → ``make_surface`` (steps 2-4) →
``make_clip`` (step 5); ``make_skin`` runs the last two. Steps (paper Sec. 8 and "characters on the run", Sec. 11):
1. the secondary layer (shoulders, arms, pectorals) is simulated one way over the recording;
2. trace vertices are bound at the recording's first frame (the end of an exhale) to the outermost
   surface beneath them and followed through every output frame;
3. one NURBS surface per frame (degree 3, periodic around the torso, clamped at pelvis and neck) is
   fitted by a single precomputed least-squares operator applied to all frames at once;
4. the fat layer offsets it along the normal; the result is tessellated with UVs and normals;
5. the last whole breath, from end of exhale to end of exhale, is resampled to a whole number of
   frames so it loops; offsets are taken from its first frame, in the rest frame and in each
   vertex's tangent frame, and compressed into a few PCA shapes with per-frame weights.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.core.limits import MAX_CLIP_FPS, MAX_SKIN_SAMPLES, MAX_SKIN_VERTICES, MIN_FPS
from tidal.sim.control import BreathStyle
from tidal.sim.recording import Recording
from tidal.sim.score import BreathScore, drive_from_mapping

from .basis import as_blend_shapes, pca_basis
from .clip import BreathClip, SkinFrames
from .fat import FatLayer, grid_faces, grid_uv, offset_surface, thickness_map, with_seam
from .nurbs import SurfaceFitter, SurfaceLayout
from .nurbs import normals as surface_normals
from .offsets import make_loop, make_shot
from .trace import TraceBinding, TraceGrid, bind_trace_grid, trace_positions

if TYPE_CHECKING:   # a type only: the skin never runs the secondary layer's simulation
    from tidal.sim.secondary import SecondaryRecording

SURFACE_CHUNK_FRAMES = 50   #: output frames traced, fitted and offset at once (1.7 s at 30 fps)

#: Skin landmarks: name → (u, rest height y [m]); u = 0 front midline, 0.25 left side, 0.5 back.
LANDMARKS = {
    "upper_chest": (0.0, 0.47),      # over the sternum at the second rib (De Groote 1997)
    "lower_chest": (0.0, 0.33),      # over the xiphoid
    "abdomen": (0.0, 0.13),          # the navel's level
    "side_chest": (0.25, 0.36),
    "back": (0.5, 0.35),
    "shoulder": (0.15, 0.58),
}


#: The tables of a skin config; an error about one of their fields is the skin's.
SKIN_SECTIONS = ("trace", "nurbs", "fat", "mesh", "offsets")


@dataclass(frozen=True)
class SkinConfig:
    """A validated skin config (configs/skin.toml).

    Attributes
    ----------
    trace : TraceGrid
        The trace vertex grid (``[trace]``).
    control_columns, control_rows : int
        The NURBS control net (``[nurbs]``).
    fat : FatLayer
        ``[fat]``.
    u_resolution, v_resolution : int
        The skin mesh's columns around and rows up (``[mesh]``).
    fps : float [1/s]
        The clip's frame rate (``[offsets]``).
    max_basis_error_mm : float [mm]
        Bound on the blend-shape basis error (``[offsets]``).
    source : dict
        The config as given (plain dicts and lists).
    """

    trace: TraceGrid = field(default_factory=TraceGrid)
    control_columns: int = 24
    control_rows: int = 16
    fat: FatLayer = field(default_factory=FatLayer)
    u_resolution: int = 64
    v_resolution: int = 40
    fps: float = 30.0
    max_basis_error_mm: float = 0.1
    source: dict = field(default_factory=dict)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "SkinConfig":
        """Validate a parsed skin TOML.

        Parameters
        ----------
        data : mapping

        Returns
        -------
        SkinConfig

        Raises
        ------
        InputError
            Naming the field, the rule and the value.
        """
        val.no_unknown_keys(data, "", set(SKIN_SECTIONS))
        tr = val.sub_table(data, "trace", "", required=False)
        val.no_unknown_keys(tr, "trace", {"columns", "rows", "bottom_y", "top_y", "shoulder_y", "top_elevation_deg"})
        trace = TraceGrid(columns=val.integer(tr, "columns", "trace", 48, lo=8, hi=512),
                          rows=val.integer(tr, "rows", "trace", 32, lo=4, hi=512),
                          bottom_y=val.number(tr, "bottom_y", "trace", 0.08, lo=0.0, hi=2.0),
                          top_y=val.number(tr, "top_y", "trace", 0.60, lo=0.0, hi=2.0),
                          shoulder_y=val.number(tr, "shoulder_y", "trace", 0.40, lo=0.0, hi=2.0),
                          top_elevation_deg=val.number(tr, "top_elevation_deg", "trace", 75.0, lo=0.0, hi=89.0))
        nu = val.sub_table(data, "nurbs", "", required=False)
        val.no_unknown_keys(nu, "nurbs", {"control_columns", "control_rows"})
        cu = val.integer(nu, "control_columns", "nurbs", 24, lo=4, hi=trace.columns - 1)
        cv = val.integer(nu, "control_rows", "nurbs", 16, lo=4, hi=trace.rows)
        fat = FatLayer.from_mapping(val.sub_table(data, "fat", "", required=False))
        me = val.sub_table(data, "mesh", "", required=False)
        val.no_unknown_keys(me, "mesh", {"u_resolution", "v_resolution"})
        ur = val.integer(me, "u_resolution", "mesh", 64, lo=3, hi=1024)
        vr = val.integer(me, "v_resolution", "mesh", 40, lo=2, hi=1024)
        vertices = vr * (ur + 1)   # the seam column is duplicated for the UVs
        if vertices > MAX_SKIN_VERTICES:
            raise InputError("mesh.u_resolution", f"keep the skin mesh at most {MAX_SKIN_VERTICES} vertices "
                                                  f"(v_resolution {vr} x (u_resolution + 1))", ur)
        of = val.sub_table(data, "offsets", "", required=False)
        val.no_unknown_keys(of, "offsets", {"fps", "max_basis_error_mm"})
        fps = val.number(of, "fps", "offsets", 30.0, lo=MIN_FPS, hi=MAX_CLIP_FPS)
        err = val.number(of, "max_basis_error_mm", "offsets", 0.1, lo=0.0, lo_open=True, hi=10.0)
        return cls(trace=trace, control_columns=cu, control_rows=cv, fat=fat, u_resolution=ur, v_resolution=vr,
                   fps=fps, max_basis_error_mm=err, source=val.plain(data))

    def surface_source(self) -> dict:
        """The part of ``source`` the skin surface depends on: all but the offsets' basis error."""
        out = {k: dict(v) if isinstance(v, dict) else v for k, v in self.source.items()}
        out.get("offsets", {}).pop("max_basis_error_mm", None)
        return out


@dataclass(frozen=True)
class SkinResult:
    """Everything :func:`make_skin` makes.

    Attributes
    ----------
    skin : SkinFrames
    clip : BreathClip
    rest_control_net : (ctrl_v, ctrl_u, 3) float64 [m]
        The rest frame's NURBS (before the fat).
    layout : SurfaceLayout
    binding : TraceBinding
    trace_rest : (rows, columns, 3) float64 [m]
        Trace vertices at the first output frame.
    metrics : dict
        :func:`skin_metrics` of the clip.
    """
    skin: SkinFrames
    clip: BreathClip
    rest_control_net: np.ndarray   #: (ctrl_v, ctrl_u, 3) [m] the rest frame's NURBS (before the fat)
    layout: SurfaceLayout
    binding: TraceBinding
    trace_rest: np.ndarray         #: (rows, columns, 3) [m] trace vertices at the first output frame
    metrics: dict


def _resample_linear(frames: np.ndarray, times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear interpolation in time of (F, ...) frames; exact sub-sampling when query ⊂ times."""
    idx = np.clip(np.searchsorted(times, query, side="right") - 1, 0, len(times) - 2)
    frac = (query - times[idx]) / (times[idx + 1] - times[idx])
    frac = np.where(np.abs(frac) < 1e-9, 0.0, frac)
    shape = (-1,) + (1,) * (frames.ndim - 1)
    a, b = frames[idx].astype(np.float64), frames[idx + 1].astype(np.float64)
    return a + frac.reshape(shape) * (b - a)


def shot_bind_time(score: BreathScore) -> float:
    """[s] A shot's bind shape: its first breath's end of exhale (before a hold at the exhale's end)."""
    first = score.breaths[0]
    return first.start_s + first.duration_s + (first.hold_s if first.hold_phase < 1.0 else 0.0)


def check_recording(recording: Recording, cfg: SkinConfig | None = None) -> BreathStyle | BreathScore:
    """The style (or a shot's score) a recording was made with, after checking it can be skinned.

    Parameters
    ----------
    recording : Recording
    cfg : SkinConfig, optional
        The skin to make of it: its size is checked too (:func:`check_skin_size`).

    Returns
    -------
    BreathStyle or sim.score.BreathScore

    Raises
    ------
    InputError
        Field ``recording``: no style in its meta, fewer than 4 frames or two breaths (a score's:
        not from its start past its first breath), or too long
        for the skin; or the skin config's field (``offsets.fps``) that cannot resolve its breath.
    """
    if "style" not in recording.meta:
        raise InputError("recording", "hold meta.style (made by this version's tidal simulate)", "missing")
    style = drive_from_mapping(recording.meta["style"], "recording.meta.style")
    span = recording.time[-1] - recording.time[0] if recording.frame_count else 0.0
    if isinstance(style, BreathScore):
        bind = shot_bind_time(style)
        # the warm-up is whole breaths, rounded to simulation steps: frame 0 within a step of 0 s
        step = float(recording.meta.get("timestep", 1.0 / recording.fps))
        if recording.frame_count < 4 or abs(recording.time[0]) > step or recording.time[-1] + step < bind:
            raise InputError("recording", f"cover its score from 0 s past its first breath's end of exhale "
                                          f"({bind:g} s)", f"{recording.time[0]:.2f}-{recording.time[-1]:.2f} s")
    elif recording.frame_count < 4 or span < 2.0 * style.period_s:
        # a whole breath from one end of exhale to the next always fits in two periods
        raise InputError("recording", f"cover at least two breaths ({2 * style.period_s:g} s) so a whole "
                                      "one can be cut from it", f"{span:.2f} s")
    if cfg is not None:
        check_skin_size(cfg, style, float(span))
    return style


def check_skin_size(cfg: SkinConfig, style: BreathStyle, span_s: float) -> None:
    """Refuse, before any work, a skin that cannot resolve the breath or passes the skin's limits.

    Parameters
    ----------
    cfg : SkinConfig
    style : BreathStyle
        The recording's style.
    span_s : float [s]
        The recording's time span (the skin has a frame every ``1 / cfg.fps`` of it).

    Raises
    ------
    InputError
        Field ``offsets.fps``: the clip would give a breath fewer than ``MIN_FRAMES_PER_BREATH``
        frames; field ``recording``: frames x skin vertices pass ``MAX_SKIN_SAMPLES``.
    """
    val.check_breath_rate("offsets.fps", cfg.fps, style.period_s, style.name)
    frames = int(span_s * cfg.fps + 1e-9) + 1
    vertices = cfg.v_resolution * (cfg.u_resolution + 1)
    if frames * vertices > MAX_SKIN_SAMPLES:
        raise InputError("recording", f"be short enough to skin: {frames} frames at {cfg.fps:g} frames/s x {vertices} "
                                      f"skin vertices pass {MAX_SKIN_SAMPLES} samples (a shorter recording, a "
                                      "coarser mesh or a lower frame rate)", f"{span_s:.2f} s")


@dataclass(frozen=True)
class SurfaceResult:
    """What the ``skin`` stage makes: the skin over the whole recording and its rest NURBS."""

    skin: SkinFrames
    rest_control_net: np.ndarray   #: (ctrl_v, ctrl_u, 3) [m] the first frame's NURBS (before the fat)
    layout: SurfaceLayout
    binding: TraceBinding
    trace_rest: np.ndarray         #: (rows, columns, 3) [m] trace vertices at the first output frame


def make_surface(recording: Recording, secondary: SecondaryRecording, cfg: SkinConfig,
                 progress: bool = False) -> SurfaceResult:
    """Steps 2-4, the ``skin`` stage: trace vertices, one NURBS per output frame, the fat layer.

    Parameters
    ----------
    recording : Recording
    secondary : SecondaryRecording
        Made from ``recording``.
    cfg : SkinConfig
    progress : bool
        Show a progress bar over chunks of frames.

    Returns
    -------
    SurfaceResult

    Raises
    ------
    InputError
        The recording cannot be skinned (:func:`check_recording`), ``secondary`` was made from
        another recording, or the fat layer folds the skin.
    """
    style = check_recording(recording)
    if secondary.time.shape != recording.time.shape or not np.array_equal(secondary.time, recording.time):
        raise InputError("secondary", "be made from this recording (the same frame times)",
                          f"{secondary.time.shape[0]} frames against {recording.frame_count}")

    # ---- 2. trace vertices, bound once at the first frame ------------------------------------------
    t_rec = recording.time
    t_out = np.arange(0.0, t_rec[-1] - t_rec[0] + 1e-9, 1.0 / cfg.fps) + t_rec[0]
    mesh_frames = {"gut": recording.gut_vertices, "thorax": recording.thorax_vertices}
    mesh_faces = {"gut": recording.gut_faces, "thorax": recording.thorax_faces}
    for name, (verts, faces) in secondary.meshes.items():
        mesh_frames[name], mesh_faces[name] = verts, faces
    rest = {n: (np.asarray(mesh_frames[n][0], dtype=np.float64), mesh_faces[n]) for n in mesh_frames}
    # the neck's points ride thorax faces on the spine (rigid). The diaphragm is inside the body: the
    # skin rides the cage and the abdominal wall, never the dome (gut faces with a dome vertex, and
    # the lung cavity's floor). The recording labels those faces.
    hidden = {"gut": recording.gut_dome_faces, "thorax": recording.thorax_floor_faces}
    binding = bind_trace_grid(cfg.trace, rest, {"thorax": recording.thorax_spine_faces}, hidden)
    rows, columns = cfg.trace.rows, cfg.trace.columns
    u = np.arange(cfg.u_resolution) / cfg.u_resolution
    v = np.linspace(0.0, 1.0, cfg.v_resolution)
    vertex_count = cfg.v_resolution * (cfg.u_resolution + 1)
    frames, normals, tangents = (np.empty((len(t_out), vertex_count, 3), dtype=np.float32) for _ in range(3))

    def trace_at(times: np.ndarray) -> np.ndarray:   # (len(times), rows, columns, 3) [m]
        meshes_then = {n: _resample_linear(f, t_rec, times) for n, f in mesh_frames.items()}
        return trace_positions(binding, meshes_then).reshape(len(times), rows, columns, 3)

    # ---- 3. NURBS: parameters, knots and the fat map are fixed for the clip, from its first frame ----
    trace_rest = trace_at(t_out[:1])[0]
    layout = SurfaceLayout.for_grid(trace_rest, cfg.control_columns, cfg.control_rows)
    try:
        fitter = SurfaceFitter(layout)
    except ValueError:   # depends on the traced shape, so it cannot be checked before the stage runs
        raise InputError("nurbs.control_rows", "leave trace data in every control row's support (use fewer "
                                               "control rows or more trace rows)", cfg.control_rows) from None
    sampler = fitter.sampler(u, v, max_order=1)
    rest_control_net = fitter.fit(trace_rest[None])[0]
    rest_surface = sampler.evaluate(rest_control_net[None])[0]
    centre = rest_surface.mean(axis=1, keepdims=True)              # (rows, 1, 3) row centres at rest
    thickness = thickness_map(cfg.fat, u, v, np.linalg.norm((rest_surface - centre)[..., [0, 2]], axis=-1))

    # Steps 2-4 go through the output frames in chunks: memory stays bounded for long recordings, and
    # each chunk is still one batched fit (one precomputed operator)
    chunks = [slice(s, min(s + SURFACE_CHUNK_FRAMES, len(t_out))) for s in range(0, len(t_out), SURFACE_CHUNK_FRAMES)]
    if progress:   # on a terminal only (disable=None), and closed even when a fold check refuses
        from tqdm import tqdm
        chunk_bar = tqdm(chunks, unit="chunk", desc="skin surface", leave=False, mininterval=0.5, disable=None)
    else:
        chunk_bar = contextlib.nullcontext(chunks)
    with chunk_bar as chunk_iter:
        for chunk in chunk_iter:
            points, du, dv = sampler.evaluate_with_derivatives(fitter.fit(trace_at(t_out[chunk])))
            normal = surface_normals(du, dv)
            # ---- 4. fat layer and mesh ----------------------------------------------------------------
            skin_grid = offset_surface(points, normal, thickness, shown=cfg.fat.thickness, first_frame=chunk.start)
            frames[chunk] = with_seam(skin_grid)
            normals[chunk] = with_seam(normal)
            tangents[chunk] = with_seam(du / np.linalg.norm(du, axis=-1, keepdims=True))
    skin = SkinFrames(time=t_out, frames=frames, normals=normals, tangents=tangents,
                      lung_volume_l=np.interp(t_out, t_rec, recording.lung_volume_l),
                      faces=grid_faces(cfg.v_resolution, cfg.u_resolution), uv=grid_uv(u, v),
                      rows=cfg.v_resolution, columns=cfg.u_resolution,
                      meta={"style": style.to_mapping(), "fps": cfg.fps, "rows": cfg.v_resolution,
                            "columns": cfg.u_resolution, "skin_config": cfg.source,
                            "secondary_volume_error_max": secondary.volume_error_max})
    return SurfaceResult(skin=skin, rest_control_net=rest_control_net, layout=layout, binding=binding,
                         trace_rest=trace_rest)


def make_clip(skin: SkinFrames, cfg: SkinConfig) -> BreathClip:
    """Step 5, the ``offsets`` stage: the loop, its offsets and blend-shape basis, from the skin.

    Parameters
    ----------
    skin : SkinFrames
    cfg : SkinConfig

    Returns
    -------
    BreathClip

    Raises
    ------
    InputError
        Field ``recording``: the breath does not repeat within it (no whole breath from one end of
        exhale to the next).
    """
    style = drive_from_mapping(skin.meta["style"], "skin.meta.style")
    if isinstance(style, BreathScore):
        return make_shot_clip(skin, cfg, style)
    try:
        # float32 as stored: make_loop widens only the samples its splines use (a breath), not the skin
        loop = make_loop(skin.frames, skin.normals, skin.tangents, skin.time, skin.lung_volume_l, style.period_s,
                         cfg.fps)
    except ValueError as err:   # the breath does not repeat within the recording
        raise InputError("recording", "hold a whole breath from one end of exhale to the next", str(err)) from None
    # the loop's frames are period / n apart: play them at that rate, so a breath lasts exactly one
    # period (= the requested fps when period x fps is whole)
    return _clip_of(loop, skin, cfg, style.to_mapping(), fps=float(loop.frame_count / style.period_s),
                    t_start_s=loop.t_start)


def _clip_of(frames, skin: SkinFrames, cfg: SkinConfig, style: Mapping[str, Any], fps: float,
             **meta: Any) -> BreathClip:
    """A clip of ``frames`` (a ``skinning.offsets.BreathLoop``, a loop's or a shot's): its offsets'
    blend-shape basis within the skin's bound, played at ``fps``; ``meta``: what the clip's meta
    says of it besides the style and the skin (its ``t_start_s``, a shot's ``bind_s`` ...)."""
    basis, weights, basis_error = pca_basis(frames.offsets, max_error_m=cfg.max_basis_error_mm * 1e-3)
    components = int(basis.shape[0])
    basis, weights = as_blend_shapes(basis, weights)
    meta = {"style": dict(style), "rows": skin.rows, "columns": skin.columns, "basis_components": components,
            "skin_config": cfg.source, **meta, "secondary_volume_error_max": skin.meta["secondary_volume_error_max"]}
    return BreathClip(rest_points=np.asarray(frames.rest_points), faces=skin.faces, uv=skin.uv,
                      rest_normals=np.asarray(frames.rest_normals), offsets=np.asarray(frames.offsets),
                      normal_offsets=np.asarray(frames.normal_offsets),
                      tangent_frames=np.asarray(frames.tangent_frames),
                      tangent_offsets=np.asarray(frames.tangent_offsets), basis=basis, weights=weights,
                      basis_max_error_m=float(basis_error), lung_volume_l=np.asarray(frames.lung_volume_l),
                      fps=fps, period_s=float(frames.period_s), loop_seam_mm=float(frames.seam_mm), meta=meta)


def make_shot_clip(skin: SkinFrames, cfg: SkinConfig, score: BreathScore) -> BreathClip:
    """The ``offsets`` stage for a shot: every skin frame of it, as offsets from the bind shape at its
    first breath's end of exhale, and one blend-shape basis over all of them within the skin's bound.

    The clip plays once: ``meta.looping`` is False, its ``period_s`` is the shot's length
    (``frames / fps``) and its ``loop_seam_mm`` 0 (it has no seam).
    """
    bind = shot_bind_time(score)
    try:
        shot = make_shot(skin.frames, skin.normals, skin.tangents, skin.time, skin.lung_volume_l, bind)
    except ValueError as err:
        raise InputError("recording", "cover its score's first breath", str(err)) from None
    return _clip_of(shot, skin, cfg, score.to_mapping(), fps=float(shot.fps), t_start_s=float(skin.time[0]),
                    bind_s=bind, looping=False)


def make_skin(recording: Recording, secondary: SecondaryRecording, cfg: SkinConfig,
              progress: bool = False) -> SkinResult:
    """The skin and offsets stages in one: the surface and its looping clip.

    Parameters
    ----------
    recording : Recording
    secondary : SecondaryRecording
        Made by ``sim.secondary.secondary_for_recording`` from ``recording``.
    cfg : SkinConfig
    progress : bool
        Show a progress bar.

    Returns
    -------
    SkinResult

    Raises
    ------
    InputError
        As :func:`make_surface` and :func:`make_clip`.
    """
    surface = make_surface(recording, secondary, cfg, progress=progress)
    clip = make_clip(surface.skin, cfg)
    return SkinResult(skin=surface.skin, clip=clip, rest_control_net=surface.rest_control_net,
                      layout=surface.layout, binding=surface.binding, trace_rest=surface.trace_rest,
                      metrics=skin_metrics(clip))


LOOP_SEAM_LIMIT_MM = 0.05   #: a clip must loop without a visible jump
BASIS_LIMIT_MM = 0.1        #: the shipped bound on the blend shapes' reconstruction error


def skin_target_rows(metrics: dict, style_name: str) -> list[tuple[str, str, str, bool | None]]:
    """Rows of the skin's targets.

    The physiology ones judge calm (casual) breath only and are None for other styles.

    Parameters
    ----------
    metrics : dict
        From :func:`skin_metrics`.
    style_name : str

    Returns
    -------
    list of (str, str, str, bool or None)
        (quantity, measured, target, met).
    """
    calm = style_name == "casual"
    m = metrics
    return [
        ("upper-chest skin motion", f"{m['upper_chest_motion_mm']:.2f} mm", "2–6 mm (casual)",
         2.0 <= m["upper_chest_motion_mm"] <= 6.0 if calm else None),
        ("abdomen outward at the navel", f"{m['abdomen_outward_mm']:.2f} mm, correlation with lung volume "
                                         f"{m['abdomen_outward_lung_correlation']:.2f}",
         "moves out with the inhale (casual)", m["abdomen_outward_lung_correlation"] > 0.5 if calm else None),
        ("loop seam", f"{m['loop_seam_mm']:.4f} mm" if m.get("looping", True) else "a shot: plays once",
         f"≤ {LOOP_SEAM_LIMIT_MM:g} mm", m["loop_seam_mm"] <= LOOP_SEAM_LIMIT_MM if m.get("looping", True) else None),
        ("blend-shape reconstruction", f"{m['basis_components']} components in {m['basis_shapes']} shapes, "
                                       f"{m['basis_max_error_mm']:.3f} mm",
         f"≤ {BASIS_LIMIT_MM:g} mm", m["basis_max_error_mm"] <= BASIS_LIMIT_MM + 1e-9),
    ]


def landmark_vertices(clip: BreathClip) -> dict[str, int]:
    """Skin vertex nearest each LANDMARKS entry (u on the grid, height y at rest).

    Parameters
    ----------
    clip : BreathClip

    Returns
    -------
    dict of str to int
        Landmark name → vertex index.
    """
    out = {}
    for name, (u, y) in LANDMARKS.items():
        du = np.abs(((clip.uv[:, 0] - u) + 0.5) % 1.0 - 0.5)
        column = du <= du.min() + 1e-12
        cand = np.flatnonzero(column)
        out[name] = int(cand[np.argmin(np.abs(clip.rest_points[cand, 1] - y))])
    return out


def skin_metrics(clip: BreathClip) -> dict:
    """Motion of the skin's landmarks over the loop.

    Peak-to-peak motion of every landmark [mm], along its main direction, and the abdomen's outward
    motion against lung volume.

    Parameters
    ----------
    clip : BreathClip

    Returns
    -------
    dict
        JSON-able; the key names carry the units (``upper_chest_motion_mm``, ...).
    """
    marks = landmark_vertices(clip)
    out: dict[str, Any] = {"frames": clip.frame_count, "vertices": int(clip.rest_points.shape[0]),
                           "basis_shapes": int(clip.basis.shape[0]),
                           "basis_components": int(clip.meta.get("basis_components", clip.basis.shape[0])),
                           "basis_max_error_mm": clip.basis_max_error_m * 1e3, "loop_seam_mm": clip.loop_seam_mm}
    if clip.meta.get("looping", True) is False:   # a shot's clip plays once
        out["looping"] = False
    for name, k in marks.items():
        d = clip.offsets[:, k]
        centred = d - d.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        out[f"{name}_motion_mm"] = float(np.ptp(centred @ vt[0]) * 1e3)
    belly = marks["abdomen"]
    outward = clip.offsets[:, belly] @ clip.rest_normals[belly]
    out["abdomen_outward_mm"] = float(np.ptp(outward) * 1e3)
    out["abdomen_outward_lung_correlation"] = (float(np.corrcoef(outward, clip.lung_volume_l)[0, 1])
                                               if np.ptp(outward) > 0 else float("nan"))
    out["max_offset_mm"] = float(np.linalg.norm(clip.offsets, axis=2).max() * 1e3)
    return out
