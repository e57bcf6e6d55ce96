"""Looping, pose-independent breath offsets from simulated skin frames.

The skin stage hands over frames sampled uniformly in time (e.g. at 30 fps) that usually start
mid-breath and last several breaths. This module cuts one whole, settled breath out of them and
turns it into a clip that loops without a jump:

1. :func:`find_steady_cycle` picks the last complete breath, from one end of exhale (the lung volume
   minimum, located at sub-frame precision) to the same instant one period T later.
2. :func:`resample_loop` / :func:`resample_signal` resample that breath at n = round(T fps) frames
   spaced T / n apart with a cubic spline, so the clip has an integer frame count even when T is
   not a multiple of the frame time. Frame n (= frame 0 one period later) is left out: a player
   shows frame n - 1 and then frame 0 again.
3. The rest shape is frame 0, the relaxed end of exhale; offsets are frames minus rest, i.e. the
   displacements a blend shape adds in its bind space. :func:`to_tangent_space` expresses them in
   per-vertex (tangent, bitangent, normal) frames of the rest shape so they can ride on a posed
   character.

Units: positions and offsets in metres [m], times and periods in seconds [s], rates in frames per
second [1/s], lung volume in litres [l]. Shapes: F input frames, V vertices, n loop frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from tidal.core import validate as val
from tidal.core.errors import caller_error, invalid
from tidal.core.geometry import rotate_each

#: [s] Slack for comparing times that were computed two ways (t_start + T against the last sample
#: time): far below a frame time, far above the rounding of sums of a few thousand frame steps.
TIME_TOLERANCE_S = 1e-9

#: Samples kept on each side of the resampled span when fitting the cubic spline. An interpolating
#: cubic spline is global, but the influence of a far sample decays by 2 - sqrt(3) ~ 0.27 per
#: sample, so 16 samples leave the end conditions ~1e-9 of the data's scale away from the span:
#: the result is the full-data spline to rounding, at a cost that does not grow with the recording.
SPLINE_MARGIN_SAMPLES = 16
SPLINE_BLOCK_COLUMNS = 1024   #: columns (coordinates of vertices) per spline, bounding its temporaries

#: A du whose component perpendicular to the normal is below this fraction of its length is taken
#: as parallel to the normal: normalising such a remainder would amplify rounding noise into an
#: arbitrary direction, so a well-defined fallback tangent is used instead.
DEGENERATE_TANGENT_FRACTION = 1e-9

METRES_TO_MM = 1000.0


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------

def _caller_value(check, field: str, value: float) -> float:
    """``check(field, value)`` (a ``core.validate`` rule) raising ValueError: the value came from code."""
    with caller_error():
        return check(field, value)


def _sample_times(times: np.ndarray) -> np.ndarray:
    """``times`` as a float64 (F,) array of finite, strictly increasing sample times [s]."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size < 2:
        raise invalid("times", "be a 1-D array of at least 2 sample times", times.shape)
    if not np.all(np.isfinite(times)):
        raise invalid("times", "be finite", _first_non_finite(times))
    steps = np.diff(times)
    if not np.all(steps > 0.0):
        raise invalid("times", "be strictly increasing (every step > 0 s)", float(steps[steps <= 0.0][0]))
    return times


def _first_non_finite(values: np.ndarray) -> float:
    return float(values[~np.isfinite(values)].flat[0])


def _per_frame(field: str, values: np.ndarray, frame_count: int, trailing: tuple[int, ...] | None = None,
               keep_float32: bool = False) -> np.ndarray:
    """``values`` as a finite float64 array with ``frame_count`` rows (and the given trailing shape).

    With ``keep_float32`` a float32 array is returned as it is, not copied: for values that only
    reach :func:`_spline_at`, which widens the samples it uses (exactly) to float64.
    """
    values = _floats(values, keep_float32)
    if values.ndim < 1 or values.shape[0] != frame_count:
        raise invalid(field, f"have one entry per sample time ({frame_count})", values.shape)
    if trailing is not None and values.shape[1:] != trailing:
        raise invalid(field, "have shape " + _shape_text((frame_count,) + trailing), values.shape)
    if not np.all(np.isfinite(values)):
        raise invalid(field, "be finite", _first_non_finite(values))
    return values


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def _floats(values: np.ndarray, keep_float32: bool) -> np.ndarray:
    values = np.asarray(values)
    if keep_float32 and values.dtype == np.float32:
        return values
    return np.asarray(values, dtype=np.float64)


