"""Breath control (paper Sec. 7): per muscle channel an on/off activation a(t) and a contraction ratio r(t).

A breath style is the paper's Table 3 row plus the timing the table leaves implicit (inhale:exhale
ratio). Channels are fixed: the diaphragm (step function by default), the outer and inner intercostals
(out-of-phase sines), and the rectus (active during exhale only, forced-exhale style). Every element of
the model listens to one channel or to none (passive).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numba import njit

from tidal.core import validate as v
from tidal.core.errors import InputError
from tidal.core.kernel_cache import drop_stale_kernels

drop_stale_kernels(__name__)   # numba's cache misses edits to other files (core.kernel_cache)

CHANNEL_DIAPHRAGM = 0
CHANNEL_OUTER_INTERCOSTAL = 1
CHANNEL_INNER_INTERCOSTAL = 2
CHANNEL_RECTUS = 3
CHANNEL_COUNT = 4
CHANNEL_NAMES = ("diaphragm", "outer_intercostals", "inner_intercostals", "rectus")
PASSIVE = -1  #: channel index of an element that is never activated

R_MIN_OPEN, R_MAX = 0.0, 1.5  #: allowed contraction ratios: r in (0, 1.5]
WAVEFORMS = ("step", "sine")
#: A style's name names its output folder (``out/<name>``), and a file name is at most 255 bytes.
MAX_NAME_CHARS = 200


@dataclass(frozen=True)
class BreathStyle:
    """One breathing style. Contraction ratios r are fractions of an element's rest length.

    Attributes
    ----------
    name, description : str
        The style's name and a line about it.
    rate_bpm : float [1/min]
        Breaths per minute.
    inhale_exhale_ratio : float
        Inhale duration / exhale duration.
    diaphragm_waveform, intercostal_waveform : str
        One of ``WAVEFORMS`` (``step`` or ``sine``).
    diaphragm_r : float
        Contraction ratio while the diaphragm is on.
    intercostal_r_mean, intercostal_r_amplitude : float
        The outer intercostals swing r_mean + amplitude (start of inhale) to r_mean - amplitude (end of
        inhale), the inner ones the opposite way.
    rectus_r : float or None
        Contraction ratio of the rectus while exhaling; None when the rectus stays off.
    """

    name: str
    description: str
    rate_bpm: float
    inhale_exhale_ratio: float
    diaphragm_waveform: str
    diaphragm_r: float
    intercostal_waveform: str
    intercostal_r_mean: float
    intercostal_r_amplitude: float
    rectus_r: float | None = None

    @property
    def period_s(self) -> float:
        """Duration of one breath [s]."""
        return 60.0 / self.rate_bpm

    @property
    def inhale_fraction(self) -> float:
        """Fraction of a breath spent inhaling."""
        return self.inhale_exhale_ratio / (1.0 + self.inhale_exhale_ratio)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], default_name: str = "custom") -> "BreathStyle":
        """Validate a parsed style TOML.

        Parameters
        ----------
        data : mapping
            The style table.
        default_name : str
            The name when ``data`` has none.

        Returns
        -------
        BreathStyle

        Raises
        ------
        InputError
            Naming the field, the rule and the value.
        """
        v.no_unknown_keys(data, "", {"name", "description", "rate_bpm", "inhale_exhale_ratio",
                                     "diaphragm", "intercostals", "rectus"})
        name = data.get("name", default_name)
        if not isinstance(name, str) or not name.strip():
            raise InputError("name", "be a non-empty string", name)
        if len(name) > MAX_NAME_CHARS or not name.isprintable():
            raise InputError("name", f"be at most {MAX_NAME_CHARS} printable characters (no tabs, newlines or "
                                     "control characters)", name[:MAX_NAME_CHARS] + ("..." if len(name) > MAX_NAME_CHARS
                                                                                    else ""))
        description = data.get("description", "")
        if not isinstance(description, str):
            raise InputError("description", "be a string", description)
        rate = v.number(data, "rate_bpm", "", lo=0.0, lo_open=True)
        if rate > 240:
            raise InputError("rate_bpm", "be at most 240 breaths per minute", rate)
        ie = v.number(data, "inhale_exhale_ratio", "", 2.0 / 3.0, lo=0.05, hi=20.0)

        dia = v.sub_table(data, "diaphragm", "")
        v.no_unknown_keys(dia, "diaphragm", {"waveform", "r"})
        dia_wave = v.choice(dia, "waveform", "diaphragm", WAVEFORMS, "step")
        dia_r = v.number(dia, "r", "diaphragm", lo=R_MIN_OPEN, hi=R_MAX, lo_open=True)

        ic = v.sub_table(data, "intercostals", "")
        v.no_unknown_keys(ic, "intercostals", {"waveform", "r_mean", "r_amplitude"})
        ic_wave = v.choice(ic, "waveform", "intercostals", WAVEFORMS, "sine")
        ic_mean = v.number(ic, "r_mean", "intercostals", lo=R_MIN_OPEN, hi=R_MAX, lo_open=True)
        ic_amp = v.number(ic, "r_amplitude", "intercostals", 0.0, lo=0.0)
        if ic_mean - ic_amp <= R_MIN_OPEN or ic_mean + ic_amp > R_MAX:
            raise InputError("intercostals.r_amplitude",
                                f"keep r_mean ± r_amplitude in (0, 1.5] (r_mean = {ic_mean:g})", ic_amp)

        rectus_r = None
        rec = v.sub_table(data, "rectus", "", required=False)
        v.no_unknown_keys(rec, "rectus", {"r"})
        if "r" in rec:
            rectus_r = v.number(rec, "r", "rectus", lo=R_MIN_OPEN, hi=R_MAX, lo_open=True)
        return cls(name=name.strip(), description=description, rate_bpm=rate, inhale_exhale_ratio=ie,
                   diaphragm_waveform=dia_wave, diaphragm_r=dia_r, intercostal_waveform=ic_wave,
                   intercostal_r_mean=ic_mean, intercostal_r_amplitude=ic_amp, rectus_r=rectus_r)

    def to_mapping(self) -> dict[str, Any]:
        """The style as a TOML-shaped dict (round-trips through from_mapping)."""
        out: dict[str, Any] = {
            "name": self.name, "description": self.description, "rate_bpm": self.rate_bpm,
            "inhale_exhale_ratio": self.inhale_exhale_ratio,
            "diaphragm": {"waveform": self.diaphragm_waveform, "r": self.diaphragm_r},
            "intercostals": {"waveform": self.intercostal_waveform, "r_mean": self.intercostal_r_mean,
                             "r_amplitude": self.intercostal_r_amplitude},
        }
        if self.rectus_r is not None:
            out["rectus"] = {"r": self.rectus_r}
        return out

    # ----------------------------------------------------------------------------------------
    def breath_phase(self, t: np.ndarray) -> np.ndarray:
        """Phase within the breath in [0, 1), 0 = start of inhale.

        Parameters
        ----------
        t : float or ndarray, any shape [s]

        Returns
        -------
        ndarray of float64, the shape of ``t``
        """
        return np.mod(np.asarray(t, dtype=np.float64) / self.period_s, 1.0)

    def inhale_depth(self, t: np.ndarray) -> np.ndarray:
        """Smooth 0 → 1 → 0 over one breath: 0 at start of inhale, 1 at end of inhale.

        The phase is warped so the inhale half of the cosine fills the inhale duration and the
        exhale half the exhale duration.

        Parameters
        ----------
        t : float or ndarray, any shape [s]

        Returns
        -------
        ndarray of float64, the shape of ``t``
        """
        return phase_depth(self.breath_phase(t), self.inhale_fraction)

    def signals_with_activation_dynamics(self, t: np.ndarray, rise_s: float, fall_s: float
                                         ) -> tuple[np.ndarray, np.ndarray]:
        """``signals`` with each channel's on/off command filtered by first-order activation dynamics.

        The style's a(t) is the neural command (a step for the diaphragm, Sec. 7); the muscle's
        activation follows it as da/dt = (u - a) / tau, with tau = rise_s while rising and fall_s while
        falling (Zajac 1989's excitation-contraction coupling, here slowed to include the gradual
        recruitment of motor units through an inspiration). Activation starts at 0.

        Parameters
        ----------
        t : (S,) float64 [s]
            Evenly spaced times from the start of the run.
        rise_s, fall_s : float [s]
            Time constants, >= 0 (0 = no filtering).

        Returns
        -------
        a, r : (S, CHANNEL_COUNT) float64
            Filtered activation and contraction ratio, as in :meth:`signals`.
        """
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        u, r = self.signals(t)
        if t.shape[0] < 2 or (rise_s <= 0 and fall_s <= 0):
            return u, r
        dt = float(t[1] - t[0])
        return first_order_activation(u, dt, rise_s, fall_s), r

    def signals(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Activation a and contraction ratio r for every channel at times t.

        Parameters
        ----------
        t : (S,) float64 [s]
            Any shape; flattened.

        Returns
        -------
        a : (S, CHANNEL_COUNT) float64
            In {0, 1} or [0, 1].
        r : (S, CHANNEL_COUNT) float64
            Contraction ratios, > 0.
        """
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        return channel_signals(self.breath_phase(t) < self.inhale_fraction, self.inhale_depth(t), self.diaphragm_r,
                               self.intercostal_r_mean, self.intercostal_r_amplitude, self.rectus_r,
                               diaphragm_waveform=self.diaphragm_waveform,
                               intercostal_waveform=self.intercostal_waveform)


