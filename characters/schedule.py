"""The breath schedule behind ``--breath auto``: how hard a character's motion works it, and how it breathes.

Three steps turn a motion into breath:

1. :func:`activity` reads an **exertion level** from the motion, frame by frame: 0 standing, 1 brisk
   walking (about 1.5 m/s), 2 running (about 3 m/s). It takes the root's horizontal speed and the mean
   speed of the hands and feet relative to the root (for motions played in place), each averaged over
   about a second, and keeps the larger of the two levels.
2. :func:`ventilation_demand` gives that level the time course of breathing in exercise. Ventilation does
   not follow the work rate at once. At the onset of exercise it rises within a breath or two, "phase 1"
   (Krogh & Lindhard 1913; reviewed by Whipp, "Ventilatory control during exercise in humans", Annu. Rev.
   Physiol. 45:393-413, 1983). Then it approaches its steady state exponentially, "phase 2", with a time
   constant of tens of seconds, a little slower than oxygen uptake's (Whipp & Ward, "Physiological
   determinants of pulmonary gas exchange kinetics during exercise", Med. Sci. Sports Exerc. 22:62-71,
   1990; phase-2 VO2 time constants of about 30-40 s in healthy adults). Recovery after stopping is slower
   than the rise. Here: a fast first-order part (:data:`FAST_FRACTION` of the change, time constant
   :data:`FAST_TAU_S`) plus a slow one (:data:`SLOW_TAU_UP_S` rising, :data:`SLOW_TAU_DOWN_S` falling).
   The numbers are approximate. They vary between people, with fitness and with intensity (above the
   lactate threshold further slow components appear, which are not modelled).
3. :func:`schedule` turns the demand into a blend of breath styles, each simulated at its own level
   (``casual`` 0, ``walk`` 1, ``run`` 2; :data:`AUTO_STYLES`). The weights are piecewise linear in the
   demand between neighbouring levels and sum to 1. Every style follows one continuous breath phase
   advancing at the blended rate (``shared_phase``, the default), so blended styles inhale together,
   one rhythm, rather than beating against each other, and a change of blend never makes the offsets
   jump. :func:`blended_weights` samples each style's clip at the phase, scales it by the style's
   weight and concatenates the styles' blend-shape weights. The map of a clip onto a character is
   linear, so blending the weights blends the offsets.

With ``shared_phase=False`` each style keeps its own phase at its own period instead.

The levels' anchor speeds (:data:`ROOT_SPEED_POINTS`, :data:`LIMB_SPEED_POINTS`) are approximate.
Walking at 1.5 m/s and running at 3 m/s are typical brisk-walk and easy-run speeds. The limb speeds were
read from CMU motion capture: 02_01 (a walk at 1.26 m/s, hands and feet 1.03 m/s relative to the root)
and 16_35 (a jog at 2.65 m/s, 1.55 m/s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .model import Motion, motion_world_transforms

#: (root horizontal speed [m/s], level): piecewise linear between, clamped at the ends
ROOT_SPEED_POINTS = ((0.2, 0.0), (1.5, 1.0), (3.0, 2.0))
#: (mean hand/foot speed relative to the root [m/s], level): piecewise linear, clamped
LIMB_SPEED_POINTS = ((0.15, 0.0), (1.1, 1.0), (1.7, 2.0))
#: the speeds are averaged over this window [s]
SMOOTHING_S = 1.0
#: per-frame speeds above this are clipped [m/s] (a glitch, e.g. a T-pose first frame, not motion)
MAX_JOINT_SPEED_M_S = 12.0
#: fraction of a change of level that ventilation follows quickly (phase 1; about a third, approximate)
FAST_FRACTION = 0.35
#: time constant of the fast part [s] (phase 1: ventilation rises within one or two breaths)
FAST_TAU_S = 3.0
#: time constant of the slow part while the demand rises [s] (phase 2, tens of seconds)
SLOW_TAU_UP_S = 45.0
#: time constant of the slow part while it falls [s] (recovery is slower than the rise)
SLOW_TAU_DOWN_S = 80.0
#: the presets ``--breath auto`` blends, with their levels
AUTO_STYLES = (("casual", 0.0), ("walk", 1.0), ("run", 2.0))
#: ``BreathSchedule.to_json``'s format tag
SCHEDULE_FORMAT = "tidal.breath_schedule/1"


# ----------------------------------------------------------------------------------------------------
# 1. Exertion from the motion

def _frames_at(fps: float, duration_s: float) -> int:
    """Frames at ``fps`` over ``duration_s`` (as ``characters.model.resample_motion`` counts them)."""
    return max(1, int(np.floor(duration_s * fps + 1e-9)))


def _speeds(positions: np.ndarray, fps: float) -> np.ndarray:
    """Velocities [m/s] of (F, ..., 3) positions, each frame's length clipped to MAX_JOINT_SPEED_M_S."""
    if positions.shape[0] < 2:
        return np.zeros_like(positions)
    velocity = np.gradient(positions, axis=0) * fps
    length = np.linalg.norm(velocity, axis=-1, keepdims=True)
    return velocity * np.minimum(1.0, MAX_JOINT_SPEED_M_S / np.maximum(length, 1e-300))


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over ``width`` frames along axis 0; the window shrinks at the ends."""
    if width <= 1 or values.shape[0] < 2:
        return values.copy()
    half = width // 2
    padded = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
    index = np.arange(values.shape[0])
    lo, hi = np.maximum(index - half, 0), np.minimum(index + half + 1, values.shape[0])
    shape = (-1,) + (1,) * (values.ndim - 1)
    return (padded[hi] - padded[lo]) / (hi - lo).reshape(shape)


def _level(speed: np.ndarray, points: Sequence[tuple[float, float]]) -> np.ndarray:
    xs, ys = zip(*points)
    return np.interp(speed, xs, ys)


def limb_joints(motion: Motion) -> tuple[int, ...]:
    """The motion's hands and feet (indices into its joints), as ``characters.skeletons`` finds them.

    Returns
    -------
    tuple of int
        Those of hand_l, hand_r, foot_l, foot_r that were found; empty when the skeleton is not
        recognised.
    """
    from .skeletons import recognise_motion

    try:
        roles = recognise_motion(motion)
    except Exception:  # an unrecognisable skeleton: the root's speed alone gives the level
        return ()
    found = (roles.hand_l, roles.hand_r, roles.foot_l, roles.foot_r)
    return tuple(int(j) for j in found if j is not None)


def _relative_positions(motion: Motion, joints: Sequence[int], chunk: int = 2048) -> np.ndarray:
    """(F, len(joints), 3) [m]: the joints' world positions minus the root's, by forward kinematics in chunks."""
    root = int(np.flatnonzero(np.asarray(motion.parents) < 0)[0])
    out = np.empty((motion.frame_count, len(joints), 3))
    for a in range(0, motion.frame_count, chunk):
        b = min(a + chunk, motion.frame_count)
        part = Motion(joint_names=motion.joint_names, parents=motion.parents, offsets=motion.offsets,
                      fps=motion.fps, rotations=motion.rotations[a:b], root_positions=motion.root_positions[a:b],
                      translations=None if motion.translations is None else motion.translations[a:b])
        world = motion_world_transforms(part)[:, :, :3, 3]
        out[a:b] = world[:, list(joints)] - world[:, [root]]
    return out


def activity(motion: Motion, fps: float, *, limbs: Sequence[int] | None = None) -> np.ndarray:
    """Exertion level per output frame: 0 standing, 1 brisk walking (~1.5 m/s), 2 running (~3 m/s).

    Two cues, each averaged over :data:`SMOOTHING_S`:

    - the root's horizontal speed (Y is up): its velocity is averaged first, so sway cancels, then
      mapped through :data:`ROOT_SPEED_POINTS` (0.2 m/s -> 0, 1.5 m/s -> 1, 3 m/s -> 2);
    - the mean speed of the hands and feet relative to the root, mapped through
      :data:`LIMB_SPEED_POINTS` (0.15 m/s -> 0, 1.1 m/s -> 1, 1.7 m/s -> 2). It is what tells a
      motion played in place (no root motion) from standing.

    The level is the larger of the two, in [0, 2].

    Parameters
    ----------
    motion : Motion
    fps : float [frames/s]
        Output rate; the frames are ``k / fps`` for k < floor(duration * fps) (at least one), as
        ``characters.model.resample_motion`` makes them.
    limbs : sequence of int or None
        Joints whose speed relative to the root counts (hands and feet). None: found by
        :func:`limb_joints`; ``()``: the root alone.

    Returns
    -------
    (T,) float64
        The level, in [0, 2].
    """
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    native = float(motion.fps)
    width = max(1, int(round(SMOOTHING_S * native)))
    root = np.asarray(motion.root_positions, dtype=np.float64)
    velocity = _moving_average(_speeds(root, native), width)
    level = _level(np.hypot(velocity[:, 0], velocity[:, 2]), ROOT_SPEED_POINTS)

    limbs = limb_joints(motion) if limbs is None else tuple(limbs)
    if limbs and motion.frame_count > 1:
        relative = _relative_positions(motion, limbs)
        speed = np.linalg.norm(_speeds(relative, native), axis=-1).mean(axis=1)
        level = np.maximum(level, _level(_moving_average(speed, width), LIMB_SPEED_POINTS))

    times = np.arange(_frames_at(fps, motion.duration_s)) / fps
    native_times = np.arange(motion.frame_count) / native
    return np.clip(np.interp(times, native_times, level), 0.0, 2.0)


# ----------------------------------------------------------------------------------------------------
# 2. The time course of ventilation

def ventilation_demand(level: np.ndarray, fps: float, *, initial: float | None = None,
                       fast_fraction: float = FAST_FRACTION, fast_tau_s: float = FAST_TAU_S,
                       slow_tau_up_s: float = SLOW_TAU_UP_S, slow_tau_down_s: float = SLOW_TAU_DOWN_S
                       ) -> np.ndarray:
    """Ventilatory demand, in level units, following the exertion level with exercise kinetics.

    ``demand = f * fast + (1 - f) * slow``, where ``fast`` and ``slow`` are first-order lags of the
    level: ``d fast/dt = (level - fast) / fast_tau_s`` and ``d slow/dt = (level - slow) / tau`` with
    ``tau = slow_tau_up_s`` while the level is above ``slow``, else ``slow_tau_down_s``. They are
    integrated exactly for a level held over each frame. A step of the level thus gives a quick rise
    of about ``f`` of the step (phase 1), then a slow approach to the level (phase 2); a step down a
    quick fall of ``f`` and a slower recovery. Sources and caveats: the module docstring.

    Parameters
    ----------
    level : (T,) float
        Exertion level per frame (:func:`activity`).
    fps : float [frames/s]
    initial : float or None
        The level the body was in steady state at before the first frame; None: ``level[0]`` (the
        motion continues what came before it).
    fast_fraction : float in [0, 1]
    fast_tau_s, slow_tau_up_s, slow_tau_down_s : float [s], > 0

    Returns
    -------
    (T,) float64
        The demand, between the level's extremes (and ``initial``).
    """
    level = np.asarray(level, dtype=np.float64).reshape(-1)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if not 0.0 <= fast_fraction <= 1.0:
        raise ValueError(f"fast_fraction must be in [0, 1], got {fast_fraction}")
    if min(fast_tau_s, slow_tau_up_s, slow_tau_down_s) <= 0:
        raise ValueError("time constants must be > 0")
    if level.size == 0:
        return level.copy()
    if not np.all(np.isfinite(level)):
        raise ValueError("level must be finite")
    dt = 1.0 / fps
    k_fast = 1.0 - math.exp(-dt / fast_tau_s)
    k_up, k_down = 1.0 - math.exp(-dt / slow_tau_up_s), 1.0 - math.exp(-dt / slow_tau_down_s)
    fast = slow = float(level[0] if initial is None else initial)
    out = np.empty_like(level)
    for n, target in enumerate(level):
        fast += (target - fast) * k_fast
        slow += (target - slow) * (k_up if target > slow else k_down)
        out[n] = fast_fraction * fast + (1.0 - fast_fraction) * slow
    return out


# ----------------------------------------------------------------------------------------------------
# 3. The blend of styles

@dataclass(frozen=True)
class ScheduleStyle:
    """One breath style the schedule can blend.

    Attributes
    ----------
    name : str
    level : float
        The exertion level it stands for (0 rest, 1 walk, 2 run).
    period_s : float [s]
        One breath (60 / rate).
    tidal_volume_l : float [L]
        Its measured tidal volume (``metrics.json``, or the clip's lung-volume range); nan if unknown.
    """

    name: str
    level: float
    period_s: float
    tidal_volume_l: float = float("nan")

    @property
    def rate_bpm(self) -> float:
        """Breaths per minute."""
        return 60.0 / self.period_s

    @classmethod
    def from_clip(cls, clip, level: float, name: str | None = None) -> "ScheduleStyle":
        """The style of a ``skinning.clip.BreathClip``: its period, the range of its lung volume, its name.

        Parameters
        ----------
        clip : skinning.clip.BreathClip
        level : float
        name : str or None
            None: the clip's style name (``meta["style"]["name"]``), else ``"style"``.
        """
        if name is None:
            style = getattr(clip, "meta", {}).get("style", {})
            name = style.get("name", "style") if isinstance(style, dict) else "style"
        lung = getattr(clip, "lung_volume_l", None)
        volume = float(np.ptp(lung)) if lung is not None and np.size(lung) else float("nan")
        return cls(name=str(name), level=float(level), period_s=float(clip.period_s), tidal_volume_l=volume)


def _as_styles(styles: Sequence[Any]) -> tuple[ScheduleStyle, ...]:
    out = []
    for k, s in enumerate(styles):
        if isinstance(s, ScheduleStyle):
            out.append(s)
            continue
        values = tuple(s)
        if not 2 <= len(values) <= 4:
            raise ValueError(f"style {k} must be (level, period_s[, tidal_volume_l[, name]]), got {s!r}")
        level, period = float(values[0]), float(values[1])
        volume = float(values[2]) if len(values) > 2 and values[2] is not None else float("nan")
        name = str(values[3]) if len(values) > 3 else f"style_{k}"
        out.append(ScheduleStyle(name=name, level=level, period_s=period, tidal_volume_l=volume))
    if not out:
        raise ValueError("schedule needs at least one style")
    for s in out:
        if not (math.isfinite(s.period_s) and s.period_s > 0):
            raise ValueError(f"style {s.name}: period_s must be > 0, got {s.period_s}")
        if not math.isfinite(s.level):
            raise ValueError(f"style {s.name}: level must be finite, got {s.level}")
    levels = sorted(s.level for s in out)
    if any(b <= a for a, b in zip(levels, levels[1:])):
        raise ValueError(f"style levels must differ, got {levels}")
    return tuple(out)


@dataclass(frozen=True)
class BreathSchedule:
    """Per output frame: which breath styles play, at what phase and weight.

    T frames, S styles (in the order given to :func:`schedule`).

    Attributes
    ----------
    fps : float [frames/s]
    times : (T,) float64 [s]
        ``k / fps``.
    levels : (T,) float64
        Exertion level (:func:`activity`; the demand itself when none was given).
    demand : (T,) float64
        Ventilatory demand in level units (:func:`ventilation_demand`).
    weights : (T, S) float64
        Blend weights, in [0, 1], each row summing to 1.
    phases : (T, S) float64
        Each style's breath phase, in [0, 1), 0 = start of inhale (a tidal clip's frame 0).
    rate_bpm : (T,) float64 [1/min]
        Blended breath rate, ``sum_i w_i 60 / period_i``.
    tidal_volume_l : (T,) float64 [L]
        Approximate tidal volume, ``sum_i w_i V_i`` (nan where a weighted style's volume is unknown).
    style_names : tuple of str, length S
    style_levels, style_periods_s, style_tidal_volumes_l : (S,) float64
    shared_phase : bool
        True: every style follows one phase at the blended rate; False: each its own period.
    """

    fps: float
    times: np.ndarray
    levels: np.ndarray
    demand: np.ndarray
    weights: np.ndarray
    phases: np.ndarray
    rate_bpm: np.ndarray
    tidal_volume_l: np.ndarray
    style_names: tuple[str, ...]
    style_levels: np.ndarray
    style_periods_s: np.ndarray
    style_tidal_volumes_l: np.ndarray
    shared_phase: bool = True

    @property
    def frame_count(self) -> int:
        return int(self.times.shape[0])

    @property
    def style_count(self) -> int:
        return len(self.style_names)

    def to_json(self) -> dict[str, Any]:
        """The schedule as a JSON-ready dict, for ``breath_schedule.json``.

        Keys: ``format``, ``fps``, ``frame_count``, ``phase_mode`` (``per_style`` or ``shared``),
        ``styles`` (name, level, period_s, rate_bpm, tidal_volume_l per style), and ``frames``: per
        frame ``time_s``, ``level``, ``demand``, ``rate_bpm``, ``tidal_volume_l``, ``dominant`` (the
        style of largest weight) and ``styles``, a list of ``{"style", "phase", "weight"}`` for every
        style. An engine plays each style's clip (or texture) at ``phase`` with ``weight``. Unknown
        tidal volumes are null.
        """
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        styles = [{"name": n, "level": float(lv), "period_s": float(p), "rate_bpm": 60.0 / float(p),
                   "tidal_volume_l": num(float(v))}
                  for n, lv, p, v in zip(self.style_names, self.style_levels, self.style_periods_s,
                                         self.style_tidal_volumes_l)]
        frames = []
        for k in range(self.frame_count):
            w, ph = self.weights[k], self.phases[k]
            frames.append({
                "time_s": float(self.times[k]), "level": float(self.levels[k]), "demand": float(self.demand[k]),
                "rate_bpm": float(self.rate_bpm[k]), "tidal_volume_l": num(float(self.tidal_volume_l[k])),
                "dominant": self.style_names[int(np.argmax(w))],
                "styles": [{"style": n, "phase": float(ph[i]), "weight": float(w[i])}
                           for i, n in enumerate(self.style_names)],
            })
        return {"format": SCHEDULE_FORMAT, "fps": float(self.fps), "frame_count": self.frame_count,
                "phase_mode": "shared" if self.shared_phase else "per_style", "styles": styles, "frames": frames}


def style_weights(demand: np.ndarray, levels: Sequence[float]) -> np.ndarray:
    """Blend weights over styles at ``levels``, piecewise linear in the demand.

    Between two neighbouring levels the weights of those two styles fall and rise linearly; below the
    lowest (above the highest) level that style alone has weight 1.

    Parameters
    ----------
    demand : (T,) float
    levels : (S,) float, all different (any order)

    Returns
    -------
    (T, S) float64
        In [0, 1], rows summing to 1.
    """
    demand = np.asarray(demand, dtype=np.float64).reshape(-1)
    levels = np.asarray(levels, dtype=np.float64).reshape(-1)
    order = np.argsort(levels)
    out = np.zeros((demand.shape[0], levels.shape[0]))
    for rank, s in enumerate(order):
        unit = np.zeros(levels.shape[0])
        unit[rank] = 1.0
        out[:, s] = np.interp(demand, levels[order], unit)  # a hat function over the sorted levels
    return out


def schedule(demand: np.ndarray, styles: Sequence[Any], fps: float, *, levels: np.ndarray | None = None,
             shared_phase: bool = True, start_phase: float = 0.0) -> BreathSchedule:
    """The blend of breath styles and their phases for every output frame.

    Parameters
    ----------
    demand : (T,) float
        Ventilatory demand per frame (:func:`ventilation_demand`), in level units.
    styles : sequence of ScheduleStyle or tuples
        The available styles (e.g. the rest, walk and run clips): :class:`ScheduleStyle`, or
        ``(level, period_s)``, ``(level, period_s, tidal_volume_l)`` or
        ``(level, period_s, tidal_volume_l, name)``. Levels must differ.
    fps : float [frames/s]
    levels : (T,) float or None
        The exertion level to record alongside (:func:`activity`); None: the demand.
    shared_phase : bool
        False: style i's phase is ``start_phase + k dt / period_i`` (mod 1), advancing by
        exactly dt / period_i every frame whatever the weights. True (default): every style follows one phase
        that advances by ``dt * rate_bpm / 60`` (the blended rate of the frame), so blended styles
        inhale together; it too never jumps.
    start_phase : float
        Phase at frame 0.

    Returns
    -------
    BreathSchedule
    """
    demand = np.asarray(demand, dtype=np.float64).reshape(-1)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if not np.all(np.isfinite(demand)):
        raise ValueError("demand must be finite")
    entries = _as_styles(styles)
    count = demand.shape[0]
    style_levels = np.array([s.level for s in entries])
    periods = np.array([s.period_s for s in entries])
    volumes = np.array([s.tidal_volume_l for s in entries])
    dt = 1.0 / fps
    weights = style_weights(demand, style_levels)
    rate = weights @ (60.0 / periods)
    frames = np.arange(count, dtype=np.float64)
    if shared_phase:
        advance = np.concatenate([[0.0], np.cumsum(rate[:-1] / 60.0 * dt)])
        phase = np.mod(start_phase + advance, 1.0)
        phases = np.repeat(phase[:, None], len(entries), axis=1)
    else:
        phases = np.mod(start_phase + frames[:, None] * (dt / periods)[None, :], 1.0)
    phases = np.where(phases >= 1.0, 0.0, phases)  # mod can round up to exactly 1.0
    # unknown volumes count only where their style has weight
    known = np.where(np.isfinite(volumes), volumes, 0.0)
    tidal = weights @ known
    unknown = (weights[:, ~np.isfinite(volumes)] > 0).any(axis=1)
    tidal = np.where(unknown, np.nan, tidal)
    level_values = demand.copy() if levels is None else np.asarray(levels, dtype=np.float64).reshape(-1)
    if level_values.shape != demand.shape:
        raise ValueError(f"levels must have the demand's shape {demand.shape}, got {level_values.shape}")
    return BreathSchedule(fps=float(fps), times=frames * dt, levels=level_values, demand=demand, weights=weights,
                          phases=phases, rate_bpm=rate, tidal_volume_l=tidal,
                          style_names=tuple(s.name for s in entries), style_levels=style_levels,
                          style_periods_s=periods, style_tidal_volumes_l=volumes, shared_phase=bool(shared_phase))


def clip_weights_at_phase(clip_weights: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """A looping clip's blend-shape weights at breath phases (linear interpolation, wrapping).

    ``characters.breathing.fixed_style_weights`` at a given phase instead of a time: phase p falls at
    frame position ``p F`` of the F-frame loop, between frames ``floor(p F)`` and the next (frame F is
    frame 0).

    Parameters
    ----------
    clip_weights : (F, K) float
    phase : (T,) float
        Any real; taken mod 1.

    Returns
    -------
    (T, K) float64
    """
    clip_weights = np.asarray(clip_weights, dtype=np.float64)
    frames = clip_weights.shape[0]
    position = np.mod(np.asarray(phase, dtype=np.float64).reshape(-1), 1.0) * frames
    k0 = np.floor(position).astype(np.int64) % frames
    k1 = (k0 + 1) % frames
    fraction = (position - np.floor(position))[:, None]
    return clip_weights[k0] * (1.0 - fraction) + clip_weights[k1] * fraction


def blended_weights(clips: Sequence[Any], breath: BreathSchedule) -> np.ndarray:
    """Every style's clip weights at its phase, times its blend weight, side by side.

    Parameters
    ----------
    clips : sequence of BreathClip-like, one per style of the schedule, in its order
        Each with ``weights`` (F_i, K_i) and ``period_s``. (The period is the schedule's; a clip whose
        period differs from its style's is refused.)
    breath : BreathSchedule

    Returns
    -------
    (T, sum K_i) float64
        Columns ``[clip 0's K_0 shapes, clip 1's K_1 shapes, ...]``: the character carries the union of
        the clips' blend shapes (see :func:`blended_shape_names`).
    """
    if len(clips) != breath.style_count:
        raise ValueError(f"need one clip per style ({breath.style_count}), got {len(clips)}")
    columns = []
    for i, clip in enumerate(clips):
        period = float(clip.period_s)
        if not breath.shared_phase and not math.isclose(period, float(breath.style_periods_s[i]), rel_tol=1e-6):
            raise ValueError(f"clip {i} lasts {period} s but style {breath.style_names[i]} "
                             f"{breath.style_periods_s[i]} s")
        sampled = clip_weights_at_phase(clip.weights, breath.phases[:, i])
        columns.append(sampled * breath.weights[:, i:i + 1])
    return np.concatenate(columns, axis=1) if columns else np.zeros((breath.frame_count, 0))


def blended_shape_names(clips: Sequence[Any], breath: BreathSchedule) -> tuple[str, ...]:
    """Names of :func:`blended_weights`' columns: ``<style>_breath_<k>``."""
    return tuple(f"{name}_breath_{k:02d}" for name, clip in zip(breath.style_names, clips)
                 for k in range(np.asarray(clip.weights).shape[1]))


def breath_schedule(motion: Motion, fps: float, styles: Sequence[Any], *, shared_phase: bool = True,
                    initial: float | None = None) -> BreathSchedule:
    """:func:`activity`, :func:`ventilation_demand` and :func:`schedule` in one call.

    Parameters
    ----------
    motion : Motion
    fps : float [frames/s]
    styles : as in :func:`schedule`
    shared_phase : bool
    initial : float or None
        As in :func:`ventilation_demand`.

    Returns
    -------
    BreathSchedule
    """
    level = activity(motion, fps)
    return schedule(ventilation_demand(level, fps, initial=initial), styles, fps, levels=level,
                    shared_phase=shared_phase)