def _frames_of_points(field: str, points: np.ndarray, frame_count: int) -> np.ndarray:
    """``points`` as a finite (F, V, 3) array: float32 as given, anything else as float64.

    Points only reach :func:`_spline_at`, which widens the samples it uses to float64 (exactly), so
    a long float32 skin is never copied whole into float64.
    """
    points = _floats(points, keep_float32=True)
    if points.ndim != 3 or points.shape[0] != frame_count or points.shape[2] != 3:
        raise invalid(field, f"have shape ({frame_count}, V, 3)", points.shape)
    if not np.all(np.isfinite(points)):
        raise invalid(field, "be finite", _first_non_finite(points))
    return points


# --------------------------------------------------------------------------------------------
# The steady cycle
# --------------------------------------------------------------------------------------------

def _parabola_vertex(t: np.ndarray, v: np.ndarray) -> float:
    """Time [s] of the vertex of the parabola through three samples (t, v), t increasing.

    Works for uneven spacing. A flat or non-convex triple (no minimum) returns the middle time;
    the vertex is kept inside [t0, t2] so a nearly flat triple cannot throw it far away.
    """
    (t0, t1, t2), (v0, v1, v2) = t, v
    # Newton form of the parabola: p(t) = v0 + slope_left (t - t0) + curvature (t - t0)(t - t1).
    slope_left = (v1 - v0) / (t1 - t0)
    slope_right = (v2 - v1) / (t2 - t1)
    curvature = (slope_right - slope_left) / (t2 - t0)  # half the second derivative
    if not curvature > 0.0:
        return float(t1)
    # Derivative of the interpolating parabola: slope_left + curvature (2 t - t0 - t1) = 0.
    vertex = 0.5 * (t0 + t1) - slope_left / (2.0 * curvature)
    return float(min(max(vertex, t0), t2))


def end_of_exhale_times(times: np.ndarray, lung_volume: np.ndarray, period_s: float) -> np.ndarray:
    """Sub-frame times of every end of exhale (lung volume minimum) in the signal, ascending.

    A sample counts when it is a local minimum that is also the lowest sample within half a period
    on either side, so each breath gives one minimum and ripples that are not the bottom of the
    breath do not count. Its time is refined by the vertex of the parabola through the
    sample and its two neighbours; for a smooth signal v(t) near the minimum the error is about
    |v'''/(6 v'')| dt^2 (0.8 ms for a strongly asymmetric 4 s breath at 30 fps), and the rest
    shape, where v' = 0, barely changes over that time.

    Parameters
    ----------
    times : (F,) float64 [s]
        Strictly increasing sample times.
    lung_volume : (F,) float64 [l]
        Any unit: only its minima matter.
    period_s : float [s]
        The breath period.

    Returns
    -------
    (k,) float64 [s]
        One time per breath found.

    Raises
    ------
    ValueError
        Malformed input.
    """
    times = _sample_times(times)
    volume = _per_frame("lung_volume", lung_volume, times.size, ())
    period_s = _caller_value(val.positive, "period_s", period_s)
    half_window = 0.5 * period_s
    found = []
    inner = np.arange(1, times.size - 1)
    # Strict on the left and loose on the right so a two-sample flat bottom is reported once.
    local_minima = inner[(volume[inner] < volume[inner - 1]) & (volume[inner] <= volume[inner + 1])]
    for k in local_minima:
        lo = np.searchsorted(times, times[k] - half_window, side="left")
        hi = np.searchsorted(times, times[k] + half_window, side="right")
        if volume[k] > volume[lo:hi].min():
            continue  # a ripple: a deeper minimum lies within the same breath
        found.append(_parabola_vertex(times[k - 1:k + 2], volume[k - 1:k + 2]))
    return np.asarray(found, dtype=np.float64)


