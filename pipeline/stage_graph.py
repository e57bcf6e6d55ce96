"""The stages of tidal, as data: what each reads, what it writes, what its key covers.

A :class:`Stage` names its input files, its output files (declared here once; every other module
reads the names from here or from ``exporters``), the part of the run's config it depends on and
the function that does its work (one module each in ``pipeline.steps``). A :class:`Task` is a stage
bound to an output folder, a config and input paths; executors (``pipeline.executors``) run lists
of tasks.

A task's key is a SHA-256 of its stage's config section, the bytes of its input files and the
source of every tidal module its step imports — found by reading the import statements of the
step's module and, recursively, of every tidal module it reaches (including imports inside
functions; ``core.sources``), so no list kept by hand can miss one. The output folder's
``manifest.json`` records, per stage, the key it last ran with and a hash of every file it wrote; a
stage whose key is unchanged and whose outputs are all present and unaltered is skipped.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from tidal.core.errors import InputError
from tidal.core.sources import closure, closure_digest
from tidal.exporters import EXPORT_MANIFEST_FILE, VAT_FILES, ExportOptions, export_files

if TYPE_CHECKING:   # the hints only: a stage imports its own configs' modules
    from tidal.sim.anatomy import AnatomyConfig
    from tidal.sim.control import BreathStyle
    from tidal.sim.secondary_model import SecondaryAnatomy
    from tidal.skinning.skin_stage import SkinConfig

from .files import (
    ALL_VOLUMES_PLOT_FILE,
    APPLY_FILE,
    BREATH_SCHEDULE_FILE,
    BREATH_SCORE_FILE,
    CHARACTER_GLTF_FILE,
    CHARACTER_PLOT_FILE,
    CHARACTER_USD_BINARY_FILE,
    CHARACTER_USD_FILE,
    CHARACTER_USDZ_FILE,
    CLIP_FILE,
    IMPACT_FILE,
    LIBRARY_BASIS_FILE,
    LIBRARY_CARD_FORMAT,
    LIBRARY_GLTF_FILE,
    LIBRARY_SUMMARY_FILE,
    LIBRARY_USD_FILE,
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    METRICS_FILE,
    PREVIEW_FILE,
    RECORDING_FILE,
    REPORT_FILE,
    RIBS_PLOT_FILE,
    SCHEDULE_PLOT_FILE,
    SECONDARY_FILE,
    SKIN_FILE,
    SKIN_METRICS_FILE,
    SKIN_NURBS_FILE,
    SKIN_PLOT_FILE,
    TORSO_PLOT_FILE,
    VOLUME_PLOT_FILE,
)

CHARACTER_FORMATS = ("usd", "gltf", "vat", "usdz")


def library_files(config: "RunConfig") -> tuple[str, ...]:
    """What the ``library`` stage writes for the clips named ``config.styles``."""
    return (LIBRARY_BASIS_FILE, LIBRARY_SUMMARY_FILE, LIBRARY_USD_FILE, LIBRARY_GLTF_FILE, *VAT_FILES,
            *(LIBRARY_CARD_FORMAT.format(name) for name in config.styles))


@dataclass(frozen=True)
class ApplyOptions:
    """How ``tidal apply`` writes a breathing character; checked when made.

    Attributes
    ----------
    fps : float [frames/s]
        The exported animation's rate, in [``MIN_FPS``, ``MAX_CLIP_FPS``] (``tidal.core.limits``).
    formats : tuple of str
        Any of ``CHARACTER_FORMATS``.
    usd_binary : bool
        ``character.usdc`` instead of ``character.usda``.
    breath : tuple of (str, float)
        The breath styles (name, exertion level): one plays throughout; several are blended by the
        motion's activity (``--breath auto``). Their clips are the stage's inputs ``breath:<name>``.
    usd_flatten : bool
        ``character.usda`` as one self-contained flattened file instead of a layer over the user's.
    animation : str or None
        The character file's animation to play: its name, ``"all"`` (each its own breathing
        animation), or None (the first whose name says idle, else the first).
    motion_units : str or None
        The BVH's units: ``m``, ``cm``, ``mm``, ``in``, ``ft`` or metres per unit as a number; None
        reads them from the posed motion.
    preview_scale : float
        ``preview.gif`` draws the breath this many times larger (1: the real offsets), in [1, 100].
    shot : bool
        The breath is the shot's own (one clip simulated from a breath score, ``--breath auto``
        with a motion that plays once): the stage also writes ``breath_score.json``.
    """

    fps: float = 30.0
    formats: tuple[str, ...] = ("usd", "gltf", "vat")
    usd_binary: bool = False
    breath: tuple[tuple[str, float], ...] = (("casual", 0.0),)
    usd_flatten: bool = False
    animation: str | None = None
    motion_units: str | None = None
    preview_scale: float = 1.0
    shot: bool = False

    def __post_init__(self) -> None:
        from tidal.core import validate as val
        from tidal.core.errors import InputError
        from tidal.core.limits import MAX_CLIP_FPS, MIN_FPS

        val.check_number("fps", self.fps, lo=MIN_FPS, hi=MAX_CLIP_FPS)
        val.check_number("preview_scale", self.preview_scale, lo=1.0, hi=100.0)
        if self.motion_units is not None:
            from tidal.characters.bvh import units_scale

            units_scale(self.motion_units)   # refuses a unit it cannot read, before any work
        if not self.formats or any(f not in CHARACTER_FORMATS for f in self.formats):
            raise InputError("formats", "be a comma-separated list of " + ", ".join(CHARACTER_FORMATS),
                             ",".join(self.formats))

    def vat_folders(self) -> tuple[str, ...]:
        """Where each style's vertex textures go: ``vat/`` for one style, ``vat/<style>/`` for several."""
        if len(self.breath) == 1:
            return ("vat",)
        return tuple(f"vat/{name}" for name, _ in self.breath)

    def files(self) -> tuple[str, ...]:
        """The files ``tidal apply`` writes with these options."""
        out = []
        if "usd" in self.formats:
            out.append(CHARACTER_USD_BINARY_FILE if self.usd_binary else CHARACTER_USD_FILE)
        if "usdz" in self.formats:
            out.append(CHARACTER_USDZ_FILE)
        if "gltf" in self.formats:
            out.append(CHARACTER_GLTF_FILE)
        if "vat" in self.formats:
            from tidal.exporters import VAT_FILES

            for folder in self.vat_folders():
                out += [folder + name[len("vat"):] for name in VAT_FILES]
            out.append(BREATH_SCHEDULE_FILE)
        if self.shot:
            out.append(BREATH_SCORE_FILE)
        return (*out, APPLY_FILE, CHARACTER_PLOT_FILE, PREVIEW_FILE, SCHEDULE_PLOT_FILE)

    def as_dict(self) -> dict:
        shot = {"shot": True} if self.shot else {}   # a loop's key as before
        return {"fps": self.fps, "formats": list(self.formats), "usd_binary": self.usd_binary,
                "breath": [list(b) for b in self.breath], "usd_flatten": self.usd_flatten,
                "animation": self.animation, "motion_units": self.motion_units, "preview_scale": self.preview_scale,
                **shot}


