"""The shot's breath score, made from the motion's activity, a list of events and the dialogue.

Three sources, in this order, each shaping the breaths the one before laid down:

1. **Activity.** The ventilation demand of :mod:`tidal.characters.schedule` (the motion's exertion
   level with its phase-1 and phase-2 lag and slower recovery), read at each breath's start. A
   breath's parameters are interpolated in the demand between the presets of the levels
   (``casual`` 0, ``walk`` 1, ``run`` 2: :data:`~tidal.characters.schedule.AUTO_STYLES`), rate
   interpolated, not period; at a preset's level the breath is that preset's. The rate changes
   breath by breath, never inside one, so the phase is continuous.
2. **Events** (``--events FILE.toml``, a list of ``[[event]]`` tables, each with ``kind`` and
   ``time_s``; :func:`read_events`):

   - ``hold`` (``duration_s``): the breath stops where it is at ``time_s``, holding the volume it
     reached, and goes on after ``duration_s``;
   - ``exhale_hold`` (``duration_s``): the breath under way at ``time_s`` exhales to its end and
     waits there ``duration_s`` before the next inhale;
   - ``sigh``: the next breath to start is a sigh. A sigh holds 2 to 5 times a normal breath's
     volume, its inspiration often in two parts, a normal breath with a larger one on top, and is
     often followed by a pause (Li & Yackle, "Sighing", Curr. Biol. 27:R88-R89, 2017); its mean
     inspiratory and expiratory flows are larger and it spends a larger fraction of its cycle
     inspiring than the breaths before it (Perez-Padilla et al., "Sighs during sleep in adult
     humans", Sleep 6:234-243, 1983). Here: :data:`SIGH_DEPTH` times the deeper drive,
     :data:`SIGH_INHALE_FACTOR` the inhale time and :data:`SIGH_EXHALE_FACTOR` the exhale;
   - ``gasp``: the next breath inhales fast and deep (:data:`GASP_INHALE_S`, :data:`GASP_DEPTH`),
     then exhales as the breaths around it;
   - ``keys`` (``end_s``, and ``rate_bpm`` and/or ``depth``): between ``time_s`` and ``end_s`` the
     breaths take that rate and scale their drive by ``depth`` (1: as the activity asks).
3. **Dialogue** (``--speech FILE.srt``; SubRip cues, :func:`read_speech`): speech breathing. Each
   phrase (a cue) is spoken on one exhale, from the cue's start to the next inhale; the inhale
   before it is quick, at most :data:`SPEECH_MAX_INHALE_S` and :data:`SPEECH_INHALE_SHARE` of its
   breath, within the gap before the cue (a breath that would reach into it waits at its exhale's
   end), and deeper before longer phrases (the volume inspired before an utterance grows with the length of
   the breath group: Winkworth et al., "Breathing patterns during spontaneous speech", J. Speech
   Hear. Res. 38:124-144, 1995; the inspiration's duration too: Whalen & Kinsella-Shaw, Phonetica
   54:138-152, 1997). In speech the inspiration is shorter and faster than at rest and the
   expiration longer, at a much lower flow (Conrad & Schönle, "Speech and respiration", Arch.
   Psychiatr. Nervenkr. 226:251-268, 1979); speech uses the middle of the vital capacity (Hixon,
   Goldman & Mead, "Kinematics of the chest wall during speech production", J. Speech Hear. Res.
   16:78-115, 1973). Inhales fall only in gaps between cues; after the last cue the activity's
   breathing comes back.

The depths and durations here are a first calibration, checked on the simulated torso: a sigh
holds 2.8 times the breaths before it (``tests/test_score.py``).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.core.toml import load_toml
from tidal.sim.control import BreathStyle
from tidal.sim.score import BreathScore, ScoreBreath, blend_breaths, concatenate

EVENT_KINDS = ("hold", "exhale_hold", "sigh", "gasp", "keys")
#: a sigh's drive: its contraction deficits (1 - r) this many times the breath's it replaces
SIGH_DEPTH = 2.5
SIGH_INHALE_FACTOR = 1.6     #: a sigh's inhale lasts this many times the breath's
SIGH_EXHALE_FACTOR = 2.0     #: and its exhale (the long exhale, the pause after it)
GASP_INHALE_S = 0.35         #: [s] a gasp's inhale
GASP_DEPTH = 2.0             #: its contraction deficits, times the breath's
#: [s] the longest quick inhale before a phrase (the issue's bound; speech inhales are a fraction of a second)
SPEECH_MAX_INHALE_S = 0.6
SPEECH_MIN_INHALE_S = 0.2    #: [s] the shortest: a gap shorter than this takes no breath
#: a speech breath's inhale is at most this fraction of its cycle (quick inhales, long exhales)
SPEECH_INHALE_SHARE = 0.2
SPEECH_GAP_S = 2.0           #: [s] a pause up to this long between phrases is spent exhaling, not breathing
SPEECH_MIN_EXHALE_S = 0.8    #: [s] the shortest exhale of a breath squeezed in before a phrase
#: a phrase's exhale is controlled: the inspiratory muscles let go linearly through it (``ScoreBreath.exhale_control``)
SPEECH_EXHALE_CONTROL = 1.0
#: a sigh's or gasp's diaphragm comes on over this fraction of its inhale (``ScoreBreath.onset``), not at once
DEEP_ONSET = 0.8
#: a phrase's inhale depth (deficits times casual's) for a phrase of this length [s], linear between
SPEECH_DEPTH_POINTS = ((1.0, 0.8), (5.0, 1.6))
#: the deepest drive a deficit may reach: ratios stay above this (the torso's checked range)
MIN_RATIO = 0.3
#: at most this many events and cues each (a file of a shot, not a generated stress test)
MAX_EVENTS = 10_000


@dataclass(frozen=True)
class Event:
    """One event of an events file: ``kind``, ``time_s`` [s]; ``duration_s`` for holds; ``end_s``,
    ``rate_bpm`` and ``depth`` for keys (None where the kind has none)."""

    kind: str
    time_s: float
    duration_s: float | None = None
    end_s: float | None = None
    rate_bpm: float | None = None
    depth: float | None = None


@dataclass(frozen=True)
class Cue:
    """One SubRip cue: its number, start and end [s] and text."""

    index: int
    start_s: float
    end_s: float
    text: str


def read_events(path: str | Path, shot_s: float, field: str = "events") -> tuple[Event, ...]:
    """The events of a TOML file of ``[[event]]`` tables, checked against a shot of ``shot_s`` [s].

    Raises
    ------
    InputError
        Naming the event (``events event[3] (sigh at 12 s)``): an unknown kind or key, a time that
        is negative, past the shot's end or before the event above it, a hold without a positive
        duration, holds that overlap, keys without an end after their start or without a rate or
        depth, or values out of range.
    """
    data = load_toml(path, field=field)
    val.no_unknown_keys(data, "", {"event"})
    rows = data.get("event", [])
    if not isinstance(rows, list) or not all(isinstance(r, Mapping) for r in rows):
        raise InputError(f"{field}.event", "be a list of [[event]] tables", type(rows).__name__)
    if len(rows) > MAX_EVENTS:
        raise InputError(f"{field}.event", f"hold at most {MAX_EVENTS} events", len(rows))
    events, before, held_until = [], -math.inf, -math.inf
    for i, row in enumerate(rows):
        kind = row.get("kind")
        where = f"{field} event[{i}]" + (f" ({kind} at {row.get('time_s')} s)" if isinstance(kind, str) else "")
        if kind not in EVENT_KINDS:
            raise InputError(where, "have a kind among " + ", ".join(EVENT_KINDS), kind)
        allowed = {"kind", "time_s"} | {"hold": {"duration_s"}, "exhale_hold": {"duration_s"},
                                         "keys": {"end_s", "rate_bpm", "depth"}}.get(kind, set())
        unknown = sorted(set(row) - allowed)
        if unknown:
            raise InputError(where, "have only the keys " + ", ".join(sorted(allowed)), unknown[0])
        time_s = _time(row, "time_s", where, shot_s)
        if time_s < before:
            raise InputError(where, f"come at or after the event above it ({before:g} s)", time_s)
        before = time_s
        event = Event(kind=kind, time_s=time_s)
        if kind in ("hold", "exhale_hold"):
            duration = _number(row, "duration_s", where, lo=0.0, lo_open=True, hi=60.0)
            if time_s < held_until:
                raise InputError(where, f"start after the hold above it ends ({held_until:g} s)", time_s)
            held_until = time_s + duration
            event = Event(kind=kind, time_s=time_s, duration_s=duration)
        elif kind == "keys":
            end = _time(row, "end_s", where, shot_s)
            if end <= time_s:
                raise InputError(where, f"end after it starts ({time_s:g} s)", end)
            if "rate_bpm" not in row and "depth" not in row:
                raise InputError(where, "set rate_bpm, depth or both", "neither")
            rate = _number(row, "rate_bpm", where, lo=3.0, hi=60.0) if "rate_bpm" in row else None
            depth = _number(row, "depth", where, lo=0.0, lo_open=True, hi=3.0) if "depth" in row else None
            event = Event(kind=kind, time_s=time_s, end_s=end, rate_bpm=rate, depth=depth)
        events.append(event)
    return tuple(events)


_SRT_TIME = r"(\d{1,3}):([0-5]\d):([0-5]\d)[,.](\d{1,3})"
_SRT_TIMING = re.compile(rf"^\s*{_SRT_TIME}\s*-->\s*{_SRT_TIME}(?:\s.*)?$")


def read_speech(path: str | Path, shot_s: float, field: str = "speech") -> tuple[Cue, ...]:
    """The cues of a SubRip (``.srt``) file, checked against a shot of ``shot_s`` [s].

    Each cue: its number on a line, ``HH:MM:SS,mmm --> HH:MM:SS,mmm`` on the next, then its text,
    up to a blank line. A UTF-8 byte-order mark and CRLF line ends are accepted.

    Raises
    ------
    InputError
        Naming the cue (``speech cue 4 (00:00:12,000)``): a missing or malformed timing line, a
        cue ending before it starts, starting before the cue above it ends, or ending past the
        shot; an empty file.
    """
    from tidal.core.limits import MAX_CONFIG_BYTES

    source = Path(path)
    if not source.is_file():
        raise InputError(field, "be an existing .srt file", str(path))
    if source.stat().st_size > MAX_CONFIG_BYTES:
        raise InputError(field, f"be at most {MAX_CONFIG_BYTES} bytes", source.stat().st_size)
    try:
        text = source.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(field, f"be UTF-8 text (byte {err.start} is not)", str(path)) from None
    blocks = [b for b in re.split(r"\n\s*\n", text.replace("\r\n", "\n").replace("\r", "\n").strip()) if b.strip()]
    if not blocks:
        raise InputError(field, "hold at least one cue", str(path))
    if len(blocks) > MAX_EVENTS:
        raise InputError(field, f"hold at most {MAX_EVENTS} cues", len(blocks))
    cues, previous_end = [], 0.0
    for n, block in enumerate(blocks):
        lines = block.split("\n")
        number = lines[0].strip()
        where = f"{field} cue {number if number.isdigit() else n + 1}"
        timing = _SRT_TIMING.match(lines[1]) if len(lines) > 1 and number.isdigit() else None
        if timing is None:
            raise InputError(where, "be a number, then HH:MM:SS,mmm --> HH:MM:SS,mmm, then its text",
                             " / ".join(lines[:2]))
        g = timing.groups()
        start = int(g[0]) * 3600 + int(g[1]) * 60 + int(g[2]) + int(g[3].ljust(3, "0")) / 1000.0
        end = int(g[4]) * 3600 + int(g[5]) * 60 + int(g[6]) + int(g[7].ljust(3, "0")) / 1000.0
        where = f"{where} ({lines[1].split('-->')[0].strip()})"
        if end <= start:
            raise InputError(where, "end after it starts", lines[1].strip())
        if start < previous_end:
            raise InputError(where, f"start after the cue above it ends ({previous_end:.3f} s)", round(start, 3))
        if end > shot_s + 1e-9:
            raise InputError(where, f"end within the shot ({shot_s:.3f} s)", round(end, 3))
        cues.append(Cue(index=int(number), start_s=start, end_s=end, text=" ".join(lines[2:]).strip()))
        previous_end = end
    return tuple(cues)


def _number(row: Mapping[str, Any], key: str, where: str, **limits) -> float:
    if key not in row:
        raise InputError(where, f"have {key}", "nothing")
    return val.check_number(f"{where} {key}", row[key], **limits)


def _time(row: Mapping[str, Any], key: str, where: str, shot_s: float) -> float:
    value = _number(row, key, where, lo=0.0)
    if value > shot_s + 1e-9:
        raise InputError(f"{where} {key}", f"be within the shot ({shot_s:.3f} s)", value)
    return value


# ----------------------------------------------------------------------------------------------------
# The score


def _deepened(breath: ScoreBreath, depth: float) -> ScoreBreath:
    """``breath`` with its contraction deficits (1 - r of the diaphragm, the intercostals' swing,
    the rectus's) times ``depth``, the ratios kept above :data:`MIN_RATIO`."""
    def deeper(r: float) -> float:
        return max(MIN_RATIO, 1.0 - (1.0 - r) * depth)

    amplitude = breath.intercostal_r_amplitude * depth
    mean = breath.intercostal_r_mean
    amplitude = min(amplitude, mean - MIN_RATIO)
    return ScoreBreath(**{**breath.to_mapping(), "diaphragm_r": deeper(breath.diaphragm_r),
                          "intercostal_r_amplitude": amplitude,
                          "rectus_r": deeper(breath.rectus_r) if breath.rectus_drive > 0 else breath.rectus_r})


def _check_depth(breath: ScoreBreath, key: Event) -> None:
    """Refuse keys whose depth would drive the torso past the contraction ratios it was checked
    for (:data:`MIN_RATIO`): one line naming the event, its time and the deepest depth allowed there."""
    def limit(room: float, deficit: float) -> float:   # the depth at which deficit x depth = room
        return room / deficit if deficit > 0.0 else math.inf

    limits = [limit(1.0 - MIN_RATIO, 1.0 - breath.diaphragm_r),
              limit(breath.intercostal_r_mean - MIN_RATIO, breath.intercostal_r_amplitude)]
    if breath.rectus_drive > 0:
        limits.append(limit(1.0 - MIN_RATIO, 1.0 - breath.rectus_r))
    deepest = min(limits)
    if key.depth > deepest + 1e-9:
        raise InputError(f"events keys at {key.time_s:g} s depth",
                         f"keep the torso within the range it was checked for: at most {deepest:.2f} at "
                         f"{breath.start_s:.1f} s (contraction ratios >= {MIN_RATIO:g})", key.depth)


def _timed(breath: ScoreBreath, inhale_s: float, exhale_s: float, kind: str, **shape: float) -> ScoreBreath:
    """``breath`` with that inhale and exhale [s], made by ``kind``; ``shape``: its ``onset`` and
    ``exhale_control``."""
    duration = inhale_s + exhale_s
    return ScoreBreath(**{**breath.to_mapping(), "duration_s": duration, "inhale_fraction": inhale_s / duration,
                          "kind": kind, **shape})


def activity_breath(demand: float, presets: Sequence[tuple[BreathStyle, float]], start_s: float) -> ScoreBreath:
    """The breath the activity asks for at ``demand``: interpolated between the presets of the two
    levels around it (clamped at the ends). ``presets``: (style, level), levels increasing."""
    levels = [level for _, level in presets]
    if demand <= levels[0]:
        breath = ScoreBreath.of_style(presets[0][0], start_s)
    elif demand >= levels[-1]:
        breath = ScoreBreath.of_style(presets[-1][0], start_s)
    else:
        k = int(np.searchsorted(levels, demand, side="right")) - 1
        w = (demand - levels[k]) / (levels[k + 1] - levels[k])
        breath = blend_breaths(ScoreBreath.of_style(presets[k][0], start_s),
                               ScoreBreath.of_style(presets[k + 1][0], start_s), w)
    return ScoreBreath(**{**breath.to_mapping(), "demand": float(demand)})


def motion_activity(motion, roles, fps: float) -> np.ndarray:
    """(T,) float64: the exertion level of ``motion`` at ``fps``
    (:func:`~tidal.characters.schedule.activity`), its hands and feet those ``roles`` (a
    ``characters.skeletons.SkeletonMap``) name."""
    from .schedule import activity

    limbs = tuple(int(j) for j in (roles.hand_l, roles.hand_r, roles.foot_l, roles.foot_r) if j is not None)
    return activity(motion, fps, limbs=limbs)


def build_score(demand: np.ndarray, fps: float, presets: Sequence[tuple[BreathStyle, float]],
                events: Sequence[Event] = (), cues: Sequence[Cue] = (), name: str = "shot") -> BreathScore:
    """The breaths of a shot of ``len(demand) / fps`` seconds, from its activity, events and cues
    (the module docstring).

    Parameters
    ----------
    demand : (T,) float64
        Ventilation demand per frame, in level units (:func:`~tidal.characters.schedule.ventilation_demand`).
    fps : float [frames/s]
    presets : sequence of (BreathStyle, float)
        The styles of the levels, levels increasing (``casual`` 0, ``walk`` 1, ``run`` 2).
    events : sequence of Event
    cues : sequence of Cue
    name : str

    Returns
    -------
    BreathScore
        Covering at least the shot (its last breath may run past its end).
    """
    demand = np.asarray(demand, dtype=np.float64).reshape(-1)
    if demand.size == 0 or not np.all(np.isfinite(demand)):
        raise InputError("demand", "be a finite series of at least one frame", demand.size)
    shot_s = demand.size / fps
    calm = ScoreBreath.of_style(presets[0][0], 0.0)

    def demand_at(t: float) -> float:
        return float(demand[min(int(t * fps), demand.size - 1)])

    keys = [e for e in events if e.kind == "keys"]
    pending = sorted((e for e in events if e.kind in ("sigh", "gasp")), key=lambda e: e.time_s)
    holds = sorted((e for e in events if e.kind in ("hold", "exhale_hold")), key=lambda e: e.time_s)
    cue_list = list(cues)
    breaths: list[ScoreBreath] = []
    t = 0.0
    while t < shot_s - 1e-9:
        # speech: the breath that carries the next phrase inhales quickly in the gap before it
        if cue_list and t >= cue_list[0].start_s - SPEECH_MAX_INHALE_S - 1e-9:
            cue = cue_list.pop(0)
            phrase_end = cue.end_s
            # cues closer than the shortest inhale are one phrase, spoken on one exhale
            while cue_list and cue_list[0].start_s - phrase_end < SPEECH_MIN_INHALE_S:
                phrase_end = cue_list.pop(0).end_s
            exhale_end = phrase_end
            if cue_list and cue_list[0].start_s - phrase_end <= SPEECH_GAP_S:
                # the next phrase soon: the exhale runs on slowly until its quick inhale
                exhale_end = cue_list[0].start_s - min(SPEECH_MAX_INHALE_S, cue_list[0].start_s - phrase_end)
            # quick, and shorter before a shorter phrase: at most SPEECH_INHALE_SHARE of the breath
            share = SPEECH_INHALE_SHARE / (1.0 - SPEECH_INHALE_SHARE)
            inhale = min(SPEECH_MAX_INHALE_S, share * (exhale_end - cue.start_s))
            inhale = max(min(inhale, cue.start_s - t), SPEECH_MIN_INHALE_S)
            if breaths and cue.start_s - inhale > t + 1e-9:   # the breath before waits at its exhale's end
                last = breaths[-1]
                wait = cue.start_s - inhale - t
                breaths[-1] = ScoreBreath(**{**last.to_mapping(), "hold_s": last.hold_s + wait,
                                             "hold_phase": last.hold_phase if last.hold_s > 0 else 1.0})
                t = breaths[-1].end_s
            phrase = phrase_end - cue.start_s
            (x0, d0), (x1, d1) = SPEECH_DEPTH_POINTS
            depth = float(np.interp(phrase, [x0, x1], [d0, d1]))
            exhale = max(exhale_end - (t + inhale), SPEECH_MIN_INHALE_S)
            breath = _timed(_deepened(ScoreBreath(**{**calm.to_mapping(), "start_s": t, "demand": demand_at(t)}),
                                      depth), inhale, exhale, "speech", exhale_control=SPEECH_EXHALE_CONTROL)
            breaths.append(breath)
            t = breath.end_s
            continue
        breath = activity_breath(demand_at(t), presets, t)
        for key in keys:
            if key.time_s <= t < key.end_s:
                if key.rate_bpm is not None:
                    breath = ScoreBreath(**{**breath.to_mapping(), "duration_s": 60.0 / key.rate_bpm})
                if key.depth is not None:
                    _check_depth(breath, key)
                    breath = _deepened(breath, key.depth)
        if pending and pending[0].time_s <= t + 1e-9:
            event = pending.pop(0)
            inhale = breath.duration_s * breath.inhale_fraction
            exhale = breath.duration_s - inhale
            if event.kind == "sigh":
                breath = _timed(_deepened(breath, SIGH_DEPTH), inhale * SIGH_INHALE_FACTOR,
                                exhale * SIGH_EXHALE_FACTOR, "sigh", onset=DEEP_ONSET)
            else:
                breath = _timed(_deepened(breath, GASP_DEPTH), GASP_INHALE_S, exhale, "gasp", onset=DEEP_ONSET)
        # a breath that would run into the next phrase's inhale ends at it: its exhale shortened,
        # or, with no room for a breath, the one before waits at its exhale's end
        if cue_list and breath.start_s + breath.duration_s > cue_list[0].start_s - SPEECH_MAX_INHALE_S:
            room = cue_list[0].start_s - SPEECH_MAX_INHALE_S - breath.start_s
            inhale = breath.duration_s * breath.inhale_fraction
            if room >= inhale + SPEECH_MIN_EXHALE_S - 1e-9:
                breath = _timed(breath, inhale, room - inhale, breath.kind)
            elif breaths and room > 0.0:
                last = breaths[-1]
                breaths[-1] = ScoreBreath(**{**last.to_mapping(), "hold_s": last.hold_s + room,
                                             "hold_phase": last.hold_phase if last.hold_s > 0 else 1.0})
                t = breaths[-1].end_s
                continue
            elif room > 0.0:   # the shot's first breath: the whole of it in the room before the phrase's inhale
                breath = _timed(breath, room * breath.inhale_fraction, room * (1.0 - breath.inhale_fraction),
                                breath.kind)
        while holds and holds[0].time_s < breath.start_s + breath.duration_s:
            hold = holds.pop(0)
            phase = 1.0 if hold.kind == "exhale_hold" else max(0.0, (hold.time_s - breath.start_s) / breath.duration_s)
            breath = ScoreBreath(**{**breath.to_mapping(), "hold_phase": min(phase, 1.0),
                                    "hold_s": breath.hold_s + float(hold.duration_s)})
        breaths.append(breath)
        t = breath.end_s
    return BreathScore(breaths=concatenate(breaths), name=name)
