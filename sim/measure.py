"""Measurements of a Recording and the physiology targets they are judged against (README, "Measured").

All cycle-based quantities use whole breaths: the recording starts at the start of an inhale (the
warm-up lasts whole breaths), so breath c spans [c T, (c + 1) T) with T the style's period.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .control import CHANNEL_OUTER_INTERCOSTAL, BreathStyle
from .model import TorsoModel
from .recording import Recording

RATE_TOLERANCE = 0.02         #: measured breath rate within ±2 % of the commanded one
CYCLE_VARIATION_LIMIT = 0.02  #: steady state: tidal volume varies < 2 % cycle to cycle
GUT_ERROR_BREATHING = 0.02    #: gut volume error while breathing (paper Sec. 6.2)
GUT_ERROR_IMPACT = 0.005      #: gut volume error through a heavy impact (paper Fig. 4)
SPEED_TARGET = 20.0           #: real-time factor on one core
SPEED_ROW = "speed (information)"
#: wall-clock figures of a run [s, x real time]: logged, and kept out of metrics.json (``without_timings``)
TIMING_KEYS = ("wall_seconds", "real_time_factor", "total_wall_seconds")
BASELINE_STYLE = "casual"     #: panting and forced exhale are judged against this style
BASELINE_SECONDS_BREATHS = 3  #: whole breaths of the baseline run
BASELINE_FPS = 30.0
HYSTERESIS = 0.3              #: fraction of the half range a breath must swing past the mean to count
#: frames whose abdomen cross-section is computed at a time: its float64 temporaries for every frame
#: at once would be several times the ring's share of the recording (about 60 MB for 600 s)
AREA_BLOCK_FRAMES = 1024


def cycles(recording: Recording, style: BreathStyle) -> list[slice]:
    """Frame slices of every whole breath in the recording.

    Parameters
    ----------
    recording : Recording
    style : BreathStyle
        The style it was made with (gives the period T).

    Returns
    -------
    list of slice
        Breath c covers frames [round(c T fps), round((c + 1) T fps)).
    """
    per = style.period_s * recording.fps
    n = int(np.floor(recording.frame_count / per + 1e-9))
    return [slice(int(round(c * per)), int(round((c + 1) * per))) for c in range(n)]


def breath_rate_bpm(time_s: np.ndarray, signal: np.ndarray) -> float:
    """Breaths per minute from the signal's upward crossings of its mean.

    A crossing counts only after the signal has been below mean - h and then reaches mean + h, with
    h = HYSTERESIS of the half range, so small ripples do not count as breaths; the crossing time is
    interpolated linearly at the mean.

    Parameters
    ----------
    time_s : (T,) float64 [s]
    signal : (T,) float64
        Any unit (e.g. lung volume [L]).

    Returns
    -------
    float [1/min]
        The median rate; nan when fewer than two breaths are found.
    """
    x = np.asarray(signal, dtype=np.float64) - np.mean(signal)
    h = HYSTERESIS * 0.5 * np.ptp(x)
    times = []
    armed = bool(x[0] < -h)  # the signal has been below -h since the last counted breath
    crossing = None      # time of the latest upward mean crossing while armed
    for k in range(1, len(x)):
        if x[k] < -h:
            armed, crossing = True, None
        elif armed and x[k - 1] < 0.0 <= x[k]:
            crossing = time_s[k - 1] + (time_s[k] - time_s[k - 1]) * (-x[k - 1]) / (x[k] - x[k - 1])
        if armed and crossing is not None and x[k] > h:
            times.append(crossing)
            armed, crossing = False, None
    if len(times) < 2:
        return float("nan")
    return float(60.0 / np.median(np.diff(times)))


def principal_ptp(points: np.ndarray) -> float:
    """Peak-to-peak extent of a trajectory along its main direction of motion.

    Parameters
    ----------
    points : (T, 3) float64
        Any length unit.

    Returns
    -------
    float
        In the unit of ``points``.
    """
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return float(np.ptp(centred @ vt[0]))


def ring_area(vertices: np.ndarray, ring: np.ndarray, block: int = AREA_BLOCK_FRAMES) -> np.ndarray:
    """Area enclosed by a loop of vertices projected on the x-z plane, per frame (shoelace formula).

    F frames, V vertices, R ring vertices.

    Parameters
    ----------
    vertices : (F, V, 3) float
        Any length unit (float32 recordings are widened to float64 first).
    ring : (R,) int
        The loop's vertex indices, in order around it.
    block : int
        Frames computed at a time: the temporaries are a block's, not the recording's.

    Returns
    -------
    (F,) float64
        In the unit of ``vertices``, squared.
    """
    area = np.empty(vertices.shape[0])
    for first in range(0, vertices.shape[0], block):
        xz = vertices[first:first + block, ring][:, :, [0, 2]].astype(np.float64)
        cross = xz[:, :, 0] * np.roll(xz[:, :, 1], -1, axis=1) - np.roll(xz[:, :, 0], -1, axis=1) * xz[:, :, 1]
        # Summed vertex by vertex in ring order, which is how np.sum(axis=1) adds a frames-first array
        # like this one, except one of a single frame, which it sums pairwise: every block then gives
        # the same bits whatever its length.
        total = cross[:, 0].copy()
        for k in range(1, cross.shape[1]):
            total += cross[:, k]
        area[first:first + block] = 0.5 * np.abs(total)
    return area


def phase_lag_s(signal: np.ndarray, drive: np.ndarray, fps: float, period_s: float) -> float:
    """Delay of ``signal`` behind ``drive`` by circular cross-correlation over whole breaths.

    Lags are searched in [0, period) and reported in (-period/2, period/2].

    Parameters
    ----------
    signal, drive : (T,) float64
        Sampled over whole breaths.
    fps : float [1/s]
    period_s : float [s]

    Returns
    -------
    float [s]
        nan when either signal is constant.
    """
    a = signal - signal.mean()
    b = drive - drive.mean()
    if not np.any(a) or not np.any(b):
        return float("nan")
    spec = np.fft.rfft(a) * np.conj(np.fft.rfft(b))
    xc = np.fft.irfft(spec, n=len(a))
    lag = int(np.argmax(xc)) / fps
    if lag > period_s / 2:
        lag -= period_s * np.ceil((lag - period_s / 2) / period_s)
    return float(lag)


def compute_metrics(recording: Recording, model: TorsoModel, style: BreathStyle) -> dict:
    """Metrics of a recording (see README for each). Volumes in litres, lengths as named.

    Parameters
    ----------
    recording : Recording
    model : TorsoModel
        The torso that made it.
    style : BreathStyle
        The style it was made with.

    Returns
    -------
    dict
        JSON-able; the key names carry the units (``tidal_volume_l``, ``diaphragm_excursion_cm``, ...).

    Raises
    ------
    ValueError
        The recording holds no whole breath.
    """
    rec = recording
    spans = cycles(rec, style)
    if not spans:
        raise ValueError(f"recording of {rec.time[-1] + 1 / rec.fps:.2f} s holds no whole breath of "
                         f"{style.period_s:.2f} s")
    lung = rec.lung_volume_l
    vt = np.array([np.ptp(lung[s]) for s in spans])
    eev = np.array([lung[s].min() for s in spans])
    steady = slice(spans[0].start, spans[-1].stop)
    names = list(rec.landmark_names)
    # The dome's summit (our single dome's top, the central tendon) stands for the hemidiaphragm domes
    # that ultrasound follows.
    dome = rec.landmarks[:, names.index("diaphragm_apex"), 1]
    belly_area = ring_area(rec.gut_vertices, model.abdomen_ring)
    chest = rec.landmarks[:, names.index("upper_chest")]
    belly = rec.landmarks[:, names.index("abdomen_front"), 2]
    drive = 1.0 - rec.contraction[:, CHANNEL_OUTER_INTERCOSTAL]
    ribs = rec.rib_angles_deg
    lung_s, belly_s = lung[steady], belly_area[steady]
    corr = float(np.corrcoef(lung_s, belly_s)[0, 1]) if np.ptp(belly_s) > 0 and np.ptp(lung_s) > 0 else float("nan")
    gut_rest = float(rec.meta.get("gut_rest_volume_l", model.gut_rest_volume * 1e3))
    sim_seconds = float(rec.meta.get("warmup_s", 0.0) + rec.meta.get("seconds", rec.frame_count / rec.fps))
    wall = float(rec.timing.get("loop_wall_seconds", np.nan))  # the stepping loop alone
    return {
        "style": style.name,
        "commanded_rate_bpm": style.rate_bpm,
        "sim_seconds": sim_seconds,
        "recorded_seconds": float(rec.meta.get("seconds", rec.frame_count / rec.fps)),
        "wall_seconds": wall,
        "real_time_factor": sim_seconds / wall if wall > 0 else float("nan"),
        "tidal_volume_l": float(vt.mean()),
        "tidal_volume_per_cycle_l": vt.tolist(),
        "tidal_volume_variation": float((vt.max() - vt.min()) / vt.mean()) if vt.mean() > 0 else float("nan"),
        "end_expiratory_volume_l": float(eev.mean()),
        # no target: people breathing calmly peak near 0.5 L/s (the step-driven dome makes more)
        "peak_inspiratory_flow_l_s": float(np.max(np.gradient(lung_s, 1.0 / rec.fps))),
        "breath_rate_bpm": breath_rate_bpm(rec.time[steady], lung_s),
        "gut_volume_error_max": float(np.max(np.abs(rec.gut_volume_l / gut_rest - 1.0))),
        "diaphragm_excursion_cm": float(np.mean([np.ptp(dome[s]) for s in spans]) * 100.0),
        "upper_chest_motion_mm": float(np.mean([principal_ptp(chest[s]) for s in spans]) * 1000.0),
        "abdomen_motion_mm": float(np.mean([np.ptp(belly[s]) for s in spans]) * 1000.0),
        "abdomen_area_change_cm2": float(np.mean([np.ptp(belly_area[s]) for s in spans]) * 1e4),
        "abdomen_lung_correlation": corr,
        "rib_rotation_deg": [float(np.mean([np.ptp(ribs[s, k]) for s in spans])) for k in range(ribs.shape[1])],
        "rib_phase_lag_s": [phase_lag_s(ribs[steady, k], drive[steady], rec.fps, style.period_s)
                            for k in range(ribs.shape[1])],
        "element_counts": model.element_counts(),
        "element_total": int(model.element_count),
        "steady_state_cycles": len(spans),
    }


# ---- targets ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """One row of the physiology targets, as a check on metrics.

    Attributes
    ----------
    quantity : str
        What is measured.
    target : str
        The target, as text.
    applies : callable (str) -> bool
        Whether the row applies to a style name.
    value : callable (dict, dict or None) -> str
        The measured value as text, from the metrics and the casual baseline's metrics.
    met : callable (dict, dict or None) -> bool or None
        Whether the target is met; None when not judged.
    """

    quantity: str
    target: str
    applies: Callable[[str], bool]
    value: Callable[[dict, dict | None], str]
    met: Callable[[dict, dict | None], bool | None]


def _styles(*names: str) -> Callable[[str], bool]:
    return lambda style: style in names


def _any(style: str) -> bool:
    return True


def _ribs_ok(m: dict) -> bool:
    """Casual ribs: a few degrees, extents differing rib to rib, lag growing down the cage."""
    amp = np.array(m["rib_rotation_deg"][10:])  # the right side, as in the paper's Fig. 9
    lag = np.array(m["rib_phase_lag_s"][10:])
    few_degrees = 0.5 <= amp.max() <= 8.0
    differ = amp.std() / amp.mean() > 0.05
    lag_grows = np.corrcoef(np.arange(10), lag)[0, 1] > 0.5 and lag[-1] > lag[0]
    return bool(few_degrees and differ and lag_grows)


def _baseline(b: dict | None, key: str) -> float:
    return float("nan") if b is None else float(b[key])


TARGETS: tuple[Target, ...] = (
    Target("tidal volume, casual", "0.45–0.55 L", _styles("casual"),
           lambda m, b: f"{m['tidal_volume_l']:.3f} L", lambda m, b: 0.45 <= m["tidal_volume_l"] <= 0.55),
    Target("tidal volume, slow/deep", "1.0–3.0 L", _styles("slow_deep"),
           lambda m, b: f"{m['tidal_volume_l']:.3f} L", lambda m, b: 1.0 <= m["tidal_volume_l"] <= 3.0),
    Target("tidal volume, panting", "0.10–0.35 L and below casual", _styles("panting"),
           lambda m, b: f"{m['tidal_volume_l']:.3f} L (casual {_baseline(b, 'tidal_volume_l'):.3f} L)",
           lambda m, b: (0.10 <= m["tidal_volume_l"] <= 0.35
                         and (b is None or m["tidal_volume_l"] < b["tidal_volume_l"]))),
    Target("forced exhale, end-expiratory volume", "≥ 0.3 L below casual's", _styles("forced_exhale"),
           lambda m, b: (f"{m['end_expiratory_volume_l']:.3f} L "
                         f"(casual {_baseline(b, 'end_expiratory_volume_l'):.3f} L)"),
           lambda m, b: None if b is None else b["end_expiratory_volume_l"] - m["end_expiratory_volume_l"] >= 0.3),
    Target("breath rate in the volume signal", "commanded ±2 %", _any,
           lambda m, b: f"{m['breath_rate_bpm']:.2f} b/min (commanded {m['commanded_rate_bpm']:g})",
           lambda m, b: abs(m["breath_rate_bpm"] / m["commanded_rate_bpm"] - 1.0) <= RATE_TOLERANCE),
    Target("gut volume error while breathing", "≤ 2 %", _any,
           lambda m, b: f"{100 * m['gut_volume_error_max']:.2f} %",
           lambda m, b: m["gut_volume_error_max"] <= GUT_ERROR_BREATHING),
    Target("diaphragm excursion, casual", "1.0–2.5 cm", _styles("casual"),
           lambda m, b: f"{m['diaphragm_excursion_cm']:.2f} cm",
           lambda m, b: 1.0 <= m["diaphragm_excursion_cm"] <= 2.5),
    Target("upper-chest motion, casual", "2–6 mm peak to peak", _styles("casual"),
           lambda m, b: f"{m['upper_chest_motion_mm']:.2f} mm", lambda m, b: 2.0 <= m["upper_chest_motion_mm"] <= 6.0),
    Target("rib rotation, casual", "a few degrees, lag growing down the cage, extents differing", _styles("casual"),
           lambda m, b: (f"{min(m['rib_rotation_deg'][10:]):.1f}–{max(m['rib_rotation_deg'][10:]):.1f} deg, "
                         f"lag {m['rib_phase_lag_s'][10]:.2f}→{m['rib_phase_lag_s'][19]:.2f} s"),
           lambda m, b: _ribs_ok(m)),
    Target("abdomen outward during inhale, casual", "abdominal wall rises with lung volume", _styles("casual"),
           lambda m, b: (f"umbilical cross-section ±{m['abdomen_area_change_cm2'] / 2:.1f} cm², "
                         f"correlation {m['abdomen_lung_correlation']:.2f}"),
           lambda m, b: m["abdomen_lung_correlation"] > 0.5),
    Target("steady state", "tidal volume varies < 2 % cycle to cycle", _any,
           lambda m, b: f"{100 * m['tidal_volume_variation']:.2f} % over {m['steady_state_cycles']} breaths",
           lambda m, b: m["tidal_volume_variation"] < CYCLE_VARIATION_LIMIT),
    # Speed is a property of the machine and its load, not of the breath: shown for information
    # (verdict None) on the console and in the log, never in metrics.json (whose bytes depend on
    # the inputs alone), and measured against its target by `make bench`.
    Target(SPEED_ROW, f"a benchmark figure (make bench: ≥ {SPEED_TARGET:g}× real time)", _any,
           lambda m, b: f"{m['real_time_factor']:.1f}× real time in this run", lambda m, b: None),
)


def without_timings(metrics: dict) -> dict:
    """``metrics`` without the wall-clock figures (``TIMING_KEYS`` and the speed row of its targets):
    what metrics.json holds, so that the same inputs give the same bytes."""
    kept = {k: v for k, v in metrics.items() if k not in TIMING_KEYS}
    if isinstance(kept.get("targets"), list):
        kept["targets"] = [t for t in kept["targets"] if not (isinstance(t, dict) and t.get("quantity") == SPEED_ROW)]
    return kept


def needs_baseline(style_name: str) -> bool:
    """True when a target of this style compares against the casual baseline."""
    return style_name in ("panting", "forced_exhale")


def target_rows(metrics: dict, baseline: dict | None = None) -> list[tuple[str, str, str, bool | None]]:
    """Rows of the targets that apply to ``metrics['style']``.

    Parameters
    ----------
    metrics : dict
        From :func:`compute_metrics`.
    baseline : dict, optional
        The casual style's metrics, needed by the panting and forced-exhale rows; without it the
        forced-exhale row reports met = None (not judged) and the panting row judges its range only.

    Returns
    -------
    list of (str, str, str, bool or None)
        (quantity, measured, target, met).
    """
    rows = []
    for t in TARGETS:
        if t.applies(metrics["style"]):
            rows.append((t.quantity, t.value(metrics, baseline), t.target, t.met(metrics, baseline)))
    return rows


# ---- a score's recording (a shot) ------------------------------------------------------------

def breath_volumes(time_s: np.ndarray, lung_volume_l: np.ndarray, score) -> list[dict]:
    """Each breath of ``score`` measured on a lung-volume signal.

    Parameters
    ----------
    time_s : (F,) float64 [s]
        From the score's start.
    lung_volume_l : (F,) float64 [L]
    score : sim.score.BreathScore

    Returns
    -------
    list of dict
        Per breath that the signal covers whole: ``start_s``, ``kind``, ``rate_bpm`` (commanded),
        ``tidal_volume_l`` (the volume's range over the breath, holds included),
        ``inhale_s``, ``hold_s`` and, for a hold, ``hold_drift`` (the largest change of volume
        during the hold, as a fraction of the volume at its start).
    """
    t = np.asarray(time_s, dtype=np.float64)
    lung = np.asarray(lung_volume_l, dtype=np.float64)
    out = []
    for b in score.breaths:
        inside = (t >= b.start_s - 1e-9) & (t < b.end_s - 1e-9)
        if b.end_s > t[-1] + 1e-9 or np.count_nonzero(inside) < 2:
            break
        row = {"start_s": b.start_s, "kind": b.kind, "rate_bpm": b.rate_bpm,
               "tidal_volume_l": float(np.ptp(lung[inside])), "inhale_s": b.duration_s * b.inhale_fraction,
               "hold_s": b.hold_s}
        if b.hold_s > 0:
            held_from = b.start_s + b.hold_phase * b.duration_s
            during = (t >= held_from - 1e-9) & (t <= held_from + b.hold_s + 1e-9)
            if np.count_nonzero(during) >= 2:
                start = float(np.interp(held_from, t, lung))
                row["hold_drift"] = float(np.max(np.abs(lung[during] - start)) / start)
        out.append(row)
    return out


def score_metrics(recording: Recording, model: TorsoModel, score) -> dict:
    """Metrics of a recording driven by a breath score (a shot): each breath's, and the gut's volume.

    Parameters
    ----------
    recording : Recording
    model : TorsoModel
    score : sim.score.BreathScore

    Returns
    -------
    dict
        JSON-able: ``style`` (the score's name), ``breath_count``, ``breaths``
        (:func:`breath_volumes`), ``gut_volume_error_max``, ``peak_inspiratory_flow_l_s``,
        ``peak_expiratory_flow_l_s`` and the timings.
    """
    rec = recording
    gut_rest = float(rec.meta.get("gut_rest_volume_l", model.gut_rest_volume * 1e3))
    sim_seconds = float(rec.meta.get("warmup_s", 0.0) + rec.meta.get("seconds", rec.frame_count / rec.fps))
    wall = float(rec.timing.get("loop_wall_seconds", np.nan))
    flow = np.gradient(rec.lung_volume_l, 1.0 / rec.fps)
    breaths = breath_volumes(rec.time, rec.lung_volume_l, score)
    return {
        "style": score.name,
        "sim_seconds": sim_seconds,
        "recorded_seconds": float(rec.meta.get("seconds", rec.frame_count / rec.fps)),
        "wall_seconds": wall,
        "real_time_factor": sim_seconds / wall if wall > 0 else float("nan"),
        "breath_count": len(breaths),
        "breaths": breaths,
        "gut_volume_error_max": float(np.max(np.abs(rec.gut_volume_l / gut_rest - 1.0))),
        "peak_inspiratory_flow_l_s": float(flow.max()),
        "peak_expiratory_flow_l_s": float(-flow.min()),
        "element_total": int(model.element_count),
    }


def score_target_rows(metrics: dict) -> list[tuple[str, str, str, bool | None]]:
    """The rows a shot's simulation is judged on here (the breath-by-breath checks are ``tidal
    apply``'s, against the score's events): the gut's volume, and the speed for information."""
    return [("gut volume error while breathing", f"{100 * metrics['gut_volume_error_max']:.2f} %", "≤ 2 %",
             metrics["gut_volume_error_max"] <= GUT_ERROR_BREATHING),
            (SPEED_ROW, f"{metrics['real_time_factor']:.1f}× real time in this run",
             f"a benchmark figure (make bench: ≥ {SPEED_TARGET:g}× real time)", None)]