@dataclass(frozen=True)
class RunConfig:
    """Everything a plan of stages depends on, validated (``pipeline.config`` builds the parts).

    Attributes
    ----------
    style : sim.control.BreathStyle, sim.score.BreathScore (a shot) or None
    baseline : sim.control.BreathStyle or None
        The calm style a panting or forced-exhale style is judged against (``sim.measure.needs_baseline``).
    anatomy : sim.anatomy.AnatomyConfig or None
    seconds : float [s]
        Simulated time after the warm-up.
    fps : float [frames/s]
        Recording rate.
    warmup : float or None [s]
        Settling time before recording (None: the simulation's own).
    skin : skinning.skin_stage.SkinConfig or None
    secondary : sim.secondary_model.SecondaryAnatomy or None
        The secondary layer's anatomy (None: the shipped ``configs/anatomy/secondary.toml``).
    export : exporters.ExportOptions
    styles : tuple of str
        The styles compared in one picture by the ``volumes`` stage.
    apply : ApplyOptions
        How the ``apply`` stage writes a breathing character.
    """

    style: BreathStyle | None = None
    baseline: BreathStyle | None = None
    anatomy: AnatomyConfig | None = None
    seconds: float = 30.0
    fps: float = 60.0
    warmup: float | None = None
    skin: SkinConfig | None = None
    secondary: SecondaryAnatomy | None = None
    export: ExportOptions = field(default_factory=ExportOptions)
    styles: tuple[str, ...] = ()
    apply: ApplyOptions = field(default_factory=ApplyOptions)


