"""The physiology checks of a shot's breath, measured on what the torso did (``apply.json``'s ``checks``).

A shot's clip (``skinning.skin_stage.make_shot_clip``) holds the simulated lung volume and the
skin's offsets at every frame; its score says what each breath was asked to be. Each check is a
row ``{"check", "measured", "target", "met"}``; ``met`` is None where the shot holds nothing to
judge (no hold, no sigh, no speech, no steady level).

- **Activity levels.** The breaths at a preset's level (the demand within
  :data:`SETTLED_DEMAND` of it, away from events and speech) breathe at the
  preset's rate within 10 %, measured on the lung volume; their tidal volume within 15 % of the
  preset's own, when its reference is given. After a rise, the rate returns more slowly than it
  rose (the demand's slower phase-2 recovery).
- **Holds.** The lung volume stays within 2 % of its value at the hold's start, and no vertex
  moves more from one frame to the next around the hold's ends than in the shot's calm breaths.
- **Sighs.** A sigh's tidal volume is at least twice each of the three breaths before it.
- **Speech.** No inhale inside a phrase (the flow into the lungs stays under
  :data:`INHALE_FLOW_L_S` there, after :data:`PHRASE_ONSET_S` for the muscles to let go); each
  phrase's inhale is at most 20 % of its breath; the exhale flow through the phrases is steadier
  (a lower coefficient of variation) than through the calm breaths' exhales.
- **Continuity.** The largest frame-to-frame change of any vertex is at most the calm breaths'
  largest times the ratio of the shot's peak flow to theirs.
- **Physiology bounds.** The gut's volume within 2 % throughout.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from tidal.sim.measure import GUT_ERROR_BREATHING, breath_rate_bpm, breath_volumes

RATE_TOLERANCE = 0.10         #: a steady level's measured rate against its preset's
VOLUME_TOLERANCE = 0.15       #: and its tidal volume against the preset's own
STEADY_DEMAND = 0.02          #: [level units] a calm breath: its demand at most this
#: [level units] a breath has settled at a preset's level when its demand is this close to it (5 % of
#: running's): the phase-2 approach is exponential, and the rate there is within 2 % of the preset's
SETTLED_DEMAND = 0.1
HOLD_DRIFT_LIMIT = 0.02       #: a hold's lung volume within 2 % of its start
SIGH_RATIO = 2.0              #: a sigh's tidal volume against each of the three breaths before it
SPEECH_INHALE_SHARE = 0.20    #: a phrase's inhale, at most this share of its breath cycle
INHALE_FLOW_L_S = 0.05        #: [L/s] inflow above this is an inhale
PHRASE_ONSET_S = 0.15         #: [s] the muscles' release at a phrase's start (activation fall time)
HOLD_EDGE_S = 0.05            #: [s] a hold's ends: the frame steps within this of them (a jump would show there)
STEADY_ACTIVITY_S = 10.0      #: [s] a preset's level held this long is expected to settle


def _row(check: str, measured: str, target: str, met: bool | None) -> dict[str, Any]:
    return {"check": check, "measured": measured, "target": target, "met": met}


def frame_changes(offsets: np.ndarray) -> np.ndarray:
    """(F - 1,) float64 [m]: the largest change of any vertex from each frame to the next."""
    out = np.empty(max(offsets.shape[0] - 1, 0))
    for a in range(0, out.size, 256):
        b = min(a + 256, out.size)
        step = np.asarray(offsets[a + 1:b + 1], dtype=np.float64) - np.asarray(offsets[a:b], dtype=np.float64)
        out[a:b] = np.sqrt(np.max(np.sum(step * step, axis=2), axis=1))
    return out


def _calm_mask(score, t: np.ndarray) -> np.ndarray:
    """Frames inside the shot's calm breaths: activity breaths at rest, no hold, not speech."""
    mask = np.zeros(t.size, dtype=bool)
    for b in score.breaths:
        if b.kind == "breath" and b.hold_s == 0.0 and b.demand <= STEADY_DEMAND:
            mask |= (t >= b.start_s) & (t < b.end_s)
    return mask


def _exhale_cv(flow: np.ndarray, mask: np.ndarray) -> float:
    """Coefficient of variation of the outflow over the masked frames (nan when there are none)."""
    out = -flow[mask]
    return float(np.std(out) / np.mean(out)) if out.size >= 3 and np.mean(out) > 0 else float("nan")


