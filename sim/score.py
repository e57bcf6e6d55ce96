"""A breath score: the torso's control, one breath at a time, for a shot that is not one loop.

A :class:`~tidal.sim.control.BreathStyle` repeats one breath forever. A :class:`BreathScore` lists
the breaths of a shot, each with its own duration, inhale fraction and drives (the same quantities a
style holds: the diaphragm's contraction ratio, the intercostals' mean and swing, the rectus during
the exhale), and holds: a breath may stop for a while at a point of its cycle (``hold_phase``, 0 the
start of the inhale, the inhale fraction its end, 1 the end of the exhale) and go on from there.

:meth:`BreathScore.signals` gives the activation a(t) and contraction ratio r(t) of every channel,
as :meth:`BreathStyle.signals` does for a style (the simulation takes either), with the same
waveforms: the diaphragm a step on while inhaling, the intercostals out-of-phase raised cosines.
A score of equal breaths of one style, back to back, gives that style's signals. The breath's
parameters change from one breath to the next, never inside one, so the phase is continuous; and
while a breath holds, its signals stay where they were (the muscles keep their contraction, so the
lungs keep their volume: a breath hold with the glottis open against no load, as the issue's hold
asks).

The rectus carries an activation amplitude besides its ratio (``rectus_drive`` in [0, 1]): a style
without it has 0, and a blend between a style with the rectus and one without scales its
activation, so each preset's level reproduces that preset exactly.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from tidal.core.errors import InputError

from .control import (
    CHANNEL_INNER_INTERCOSTAL,
    CHANNEL_OUTER_INTERCOSTAL,
    CHANNEL_RECTUS,
    R_MAX,
    R_MIN_OPEN,
    BreathStyle,
    channel_signals,
    phase_depth,
)

SCORE_FORMAT = "tidal.breath_score/1"
#: A controlled exhale (speech): the diaphragm's command drops to this fraction of the activation
#: its inhale reached, then falls linearly to 0 over the exhale; the intercostals return as
#: (1 - x) ** INTERCOSTAL_RELEASE_POWER (x: 0 -> 1 over the exhale) instead of along the cosine.
#: Calibrated on the torso for five phrases of 2-5 s after 0.6-s inhales: no inflow after a
#: phrase's first 0.15 s, and an outflow whose coefficient of variation is 0.20 against calm
#: breathing's 0.45 (a command held higher keeps the lungs inflating into the phrase, the soft
#: torso lagging the drive; the relaxed exhale's recoil gives 0.54).
RELEASE_FRACTION = 0.2
INTERCOSTAL_RELEASE_POWER = 1.6
#: A hold (the muscles' activation rises slowly, tau 3 s, and falls fast, 0.15 s, and the lungs lag
#: the drive): in the inhale the diaphragm's command is this fraction of the activation reached
#: (at full command the slow rise would go on inflating the lungs); in the exhale the intercostals
#: stand where the breath was HOLD_LAG_S [s] before and the diaphragm's command is the activation
#: left; after it the commands return to the breath's over HOLD_EASE_S [s]. Calibrated on the
#: torso (casual, 4-s holds): 0.2 % drift holding mid-inhale, 0.5-1.7 % late in the exhale, 1.0 %
#: at its end; early in a relaxed exhale (0.6 s in) 3.3 %, the diaphragm already let go.
HOLD_FRACTION = 0.5
HOLD_LAG_S = 0.4
HOLD_EASE_S = 0.6
#: what made a breath: the motion's activity, an event or a phrase of speech
KINDS = ("breath", "sigh", "gasp", "speech")


@dataclass(frozen=True)
class ScoreBreath:
    """One breath of a score.

    Attributes
    ----------
    start_s : float [s]
        When its inhale starts, from the start of the shot.
    duration_s : float [s]
        Inhale and exhale, holds excluded (> 0).
    inhale_fraction : float
        Of ``duration_s``, in (0, 1).
    diaphragm_r : float
        The diaphragm's contraction ratio while on, in (0, 1.5].
    intercostal_r_mean, intercostal_r_amplitude : float
        The intercostals' swing (as :class:`BreathStyle`'s); mean ± amplitude in (0, 1.5].
    rectus_r : float
        The rectus's ratio while it exhales actively, in (0, 1.5].
    rectus_drive : float
        Its activation during the exhale, in [0, 1] (0: off).
    hold_phase : float
        Where in the cycle a hold starts, in [0, 1] (the inhale's end is ``inhale_fraction``).
    hold_s : float [s]
        How long the breath stays there (0: no hold).
    kind : str
        One of ``KINDS``.
    demand : float
        The ventilation demand it was made for, in level units (0 rest, 1 walking, 2 running; a
        style's breath: 0).
    onset : float
        Of the inhale, in [0, 1): the diaphragm's activation rises linearly over this fraction of
        it (0: a step, the paper's and every style's). A deep breath's full drive switched on at
        once snaps the front of the gut outward (measured: 3 mm in one 60-Hz frame for a sigh).
    exhale_control : float
        In [0, 1]: 0 a relaxed exhale (the diaphragm off at once, the intercostals back along
        the cosine), 1 a controlled one (both let go linearly over the exhale, as in speech,
        where the inspiratory muscles brake the recoil for a steady flow), or between.
    """

    start_s: float
    duration_s: float
    inhale_fraction: float
    diaphragm_r: float
    intercostal_r_mean: float
    intercostal_r_amplitude: float
    rectus_r: float = 1.0
    rectus_drive: float = 0.0
    hold_phase: float = 1.0
    hold_s: float = 0.0
    kind: str = "breath"
    demand: float = 0.0
    onset: float = 0.0
    exhale_control: float = 0.0

    @property
    def end_s(self) -> float:
        """When the next breath starts [s]."""
        return self.start_s + self.duration_s + self.hold_s

    @property
    def rate_bpm(self) -> float:
        """The breath's rate were it repeated [1/min] (holds excluded)."""
        return 60.0 / self.duration_s

    @classmethod
    def of_style(cls, style: BreathStyle, start_s: float, kind: str = "breath") -> "ScoreBreath":
        """One breath of ``style``, starting at ``start_s``.

        Raises
        ------
        InputError
            ``style``'s waveforms are not the score's (a step diaphragm, sine intercostals).
        """
        if style.diaphragm_waveform != "step" or style.intercostal_waveform != "sine":
            raise InputError(f"style {style.name}", "have a step diaphragm and sine intercostals to be scored",
                             f"{style.diaphragm_waveform}, {style.intercostal_waveform}")
        return cls(start_s=float(start_s), duration_s=style.period_s, inhale_fraction=style.inhale_fraction,
                   diaphragm_r=style.diaphragm_r, intercostal_r_mean=style.intercostal_r_mean,
                   intercostal_r_amplitude=style.intercostal_r_amplitude,
                   rectus_r=1.0 if style.rectus_r is None else style.rectus_r,
                   rectus_drive=0.0 if style.rectus_r is None else 1.0, kind=kind)

    def to_mapping(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def blend_breaths(a: ScoreBreath, b: ScoreBreath, w: float) -> ScoreBreath:
    """The breath ``(1 - w) a + w b`` (``w`` in [0, 1]), parameter by parameter, at ``a``'s start.

    The rate is blended, not the period: a blend of 15 and 30 breaths/min halfway is 22.5/min. The
    rectus's ratio is taken from whichever breath uses the rectus (blending with an unused ratio of
    1 would weaken it twice, through its drive and through its ratio).
    """
    w = float(min(max(w, 0.0), 1.0))

    def mix(x: float, y: float) -> float:
        return (1.0 - w) * x + w * y

    rate = mix(a.rate_bpm, b.rate_bpm)
    if a.rectus_drive > 0.0 and b.rectus_drive > 0.0:
        rectus_r = mix(a.rectus_r, b.rectus_r)
    else:
        rectus_r = b.rectus_r if b.rectus_drive > 0.0 else a.rectus_r
    return ScoreBreath(start_s=a.start_s, duration_s=60.0 / rate, demand=mix(a.demand, b.demand),
                       onset=mix(a.onset, b.onset), exhale_control=mix(a.exhale_control, b.exhale_control),
                       inhale_fraction=mix(a.inhale_fraction, b.inhale_fraction),
                       diaphragm_r=mix(a.diaphragm_r, b.diaphragm_r),
                       intercostal_r_mean=mix(a.intercostal_r_mean, b.intercostal_r_mean),
                       intercostal_r_amplitude=mix(a.intercostal_r_amplitude, b.intercostal_r_amplitude),
                       rectus_r=rectus_r, rectus_drive=mix(a.rectus_drive, b.rectus_drive), kind=a.kind)


@dataclass(frozen=True)
class BreathScore:
    """The breaths of a shot, back to back from t = 0; checked when made.

    Attributes
    ----------
    breaths : tuple of ScoreBreath
        In time order, each starting where the one before ends (within 1 µs).
    name : str
        Names the score in the simulation's outputs (``meta.style.name``).
    """

    breaths: tuple[ScoreBreath, ...]
    name: str = "shot"

    def __post_init__(self) -> None:
        if not self.breaths:
            raise InputError("score", "hold at least one breath", 0)
        expected = 0.0
        for i, b in enumerate(self.breaths):
            where = f"score breath {i} at {b.start_s:.3f} s"
            values = (b.start_s, b.duration_s, b.inhale_fraction, b.diaphragm_r, b.intercostal_r_mean,
                      b.intercostal_r_amplitude, b.rectus_r, b.rectus_drive, b.hold_phase, b.hold_s, b.demand,
                      b.onset, b.exhale_control)
            if not all(math.isfinite(x) for x in values):
                raise InputError(where, "have finite parameters", values)
            if abs(b.start_s - expected) > 1e-6:
                raise InputError(where, f"start where the breath before it ends ({expected:.6f} s)", b.start_s)
            if b.duration_s <= 0.0 or not 0.0 < b.inhale_fraction < 1.0:
                raise InputError(where, "last > 0 s and inhale for a fraction in (0, 1) of it",
                                 (b.duration_s, b.inhale_fraction))
            low = b.intercostal_r_mean - b.intercostal_r_amplitude
            high = b.intercostal_r_mean + b.intercostal_r_amplitude
            ratios = (b.diaphragm_r, b.rectus_r, low, high)
            if b.intercostal_r_amplitude < 0.0 or not all(R_MIN_OPEN < r <= R_MAX for r in ratios):
                raise InputError(where, f"keep its contraction ratios in ({R_MIN_OPEN:g}, {R_MAX:g}]", ratios)
            if not 0.0 <= b.rectus_drive <= 1.0 or not 0.0 <= b.hold_phase <= 1.0 or b.hold_s < 0.0:
                raise InputError(where, "have its rectus drive and hold phase in [0, 1] and a hold >= 0 s",
                                 (b.rectus_drive, b.hold_phase, b.hold_s))
            if not 0.0 <= b.onset < 1.0 or not 0.0 <= b.exhale_control <= 1.0:
                raise InputError(where, "have its onset in [0, 1) and its exhale control in [0, 1]",
                                 (b.onset, b.exhale_control))
            if b.kind not in KINDS:
                raise InputError(where, "be of a kind among " + ", ".join(KINDS), b.kind)
            expected = b.end_s

    @property
    def duration_s(self) -> float:
        """From the first inhale to the end of the last breath [s]."""
        return self.breaths[-1].end_s

    @property
    def period_s(self) -> float:
        """The first breath's duration [s]: the simulation's warm-up is whole breaths of it."""
        return self.breaths[0].duration_s

    @functools.cached_property
    def starts(self) -> np.ndarray:
        """(B,) float64 [s]: each breath's start."""
        return np.array([b.start_s for b in self.breaths])

    @functools.cached_property
    def _columns(self) -> dict[str, np.ndarray]:
        """Each breath parameter as a (B,) array (made once: the simulation asks for every block of steps)."""
        names = ("duration_s", "inhale_fraction", "diaphragm_r", "intercostal_r_mean", "intercostal_r_amplitude",
                 "rectus_r", "rectus_drive", "hold_phase", "hold_s", "onset", "exhale_control")
        return {n: np.array([getattr(b, n) for b in self.breaths]) for n in names}

    def breath_index(self, t: np.ndarray) -> np.ndarray:
        """(S,) int64: the breath each time falls in (the last one after the score's end, the
        first before t = 0)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        return np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.breaths) - 1)

    def breath_phase(self, t: np.ndarray) -> np.ndarray:
        """(S,) float64 in [0, 1): each time's phase in its breath (0 = start of inhale), standing
        still through a hold. After the score's end the last breath repeats."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        return self._phase(t, self.breath_index(t))

    def _phase(self, t: np.ndarray, k: np.ndarray) -> np.ndarray:
        """:meth:`breath_phase` of times ``t`` in breaths ``k``."""
        return self._phase_and_holding(t, k)[0]

    def _phase_and_holding(self, t: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`breath_phase` of times ``t`` in breaths ``k``, whether each is in a hold, and the
        time since its breath's hold ended [s] (inf before it, or without one)."""
        duration, hold = self._columns["duration_s"][k], self._columns["hold_s"][k]
        local = t - self.starts[k]
        total = duration + hold
        local = np.maximum(np.where(local >= total, np.mod(local, total), local), 0.0)
        held_from = self._columns["hold_phase"][k] * duration
        holding = (hold > 0.0) & (local >= held_from) & (local < held_from + hold)
        after = np.where((hold > 0.0) & (local >= held_from + hold), local - held_from - hold, np.inf)
        active = np.where(local < held_from, local, np.where(local < held_from + hold, held_from, local - hold))
        return np.minimum(active / duration, np.nextafter(1.0, 0.0)), holding, after

    def signals(self, t: np.ndarray, activation_rise_s: float | None = None,
                activation_fall_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Activation a and contraction ratio r of every channel at times ``t``, as
        :meth:`BreathStyle.signals` gives them for a style.

        A breath with neither an ``onset``, an ``exhale_control`` nor a hold gives its style's
        signals bit for bit. With the muscles' activation time constants (the simulation's), the
        commands also allow for how slowly activation rises and how fast it falls:

        - a controlled exhale's diaphragm command starts at :data:`RELEASE_FRACTION` of the
          activation its inhale reached (``1 - exp(-T / rise)`` for an inhale of T on full
          command, an onset ramp counted half) and falls linearly to 0;
        - in a hold, the diaphragm's command is the activation there (in the inhale,
          :data:`HOLD_FRACTION` of it; the lungs lag the drive), and in the exhale the
          intercostals stand where the breath was :data:`HOLD_LAG_S` before; after the hold the
          commands return to the breath's over :data:`HOLD_EASE_S`, smoothly.

        Parameters
        ----------
        t : (S,) float64 [s]
            Any shape; flattened.
        activation_rise_s, activation_fall_s : float [s] or None
            The muscles' activation time constants; None: the commands above from full command,
            and holds that only stand the signals still.

        Returns
        -------
        a : (S, CHANNEL_COUNT) float64
            In [0, 1].
        r : (S, CHANNEL_COUNT) float64
            Contraction ratios, > 0.
        """
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        k = self.breath_index(t)
        c = {n: v[k] for n, v in self._columns.items()}
        p, holding, after = self._phase_and_holding(t, k)
        fi = c["inhale_fraction"]
        inhaling = p < fi
        dynamics = (activation_rise_s is not None and activation_rise_s > 0 and activation_fall_s is not None
                    and activation_fall_s > 0)
        shaped = (c["onset"] > 0.0) | (c["exhale_control"] > 0.0)
        if dynamics:
            shaped = shaped | (c["hold_s"] > 0.0)
        diaphragm = None
        depth = phase_depth(p, fi)
        if np.any(shaped):   # only a shaped breath's times change: a style's breaths stay bit for bit
            rise = activation_rise_s if dynamics else None
            command, shape = self._command(c, p, rise), self._depth(c, p)
            if dynamics:
                p_hold = c["hold_phase"]
                hold_command, hold_depth = self._command(c, p_hold, rise), self._depth(c, p_hold)
                in_inhale = p_hold < fi
                on_s = c["duration_s"] * np.minimum(p_hold, fi) * (1.0 - 0.5 * np.minimum(
                    c["onset"] * fi / np.maximum(np.minimum(p_hold, fi), 1e-300), 1.0))
                reached = 1.0 - np.exp(-on_s / activation_rise_s)
                since = c["duration_s"] * np.maximum(p_hold - fi, 0.0)
                left = (1.0 - c["exhale_control"]) * reached * np.exp(-since / activation_fall_s) + hold_command
                hold_command = np.where(in_inhale, HOLD_FRACTION * reached, np.where(p_hold < 1.0, left, hold_command))
                back = np.maximum(p_hold - HOLD_LAG_S / c["duration_s"], fi)
                hold_depth = np.where(in_inhale | (p_hold >= 1.0), hold_depth, self._depth(c, back))
                w = np.where(holding, 0.0, np.where(np.isfinite(after), np.clip(after / HOLD_EASE_S, 0.0, 1.0), 1.0))
                w = w * w * (3.0 - 2.0 * w)   # smoothstep: no kink where the hold ends or the ease does
                command = (1.0 - w) * hold_command + w * command
                shape = (1.0 - w) * hold_depth + w * shape
            diaphragm = np.where(shaped, command, inhaling.astype(np.float64))
            depth = np.where(shaped, shape, depth)
        a, r = channel_signals(inhaling, depth, c["diaphragm_r"], c["intercostal_r_mean"],
                               c["intercostal_r_amplitude"], c["rectus_r"], c["rectus_drive"],
                               diaphragm_activation=diaphragm)
        # The intercostals' ratios where a breath ends (its swing back at +1) and where the next one
        # starts differ when their drives do: the step is spread over the next inhale, fading as it
        # deepens, so the ratio (which no activation filter smooths) never jumps. Equal breaths
        # back to back add exactly 0.
        step_outer, step_inner = self._intercostal_steps
        fade = np.where(inhaling, 1.0 - depth, 0.0)
        r[:, CHANNEL_OUTER_INTERCOSTAL] += step_outer[k] * fade
        r[:, CHANNEL_INNER_INTERCOSTAL] += step_inner[k] * fade
        # The rectus's activation left from the exhale before decays through the inhale (its command
        # is off): its ratio stays the one it exhaled with, and changes where this breath's own
        # exhale starts (a ratio switched under a still-active muscle jerks the belly).
        r[:, CHANNEL_RECTUS] = np.where(inhaling, self._previous_rectus_r[k], r[:, CHANNEL_RECTUS])
        return a, r

    @functools.cached_property
    def _previous_rectus_r(self) -> np.ndarray:
        """(B,) the rectus's ratio in the breath before each breath (its own for the first)."""
        ratio = self._columns["rectus_r"]
        return np.r_[ratio[:1], ratio[:-1]]

    @functools.cached_property
    def _intercostal_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """(B,) each: the outer and inner intercostals' ratio at the end of the breath before each
        breath minus at its start (0 for the first)."""
        mean, amplitude = self._columns["intercostal_r_mean"], self._columns["intercostal_r_amplitude"]
        outer, inner = mean + amplitude, mean - amplitude
        return np.r_[0.0, outer[:-1] - outer[1:]], np.r_[0.0, inner[:-1] - inner[1:]]

    @staticmethod
    def _command(c: Mapping[str, np.ndarray], p: np.ndarray, rise_s: float | None) -> np.ndarray:
        """The diaphragm's command at phases ``p`` of breaths with parameters ``c``: its onset ramp
        while inhaling (1 without one), then 0, or a controlled exhale's linear release."""
        fi, onset, control = c["inhale_fraction"], c["onset"], c["exhale_control"]
        inhaling = p < fi
        inhaled = np.where(inhaling, p / fi, 1.0)                        # 0 -> 1 over the inhale
        exhaled = np.where(inhaling, 0.0, (p - fi) / (1.0 - fi))         # 0 -> 1 over the exhale
        rising = np.where(onset > 0.0, np.minimum(inhaled / np.maximum(onset, 1e-300), 1.0), 1.0)
        reached = 1.0
        if rise_s is not None:
            reached = 1.0 - np.exp(-c["duration_s"] * fi * (1.0 - 0.5 * onset) / rise_s)
        return np.where(inhaling, rising, control * RELEASE_FRACTION * reached * (1.0 - exhaled))

    @staticmethod
    def _depth(c: Mapping[str, np.ndarray], p: np.ndarray) -> np.ndarray:
        """The intercostals' swing (0 -> 1 -> 0, :func:`phase_depth`) at phases ``p``: along the
        cosine, or in a controlled exhale as ``(1 - x) ** INTERCOSTAL_RELEASE_POWER``."""
        fi, control = c["inhale_fraction"], c["exhale_control"]
        depth = phase_depth(p, fi)
        exhaled = np.where(p < fi, 0.0, (p - fi) / (1.0 - fi))
        controlled = (1.0 - control) * depth + control * (1.0 - exhaled) ** INTERCOSTAL_RELEASE_POWER
        return np.where((p < fi) | (control == 0.0), depth, controlled)

    def to_mapping(self) -> dict[str, Any]:
        """The score as JSON values (``breath_score.json``)."""
        return {"format": SCORE_FORMAT, "name": self.name, "duration_s": self.duration_s,
                "breaths": [b.to_mapping() for b in self.breaths]}

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], field: str = "score") -> "BreathScore":
        """Read :meth:`to_mapping`'s values back, checked.

        Raises
        ------
        InputError
            Not a score of this format, a breath with unknown or missing fields, or values the
            checks above refuse.
        """
        if not isinstance(data, Mapping) or data.get("format") != SCORE_FORMAT:
            raise InputError(field, f"be a {SCORE_FORMAT} object", data.get("format") if isinstance(data, Mapping)
                             else type(data).__name__)
        rows = data.get("breaths")
        if not isinstance(rows, list):
            raise InputError(f"{field}.breaths", "be a list", type(rows).__name__)
        known = set(ScoreBreath.__dataclass_fields__)
        breaths = []
        for i, row in enumerate(rows):
            if not isinstance(row, Mapping) or set(row) != known:
                raise InputError(f"{field}.breaths[{i}]", "hold exactly the fields " + ", ".join(sorted(known)),
                                 sorted(row) if isinstance(row, Mapping) else row)
            try:
                breaths.append(ScoreBreath(**{n: (str(row[n]) if n == "kind" else float(row[n])) for n in known}))
            except (TypeError, ValueError):
                raise InputError(f"{field}.breaths[{i}]", "hold numbers (and a kind)", dict(row)) from None
        return cls(breaths=tuple(breaths), name=str(data.get("name", "shot")))


def score_of_style(style: BreathStyle, seconds: float) -> BreathScore:
    """``style`` repeated over at least ``seconds`` [s], in whole breaths."""
    count = max(1, math.ceil(seconds / style.period_s - 1e-9))
    return BreathScore(breaths=tuple(ScoreBreath.of_style(style, k * style.period_s) for k in range(count)),
                       name=style.name)


def with_lead_in(score: BreathScore, lead_s: float) -> BreathScore:
    """``score`` after ``lead_s`` [s] of its first breath repeated (the simulation's warm-up, in
    whole breaths of the first breath: ``lead_s`` is rounded up to them)."""
    first = score.breaths[0]
    count = math.ceil(lead_s / first.duration_s - 1e-9) if lead_s > 0 else 0
    lead = [ScoreBreath(**{**first.to_mapping(), "hold_s": 0.0, "hold_phase": 1.0, "kind": "breath"})] * count
    return BreathScore(breaths=concatenate([*lead, *score.breaths]), name=score.name)


def concatenate(breaths: Sequence[ScoreBreath]) -> tuple[ScoreBreath, ...]:
    """``breaths`` laid back to back from t = 0 (each one's ``start_s`` set to where the one before
    it ends)."""
    out, t = [], 0.0
    for b in breaths:
        moved = ScoreBreath(**{**b.to_mapping(), "start_s": t})
        out.append(moved)
        t = moved.end_s
    return tuple(out)


def drive_from_mapping(data: Mapping[str, Any], field: str = "style") -> "BreathStyle | BreathScore":
    """What a recording, skin or clip was driven by (their ``meta.style``): a score's mapping (its
    ``format`` is :data:`SCORE_FORMAT`) read back as a :class:`BreathScore`, anything else as a
    :class:`BreathStyle`."""
    if isinstance(data, Mapping) and data.get("format") == SCORE_FORMAT:
        return BreathScore.from_mapping(data, field)
    return BreathStyle.from_mapping(data)


def score_digest(score: BreathScore) -> str:
    """A SHA-256 of the score's JSON (hex): the same breaths give the same digest."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(score.to_mapping(), sort_keys=True).encode()).hexdigest()