@dataclass(frozen=True)
class Stage:
    """One stage of the pipeline.

    Attributes
    ----------
    name : str
    step : str
        The module of ``pipeline.steps`` whose ``run(config, inputs, out, progress)`` does the work:
        ``config`` a RunConfig, ``inputs`` input name → path, ``out`` a ``pipeline.outputs.OutputDir``
        to write the outputs into, ``progress`` whether to show progress bars.
    inputs : tuple of str
        Input names: by default the files of those names in the task's folder.
    outputs : callable (RunConfig) -> tuple of str
        The files it writes, relative to its folder.
    config_key : callable (RunConfig) -> mapping
        The JSON-able part of the config the stage depends on.
    publish_first : tuple of str
        Outputs moved into place before the others (a manifest that must list them first).
    """

    name: str
    step: str
    inputs: tuple[str, ...]
    outputs: Callable[[RunConfig], tuple[str, ...]]
    config_key: Callable[[RunConfig], Mapping[str, Any]]
    publish_first: tuple[str, ...] = ()

    @property
    def module(self) -> str:
        return f"tidal.pipeline.steps.{self.step}"

    def function(self) -> Callable[..., None]:
        """The step's ``run`` function (its module imported now)."""
        return importlib.import_module(self.module).run


def _fixed(*names: str) -> Callable[[RunConfig], tuple[str, ...]]:
    return lambda config: names


def _simulate_outputs(c: RunConfig) -> tuple[str, ...]:
    """The recording, its metrics and pictures; and, for a score (a shot), the score itself."""
    shot = c.style is not None and getattr(c.style, "breaths", None) is not None
    return (RECORDING_FILE, METRICS_FILE, VOLUME_PLOT_FILE, RIBS_PLOT_FILE) + ((BREATH_SCORE_FILE,) if shot else ())


def _simulate_key(c: RunConfig) -> dict:
    return {"style": c.style.to_mapping(), "anatomy": c.anatomy.data, "seconds": c.seconds, "fps": c.fps,
            "warmup": c.warmup, "baseline": None if c.baseline is None else c.baseline.to_mapping()}


def _step_key(step: str) -> Callable[[RunConfig], Mapping[str, Any]]:
    """The config section a step module states itself (its ``config_key(config)``), imported when the key
    is made, as :meth:`Stage.function` imports its ``run``: the steps import this module, and an import
    here would put the step's code in the key of every stage that does."""
    return lambda config: importlib.import_module(f"tidal.pipeline.steps.{step}").config_key(config)