def shot_checks(score, clip, cues: Sequence[Any] = (), presets: Sequence[tuple[str, float, float]] = (),
                preset_volumes_l: Mapping[str, float] | None = None,
                gut_volume_error_max: float | None = None, events: Sequence[Any] = (),
                activity_level: np.ndarray | None = None, fps: float | None = None) -> list[dict[str, Any]]:
    """The checks above on a shot's clip.

    Parameters
    ----------
    score : sim.score.BreathScore
    clip : skinning.clip.BreathClip
        The shot's (frame k at k / clip.fps from the shot's start).
    cues : sequence of characters.score.Cue
    presets : sequence of (name, level, rate_bpm)
        The activity's presets.
    preset_volumes_l : mapping of str to float, optional
        Each preset's tidal volume simulated on its own [L]; without it the volume is reported,
        not judged.
    gut_volume_error_max : float, optional
        From the shot's simulation (``metrics.json``).
    events : sequence of characters.score.Event
        The holds judged are these (a breath waiting for a phrase holds too, and is not judged).
    activity_level : (T,) float64, optional
        The motion's activity at ``fps``: a preset's level held for :data:`STEADY_ACTIVITY_S`
        whose breaths never settle at it is reported as not reached, with the demand it reached.
    fps : float, optional
        ``activity_level``'s rate [frames/s].

    Returns
    -------
    list of dict
    """
    lung = np.asarray(clip.lung_volume_l, dtype=np.float64)
    t = np.arange(lung.size) / float(clip.fps)
    flow = np.gradient(lung, 1.0 / float(clip.fps))
    measured = breath_volumes(t, lung, score)
    rows: list[dict[str, Any]] = []
    busy = [(b.start_s, b.end_s) for b in score.breaths if b.kind != "breath" or b.hold_s > 0]
    busy += [(c.start_s, c.end_s) for c in cues]

    # ---- activity levels -------------------------------------------------------------------------
    settled: set[str] = set()
    for name, level, rate in presets:
        steady = [m for m, b in zip(measured, score.breaths)
                  if b.kind == "breath" and b.hold_s == 0.0 and abs(b.demand - level) <= SETTLED_DEMAND
                  and not any(s < b.end_s and b.start_s < e for s, e in busy)]
        if len(steady) < 3:
            continue
        # the longest run of such breaths back to back, its first breath left out (the lag)
        runs, current = [], [steady[0]]
        for m in steady[1:]:
            if abs(m["start_s"] - (current[-1]["start_s"] + 60.0 / current[-1]["rate_bpm"])) < 1e-6:
                current.append(m)
            else:
                runs.append(current)
                current = [m]
        runs.append(current)
        run = max(runs, key=len)[1:]
        if len(run) < 2:
            continue
        settled.add(name)
        start, stop = run[0]["start_s"], run[-1]["start_s"] + 60.0 / run[-1]["rate_bpm"]
        inside = (t >= start) & (t < stop)
        measured_rate = breath_rate_bpm(t[inside], lung[inside])
        volume = float(np.mean([m["tidal_volume_l"] for m in run]))
        rows.append(_row(f"rate at the {name} level", f"{measured_rate:.2f} /min over {len(run)} breaths "
                         f"({start:.1f}-{stop:.1f} s)", f"{rate:g} /min ±{100 * RATE_TOLERANCE:g} %",
                         abs(measured_rate / rate - 1.0) <= RATE_TOLERANCE))
        reference = None if preset_volumes_l is None else preset_volumes_l.get(name)
        rows.append(_row(f"tidal volume at the {name} level", f"{volume:.3f} L",
                         f"{name}'s own ±{100 * VOLUME_TOLERANCE:g} %" + (f" ({reference:.3f} L)" if reference else ""),
                         None if reference is None else abs(volume / reference - 1.0) <= VOLUME_TOLERANCE))
    if activity_level is not None and fps:
        rows += _unsettled_rows(score, presets, settled, np.asarray(activity_level, dtype=np.float64), float(fps))
    rows.append(_recovery_row(score))

    # ---- holds, sighs ------------------------------------------------------------------------------
    changes = frame_changes(clip.offsets)
    calm = _calm_mask(score, t)
    calm_steps = calm[:-1] & calm[1:]
    calm_change = float(changes[calm_steps].max()) if np.any(calm_steps) else float("nan")
    asked = [e for e in events if e.kind in ("hold", "exhale_hold")]
    for m, b in zip(measured, score.breaths):
        if b.hold_s <= 0 or not any(b.start_s - 1e-9 <= e.time_s < b.end_s for e in asked):
            continue
        held_from = b.start_s + b.hold_phase * b.duration_s
        edges = np.zeros(changes.size, dtype=bool)
        for edge in (held_from, held_from + b.hold_s):   # the frame steps across each end
            edges |= (t[1:] >= edge - HOLD_EDGE_S) & (t[:-1] <= edge + HOLD_EDGE_S)
        jump = float(changes[edges].max()) if np.any(edges) else float("nan")
        drift = m.get("hold_drift", float("nan"))
        rows.append(_row(f"hold at {held_from:.2f} s for {b.hold_s:g} s: lung volume", f"{100 * drift:.2f} % drift",
                         f"≤ {100 * HOLD_DRIFT_LIMIT:g} %", bool(drift <= HOLD_DRIFT_LIMIT)))
        rows.append(_row(f"hold at {held_from:.2f} s: frame-to-frame change at its ends",
                         f"{1e3 * jump:.3f} mm (calm breaths {1e3 * calm_change:.3f} mm)",
                         "no more than in calm breathing",
                         None if not np.isfinite(calm_change) else bool(jump <= calm_change)))
    for k, (m, b) in enumerate(zip(measured, score.breaths)):
        if b.kind != "sigh" or k < 3:
            continue
        before = [x["tidal_volume_l"] for x in measured[k - 3:k]]
        volume = m["tidal_volume_l"]
        rows.append(_row(f"sigh at {b.start_s:.2f} s", f"{volume:.3f} L, {volume / max(before):.2f}x "
                         f"the largest of the three before ({max(before):.3f} L)", f"≥ {SIGH_RATIO:g}x each",
                         bool(m["tidal_volume_l"] >= SIGH_RATIO * max(before))))

    # ---- speech ------------------------------------------------------------------------------------
    if cues:
        rows += _speech_rows(score, cues, t, flow, calm)

    # ---- continuity, bounds ------------------------------------------------------------------------
    if np.any(calm_steps):
        calm_peak = float(flow[calm].max())
        ratio = float(flow.max()) / calm_peak if calm_peak > 0 else float("nan")
        limit = calm_change * ratio
        rows.append(_row("continuity: largest frame-to-frame change of any vertex", f"{1e3 * changes.max():.3f} mm",
                         f"≤ calm breaths' {1e3 * calm_change:.3f} mm x peak-flow ratio {ratio:.2f} = "
                         f"{1e3 * limit:.3f} mm",
                         bool(changes.max() <= limit)))
    else:
        rows.append(_row("continuity: largest frame-to-frame change of any vertex", f"{1e3 * changes.max():.3f} mm",
                         "≤ calm breaths' x peak-flow ratio (no calm breaths in this shot)", None))
    if gut_volume_error_max is not None:
        rows.append(_row("gut volume error", f"{100 * gut_volume_error_max:.2f} %",
                         f"≤ {100 * GUT_ERROR_BREATHING:g} %", bool(gut_volume_error_max <= GUT_ERROR_BREATHING)))
    return rows


