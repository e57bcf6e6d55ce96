"""Plans: the lists of tasks behind each command, and the checks a request must pass first.

Every check here runs before any task does, so bad input is refused at once. Fields in the
messages are the request's own (``seconds``, ``fps``); the command line names them by its flags.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from core.errors import InputError

from .logs import run_log, stage_logger
from .stages import (
    ALL_VOLUMES_PLOT_FILE,
    CLIP_FILE,
    RECORDING_FILE,
    RUN_LOG_FILE,
    STAGES,
    VOLUME_PLOT_FILE,
    RunConfig,
    Task,
    task,
)


def check_simulation(style: Any, anatomy: Any, seconds: float, fps: float) -> None:
    """Frames must land on simulation steps, and a recording must hold a whole breath to be measured."""
    from sim.simulate import steps_per_frame

    rate = 1.0 / float(anatomy.data["timestep"])
    if fps > rate or steps_per_frame(1.0 / rate, fps) is None:
        raise InputError("fps", f"divide the simulation's step rate of {rate:g} Hz (e.g. 30, 60, 120)", fps)
    if seconds + 1e-9 < style.period_s:
        raise InputError("seconds", f"cover at least one breath of {style.name} ({style.period_s:g} s)", seconds)


def with_baseline(config: RunConfig) -> RunConfig:
    """``config`` with the calm style its breath is judged against, when it needs one (panting, forced exhale)."""
    from sim.measure import BASELINE_STYLE, needs_baseline

    from .config import load_style

    if config.style is None or not needs_baseline(config.style.name):
        return config
    return dataclasses.replace(config, baseline=load_style(BASELINE_STYLE))


def check_run(config: RunConfig) -> None:
    """A whole run also needs more than two breaths: the skin stage cuts a whole one from two."""
    check_simulation(config.style, config.anatomy, config.seconds, config.fps)
    style = config.style
    if config.seconds < 2.0 * style.period_s + 1.0 / config.fps:
        raise InputError("seconds", f"cover more than two breaths of {style.name} ({2 * style.period_s:g} s) "
                                    "for the skin stage", config.seconds)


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


def check_skin_input(recording: str | Path) -> None:
    """The recording ``tidal skin`` is given must load and be long enough to cut a whole breath from."""
    from sim.recording import Recording
    from skinning.stage import check_recording

    from .steps import load_input

    check_recording(load_input(Recording, recording, "recording", RECORDING_FILE))


def run_styles(runs: dict[str, tuple[RunConfig, Path]], root: str | Path, executor: Any) -> None:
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
    """
    import contextlib

    from .outputs import folder_lock, make_folder

    log = stage_logger("run")
    folders = ([Path(root)] if len(runs) > 1 else []) + [folder for _, folder in runs.values()]
    with contextlib.ExitStack() as locks:   # every folder the run writes, held for the whole run
        for folder in sorted({Path(f).absolute() for f in folders}):
            locks.enter_context(folder_lock(make_folder(folder)))
        for cfg, folder in runs.values():
            with run_log(folder / RUN_LOG_FILE):
                log.info(f"== tidal run: {cfg.style.name} into {folder.as_posix()}/")
                executor.run(style_plan(folder, cfg))
        volume_plot = None
        if len(runs) > 1:
            executor.run([volumes_task(root, {name: folder for name, (_, folder) in runs.items()})])
            volume_plot = all_volumes_plot(root)
        for cfg, folder in runs.values():
            with run_log(folder / RUN_LOG_FILE):
                executor.run([report_task(folder, cfg, volume_plot)])



def check_apply_inputs(files: dict[str, Path]) -> bool:
    """Read the character and the motion and find their joints, so bad input is refused before
    anything is simulated (``files``: input name → path, as the ``apply`` stage takes them).

    Returns
    -------
    bool
        Whether anything moves: a motion is given or the character has an animation of its own.
    """
    from characters.breathing import torso_joints_from_roles
    from characters.read import read_character, read_motion
    from characters.retarget import retarget
    from characters.skeletons import recognise_motion, recognise_skeleton

    character = read_character(files["character"], files.get("rig"), files.get("weights"))
    target = recognise_skeleton(character.skeleton, files.get("joint_map"))
    torso_joints_from_roles(character, target)
    if "motion" in files:
        motion = read_motion(files["motion"])
        try:
            source = recognise_motion(motion, files.get("joint_map"))
        except InputError as err:   # say it of the motion, with the names it has
            raise InputError("motion", f"have joints tidal can match to the character's, by known names or a "
                                       f"--joint-map ({err.rule})", list(motion.joint_names[:6])) from None
        retarget(motion, source, character, target)   # refuses units that disagree (tens of ms)
        return True
    return character.animation is not None


def apply_plan(out: str | Path, config: RunConfig, files: dict[str, Path], breaths: dict[str, Any],
               clip_root: Path) -> list[Task]:
    """Each breath style's clip stages, then the ``apply`` stage into ``out``.

    ``breaths``: style name → a ``BreathStyle`` (its clip is simulated and skinned into
    ``clip_root/<name>``, cached like ``tidal run``'s stages) or the path of a clip.npz to use as it
    is; ``config.apply.breath`` lists the same names, with their exertion levels.
    """
    import dataclasses

    tasks, inputs = [], {}
    for name, _ in config.apply.breath:
        breath = breaths[name]
        if isinstance(breath, (str, Path)):
            clip = Path(breath)
        else:
            folder = Path(clip_root) / name
            style_config = with_baseline(dataclasses.replace(config, style=breath, baseline=None))
            check_run(style_config)
            tasks += [task(stage, folder, style_config) for stage in ("simulate", "secondary", "skin", "offsets")]
            clip = folder / CLIP_FILE
        inputs[f"breath:{name}"] = clip
    tasks.append(task("apply", out, config, {**inputs, **files}))
    return tasks