STAGES: dict[str, Stage] = {s.name: s for s in (
    Stage("simulate", "simulate", (), _simulate_outputs, _simulate_key),
    Stage("impact", "impact", (), _fixed(IMPACT_FILE),
          lambda c: {"anatomy": c.anatomy.data, "seconds": c.seconds}),
    Stage("secondary", "secondary", (RECORDING_FILE,), _fixed(SECONDARY_FILE), _step_key("secondary")),
    Stage("skin", "skin", (RECORDING_FILE, SECONDARY_FILE), _fixed(SKIN_FILE, SKIN_NURBS_FILE),
          lambda c: {"skin": c.skin.surface_source()}),
    Stage("offsets", "offsets", (SKIN_FILE,), _fixed(CLIP_FILE, SKIN_PLOT_FILE, SKIN_METRICS_FILE),
          lambda c: {"skin": c.skin.source}),
    Stage("export", "export", (CLIP_FILE,), lambda c: (*export_files(c.export), EXPORT_MANIFEST_FILE),
          lambda c: {"export": c.export.as_dict()}, publish_first=(EXPORT_MANIFEST_FILE,)),
    Stage("report", "report", (METRICS_FILE, SKIN_METRICS_FILE, CLIP_FILE, VOLUME_PLOT_FILE, RIBS_PLOT_FILE,
                               SKIN_PLOT_FILE), _fixed(TORSO_PLOT_FILE, PREVIEW_FILE, REPORT_FILE), lambda c: {}),
    # every style's lung volume on one plot (paper Fig. 6): inputs are the styles' recordings
    Stage("volumes", "volumes", (), _fixed(ALL_VOLUMES_PLOT_FILE), lambda c: {"styles": list(c.styles)}),
    # a user's character breathing tidal's clips while its motion plays; inputs: breath:<style> (each
    # style's clip.npz), character (and rig, weights), motion, joint_map, whichever are given
    Stage("apply", "apply", (), lambda c: c.apply.files(), lambda c: {"apply": c.apply.as_dict()}),
    # a library's clips on one shared basis (``tidal library``): inputs are named by clip
    # (``config.styles``), each a clip.npz; the skin config gives the bound and the nominal rate
    Stage("library", "library", (), library_files,
          lambda c: {"clips": list(c.styles), "export": c.export.as_dict(), "fps": c.skin.fps,
                     "max_basis_error_mm": c.skin.max_basis_error_mm}),
)}


@dataclass(frozen=True)
class Task:
    """A stage to run into ``folder`` with ``config``; ``inputs`` maps input names to paths."""

    stage: Stage
    folder: Path
    config: RunConfig
    inputs: Mapping[str, Path]

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self.stage.outputs(self.config))

    def key(self) -> str:
        """The key of this task now: its config section, its inputs' bytes and its code."""
        return stage_key(self.stage, self.stage.config_key(self.config), self.inputs)


def task(stage: str, folder: str | Path, config: RunConfig, inputs: Mapping[str, str | Path] | None = None) -> Task:
    """A task of the named stage; inputs not given are the files of their names in ``folder``."""
    spec = STAGES[stage]
    folder = Path(folder)
    given = {k: Path(v) for k, v in (inputs or {}).items()}
    resolved = {name: given.get(name, folder / name) for name in spec.inputs}
    resolved.update({k: v for k, v in given.items() if k not in resolved})
    return Task(spec, folder, config, resolved)


# --------------------------------------------------------------------------------------------
# Keys