def _unsettled_rows(score, presets, settled: set[str], level: np.ndarray, fps: float) -> list[dict[str, Any]]:
    """A row for each preset whose level the activity held for ``STEADY_ACTIVITY_S`` or more while
    no breath settled at it: the demand's phase-2 lag (tens of seconds) had not caught up."""
    rows = []
    starts = np.array([b.start_s for b in score.breaths])
    demands = np.array([b.demand for b in score.breaths])
    for name, lv, rate in presets:
        if name in settled:
            continue
        at = np.abs(level - lv) <= SETTLED_DEMAND
        if not np.any(at):
            continue
        edges = np.flatnonzero(np.diff(np.r_[0, at.astype(np.int8), 0]))
        spans = [(a / fps, b / fps) for a, b in zip(edges[::2], edges[1::2])]
        a, b = max(spans, key=lambda s: s[1] - s[0])
        if b - a < STEADY_ACTIVITY_S:
            continue
        inside = (starts >= a) & (starts < b)
        if not np.any(inside):
            continue
        nearest = demands[inside][np.argmin(np.abs(demands[inside] - lv))]
        if abs(nearest - lv) <= SETTLED_DEMAND:   # settled, but its breaths were the events' and the speech's
            rows.append(_row(f"rate at the {name} level", "not judged: its settled breaths are events' and speech's",
                             f"{rate:g} /min ±{100 * RATE_TOLERANCE:g} %", None))
            continue
        rates = [x.rate_bpm for x, i in zip(score.breaths, inside) if i]
        closest = rates[int(np.argmin(np.abs(np.array(rates) - rate)))]
        rows.append(_row(f"rate at the {name} level", f"not settled: over {b - a:.0f} s at the {name} level the "
                         f"demand reached {nearest:.2f} (of {lv:g}), the rate {closest:.1f} /min",
                         f"{rate:g} /min ±{100 * RATE_TOLERANCE:g} % once settled", False))
    return rows


