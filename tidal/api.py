"""tidal's Python API: the commands of the ``tidal`` CLI as functions.

``simulate``, ``run``, ``skin``, ``export``, ``apply``, ``library`` and ``inspect`` take the command's
options as keyword arguments (the flag ``--vat-max-width`` is ``vat_max_width``), check them before
any work, run the command's plan of stages and return a :class:`Result`: the files written, the
metrics with their verdicts and each stage's wall time. They raise what the CLI turns into exit
codes:

- :class:`tidal.core.errors.InputError` (exit 2) for bad input, naming the keyword argument (or the
  config field, ``style.rate_bpm``) with the rule and the value; nothing is left written;
- :class:`tidal.sim.simulate.SimulationDiverged` (exit 3) with the time and the group;
- :class:`tidal.core.errors.EnvironmentProblem` and ``OSError`` (exit 4) when the machine refuses.

Each command is all or nothing, as on the command line: when it fails, every file it had published
is put back as it was. Progress goes to the ``tidal`` logger (``logging``; the CLI shows it on the
terminal) and, when ``progress`` is true, to tqdm bars on stderr; nothing is printed.

    import tidal

    done = tidal.run("slow_deep", seconds=30, out="out/slow_deep")
    print(done.metrics["slow_deep"]["tidal_volume_l"], done.verdicts)
    tidal.apply("hero.glb", breath="auto", formats=("gltf",), out="out/hero")
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from tidal.core import validate as val
from tidal.core.errors import InputError
from tidal.core.limits import MAX_LOCAL_WORKERS

DEFAULT_STYLE = "casual"
DEFAULT_SECONDS = 30.0         #: simulated time of a style run [s]
DEFAULT_IMPACT_SECONDS = 3.0   #: simulated time of the impact scenario [s]
DEFAULT_FPS = 60.0             #: recording rate [frames/s]
DEFAULT_OUT_ROOT = Path("out")
ALL_STYLES = "all"             #: ``run(ALL_STYLES)``: every shipped preset
AUTO_BREATH = "auto"           #: ``apply(breath=AUTO_BREATH)``: the shot's own breath, simulated from its score
LOOPS_BREATH = "loops"         #: ``apply(breath=LOOPS_BREATH)``: looping clips blended by the motion's activity
SCENARIOS = ("impact",)

log = logging.getLogger("tidal.api")


@dataclass(frozen=True)
class Result:
    """What a command did.

    Attributes
    ----------
    command : str
        ``run``, ``simulate``, ``skin``, ``export``, ``apply`` or ``library``.
    out : Path
        The folder it wrote into.
    written : tuple of Path
        The files written by this call (a stage whose outputs were current wrote none).
    files : tuple of Path
        Every file its stages own, written now or current from an earlier call.
    timings : dict of str to float
        Each stage that ran → its wall time [s] (``<folder name>/<stage>`` when several folders).
    metrics : dict
        The command's measurements, as its JSON files hold them: ``run`` → per style, its
        ``metrics.json`` with its ``skin_metrics.json`` under ``"skin"``; ``simulate`` →
        ``metrics.json`` (or ``impact.json``); ``skin`` → ``skin_metrics.json``; ``apply`` →
        ``apply.json``; ``library`` → ``index.json``; ``export`` → {}.
    verdicts : tuple of (str, str, str, bool or None)
        The physiology targets judged: (quantity, measured, target, met); None is not judged.
    """

    command: str
    out: Path
    written: tuple[Path, ...] = ()
    files: tuple[Path, ...] = ()
    timings: Mapping[str, float] = field(default_factory=dict)
    metrics: Mapping[str, Any] = field(default_factory=dict)
    verdicts: tuple[tuple[str, str, str, bool | None], ...] = ()

    @property
    def targets_met(self) -> bool:
        """No judged target was missed."""
        return all(met is not False for _, _, _, met in self.verdicts)


@dataclass(frozen=True)
class LibraryResult(Result):
    """A library's :class:`Result`, with what became of its runs.

    Attributes
    ----------
    runs : int
        Runs in the spec.
    runs_ok : int
        Those that succeeded.
    tasks_ran : int
        Tasks that ran (the others were current).
    failure : str or None
        One line naming the failed runs (None: every run and the shared basis succeeded).
    diverged : bool
        Every failure was a simulation that diverged (the CLI's exit 3, else 2).
    index, sheet : Path
        ``index.json`` and the contact sheet.
    """

    runs: int = 0
    runs_ok: int = 0
    tasks_ran: int = 0
    failure: str | None = None
    diverged: bool = False
    index: Path | None = None
    sheet: Path | None = None


@dataclass(frozen=True)
class Inspection:
    """What ``inspect`` found: ``lines`` describe ``path`` as ``tidal inspect`` prints them."""

    path: Path
    lines: tuple[str, ...]


# --------------------------------------------------------------------------------------------
# Commands


def simulate(style: str = DEFAULT_STYLE, *, seconds: float | None = None, fps: float = DEFAULT_FPS,
             warmup: float | None = None, anatomy: str | Path | None = None, sets: Sequence[str] = (),
             scenario: str | None = None, out: str | Path | None = None, force: bool = False,
             progress: bool = False) -> Result:
    """Simulate one breath style (or a test scenario) into ``recording.npz`` and ``metrics.json``.

    Parameters
    ----------
    style : str
        A preset name or a style TOML file.
    seconds : float, optional
        Simulated time after warm-up [s] (default 30; 3 for the impact scenario).
    fps : float
        Recorded frames per second.
    warmup : float, optional
        Settling time before recording [s] (default: the simulation's own).
    anatomy : str or Path, optional
        An anatomy TOML (default: the shipped adult).
    sets : sequence of str
        ``KEY=VALUE`` overrides in TOML syntax: anatomy keys, or ``style.`` keys.
    scenario : str, optional
        ``"impact"``: the impact test scenario instead of a style.
    out : str or Path, optional
        Output folder (default ``out/<style>`` or ``out/<scenario>``).
    force : bool
        Run even when the folder's outputs are current.
    progress : bool
        tqdm progress bars on stderr.

    Returns
    -------
    Result
    """
    from tidal.pipeline import config
    from tidal.pipeline.executors import LocalExecutor
    from tidal.pipeline.plans import check_scenario, check_simulation, with_baseline
    from tidal.pipeline.stage_graph import RunConfig, task

    if scenario is not None:
        val.check_choice("scenario", scenario, SCENARIOS)
    seconds, fps, warmup = _simulation_values(seconds, fps, warmup, sets,
                                              DEFAULT_IMPACT_SECONDS if scenario else DEFAULT_SECONDS)
    style_sets, anatomy_sets = config.split_overrides(sets)
    executor = LocalExecutor(cache=False, force=force, progress=progress)
    with _command():
        if scenario:
            cfg = RunConfig(anatomy=config.load_anatomy(anatomy, anatomy_sets), seconds=seconds)
            check_scenario(cfg.anatomy, seconds)
            folder = Path(out) if out else DEFAULT_OUT_ROOT / scenario
            results = executor.run([task(scenario, folder, cfg)])
            return _result("simulate", folder, results, _read_json(folder / "impact.json"))
        cfg = with_baseline(RunConfig(style=config.load_style(style, style_sets),
                                      anatomy=config.load_anatomy(anatomy, anatomy_sets),
                                      seconds=seconds, fps=fps, warmup=warmup))
        check_simulation(cfg.style, cfg.anatomy, seconds, fps, warmup)
        folder = Path(out) if out else DEFAULT_OUT_ROOT / _folder_name(cfg.style.name)
        results = executor.run([task("simulate", folder, cfg)])
        metrics = _read_json(folder / "metrics.json")
        return _result("simulate", folder, results, metrics, _verdicts(metrics))


def run(style: str = DEFAULT_STYLE, *, seconds: float | None = None, fps: float = DEFAULT_FPS,
        warmup: float | None = None, anatomy: str | Path | None = None, sets: Sequence[str] = (),
        out: str | Path | None = None, force: bool = False, progress: bool = False) -> Result:
    """The default job: simulate, skin, export and report a style, each stage skipped when current.

    Parameters
    ----------
    style : str
        A preset, a style TOML file, or ``"all"`` (every preset, each in ``out/<style>``).
    seconds, fps, warmup, anatomy : optional
        As for :func:`simulate`.
    sets : sequence of str
        ``KEY=VALUE`` overrides: anatomy keys, ``style.`` keys and ``skin.`` keys.
    out : str or Path, optional
        Output folder (default ``out/<style>``; with ``"all"``, the folder of the styles' folders).
    force, progress : bool
        As for :func:`simulate`.

    Returns
    -------
    Result
        ``metrics`` per style name.
    """
    from tidal.pipeline import config
    from tidal.pipeline.executors import LocalExecutor
    from tidal.pipeline.plans import check_run, run_styles, with_baseline
    from tidal.pipeline.stage_graph import RunConfig

    seconds, fps, warmup = _simulation_values(seconds, fps, warmup, sets, DEFAULT_SECONDS)
    style_sets, anatomy_sets = config.split_overrides(sets)
    anatomy_sets, skin_sets = config.split_skin_overrides(anatomy_sets)
    names = config.preset_names() if style == ALL_STYLES else [style]
    root = Path(out) if out else DEFAULT_OUT_ROOT
    with _command():
        loaded = config.load_anatomy(anatomy, anatomy_sets)
        skin_cfg = config.load_skin_config(None, skin_sets)
        runs = {}
        for name in names:   # check every style before running any
            cfg = with_baseline(RunConfig(style=config.load_style(name, style_sets), anatomy=loaded,
                                          seconds=seconds, fps=fps, warmup=warmup, skin=skin_cfg))
            check_run(cfg)
            single = style != ALL_STYLES and out
            runs[cfg.style.name] = (cfg, Path(out) if single else root / _folder_name(cfg.style.name))
        try:
            results = run_styles(runs, root, LocalExecutor(force=force, progress=progress))
        except InputError as err:   # a skin value refused late (a fold): named as sets takes it
            from tidal.skinning.skin_stage import SKIN_SECTIONS

            if err.field.split(".")[0].split("[")[0] in SKIN_SECTIONS:
                raise err.renamed(config.SKIN_PREFIX + err.field) from None
            raise
    metrics = {name: {**_read_json(folder / "metrics.json"), "skin": _read_json(folder / "skin_metrics.json")}
               for name, (_, folder) in runs.items()}
    verdicts = tuple(v for m in metrics.values() for v in _verdicts(m))
    folder = next(iter(runs.values()))[1] if len(runs) == 1 else root
    return _result("run", folder, results, metrics, verdicts)


def skin(recording: str | Path, *, out: str | Path | None = None, skin_config: str | Path | None = None,
         fps: float | None = None, sets: Sequence[str] = (), force: bool = False, progress: bool = False) -> Result:
    """Skin a recording and cut its looping clip: ``skin.npz``, ``clip.npz`` and their metrics.

    Parameters
    ----------
    recording : str or Path
        A ``recording.npz`` of :func:`simulate`.
    out : str or Path, optional
        Output folder (default: the recording's).
    skin_config : str or Path, optional
        A skin TOML (default: the shipped ``skin.toml``).
    fps : float, optional
        Frame rate of the skin and the clip (default: the skin config's ``offsets.fps``, 30).
    sets : sequence of str
        ``KEY=VALUE`` overrides of the skin config (its keys, without ``skin.``).
    force, progress : bool
        As for :func:`simulate`.

    Returns
    -------
    Result
        ``metrics``: ``skin_metrics.json``.
    """
    from tidal.pipeline import config
    from tidal.pipeline.executors import LocalExecutor
    from tidal.pipeline.plans import check_skin_input, skin_plan
    from tidal.pipeline.stage_graph import RunConfig

    for item in sets:
        config.parse_override(item)
    overrides = list(sets)
    if fps is not None:   # the skin config's offsets.fps, checked by its rules and named as the argument
        overrides.append(f"offsets.fps={val.positive('fps', fps)!r}")
    try:
        cfg = RunConfig(skin=config.load_skin_config(skin_config, overrides, prefix=""))
        check_skin_input(recording, cfg.skin)
    except InputError as err:
        if fps is not None and err.field == "offsets.fps":
            raise err.renamed("fps") from None
        raise
    folder = Path(out) if out else Path(recording).parent
    with _command():
        # all or nothing: a skin refused half-way (a fold, say) leaves no file
        results = LocalExecutor(cache=False, together=True, force=force,
                                progress=progress).run(skin_plan(recording, folder, cfg))
    return _result("skin", folder, results, _read_json(folder / "skin_metrics.json"))


def export(clip: str | Path, *, formats: Sequence[str] | str = ("usd", "vat", "gltf"), units: str = "m",
           usd_binary: bool = False, vat_space: str = "object", vat_max_width: int = 4096,
           out: str | Path | None = None, force: bool = False) -> Result:
    """Write a clip as USD blend shapes, EXR vertex textures and glTF morph targets.

    Parameters
    ----------
    clip : str or Path
        A ``clip.npz`` of :func:`skin`.
    formats : sequence of str, or a comma-separated str
        Any of ``usd``, ``vat``, ``gltf``.
    units : str
        USD units, ``m`` or ``cm``.
    usd_binary : bool
        ``breath.usdc`` instead of ``breath.usda``.
    vat_space : str
        Vertex-texture offsets in the rest frame (``object``) or the tangent frame (``tangent``).
    vat_max_width : int
        Widest vertex texture [texels], 1 to 8192.
    out : str or Path, optional
        Output folder (default: the clip's).
    force : bool
        Write even when the outputs are current.

    Returns
    -------
    Result
    """
    from tidal.exporters import ExportOptions
    from tidal.pipeline.executors import LocalExecutor
    from tidal.pipeline.files import CLIP_FILE
    from tidal.pipeline.stage_graph import RunConfig, task

    options = ExportOptions(formats=_formats(formats), units=units, usd_binary=usd_binary, vat_space=vat_space,
                            vat_max_width=vat_max_width)
    folder = Path(out) if out else Path(clip).parent
    with _command():
        results = LocalExecutor(cache=False, force=force).run([task("export", folder, RunConfig(export=options),
                                                                    {CLIP_FILE: clip})])
    return _result("export", folder, results)


def apply(character: str | Path, *, rig: str | Path | None = None, weights: str | Path | None = None,
          motion: str | Path | None = None, breath: str | Path = AUTO_BREATH, joint_map: str | Path | None = None,
          formats: Sequence[str] | str = ("usd", "gltf", "vat"), fps: float = 30.0, usd_binary: bool = False,
          usd_flatten: bool = False, animation: str | None = None, motion_units: str | None = None,
          preview_scale: float = 1.0, events: str | Path | None = None, speech: str | Path | None = None,
          out: str | Path | None = None, force: bool = False, progress: bool = False) -> Result:
    """Carry tidal's breath onto a user's skinned character playing a motion.

    Parameters
    ----------
    character : str or Path
        A glTF (``.glb``/``.gltf``), a UsdSkel file, or a MakeHuman OBJ.
    rig, weights : str or Path, optional
        A MakeHuman OBJ's rig and weights JSON, when not beside it.
    motion : str or Path, optional
        A BVH retargeted onto the character (default: its own animation, else its bind pose).
    breath : str or Path
        ``"auto"``: the shot's own breath. A breath score is made from the motion's activity
        (between the casual, walk and run presets), ``events`` and ``speech``, and the torso is
        simulated over the shot (cached in ``OUT/breath/shot-<score>/``). A motion that loops (a
        game's cycle), or none, keeps looping breaths. ``"loops"``: the casual, walk and run loops
        blended by the activity, one rhythm. Or a style preset, a style TOML, or a ``clip.npz``.
    joint_map : str or Path, optional
        A TOML naming the character's joints by role, when its names are not recognised.
    formats : sequence of str, or a comma-separated str
        Any of ``usd``, ``gltf``, ``vat``, ``usdz``.
    fps : float
        Frame rate of the result, in [``MIN_FPS``, ``MAX_CLIP_FPS``] of ``tidal.core.limits`` (10 to 240).
    usd_binary, usd_flatten : bool
        ``character.usdc``; one flattened file instead of a layer over the user's.
    animation : str, optional
        The character's animation to play, or ``"all"`` (default: the first named idle, else the first).
    motion_units : str, optional
        The BVH's units (``m``, ``cm``, ``mm``, ``in``, ``ft`` or metres per unit).
    preview_scale : float
        ``preview.gif`` draws the breath this many times larger, in [1, 100].
    events : str or Path, optional
        A TOML of ``[[event]]`` tables (hold, exhale_hold, sigh, gasp, keys) for the shot.
    speech : str or Path, optional
        SubRip subtitles: the shot's dialogue.
    out : str or Path, optional
        Output folder (default ``out/apply/<character>``).
    force, progress : bool
        As for :func:`simulate`.

    Returns
    -------
    Result
        ``metrics``: ``apply.json``.
    """
    from tidal.pipeline import config
    from tidal.pipeline.executors import LocalExecutor
    from tidal.pipeline.files import APPLY_FILE, RUN_LOG_FILE
    from tidal.pipeline.logs import run_log
    from tidal.pipeline.outputs import folder_lock, make_folder
    from tidal.pipeline.plans import SHOT_NAME, apply_plan, check_apply_inputs, shot_score
    from tidal.pipeline.stage_graph import ApplyOptions, RunConfig

    options = ApplyOptions(fps=fps, formats=_formats(formats), usd_binary=usd_binary, usd_flatten=usd_flatten,
                           animation=animation, motion_units=motion_units, preview_scale=preview_scale)
    files = {}
    for name, value in (("character", character), ("rig", rig), ("weights", weights), ("motion", motion),
                        ("joint_map", joint_map)):
        if value is not None:
            if not Path(value).is_file():   # a MakeHuman rig and weights belong to the character
                raise InputError(f"character.{name}" if name in ("rig", "weights") else name,
                                 "be an existing file", str(value))
            files[name] = Path(value)
    for name, value in (("events", events), ("speech", speech)):
        if value is not None:
            if str(breath) != AUTO_BREATH:
                raise InputError(name, "come with --breath auto (the shot's own breath)", str(breath))
            if not Path(value).is_file():
                raise InputError(name, "be an existing file", str(value))
    read = check_apply_inputs(files, options)
    score = None
    if str(breath) == AUTO_BREATH:
        score = shot_score(read, files, options, *(None if v is None else Path(v) for v in (events, speech)))
    if score is not None:
        breaths, levels = {SHOT_NAME: score}, ((SHOT_NAME, 0.0),)
        files.update({name: Path(v) for name, v in (("events", events), ("speech", speech)) if v is not None})
    else:
        breaths, levels = _breaths(str(breath), read.moves)
    cfg = RunConfig(anatomy=config.load_anatomy(), seconds=DEFAULT_SECONDS, fps=DEFAULT_FPS,
                    skin=config.load_skin_config(),
                    apply=dataclasses.replace(options, breath=levels, shot=score is not None))
    folder = Path(out) if out else DEFAULT_OUT_ROOT / "apply" / _folder_name(Path(character).stem)
    plan = apply_plan(folder, cfg, files, breaths, folder / "breath")
    with _command(), folder_lock(make_folder(folder)), run_log(folder / RUN_LOG_FILE):
        results = LocalExecutor(force=force, progress=progress).run(plan)
    return _result("apply", folder, results, _read_json(folder / APPLY_FILE))


def library(spec: str | Path | None = None, *, preset: str | None = None, out: str | Path | None = None,
            workers: int | None = None, scheduler: str | None = None, force: bool = False, progress: bool = False,
            on_start: Callable[[str, int, Path], None] | None = None) -> LibraryResult:
    """Run every entry of a library spec on a Dask cluster, then its index, breath space and sheet.

    A run that fails is recorded and the others go on: the result's ``failure`` names them (this
    function raises only for bad input, before anything runs).

    Parameters
    ----------
    spec : str or Path, optional
        A library spec TOML.
    preset : str, optional
        A shipped library instead (``breath_space``: the paper's Fig. 7).
    out : str or Path, optional
        Output folder (default ``out/library/<name>``).
    workers : int, optional
        Worker processes of the local cluster (default: the CPU count), at most ``MAX_LOCAL_WORKERS``.
    scheduler : str, optional
        An existing Dask scheduler's address (``tcp://host:port``) instead of a local cluster.
    force, progress : bool
        As for :func:`simulate`.
    on_start : callable (dashboard link, number of runs, folder) -> None, optional
        Called once the cluster is up, before the runs start.

    Returns
    -------
    LibraryResult
    """
    from tidal.pipeline import library_runs
    from tidal.pipeline.library_runs import INDEX_FILE

    if (spec is None) == (preset is None):
        raise InputError("spec", "be given, or preset instead (not both)", str(spec or preset))
    if workers is not None:
        val.check_integer("workers", workers, lo=1, hi=MAX_LOCAL_WORKERS)
    data_spec = library_runs.load_spec(spec, preset)
    name = preset or _folder_name(Path(spec).stem)
    folder = Path(out) if out else DEFAULT_OUT_ROOT / "library" / name
    try:
        lib = library_runs.expand(data_spec, folder)   # every run checked before anything starts
    except InputError as err:
        if preset:
            raise err.renamed(f"preset {preset} {err.field}") from None
        raise
    with _cluster(workers, scheduler) as client:
        if on_start is not None:
            on_start(client.dashboard_link, len(lib.runs), folder)
        outcome = library_runs.run_library(lib, client, force=force, progress=progress)
    data = library_runs.write_index(outcome, folder)
    if lib.breath_space is not None:
        library_runs.write_breath_space(library_runs.breath_space_cells(outcome.runs, data["runs"],
                                                                        lib.breath_space), folder)
    sheet = library_runs.write_sheet(data, folder, breath_space=lib.breath_space is not None)
    failed = bool(outcome.failed) or outcome.shared_error is not None
    return LibraryResult(
        command="library", out=folder, files=tuple(sorted(p for p in folder.rglob("*") if p.is_file())),
        metrics=data, runs=len(outcome.runs), runs_ok=int(data["ok"]),
        tasks_ran=sum(o.ran for o in outcome.runs) + int(outcome.shared_ran),
        failure=library_runs.failure_line(outcome) if failed else None,
        diverged=failed and outcome.shared_error is None and all(o.diverged for o in outcome.failed),
        index=folder / INDEX_FILE, sheet=sheet)


def inspect(file: str | Path) -> Inspection:
    """What a file is: any npz tidal writes, a USD, glTF, EXR, BVH, character or config.

    Returns
    -------
    Inspection
        The lines ``tidal inspect`` prints.
    """
    from tidal.pipeline.describe import describe

    return Inspection(path=Path(file), lines=tuple(describe(file)))


# --------------------------------------------------------------------------------------------
# Helpers


def _simulation_values(seconds: float | None, fps: float, warmup: float | None, sets: Sequence[str],
                       default_seconds: float) -> tuple[float, float, float | None]:
    """(seconds, fps, warmup), checked; the overrides' syntax too, before any file is read."""
    from tidal.pipeline import config

    seconds = val.positive("seconds", default_seconds if seconds is None else seconds)
    fps = val.positive("fps", fps)
    warmup = None if warmup is None else val.non_negative("warmup", warmup)
    for item in sets:
        config.parse_override(item)
    return seconds, fps, warmup


def _formats(formats: Sequence[str] | str) -> tuple[str, ...]:
    items = formats.split(",") if isinstance(formats, str) else formats
    return tuple(str(f).strip() for f in items if str(f).strip())


def _folder_name(name: str) -> str:
    """A style's or a file's name as one safe path component (a user's style may be named anything)."""
    from tidal.pipeline.outputs import folder_name

    return folder_name(name)


def _breaths(breath: str, moves: bool) -> tuple[dict[str, Any], tuple[tuple[str, float], ...]]:
    """``apply``'s breath: (name → style or clip path, the styles' (name, exertion level))."""
    from tidal.pipeline import config

    if breath.lower().endswith(".npz"):
        if not Path(breath).is_file():
            raise InputError("breath", "be auto, a style preset, a style .toml or an existing clip.npz", breath)
        from tidal.pipeline.steps import load_input
        from tidal.skinning.clip import BreathClip

        clip = load_input(BreathClip, breath, "breath", "clip.npz")
        name = str(clip.meta.get("style", {}).get("name", "clip"))
        return {name: Path(breath)}, ((name, 0.0),)
    if breath in (AUTO_BREATH, LOOPS_BREATH) and moves:
        from tidal.characters.schedule import AUTO_STYLES

        return ({name: config.load_style(name) for name, _ in AUTO_STYLES},
                tuple((name, float(level)) for name, level in AUTO_STYLES))
    style = config.load_style(DEFAULT_STYLE if breath in (AUTO_BREATH, LOOPS_BREATH) else breath)
    return {style.name: style}, ((style.name, 0.0),)


@contextlib.contextmanager
def _command():
    """One command, all or nothing: on any failure, every file it published is put back."""
    from tidal.pipeline.outputs import journal

    with journal():
        yield


@contextlib.contextmanager
def _cluster(workers: int | None, scheduler: str | None):
    """A Dask client: of the scheduler at ``scheduler``, else of a local cluster of ``workers``
    single-threaded processes, closed (with the cluster) afterwards."""
    import distributed

    if scheduler:
        client, cluster = distributed.Client(scheduler), None
    else:
        cluster = distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                           processes=True, silence_logs=logging.CRITICAL)
        client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _verdicts(metrics: Mapping[str, Any]) -> tuple[tuple[str, str, str, bool | None], ...]:
    return tuple((t["quantity"], t["measured"], t["target"], t["met"]) for t in metrics.get("targets", ()))


def _result(command: str, folder: Path, results: Sequence, metrics: Mapping[str, Any] | None = None,
            verdicts: tuple = ()) -> Result:
    """A Result from the executor's TaskResults."""
    folders = {r.task.folder for r in results}
    written, files, timings = [], [], {}
    for r in results:
        declared = r.task.stage.outputs(r.task.config)
        written += [Path(r.task.folder) / name for name in r.written]
        files += [Path(r.task.folder) / name for name in dict.fromkeys([*declared, *r.written])]
        if r.ran:
            label = r.task.stage.name if len(folders) == 1 else f"{Path(r.task.folder).name}/{r.task.stage.name}"
            timings[label] = timings.get(label, 0.0) + r.seconds
    return Result(command=command, out=Path(folder), written=tuple(dict.fromkeys(written)),
                  files=tuple(dict.fromkeys(files)), timings=timings, metrics=dict(metrics or {}),
                  verdicts=tuple(verdicts))


__all__ = ["ALL_STYLES", "AUTO_BREATH", "Inspection", "LibraryResult", "Result", "apply", "export", "inspect",
           "library", "run", "simulate", "skin"]