#: Digests this process has computed, by the file's (device, inode, size, mtime, ctime): a stage's
#: outputs are hashed when the manifest records them and again as the next stages' inputs. Any write
#: to a file, and any replacement of it, changes its ctime or inode, which no one can set back (a
#: same-size rewrite in place within one tick of the file system's clock would not; tidal never
#: rewrites in place, it publishes new files by rename).
_DIGESTS: dict[tuple[int, ...], str] = {}
_DIGESTS_KEPT = 4096   #: entries before the oldest are dropped (a library worker runs many tasks)


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex); a file unchanged since this process hashed it is not read."""
    with open(path, "rb") as fh:
        st = os.fstat(fh.fileno())
        key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        known = _DIGESTS.get(key)
        if known is not None:
            return known
        digest = hashlib.sha256()
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    if len(_DIGESTS) >= _DIGESTS_KEPT:
        del _DIGESTS[next(iter(_DIGESTS))]
    _DIGESTS[key] = digest.hexdigest()
    return _DIGESTS[key]


def code_modules(stage: Stage) -> list[str]:
    """Names of the tidal modules a stage's key covers (its step and all it imports:
    ``core.sources.closure``)."""
    return [name for name, _ in closure(stage.module)]


def code_version(stage: Stage) -> str:
    """SHA-256 over the sources of :func:`code_modules` (names and bytes): any edit changes it."""
    return closure_digest(stage.module)


def stage_key(stage: Stage, config: Mapping[str, Any], inputs: Mapping[str, str | Path]) -> str:
    """The key of ``stage`` for this config section, these input files (name → path) and its code."""
    payload = {"stage": stage.name, "config": config,
               "inputs": {name: file_digest(path) for name, path in sorted(inputs.items())},
               "code": code_version(stage)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


# --------------------------------------------------------------------------------------------
# The manifest


class Manifest:
    """The output folder's record of which stage ran with which key and wrote which files."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.stages: dict[str, dict] = {}
        path = self.folder / MANIFEST_FILE
        if path.is_file():
            try:
                data = json.loads(path.read_text())
                if isinstance(data, dict) and data.get("format") == MANIFEST_FORMAT:
                    self.stages = _valid_stages(data.get("stages"))
            except (ValueError, OSError):
                self.stages = {}   # unreadable: every stage reruns

    def is_current(self, stage: str, key: str) -> bool:
        """True when ``stage`` last ran with ``key`` and every file it wrote is there, unaltered."""
        entry = self.stages.get(stage)
        if not entry or entry.get("key") != key:
            return False
        for name, digest in entry.get("outputs", {}).items():
            path = self.folder / name
            if not path.is_file() or file_digest(path) != digest:
                return False
        return True

    def record(self, stage: str, key: str, outputs: Iterable[str]) -> None:
        """Note that ``stage`` ran with ``key`` and wrote ``outputs`` (names in the folder); saved at once."""
        files = {name: file_digest(self.folder / name) for name in outputs}
        self.stages[stage] = {"key": key, "outputs": dict(sorted(files.items()))}
        self.save()

    def recorded(self) -> dict[str, str]:
        """Every file (name → SHA-256) the stages recorded here wrote."""
        return {name: digest for entry in self.stages.values() for name, digest in entry.get("outputs", {}).items()}

    def forget(self, stage: str) -> None:
        self.stages.pop(stage, None)
        self.save()

    def save(self) -> None:
        from .outputs import replace_text

        replace_text(self.folder / MANIFEST_FILE,
                     json.dumps({"format": MANIFEST_FORMAT, "stages": self.stages}, sort_keys=True, indent=2) + "\n")


def _valid_stages(stages: Any) -> dict[str, dict]:
    """The entries of a manifest's ``stages`` that have the form tidal writes (a key and a table of
    file names to hex digests); anything else (a damaged or hand-edited manifest) is dropped, so its
    stage reruns."""
    if not isinstance(stages, dict):
        return {}
    valid = {}
    for name, entry in stages.items():
        if (isinstance(entry, dict) and isinstance(entry.get("key"), str) and isinstance(entry.get("outputs"), dict)
                and all(isinstance(k, str) and isinstance(v, str) for k, v in entry["outputs"].items())):
            valid[name] = {"key": entry["key"], "outputs": dict(entry["outputs"])}
    return valid


def export_manifest_files(folder: str | Path) -> dict[str, str]:
    """The files (name → SHA-256) an earlier export recorded in ``folder``'s export manifest; {} when none."""
    path = Path(folder) / EXPORT_MANIFEST_FILE
    try:
        files = json.loads(path.read_text()).get("files", {}) if path.is_file() else {}
    except (ValueError, AttributeError, OSError):
        files = {}
    if not isinstance(files, dict):
        return {}
    return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str)}


def check_unchanged(folder: str | Path, names: Iterable[str], recorded: Mapping[str, str]) -> None:
    """Refuse to replace an output whose bytes no longer match what tidal recorded writing it.

    Such a file was edited (or replaced) by someone since: it is the user's now, and rerunning must
    not silently destroy the edit (the command's ``--force`` replaces it).

    Parameters
    ----------
    folder : str or Path
    names : iterable of str
        The files about to be written, relative to ``folder``.
    recorded : mapping of str to str
        Name → SHA-256 that tidal recorded (a manifest's).

    Raises
    ------
    core.errors.InputError
        Field ``out``, naming the first changed file.
    """
    folder = Path(folder)
    for name in names:
        path = folder / name
        if name in recorded and path.is_file() and not path.is_symlink() and file_digest(path) != recorded[name]:
            raise InputError("out", "hold only files tidal wrote to replace them (this one changed since; "
                                    "rerun with --force to replace it)", path.as_posix())