def find_steady_cycle(times: np.ndarray, lung_volume: np.ndarray, period_s: float,
                      min_start_s: float = 0.0) -> tuple[float, float]:
    """The last whole breath in the signal, from one end of exhale to the same instant a period later.

    t_start is the latest end of exhale (see :func:`end_of_exhale_times`) such that
    t_start >= min_start_s and the whole breath lies inside the samples, and t_end = t_start + period_s
    exactly: the simulation is driven at the commanded period, so one period later is the same phase,
    and a measured second minimum would only add its own location error. The last breath is chosen
    because it is the most settled.

    Parameters
    ----------
    times : (F,) float64 [s]
        Sample times.
    lung_volume : (F,) float64 [l]
        At those times.
    period_s : float [s]
        The style's breath period T.
    min_start_s : float [s]
        Earliest allowed start (to skip a transient).

    Returns
    -------
    t_start, t_end : float [s]

    Raises
    ------
    ValueError
        No whole breath starting at or after ``min_start_s`` fits in the signal, or the input is
        malformed.
    """
    times = _sample_times(times)
    period_s = _caller_value(val.positive, "period_s", period_s)
    min_start_s = _caller_value(val.check_number, "min_start_s", min_start_s)
    starts = end_of_exhale_times(times, lung_volume, period_s)
    fits = ((starts >= min_start_s - TIME_TOLERANCE_S)
            & (starts + period_s <= times[-1] + TIME_TOLERANCE_S))
    if not np.any(fits):
        raise ValueError(
            f"the lung volume signal holds no whole breath of period {period_s:g} s that starts at an "
            f"end of exhale at or after {min_start_s:g} s: it spans [{times[0]:g}, {times[-1]:g}] s "
            f"and has {starts.size} end(s) of exhale; two periods after min_start_s always hold one")
    t_start = float(starts[fits][-1])
    return t_start, t_start + period_s


# --------------------------------------------------------------------------------------------
# Resampling one period into a loop
# --------------------------------------------------------------------------------------------

def loop_frame_count(period_s: float, fps: float) -> int:
    """Frames n in the loop: max(1, round(period_s fps)), halves rounding up.

    Parameters
    ----------
    period_s : float [s]
    fps : float [1/s]

    Returns
    -------
    int
    """
    period_s = _caller_value(val.positive, "period_s", period_s)
    fps = _caller_value(val.positive, "fps", fps)
    return max(1, int(math.floor(period_s * fps + 0.5)))


def loop_times(t_start: float, period_s: float, fps: float) -> np.ndarray:
    """Times of the loop frames: t_start + k period_s / n for k = 0 .. n - 1.

    The spacing is period_s / n, not 1 / fps: an integer frame count must fill exactly one period
    for the clip to loop, so the playback rate differs from ``fps`` by under half a frame per period.

    Parameters
    ----------
    t_start : float [s]
    period_s : float [s]
    fps : float [1/s]

    Returns
    -------
    (n,) float64 [s]
    """
    t_start = _caller_value(val.check_number, "t_start", t_start)
    n = loop_frame_count(period_s, fps)
    return t_start + np.arange(n, dtype=np.float64) * (float(period_s) / n)