def phase_depth(phase: np.ndarray, inhale_fraction: np.ndarray | float) -> np.ndarray:
    """Smooth 0 → 1 → 0 over a breath's phase in [0, 1): 1 at the end of the inhale. The phase is
    warped so the inhale half of the cosine fills the inhale (``inhale_fraction`` of the breath,
    a number or one per phase) and the exhale half the exhale."""
    fi = inhale_fraction
    phi = np.where(phase < fi, math.pi * phase / fi, math.pi + math.pi * (phase - fi) / (1.0 - fi))
    return 0.5 * (1.0 - np.cos(phi))


def channel_signals(inhaling: np.ndarray, depth: np.ndarray, diaphragm_r, intercostal_r_mean, intercostal_r_amplitude,
                    rectus_r=None, rectus_drive=1.0, *, diaphragm_waveform: str = "step",
                    intercostal_waveform: str = "sine",
                    diaphragm_activation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every channel's activation a and contraction ratio r from where each time is in its breath.

    Parameters
    ----------
    inhaling : (S,) bool
    depth : (S,) float64
        :func:`phase_depth` of each time's phase.
    diaphragm_r, intercostal_r_mean, intercostal_r_amplitude : float or (S,) float64
        The drives (as :class:`BreathStyle`'s), one for all times or one per time.
    rectus_r : float, (S,) float64 or None
        The rectus's ratio while exhaling; None: the rectus stays off.
    rectus_drive : float or (S,) float64
        Its activation while exhaling, in [0, 1].
    diaphragm_waveform, intercostal_waveform : str
        One of ``WAVEFORMS``.
    diaphragm_activation : (S,) float64 or None
        A step diaphragm's activation, in [0, 1], instead of ``inhaling`` (a score's shaped
        breaths: a gradual onset, a controlled release).

    Returns
    -------
    a, r : (S, CHANNEL_COUNT) float64
    """
    n = inhaling.shape[0]
    a = np.zeros((n, CHANNEL_COUNT))
    r = np.ones((n, CHANNEL_COUNT))
    if diaphragm_waveform == "step":
        a[:, CHANNEL_DIAPHRAGM] = inhaling if diaphragm_activation is None else diaphragm_activation
        r[:, CHANNEL_DIAPHRAGM] = diaphragm_r
    else:
        a[:, CHANNEL_DIAPHRAGM] = 1.0
        r[:, CHANNEL_DIAPHRAGM] = 1.0 - (1.0 - diaphragm_r) * depth

    if intercostal_waveform == "sine":
        swing = 1.0 - 2.0 * depth  # +1 at start of inhale, -1 at end of inhale
    else:
        swing = np.where(inhaling, -1.0, 1.0)
    a[:, CHANNEL_OUTER_INTERCOSTAL] = 1.0
    a[:, CHANNEL_INNER_INTERCOSTAL] = 1.0
    r[:, CHANNEL_OUTER_INTERCOSTAL] = intercostal_r_mean + intercostal_r_amplitude * swing
    r[:, CHANNEL_INNER_INTERCOSTAL] = intercostal_r_mean - intercostal_r_amplitude * swing

    if rectus_r is not None:
        a[:, CHANNEL_RECTUS] = np.where(inhaling, 0.0, rectus_drive)
        r[:, CHANNEL_RECTUS] = rectus_r
    return a, r


def first_order_activation(command: np.ndarray, dt: float, rise_s: float, fall_s: float,
                           state: np.ndarray | None = None) -> np.ndarray:
    """Filter commands through da/dt = (u - a) / tau, exactly for piecewise-constant u.

    tau = rise_s when u > a, fall_s otherwise; a starts at 0, or at ``state``.

    Parameters
    ----------
    command : (S, C) float64
        Commands u in [0, 1], one row per step.
    dt : float [s]
        Step between rows.
    rise_s, fall_s : float [s]
        Time constants (0 = follow the command at once).
    state : (C,) float64, optional
        The activations before the first row, replaced in place by those after the last, so a long
        run can be filtered block by block with the same bits as in one call.

    Returns
    -------
    (S, C) float64
        Activations.
    """
    k_rise = 1.0 - math.exp(-dt / rise_s) if rise_s > 0 else 1.0
    k_fall = 1.0 - math.exp(-dt / fall_s) if fall_s > 0 else 1.0
    command = np.ascontiguousarray(command, dtype=np.float64)
    return _filter(command, k_rise, k_fall, np.zeros(command.shape[1]) if state is None else state)


@njit(cache=True)
def _filter(command, k_rise, k_fall, state):
    out = np.empty_like(command)
    for c in range(command.shape[1]):
        a = state[c]
        for n in range(command.shape[0]):
            u = command[n, c]
            a += (u - a) * (k_rise if u > a else k_fall)
            out[n, c] = a
        state[c] = a
    return out
