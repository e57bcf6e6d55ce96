"""Plans: the lists of tasks behind each command, and the checks a request must pass first.

Every check here runs before any task does, so bad input is refused at once. Fields in the
messages are the request's own (``seconds``, ``fps``); the command line names them by its flags.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.core.limits import MAX_FRAMES, MAX_SIMULATED_S, MAX_SIMULATION_STEPS

from .config import SKIN_PREFIX
from .files import (
    ALL_VOLUMES_PLOT_FILE,
    BREATH_SCORE_FILE,
    CLIP_FILE,
    METRICS_FILE,
    RECORDING_FILE,
    RUN_LOG_FILE,
    VOLUME_PLOT_FILE,
)
from .logs import run_log, stage_logger
from .outputs import folder_name
from .stage_graph import STAGES, RunConfig, Task, task

_IMPACT_FPS = 60.0   #: the impact scenario's sampling rate (sim.scenarios.run_impact's default, the stage's)


def check_simulation(style: Any, anatomy: Any, seconds: float, fps: float, warmup: float | None = None) -> None:
    """Check a simulation request before anything is simulated.

    Frames must land on simulation steps and resolve a breath, a recording must hold a whole breath
    to be measured, and the run must stay inside tidal's limits (``core.limits``): simulated time,
    recorded frames and simulation steps.

    Parameters
    ----------
    style : sim.control.BreathStyle
    anatomy : sim.anatomy.AnatomyConfig
    seconds : float [s]
        Recorded time, after the warm-up.
    fps : float [frames/s]
    warmup : float [s] or None
        None: the simulation's own (``sim.simulate.default_warmup``).

    Raises
    ------
    InputError
        Field ``seconds``, ``fps``, ``warmup`` or ``timestep`` (the anatomy's).
    """
    from tidal.sim.simulate import default_warmup, steps_per_frame

    seconds = val.positive("seconds", seconds)
    fps = val.positive("fps", fps)
    warmup_s = default_warmup(style) if warmup is None else val.non_negative("warmup", warmup)
    timestep = float(anatomy.data["timestep"])
    rate = 1.0 / timestep
    val.check_breath_rate("fps", fps, style.period_s, style.name)
    if fps > rate or steps_per_frame(timestep, fps) is None:
        raise InputError("fps", f"divide the simulation's step rate of {rate:g} Hz (e.g. 30, 60, 120)", fps)
    if seconds + 1e-9 < style.period_s:
        raise InputError("seconds", f"cover at least one breath of {style.name} ({style.period_s:g} s)", seconds)
    if seconds + warmup_s > MAX_SIMULATED_S:
        field, value = ("warmup", warmup) if warmup is not None and seconds <= MAX_SIMULATED_S else ("seconds", seconds)
        raise InputError(field, f"keep the simulated time at most {MAX_SIMULATED_S:g} s ({seconds:g} s recorded "
                                f"after a warm-up of {warmup_s:g} s)", value)
    _check_budget(seconds + warmup_s, timestep, seconds, fps)


def check_scenario(anatomy: Any, seconds: float) -> None:
    """Check a test scenario's request (``tidal simulate --scenario impact``) before it runs.

    Parameters
    ----------
    anatomy : sim.anatomy.AnatomyConfig
    seconds : float [s]
        Simulated time after the ball's release.

    Raises
    ------
    InputError
        Field ``seconds`` (too short to see the ball land, or too long), ``gravity`` (none: the ball
        would never fall) or ``timestep``.
    """
    import math

    from tidal.sim.scenarios import BALL_DROP_HEIGHT, SETTLE_S

    seconds = val.positive("seconds", seconds)
    gravity = float(anatomy.data["gravity"])
    if gravity <= 0:
        raise InputError("gravity", "be positive for the impact scenario (the ball falls under it)", gravity)
    # the ball's fall onto the belly, and a sample after it (the run's result is measured on samples)
    shortest = math.sqrt(2.0 * BALL_DROP_HEIGHT / gravity) + 1.0 / _IMPACT_FPS
    if seconds < shortest:
        raise InputError("seconds", f"be at least {shortest:.3g} s for the impact scenario, so the ball lands "
                                    f"({BALL_DROP_HEIGHT:g} m at {gravity:g} m/s^2) and is sampled", seconds)
    if seconds + SETTLE_S > MAX_SIMULATED_S:
        raise InputError("seconds", f"keep the simulated time at most {MAX_SIMULATED_S:g} s, the {SETTLE_S:g} s "
                                    "of rest before the ball's release included", seconds)
    # its samples (60 a second) stay inside MAX_FRAMES once the time does; its steps may not
    _check_budget(seconds + SETTLE_S, float(anatomy.data["timestep"]))


def _check_budget(total_s: float, timestep: float, recorded_s: float = 0.0, fps: float = 0.0) -> None:
    """Recorded frames (``recorded_s`` [s] at ``fps``) and the steps of ``total_s`` [s] simulated at
    ``timestep`` [s] inside MAX_FRAMES and MAX_SIMULATION_STEPS."""
    frames = recorded_s * fps
    if frames > MAX_FRAMES:
        raise InputError("seconds", f"record at most {MAX_FRAMES} frames ({frames:.0f} at {fps:g} frames/s)",
                         recorded_s)
    if total_s / timestep > MAX_SIMULATION_STEPS:
        raise InputError("timestep", f"be at least {total_s / MAX_SIMULATION_STEPS:.3g} s for {total_s:g} s of "
                                     f"simulated time (at most {MAX_SIMULATION_STEPS} steps)", timestep)


def with_baseline(config: RunConfig) -> RunConfig:
    """``config`` with the calm style its breath is judged against, when it needs one (panting, forced exhale)."""
    from tidal.sim.measure import BASELINE_STYLE, needs_baseline

    from .config import load_style

    if config.style is None or not needs_baseline(config.style.name):
        return config
    return dataclasses.replace(config, baseline=load_style(BASELINE_STYLE))


def check_run(config: RunConfig) -> None:
    """Check a whole run (simulate to export) before anything runs.

    On top of :func:`check_simulation`, a run needs more than two breaths (the skin stage cuts a
    whole one from two), and its skin must fit the skin's limits (``skinning.skin_stage.check_skin_size``).

    Parameters
    ----------
    config : RunConfig
        With a style, an anatomy and a skin config.

    Raises
    ------
    InputError
        Field ``seconds``, ``fps``, ``warmup``, ``timestep`` or one of the skin config's, as
        ``skin.<key>`` (``tidal run --set skin.offsets.fps=...``).
    """
    from tidal.skinning.skin_stage import check_skin_size

    check_simulation(config.style, config.anatomy, config.seconds, config.fps, config.warmup)
    style = config.style
    if config.seconds < 2.0 * style.period_s + 1.0 / config.fps:
        raise InputError("seconds", f"cover more than two breaths of {style.name} ({2 * style.period_s:g} s) "
                                    "for the skin stage", config.seconds)
    if config.skin is not None:
        try:
            check_skin_size(config.skin, style, config.seconds)
        except InputError as err:
            # the run's recording is not made yet: its length is the request's seconds
            raise err.renamed("seconds" if err.field == "recording" else SKIN_PREFIX + err.field) from None


def style_plan(folder: str | Path, config: RunConfig) -> list[Task]:
    """simulate → secondary → skin → offsets → export for one style into ``folder``."""
    return [task(name, folder, config) for name in ("simulate", "secondary", "skin", "offsets", "export")]


def report_task(folder: str | Path, config: RunConfig, volume_plot: str | Path | None = None) -> Task:
    """The report of a style's folder; ``volume_plot`` replaces the style's own volume.png."""
    folder = Path(folder)
    return task("report", folder, config, {VOLUME_PLOT_FILE: Path(volume_plot or folder / VOLUME_PLOT_FILE)})


def volumes_task(root: str | Path, folders: dict[str, Path]) -> Task:
    """Every style's lung volume on one plot in ``root`` (``folders``: style name → its folder)."""
    return task("volumes", root, RunConfig(styles=tuple(folders)),
                {name: Path(folder) / RECORDING_FILE for name, folder in folders.items()})


def all_volumes_plot(root: str | Path) -> Path:
    return Path(root) / ALL_VOLUMES_PLOT_FILE


def skin_plan(recording: str | Path, folder: str | Path, config: RunConfig) -> list[Task]:
    """secondary → skin → offsets over a recording anywhere, into ``folder`` (what ``tidal skin`` runs)."""
    inputs = {RECORDING_FILE: Path(recording)}
    return [task(name, folder, config, inputs if RECORDING_FILE in STAGES[name].inputs else None)
            for name in ("secondary", "skin", "offsets")]


def check_skin_input(recording: str | Path, skin: Any = None) -> None:
    """The recording ``tidal skin`` is given must load and be long enough to cut a whole breath from,
    and, with the ``skin`` config (``skinning.skin_stage.SkinConfig``) to be made of it, fit the skin's limits."""
    from tidal.sim.recording import Recording
    from tidal.skinning.skin_stage import check_recording

    from .steps import load_input

    check_recording(load_input(Recording, recording, "recording", RECORDING_FILE), skin)


def run_styles(runs: dict[str, tuple[RunConfig, Path]], root: str | Path, executor: Any) -> list:
    """``tidal run``'s order: each style's stages with its log in its folder's run.log; with several
    styles, their volumes on one plot in ``root``; then each style's report (showing that plot).

    Parameters
    ----------
    runs : dict of str to (RunConfig, Path)
        Style name → its checked config and its folder.
    root : str or Path
        Where the plot of every style goes.
    executor : pipeline.executors.LocalExecutor or alike
        Anything with ``run(plan)``.

    Returns
    -------
    list of pipeline.executors.TaskResult
        Every task's, in the order they ran.
    """
    import contextlib

    from .outputs import folder_lock, make_folder

    log = stage_logger("run")
    results: list = []
    folders = ([Path(root)] if len(runs) > 1 else []) + [folder for _, folder in runs.values()]
    with contextlib.ExitStack() as locks:   # every folder the run writes, held for the whole run
        for folder in sorted({Path(f) for f in folders}, key=lambda f: f.absolute().as_posix()):
            locks.enter_context(folder_lock(make_folder(folder)))
        for cfg, folder in runs.values():
            with run_log(folder / RUN_LOG_FILE):
                log.info(f"== tidal run: {cfg.style.name} into {folder.as_posix()}/")
                results += executor.run(style_plan(folder, cfg))
        volume_plot = None
        if len(runs) > 1:
            results += executor.run([volumes_task(root, {name: folder for name, (_, folder) in runs.items()})])
            volume_plot = all_volumes_plot(root)
        for cfg, folder in runs.values():
            with run_log(folder / RUN_LOG_FILE):
                results += executor.run([report_task(folder, cfg, volume_plot)])
    return results


class ApplyInputs(NamedTuple):
    """What :func:`check_apply_inputs` read: whether anything moves, and what plays (the BVH as
    captured, else the character's own chosen animation; None for the bind pose) with its joints'
    roles, for :func:`shot_score` (so the inputs are read once)."""

    moves: bool
    motion: Any = None
    roles: Any = None


def check_apply_inputs(files: dict[str, Path], options=None) -> ApplyInputs:
    """Read the character and the motion and find their joints, so bad input is refused before
    anything is simulated (``files``: input name → path, as the ``apply`` stage takes them;
    ``options``: the ``ApplyOptions``, for the animation and the motion's units).

    Returns
    -------
    ApplyInputs
        ``moves``: a motion is given or the character has an animation of its own.
    """
    from tidal.characters.breathing import torso_joints_from_roles
    from tidal.characters.read import read_character, read_motion
    from tidal.characters.retarget import retarget
    from tidal.characters.skeletons import recognise_motion, recognise_skeleton

    animation = None if options is None else options.animation
    units = None if options is None else options.motion_units
    character = read_character(files["character"], files.get("rig"), files.get("weights"), animation=animation)
    target = recognise_skeleton(character.skeleton, files.get("joint_map"))
    torso_joints_from_roles(character, target)
    if "motion" in files:
        motion = read_motion(files["motion"], units=units)
        try:
            source = recognise_motion(motion, files.get("joint_map"))
        except InputError as err:   # say it of the motion, with the names it has
            raise InputError("motion", f"have joints tidal can match to the character's, by known names or a "
                                       f"--joint-map ({err.rule})", list(motion.joint_names[:6])) from None
        retarget(motion, source, character, target)   # refuses units that disagree (tens of ms)
        return ApplyInputs(True, motion, source)
    if character.animation is None:
        return ApplyInputs(False)
    return ApplyInputs(True, character.animation, target)


#: [s] a shot is simulated this much past its score's end, so its clip covers the last frame of the
#: motion whatever the rates of the recording and the clip
SHOT_MARGIN_S = 1.0
SHOT_NAME = "shot"   #: the breath name of a shot (``apply.json``, the clip's style name)


def shot_score(inputs: ApplyInputs, files: dict[str, Path], options, events: Path | None = None,
               speech: Path | None = None):
    """The breath score of ``tidal apply --breath auto``'s shot, or None when nothing plays once.

    The motion that plays is a shot when it is a BVH, or the character's own animation when it is
    not a loop (a game's cycle loops, and its breath must too: it keeps the blend of loops). Its
    activity (``characters.schedule.activity``, on the motion as captured, so any character it is
    put on gets the same score) gives the ventilation demand at ``options.fps``; the events file
    and the subtitles are read against the shot's length.

    Parameters
    ----------
    inputs : ApplyInputs
        What :func:`check_apply_inputs` read.
    files : dict of str to Path
        As :func:`check_apply_inputs` takes them.
    options : ApplyOptions
    events, speech : Path, optional
        ``--events`` TOML and ``--speech`` SubRip files.

    Returns
    -------
    sim.score.BreathScore or None

    Raises
    ------
    InputError
        Events or speech with no motion that plays once; a bad events file or subtitles (naming
        the event or the cue).
    """
    from tidal.characters.animate import closed_loop
    from tidal.characters.model import ALL_ANIMATIONS
    from tidal.characters.schedule import AUTO_STYLES, ventilation_demand
    from tidal.characters.score import build_score, motion_activity, read_events, read_speech

    from .config import load_style

    motion, roles = inputs.motion, inputs.roles
    if motion is not None and "motion" not in files and (options.animation == ALL_ANIMATIONS
                                                         or closed_loop(motion) is not None):
        motion = None   # the character's own cycles (or every animation): looping breaths
    if motion is None:
        for field, given in (("events", events), ("speech", speech)):
            if given is not None:
                raise InputError(field, "come with a motion that plays once (a BVH, or the character's own "
                                        "animation when it is not a loop)", str(given))
        return None
    level = motion_activity(motion, roles, options.fps)
    shot_s = level.size / options.fps
    event_list = read_events(events, shot_s) if events is not None else ()
    cues = read_speech(speech, shot_s) if speech is not None else ()
    presets = [(load_style(name), float(lv)) for name, lv in AUTO_STYLES]
    return build_score(ventilation_demand(level, options.fps), options.fps, presets, event_list, cues,
                       name=SHOT_NAME)


def apply_plan(out: str | Path, config: RunConfig, files: dict[str, Path], breaths: dict[str, Any],
               clip_root: Path) -> list[Task]:
    """Each breath style's clip stages, then the ``apply`` stage into ``out``.

    ``breaths``: style name → a ``BreathStyle`` (its clip is simulated and skinned into
    ``clip_root/<name>``, cached like ``tidal run``'s stages) or the path of a clip.npz to use as it
    is; ``config.apply.breath`` lists the same names, with their exertion levels.
    """
    import dataclasses

    from tidal.sim.score import BreathScore, score_digest

    tasks, inputs = [], {}
    for name, _ in config.apply.breath:
        breath = breaths[name]
        if isinstance(breath, (str, Path)):
            clip = Path(breath)
        elif isinstance(breath, BreathScore):
            # a shot: its stages in a folder named by its score (another character, other formats
            # re-use it; an edited event makes another), simulated a margin past the score's end
            folder = Path(clip_root) / f"{SHOT_NAME}-{score_digest(breath)[:16]}"
            shot_config = dataclasses.replace(config, style=breath, baseline=None,
                                              seconds=breath.duration_s + SHOT_MARGIN_S)
            check_run(shot_config)
            tasks += [task(stage, folder, shot_config) for stage in ("simulate", "secondary", "skin", "offsets")]
            clip = folder / CLIP_FILE
            inputs["score"] = folder / BREATH_SCORE_FILE
            inputs["shot_metrics"] = folder / METRICS_FILE
        else:
            # the style's name (a user's style file says it) as one safe path component under clip_root
            folder = Path(clip_root) / folder_name(name)   # as the command line names a style's folder
            style_config = with_baseline(dataclasses.replace(config, style=breath, baseline=None))
            check_run(style_config)
            tasks += [task(stage, folder, style_config) for stage in ("simulate", "secondary", "skin", "offsets")]
            clip = folder / CLIP_FILE
        inputs[f"breath:{name}"] = clip
    tasks.append(task("apply", out, config, {**inputs, **files}))
    return tasks