def _spline_at(values: np.ndarray, times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Cubic-spline interpolation of per-frame ``values`` (F, ...) at ``query`` (Q,) times [s].

    Only the samples covering the query span plus SPLINE_MARGIN_SAMPLES on each side enter the
    spline (not-a-knot ends), so the cost depends on the span, not on the recording's length.
    """
    lo = max(0, int(np.searchsorted(times, query.min(), side="right")) - 1 - SPLINE_MARGIN_SAMPLES)
    hi = min(times.size, int(np.searchsorted(times, query.max(), side="left")) + 1 + SPLINE_MARGIN_SAMPLES)
    span_times = times[lo:hi]
    flat = values[lo:hi].reshape(hi - lo, -1)
    # Rounding may put a query a hair outside the samples; clamp instead of extrapolating.
    query = np.clip(query, span_times[0], span_times[-1])
    if span_times.size < 3:
        # Too few samples for a cubic: interpolate linearly (only reachable with 2-sample input).
        columns = [np.interp(query, span_times, flat[:, j]) for j in range(flat.shape[1])]
        result = np.stack(columns, axis=1) if columns else np.empty((query.size, 0))
        return result.reshape((query.size,) + values.shape[1:])
    # Column by column the spline is independent (one tridiagonal matrix for every column, and
    # each coefficient and value is elementwise per column), so blocks of columns give the bits of
    # one spline over all of them, with temporaries (four coefficients per sample) a block in size.
    result = np.empty((query.size, flat.shape[1]))
    for first in range(0, flat.shape[1], SPLINE_BLOCK_COLUMNS):
        block = flat[:, first:first + SPLINE_BLOCK_COLUMNS].astype(np.float64)   # float32 widens exactly
        result[:, first:first + SPLINE_BLOCK_COLUMNS] = CubicSpline(span_times, block, axis=0)(query)
    return result.reshape((query.size,) + values.shape[1:])


def _check_span(times: np.ndarray, t_start: float, period_s: float) -> None:
    """The period [t_start, t_start + period_s] must lie inside the samples (no extrapolation)."""
    if (t_start < times[0] - TIME_TOLERANCE_S
            or t_start + period_s > times[-1] + TIME_TOLERANCE_S):
        raise invalid(
            "t_start",
            f"lie in [{times[0]:g}, {times[-1] - period_s:g}] s so the whole period of "
            f"{period_s:g} s is sampled",
            t_start)


def _resample_with_closure(values: np.ndarray, times: np.ndarray, t_start: float, period_s: float,
                           fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Loop frames (n, ...) of per-frame ``values`` and their value at t_start + period_s (...)."""
    times = _sample_times(times)
    values = _per_frame("values", values, times.size, keep_float32=True)
    t_start = _caller_value(val.check_number, "t_start", t_start)
    period_s = _caller_value(val.positive, "period_s", period_s)
    _check_span(times, t_start, period_s)
    frame_times = loop_times(t_start, period_s, fps)
    # One spline evaluation for the loop frames and the closing instant, so both see the same fit.
    sampled = _spline_at(values, times, np.append(frame_times, t_start + period_s))
    return sampled[:-1], sampled[-1]


def resample_signal(values: np.ndarray, times: np.ndarray, t_start: float, period_s: float,
                    fps: float) -> np.ndarray:
    """Any per-frame array resampled into loop frames.

    Frame k is at t_start + k period_s / n with n = :func:`loop_frame_count`. The instant
    t_start + period_s itself is not included, so the clip loops from frame n - 1 back to frame 0.

    Parameters
    ----------
    values : (F, ...) float64
        Normals, tangents, lung volume [l], ... at ``times``.
    times : (F,) float64 [s]
    t_start : float [s]
    period_s : float [s]
    fps : float [1/s]

    Returns
    -------
    (n, ...) float64

    Raises
    ------
    ValueError
        Malformed input, or the period is not inside the samples.
    """
    frames, _ = _resample_with_closure(values, times, t_start, period_s, fps)
    return frames


def resample_loop(points: np.ndarray, times: np.ndarray, t_start: float, period_s: float,
                  fps: float) -> tuple[np.ndarray, float]:
    """Skin points over one period resampled into loop frames, and how well the period closes.

    Parameters
    ----------
    points : (F, V, 3) float32 or float64 [m]
        At ``times``.
    times : (F,) float64 [s]
    t_start : float [s]
    period_s : float [s]
    fps : float [1/s]

    Returns
    -------
    frames : (n, V, 3) float64 [m]
        As in :func:`resample_signal`.
    seam_mm : float [mm]
        max over vertices of |p(t_start + period_s) - p(t_start)|, the jump the loop would show if
        the motion were not periodic (cycle-to-cycle drift, a wrong period, or an unsettled start).
    """
    times = _sample_times(times)
    points = _frames_of_points("points", points, times.size)
    frames, closing = _resample_with_closure(points, times, t_start, period_s, fps)
    gap = np.linalg.norm(closing - frames[0], axis=-1)
    seam_mm = float(gap.max() * METRES_TO_MM) if gap.size else 0.0
    return frames, seam_mm


# --------------------------------------------------------------------------------------------
# Tangent frames
# --------------------------------------------------------------------------------------------

def tangent_frames(normals: np.ndarray, du: np.ndarray) -> np.ndarray:
    """Per-vertex orthonormal frames with rows (tangent T, bitangent B, normal N).

    N = n / |n|; T = du minus its component along N, normalised; B = N x T, so the frame is
    right-handed (T x B = N) and ``frame @ x`` gives the components of x along T, B, N.

    Where du is zero or parallel to n (its perpendicular part below DEGENERATE_TANGENT_FRACTION of
    its length) T is instead N x e, normalised, with e the coordinate axis least aligned with N:
    any perpendicular would do, this one is well conditioned and deterministic.

    Parameters
    ----------
    normals : (V, 3) float64
        Surface normals (any non-zero length).
    du : (V, 3) float64
        Surface derivative along the around-the-torso direction (any length).

    Returns
    -------
    (V, 3, 3) float64

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values or a zero normal.
    """
    normals = np.asarray(normals, dtype=np.float64)
    du = np.asarray(du, dtype=np.float64)
    if normals.ndim != 2 or normals.shape[1] != 3:
        raise invalid("normals", "have shape (V, 3)", normals.shape)
    if du.shape != normals.shape:
        raise invalid("du", "have the same shape as normals " + _shape_text(normals.shape), du.shape)
    if not (np.all(np.isfinite(normals)) and np.all(np.isfinite(du))):
        raise invalid("normals and du", "be finite",
                          _first_non_finite(np.concatenate([normals.ravel(), du.ravel()])))
    normal_length = np.linalg.norm(normals, axis=1)
    if np.any(normal_length == 0.0):
        raise invalid("normals", "be non-zero vectors", normals[int(np.argmin(normal_length))].tolist())
    unit_normal = normals / normal_length[:, None]

    in_plane = du - np.sum(du * unit_normal, axis=1, keepdims=True) * unit_normal
    in_plane_length = np.linalg.norm(in_plane, axis=1)
    degenerate = in_plane_length <= DEGENERATE_TANGENT_FRACTION * np.linalg.norm(du, axis=1)
    if np.any(degenerate):
        least_aligned_axis = np.argmin(np.abs(unit_normal[degenerate]), axis=1)
        axis = np.eye(3)[least_aligned_axis]
        in_plane[degenerate] = np.cross(unit_normal[degenerate], axis)
        in_plane_length[degenerate] = np.linalg.norm(in_plane[degenerate], axis=1)
    tangent = in_plane / in_plane_length[:, None]
    bitangent = np.cross(unit_normal, tangent)
    return np.stack([tangent, bitangent, unit_normal], axis=1)


def _check_frames(frames: np.ndarray, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    frames = np.asarray(frames, dtype=np.float64)
    vectors = np.asarray(vectors, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[1:] != (3, 3):
        raise invalid("frames", "have shape (V, 3, 3)", frames.shape)
    if vectors.ndim < 2 or vectors.shape[-2:] != (frames.shape[0], 3):
        raise invalid("offsets", f"have shape (..., {frames.shape[0]}, 3)", vectors.shape)
    return frames, vectors


def to_tangent_space(offsets: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Offsets in world axes → components along each vertex's (T, B, N).

    Parameters
    ----------
    offsets : (..., V, 3) float64 [m]
    frames : (V, 3, 3) float64
        From :func:`tangent_frames` of the REST shape: the offsets are displacements from the rest
        shape, so they are expressed in the frame they are added to.

    Returns
    -------
    (..., V, 3) float64 [m]
    """
    frames, offsets = _check_frames(frames, offsets)
    return rotate_each(frames, offsets)


def from_tangent_space(tangent_offsets: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_tangent_space`: (T, B, N) components → world axes.

    The frames are orthonormal, so the inverse is the transpose.

    Parameters
    ----------
    tangent_offsets : (..., V, 3) float64 [m]
    frames : (V, 3, 3) float64

    Returns
    -------
    (..., V, 3) float64 [m]
    """
    frames, tangent_offsets = _check_frames(frames, tangent_offsets)
    return rotate_each(frames, tangent_offsets, transpose=True)



# --------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------

def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class BreathLoop:
    """One looping breath, n frames of V vertices, starting at the relaxed end of exhale.

    Arrays are read-only. Positions and offsets in metres, times in seconds.

    Attributes
    ----------
    rest_points : (V, 3) float64 [m]
        Skin at the loop's frame 0 (end of exhale): the bind shape.
    frames : (n, V, 3) float64 [m]
        Skin at t_start + k period_s / n, k = 0 .. n - 1.
    offsets : (n, V, 3) float64 [m]
        frames - rest_points (frame 0 is exactly zero).
    tangent_offsets : (n, V, 3) float64 [m]
        Offsets as components along the rest (T, B, N) frames.
    rest_normals : (V, 3) float64
        Unit normals of the rest shape.
    normal_offsets : (n, V, 3) float64
        Unit normals per frame minus rest_normals (frame 0 is zero).
    tangent_frames : (V, 3, 3) float64
        Rest frames, rows (tangent, bitangent, normal).
    lung_volume_l : (n,) float64 [l]
        Lung volume at the loop frames (drives blend-shape weights).
    fps : float [1/s]
        Requested frame rate; frames are period_s / n apart.
    period_s : float [s]
        Breath period T.
    t_start : float [s]
        Time of frame 0 in the source recording.
    seam_mm : float [mm]
        Largest vertex jump between t_start + T and t_start.
    """

    rest_points: np.ndarray
    frames: np.ndarray
    offsets: np.ndarray
    tangent_offsets: np.ndarray
    rest_normals: np.ndarray
    normal_offsets: np.ndarray
    tangent_frames: np.ndarray
    lung_volume_l: np.ndarray
    fps: float
    period_s: float
    t_start: float
    seam_mm: float

    @property
    def frame_count(self) -> int:
        """n, the number of frames in the loop."""
        return int(self.frames.shape[0])


def make_loop(points: np.ndarray, normals: np.ndarray, du: np.ndarray, times: np.ndarray,
              lung_volume: np.ndarray, period_s: float, fps: float, min_start_s: float = 0.0
              ) -> BreathLoop:
    """Cut the last whole breath out of skin frames and turn it into a :class:`BreathLoop`.

    Interpolated normals are renormalised per frame (a spline of unit vectors is not exactly unit).
    Only the rest frame's du is used: it defines the rest tangent frames.

    Parameters
    ----------
    points : (F, V, 3) float32 or float64 [m]
    normals : (F, V, 3) float32 or float64
        Unit normals.
    du : (F, V, 3) float32 or float64
        Around-the-torso surface derivative.
    times : (F,) float64 [s]
    lung_volume : (F,) float64 [l]
    period_s : float [s]
        The style's period.
    fps : float [1/s]
        The loop's frame rate.
    min_start_s : float [s]
        Earliest breath start.

    Returns
    -------
    BreathLoop

    Raises
    ------
    ValueError
        No whole breath fits in the signal (see :func:`find_steady_cycle`), or the input is malformed.
    """
    times = _sample_times(times)
    frame_count = times.size
    points = _frames_of_points("points", points, frame_count)
    normals = _frames_of_points("normals", normals, frame_count)
    du = _frames_of_points("du", du, frame_count)
    if normals.shape != points.shape or du.shape != points.shape:
        raise invalid("normals and du", "have the shape of points " + _shape_text(points.shape),
                          (normals.shape, du.shape))
    lung_volume = _per_frame("lung_volume", lung_volume, frame_count, ())
    period_s = _caller_value(val.positive, "period_s", period_s)
    fps = _caller_value(val.positive, "fps", fps)

    t_start, _ = find_steady_cycle(times, lung_volume, period_s, min_start_s)
    frames, seam_mm = resample_loop(points, times, t_start, period_s, fps)
    loop_normals = resample_signal(normals, times, t_start, period_s, fps)
    normal_length = np.linalg.norm(loop_normals, axis=-1, keepdims=True)
    if np.any(normal_length == 0.0):
        raise invalid("normals", "stay non-zero between samples (interpolated)",
                          loop_normals[normal_length[..., 0] == 0.0][0].tolist())
    loop_normals = loop_normals / normal_length
    rest_du = _spline_at(du, times, np.array([t_start]))[0]
    loop_volume = resample_signal(lung_volume, times, t_start, period_s, fps)

    rest_points = frames[0]
    rest_normals = loop_normals[0]
    offsets = frames - rest_points
    rest_frames = tangent_frames(rest_normals, rest_du)
    return BreathLoop(
        rest_points=_read_only(rest_points),
        frames=_read_only(frames),
        offsets=_read_only(offsets),
        tangent_offsets=_read_only(to_tangent_space(offsets, rest_frames)),
        rest_normals=_read_only(rest_normals),
        normal_offsets=_read_only(loop_normals - rest_normals),
        tangent_frames=_read_only(rest_frames),
        lung_volume_l=_read_only(loop_volume),
        fps=fps,
        period_s=period_s,
        t_start=t_start,
        seam_mm=seam_mm,
    )


def make_shot(points: np.ndarray, normals: np.ndarray, du: np.ndarray, times: np.ndarray,
              lung_volume: np.ndarray, bind_s: float) -> BreathLoop:
    """Every skin frame of a shot as offsets from its shape at ``bind_s``: a clip that plays once.

    The shot's frames are kept as they were sampled (no loop is cut, nothing is resampled): frame
    k is the skin at ``times[k]``. The bind shape, normals and tangent frames are the skin's at
    ``bind_s`` (the first breath's end of exhale), by the same cubic spline :func:`make_loop` uses.

    Parameters
    ----------
    points, normals, du : (F, V, 3) float32 or float64
        As in :func:`make_loop`.
    times : (F,) float64 [s]
        Evenly spaced, from the shot's start.
    lung_volume : (F,) float64 [L]
    bind_s : float [s]
        Within ``times``.

    Returns
    -------
    BreathLoop
        ``period_s`` the shot's length (F frames at ``fps``), ``t_start`` = ``bind_s``, ``seam_mm`` 0
        (a shot does not loop).

    Raises
    ------
    ValueError
        ``bind_s`` outside the frames, or malformed input.
    """
    times = _sample_times(times)
    frame_count = times.size
    points = _frames_of_points("points", points, frame_count)
    normals = _frames_of_points("normals", normals, frame_count)
    du = _frames_of_points("du", du, frame_count)
    lung_volume = _per_frame("lung_volume", lung_volume, frame_count, ())
    if not times[0] - 1e-9 <= bind_s <= times[-1] + 1e-9:
        raise invalid("bind_s", f"lie within the frames ({times[0]:g}-{times[-1]:g} s)", bind_s)
    query = np.array([float(bind_s)])
    rest_points = _spline_at(points, times, query)[0]
    rest_normals = _spline_at(normals, times, query)[0]
    rest_normals = rest_normals / np.linalg.norm(rest_normals, axis=-1, keepdims=True)
    rest_frames = tangent_frames(rest_normals, _spline_at(du, times, query)[0])
    frames = points.astype(np.float64)
    offsets = frames - rest_points
    shot_normals = normals.astype(np.float64)
    shot_normals /= np.linalg.norm(shot_normals, axis=-1, keepdims=True)
    fps = (frame_count - 1) / (times[-1] - times[0]) if frame_count > 1 else 1.0
    return BreathLoop(
        rest_points=_read_only(rest_points), frames=_read_only(frames), offsets=_read_only(offsets),
        tangent_offsets=_read_only(to_tangent_space(offsets, rest_frames)),
        rest_normals=_read_only(rest_normals), normal_offsets=_read_only(shot_normals - rest_normals),
        tangent_frames=_read_only(rest_frames), lung_volume_l=_read_only(lung_volume.astype(np.float64)),
        fps=float(fps), period_s=float(frame_count / fps), t_start=float(bind_s), seam_mm=0.0)