def _recovery_row(score) -> dict[str, Any]:
    """The rate's rise and return over the same change: 10 % to 90 % of the way up from its start to
    its peak, against 10 % to 90 % of the way back down from the peak (the demand's phase 2 falls
    more slowly than it rises), from the activity's breaths of the score. Not back by the shot's
    end: the time left is a lower bound, judged only when it already exceeds the rise."""
    # the activity's own breaths: not one fitted before a phrase or an event's breath, not a held one
    kept = [b for b, following in zip(score.breaths, [*score.breaths[1:], None])
            if b.kind == "breath" and b.hold_s == 0.0 and (following is None or following.kind == "breath")]
    starts = np.array([b.start_s for b in kept])
    rates = np.array([b.rate_bpm for b in kept])
    check, target = "recovery after exertion", "the rate returns (10-90 %) more slowly than it rose"
    if rates.size < 4:
        return _row(check, "too few breaths", target, None)
    peak = int(np.argmax(rates))
    rise = rates[peak] - rates[0]
    if rise < 2.0 or peak == rates.size - 1:
        return _row(check, f"no rise and return of the rate (rise {rise:.1f} /min)", target, None)
    up_t, up_r = starts[:peak + 1], rates[:peak + 1]
    rise_s = float(up_t[up_r >= rates[0] + 0.9 * rise][0] - up_t[up_r >= rates[0] + 0.1 * rise][0])
    down_t, down_r = starts[peak:], rates[peak:]
    began = down_t[down_r <= rates[peak] - 0.1 * rise]
    back = down_t[down_r <= rates[peak] - 0.9 * rise]
    if not began.size:
        return _row(check, f"rose in {rise_s:.1f} s; no return within the shot", target, None)
    if back.size:
        fall_s = float(back[0] - began[0])
        return _row(check, f"rose in {rise_s:.1f} s, returned in {fall_s:.1f} s", target, bool(fall_s > rise_s))
    fall_s = float(score.duration_s - began[0])
    return _row(check, f"rose in {rise_s:.1f} s; not back within the {fall_s:.1f} s left", target,
                True if fall_s > rise_s else None)


def _speech_rows(score, cues, t: np.ndarray, flow: np.ndarray, calm: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    inside = np.zeros(t.size, dtype=bool)
    for c in cues:
        inside |= (t >= c.start_s + PHRASE_ONSET_S) & (t < c.end_s)
    inflow = float(flow[inside].max()) if np.any(inside) else float("nan")
    rows.append(_row("speech: every inhale in a gap between phrases",
                     f"largest inflow inside a phrase {inflow:.3f} L/s", f"< {INHALE_FLOW_L_S:g} L/s after "
                     f"{PHRASE_ONSET_S:g} s of each phrase", bool(inflow < INHALE_FLOW_L_S)))
    shares = [b.duration_s * b.inhale_fraction / (b.duration_s + b.hold_s) for b in score.breaths if b.kind == "speech"]
    rows.append(_row("speech: inhale share of each phrase's breath", f"at most {100 * max(shares):.1f} %",
                     f"≤ {100 * SPEECH_INHALE_SHARE:g} %", bool(max(shares) <= SPEECH_INHALE_SHARE + 1e-9)))
    calm_exhale = calm & (flow < 0)
    speech_cv, calm_cv = _exhale_cv(flow, inside), _exhale_cv(flow, calm_exhale)
    rows.append(_row("speech: exhale flow through the phrases", f"coefficient of variation {speech_cv:.2f} "
                     f"(calm exhales {calm_cv:.2f})", "steadier than calm breathing",
                     None if not np.isfinite(calm_cv) else bool(speech_cv < calm_cv)))
    return rows
