"""The ``tidal`` command line.

Commands: ``tidal run`` (the default job: simulate, skin and export a style into ``out/<style>/``,
cached per stage), ``tidal simulate`` (one style or one test scenario), ``tidal skin`` (a recording
into a skin and a looping clip), ``tidal export`` (a clip into USD, EXR vertex textures and glTF),
``tidal inspect`` (what a file is) and ``tidal styles`` (the shipped presets).

Exit status: 0 on success; 2 on bad input (a flag, a config file, a config value, an output folder)
with one line ``tidal: error: <field> must <rule>, got <value>`` on stderr and no files written;
3 when the simulation diverges, again with one line and no files; 130 when interrupted.
All input is checked before the simulation starts, so mistakes are reported at once.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable, NoReturn, Sequence

from sim.validate import ConfigError

from . import config
from .outputs import OutputDir

PROG = "tidal"
EXIT_OK = 0
EXIT_BAD_INPUT = 2  #: the status argparse and most Unix tools give a usage error
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130  #: 128 + SIGINT, as shells report it

DEFAULT_STYLE = "casual"
DEFAULT_SECONDS = 30.0  #: simulated time of a style run [s]
DEFAULT_IMPACT_SECONDS = 3.0  #: simulated time of the impact scenario [s]
DEFAULT_FPS = 60.0  #: recording rate [frames/s]
DEFAULT_OUT_ROOT = Path("out")

RECORDING_FILE = "recording.npz"
METRICS_FILE = "metrics.json"
VOLUME_PLOT_FILE = "volume.png"
RIBS_PLOT_FILE = "ribs.png"

_UNSAFE_FOLDER_CHARS = re.compile(r"[^A-Za-z0-9_.-]+")  # a style name used as a folder name


class UsageError(Exception):
    """A command-line mistake found by argparse (unknown flag, value not a number, ...)."""


class CommandFailed(Exception):
    """A command could not finish; carries the one-line message and the exit status."""

    def __init__(self, exit_status: int, message: str):
        super().__init__(message)
        self.exit_status = exit_status


class _Parser(argparse.ArgumentParser):
    """argparse, but a mistake becomes one ``tidal: error:`` line instead of usage text and exit."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


# --------------------------------------------------------------------------------------------
# Entry point


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tidal`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        return _fail(EXIT_BAD_INPUT, str(err))
    except SystemExit as done:  # --help prints and exits through argparse
        return done.code if isinstance(done.code, int) else EXIT_OK
    try:
        return args.handler(args)
    except ConfigError as err:
        return _fail(EXIT_BAD_INPUT, str(err))
    except CommandFailed as err:
        return _fail(err.exit_status, str(err))
    except KeyboardInterrupt:
        return _fail(EXIT_INTERRUPTED, "interrupted")


def _fail(status: int, message: str) -> int:
    # Exactly one line, whatever the message holds, so scripts can grep it and humans read it.
    print(f"{PROG}: error: {' '.join(message.splitlines())}", file=sys.stderr)
    return status


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of all ``tidal`` commands."""
    parser = _Parser(prog=PROG, description="Physically based human breathing, turned into "
                                             "breath offsets for characters.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = commands.add_parser("run", help="simulate, skin and export the casual breath into out/casual/",
                              description="The default job: simulate a breath style (casual unless "
                                          "--style says otherwise), skin it into a looping clip and "
                                          "export USD, EXR vertex textures and glTF, all into one folder.")
    _add_simulation_flags(run)
    run.add_argument("--force", action="store_true", help="rerun every stage even when nothing changed")
    # --style also takes "all": every preset, each into out/<style>/ (and --out names the root)
    run.set_defaults(handler=_cmd_run)

    simulate = commands.add_parser("simulate", help="simulate one breath style or a test scenario",
                                   description="Simulate a breath style and write recording.npz, "
                                               "metrics.json, volume.png and ribs.png.")
    _add_simulation_flags(simulate)
    simulate.add_argument("--scenario", choices=sorted(_SCENARIOS),
                          help="run a test scenario instead of a breath: impact (a blow to the "
                               "belly; writes impact.json into out/impact/ unless --out is given; "
                               "uses --seconds, --anatomy and --set only)")
    simulate.set_defaults(handler=_cmd_simulate)

    skin = commands.add_parser("skin", help="turn a recording into a skin and a looping breath clip",
                               description="Skin a torso recording: secondary layer, NURBS skin with fat, "
                                           "looping pose-independent offsets. Writes skin.npz, clip.npz, "
                                           "skin_change.png, skin_rest_nurbs.json and skin_metrics.json.")
    skin.add_argument("--recording", required=True, metavar="FILE.npz", help="a recording.npz of tidal simulate")
    skin.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the recording's)")
    skin.add_argument("--fps", type=float, default=None, metavar="N",
                      help="frame rate of the skin and the clip (default 30, from the skin config)")
    skin.add_argument("--skin-config", default=None, metavar="FILE.toml",
                      help="skin config (default: the shipped skin.toml)")
    skin.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                      help="override a skin config value (fat.thickness=6, mesh.u_resolution=96); repeatable")
    skin.add_argument("--quiet", action="store_true", help="print nothing on success")
    skin.set_defaults(handler=_cmd_skin)

    export = commands.add_parser("export", help="write a breath clip as USD, EXR vertex textures and glTF",
                                 description="Export clip.npz: USD blend shapes (breath.usda) and a point "
                                             "cache (breath_points.usdc), EXR vertex-animation textures "
                                             "(vat/), glTF morph targets (breath.glb).")
    export.add_argument("--clip", required=True, metavar="FILE.npz", help="a clip.npz of tidal skin")
    export.add_argument("--formats", default=",".join(EXPORT_FORMATS), metavar="LIST",
                        help=f"comma-separated, any of {', '.join(EXPORT_FORMATS)} (default: all)")
    export.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the clip's)")
    export.add_argument("--units", default="m", metavar="m|cm",
                        help="USD units: metres or centimetres (points and metersPerUnit together)")
    export.add_argument("--usd-binary", action="store_true", help="write breath.usdc instead of breath.usda")
    export.add_argument("--vat-space", default="object", metavar="object|tangent",
                        help="offsets in the rest (object) frame or each vertex's tangent frame")
    export.add_argument("--vat-max-width", type=int, default=4096, metavar="N",
                        help="widest vertex texture (texels); rows wrap beyond it (default 4096, at most 8192)")
    export.add_argument("--quiet", action="store_true", help="print nothing on success")
    export.set_defaults(handler=_cmd_export)

    inspect = commands.add_parser("inspect", help="summarise a file tidal wrote (npz, USD, EXR, glTF, JSON)")
    inspect.add_argument("file", metavar="FILE")
    inspect.set_defaults(handler=_cmd_inspect)

    styles = commands.add_parser("styles", help="list the breath-style presets and their values")
    styles.set_defaults(handler=_cmd_styles)
    return parser


def _add_simulation_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--style", default=DEFAULT_STYLE, metavar="NAME|FILE.toml",
                        help=f"a preset ({', '.join(config.preset_names())}) or a style TOML file "
                             f"(default {DEFAULT_STYLE})")
    parser.add_argument("--seconds", type=float, default=None, metavar="S",
                        help=f"simulated time after warm-up [s] (default {DEFAULT_SECONDS:g}; "
                             f"{DEFAULT_IMPACT_SECONDS:g} for --scenario impact)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, metavar="N",
                        help=f"recorded frames per second (default {DEFAULT_FPS:g})")
    parser.add_argument("--warmup", type=float, default=None, metavar="S",
                        help="simulated settling time before recording starts [s] "
                             "(default: the simulation's own)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="output folder (default out/<style>)")
    parser.add_argument("--anatomy", default=None, metavar="FILE.toml",
                        help=f"anatomy config (default: the shipped {config.DEFAULT_ANATOMY_FILE})")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, VALUE in TOML syntax; repeatable. Keys name "
                             "the anatomy (muscles.intercostals.kpe=40) or, prefixed with style., "
                             "the breath style (style.rate_bpm=20)")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success, no progress bar")


# --------------------------------------------------------------------------------------------
# Commands


RUN_LOG_FILE = "run.log"
ALL_STYLES = "all"


class _Tee:
    """Writes to the terminal (unless quiet) and to the run's log file."""

    def __init__(self, stream, log, quiet: bool):
        self.stream, self.log, self.quiet = stream, log, quiet

    def write(self, text: str) -> int:
        if not self.quiet:
            self.stream.write(text)
        self.log.write(text)
        return len(text)

    def flush(self) -> None:
        self.stream.flush()
        self.log.flush()


def _cmd_run(args: argparse.Namespace) -> int:
    """simulate → skin → export → report for one style (or every preset with --style all), each stage
    skipped when its key is unchanged; a log of the run goes to <folder>/run.log."""
    import contextlib

    args.scenario = None
    seconds = _positive("--seconds", DEFAULT_SECONDS if args.seconds is None else args.seconds)
    fps = _positive("--fps", args.fps)
    warmup = None if args.warmup is None else _non_negative("--warmup", args.warmup)
    for item in args.sets:
        config.parse_override(item)
    names = config.preset_names() if args.style == ALL_STYLES else [args.style]
    root = Path(args.out) if args.out else DEFAULT_OUT_ROOT
    plans = []
    for name in names:   # check every style before running any
        style_sets, anatomy_sets = config.split_overrides(args.sets)
        skin_sets = [s[len("skin."):] for s in anatomy_sets if s.startswith("skin.")]
        anatomy_sets = [s for s in anatomy_sets if not s.startswith("skin.")]
        style = config.load_style(name, style_sets)
        anatomy = config.load_anatomy(args.anatomy, anatomy_sets)
        _check_recording_size(style, anatomy, seconds, fps)
        if seconds < 2.0 * style.period_s + 1.0 / fps:   # the skin stage cuts a whole breath from two
            raise ConfigError("--seconds", f"cover more than two breaths of {style.name} "
                                           f"({2 * style.period_s:g} s) for the skin stage", seconds)
        skin_cfg = config.load_skin_config(None, skin_sets)
        single = args.style != ALL_STYLES and args.out
        folder = Path(args.out) if single else root / _folder_name(style.name)
        plans.append((name, style, anatomy, skin_cfg, style_sets, anatomy_sets, folder))
    for plan in plans:
        folder = plan[-1]
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / RUN_LOG_FILE, "a", encoding="utf-8") as log, \
                contextlib.redirect_stdout(_Tee(sys.stdout, log, args.quiet)):
            print(f"== tidal run: {plan[1].name} into {folder.as_posix()}/")
            status = _run_stages(args, seconds, fps, warmup, *plan)
        if status != EXIT_OK:
            return status
    volumes = [p[-1] / VOLUME_PLOT_FILE for p in plans]
    if len(plans) > 1:
        from sim.recording import Recording

        from .plots import plot_volume

        recordings = {p[1].name: Recording.load_npz(p[-1] / RECORDING_FILE) for p in plans}
        combined = root / "volume_all_styles.png"
        plot_volume(recordings, combined)
        volumes = [combined] * len(plans)
    for plan, volume in zip(plans, volumes):
        status = _report_stage(args, plan[-1], volume)
        if status != EXIT_OK:
            return status
    return EXIT_OK


def _run_stages(args, seconds, fps, warmup, name, style, anatomy, skin_cfg, style_sets, anatomy_sets,
                folder) -> int:
    """simulate → secondary → skin → offsets → export into ``folder``; each stage runs only when its
    key (its config, the bytes of its inputs and its code) differs from the manifest's."""
    from .stages import Manifest, stage_key

    manifest = Manifest(folder)
    quiet = bool(args.quiet)

    def simulate() -> int:
        sim_args = argparse.Namespace(**{**vars(args), "style": name, "out": str(folder), "seconds": seconds,
                                         "sets": [f"style.{s}" for s in style_sets] + anatomy_sets})
        return _cmd_simulate(sim_args)

    def export() -> int:
        return _cmd_export(build_parser().parse_args(["export", "--clip", str(folder / CLIP_FILE),
                                                      "--out", str(folder), *(["--quiet"] if quiet else [])]))

    # (stage, its config, its input files, how to run it, what it writes); a key reads the bytes of
    # its inputs, so each is made only once the stage before has written them
    stages = [
        ("simulate", {"style": style.to_mapping(), "anatomy": anatomy.data, "seconds": seconds, "fps": fps,
                      "warmup": warmup}, {}, simulate,
         (RECORDING_FILE, METRICS_FILE, VOLUME_PLOT_FILE, RIBS_PLOT_FILE)),
        ("secondary", {}, {"recording": RECORDING_FILE}, lambda: _secondary_stage(folder, quiet),
         (SECONDARY_FILE,)),
        ("skin", {"skin": skin_cfg.surface_source()}, {"recording": RECORDING_FILE, "secondary": SECONDARY_FILE},
         lambda: _surface_stage(folder, skin_cfg, quiet), (SKIN_FILE, SKIN_NURBS_FILE)),
        ("offsets", {"skin": skin_cfg.source}, {"skin": SKIN_FILE}, lambda: _offsets_stage(folder, skin_cfg, quiet),
         (CLIP_FILE, SKIN_PLOT_FILE, SKIN_METRICS_FILE)),
        ("export", {"formats": list(EXPORT_FORMATS)}, {"clip": CLIP_FILE}, export,
         (*_export_targets(EXPORT_FORMATS, False), EXPORT_MANIFEST)),
    ]
    for stage, stage_config, inputs, run, outputs in stages:
        key = stage_key(stage, stage_config, {k: folder / n for k, n in inputs.items()})
        if args.force or not manifest.is_current(stage, key):
            manifest.forget(stage)
            status = run()
            if status != EXIT_OK:
                return status
            manifest.record(stage, key, [folder / n for n in outputs])
        else:
            print(f"{stage}: up to date (skipped)")
    return EXIT_OK


def _secondary_stage(folder: Path, quiet: bool) -> int:
    """recording.npz → secondary.npz: the shoulders, arms and soft bodies over the recording."""
    from skinning.stage import make_secondary

    recording = _load_recording(str(folder / RECORDING_FILE))
    with OutputDir(folder) as out:
        secondary = _unless_diverged(make_secondary, recording, progress=not quiet)
        secondary.save_npz(out.path(SECONDARY_FILE))
    if not quiet:
        worst = max(secondary.volume_error_max.values())
        print(f"secondary: {len(secondary.meshes)} soft bodies over {secondary.time.shape[0]} frames, "
              f"volume kept within {100 * worst:.3f} %; wrote {_written_list(folder, out.written)}")
    return EXIT_OK


def _surface_stage(folder: Path, skin_cfg: Any, quiet: bool) -> int:
    """recording.npz + secondary.npz → skin.npz (the skin at the output rate) and the rest NURBS."""
    from sim.secondary import SecondaryRecording
    from skinning.nurbs import save_geomdl_json
    from skinning.stage import make_surface

    recording = _load_recording(str(folder / RECORDING_FILE))
    secondary = _load_npz_value(SecondaryRecording, str(folder / SECONDARY_FILE), "secondary", SECONDARY_FILE)
    with OutputDir(folder) as out:
        surface = make_surface(recording, secondary, skin_cfg, progress=not quiet)
        surface.skin.save_npz(out.path(SKIN_FILE))
        save_geomdl_json(surface.rest_control_net, surface.layout, out.path(SKIN_NURBS_FILE))
    if not quiet:
        frames = surface.skin.frames
        print(f"skin: {frames.shape[1]} vertices over {frames.shape[0]} frames at {skin_cfg.fps:g} fps; "
              f"wrote {_written_list(folder, out.written)}")
    return EXIT_OK


def _offsets_stage(folder: Path, skin_cfg: Any, quiet: bool) -> int:
    """skin.npz → clip.npz (one looping breath of offsets and its blend shapes), its picture and metrics."""
    from skinning.clip import SkinFrames
    from skinning.stage import make_clip, skin_metrics, skin_target_rows

    from .plots import plot_skin_change

    skin = _load_npz_value(SkinFrames, str(folder / SKIN_FILE), "skin", SKIN_FILE)
    with OutputDir(folder) as out:
        clip = make_clip(skin, skin_cfg)
        metrics = skin_metrics(clip)
        clip.save_npz(out.path(CLIP_FILE))
        plot_skin_change(clip, out.path(SKIN_PLOT_FILE))
        out.write_json(SKIN_METRICS_FILE, metrics)
    if not quiet:
        _print_clip_summary(metrics, skin_cfg.fps)
        print(format_target_table(skin_target_rows(metrics, clip.meta["style"]["name"])))
        print(f"wrote {_written_list(folder, out.written)}")
    return EXIT_OK


def _print_clip_summary(metrics: dict[str, Any], fps: float) -> None:
    m = metrics
    print(f"offsets: {m['vertices']} vertices, loop of {m['frames']} frames at {fps:g} fps "
          f"(seam {m['loop_seam_mm']:.3f} mm), {m['basis_components']} basis components in {m['basis_shapes']} shapes "
          f"(largest error {m['basis_max_error_mm']:.3f} mm)")


def _report_stage(args, folder: Path, volume_png: Path) -> int:
    """report.html and torso.png, rebuilt when any picture or metric behind them changed."""
    import json

    from .report import REPORT_FILE, TORSO_PLOT_FILE, plot_torso, write_report
    from .stages import Manifest, stage_key

    manifest = Manifest(folder)
    inputs = {"metrics": folder / METRICS_FILE, "skin_metrics": folder / SKIN_METRICS_FILE,
              "clip": folder / CLIP_FILE, "volume": volume_png, "ribs": folder / RIBS_PLOT_FILE,
              "skin_change": folder / SKIN_PLOT_FILE}
    key = stage_key("report", {}, inputs)
    if not args.force and manifest.is_current("report", key):
        if not args.quiet:
            print(f"report: up to date (skipped): {(folder / REPORT_FILE).as_posix()}")
        return EXIT_OK
    manifest.forget("report")
    with OutputDir(folder) as out:
        clip = _load_clip(str(folder / CLIP_FILE))
        plot_torso(clip, out.path(TORSO_PLOT_FILE))
        images = {"Lung volume over time (Fig. 6)": volume_png,
                  "Rib rotations, right side (Fig. 9)": folder / RIBS_PLOT_FILE,
                  "Skin cross-sections at four phases and the largest offsets (Fig. 8)": folder / SKIN_PLOT_FILE,
                  "The torso at full exhale and full inhale, coloured by offset (Fig. 2)": out.path(TORSO_PLOT_FILE)}
        from skinning.stage import skin_target_rows

        metrics = json.loads((folder / METRICS_FILE).read_text())
        skin_metrics = json.loads((folder / SKIN_METRICS_FILE).read_text())
        skin_rows = [{"quantity": q, "measured": v, "target": t, "met": ok}
                     for q, v, t, ok in skin_target_rows(skin_metrics, str(metrics.get("style")))]
        write_report(folder, images, {**metrics, "targets": metrics.get("targets", []) + skin_rows},
                     skin_metrics, out.path(REPORT_FILE))
    manifest.record("report", key, [folder / TORSO_PLOT_FILE, folder / REPORT_FILE])
    if not args.quiet:
        print(f"report: {(folder / REPORT_FILE).as_posix()}")
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    seconds_default = DEFAULT_IMPACT_SECONDS if args.scenario else DEFAULT_SECONDS
    seconds = _positive("--seconds", seconds_default if args.seconds is None else args.seconds)
    fps = _positive("--fps", args.fps)
    warmup = None if args.warmup is None else _non_negative("--warmup", args.warmup)
    for item in args.sets:  # syntax first, before any file is read
        config.parse_override(item)
    style_sets, anatomy_sets = config.split_overrides(args.sets)

    if args.scenario:
        return _SCENARIOS[args.scenario](args, seconds, anatomy_sets)

    style = config.load_style(args.style, style_sets)
    anatomy = config.load_anatomy(args.anatomy, anatomy_sets)
    _check_recording_size(style, anatomy, seconds, fps)
    out_folder = Path(args.out) if args.out else DEFAULT_OUT_ROOT / _folder_name(style.name)
    with OutputDir(out_folder) as out:
        model = _build_model(args.anatomy, anatomy_sets)
        # Imported after all input is validated: bad input never waits for (or depends on) them.
        from sim.measure import (BASELINE_FPS, BASELINE_SECONDS_BREATHS, BASELINE_STYLE, compute_metrics,
                                 needs_baseline, target_rows)
        from sim.simulate import simulate

        from .plots import plot_ribs, plot_volume

        started = time.perf_counter()
        recording = _unless_diverged(simulate, model, style, seconds, fps=fps, warmup_s=warmup,
                                     progress=not args.quiet)
        # wall_seconds and the real-time factor time the stepping loop alone (what the model costs);
        # the whole command, model building and kernel loading included, is total_wall_seconds.
        metrics = compute_metrics(recording, model, style)
        metrics["total_wall_seconds"] = time.perf_counter() - started
        baseline = None
        if needs_baseline(style.name):
            # panting and forced exhale are judged against calm breathing of the same torso
            casual = config.load_style(BASELINE_STYLE)
            base_rec = _unless_diverged(simulate, model, casual, BASELINE_SECONDS_BREATHS * casual.period_s,
                                        fps=BASELINE_FPS)
            baseline = compute_metrics(base_rec, model, casual)
            metrics["baseline"] = {key: baseline[key] for key in ("style", "tidal_volume_l",
                                                                   "end_expiratory_volume_l")}
        metrics["targets"] = [{"quantity": q, "measured": m, "target": t, "met": ok}
                              for q, m, t, ok in target_rows(metrics, baseline)]

        recording.save_npz(out.path(RECORDING_FILE))
        out.write_json(METRICS_FILE, metrics)
        plot_volume({style.name: recording}, out.path(VOLUME_PLOT_FILE))
        plot_ribs(recording, out.path(RIBS_PLOT_FILE))
    if not args.quiet:
        print(_run_summary(style.name, metrics))
        print(format_target_table([(r["quantity"], r["measured"], r["target"], r["met"])
                                   for r in metrics["targets"]]))
        print(f"wrote {_written_list(out_folder, out.written)}")
    return EXIT_OK


def _run_impact(args: argparse.Namespace, seconds: float, anatomy_sets: list[str]) -> int:
    """The impact scenario: a blow to the belly; the gut must keep its volume (paper Sec. 6)."""
    out_folder = Path(args.out) if args.out else DEFAULT_OUT_ROOT / "impact"
    with OutputDir(out_folder) as out:
        model = _build_model(args.anatomy, anatomy_sets)
        from sim.scenarios import run_impact

        result = _unless_diverged(run_impact, model, seconds=seconds)
        out.write_json("impact.json", result)
    if not args.quiet:
        from sim.measure import GUT_ERROR_IMPACT

        error = float(result["gut_volume_error_max"])
        print(f"impact: {result['ball_mass_kg']:g} kg ball at {result['impact_speed_m_s']:.2f} m/s, peak contact "
              f"force {result['peak_contact_force_n']:.0f} N")
        print(format_target_table([("gut volume error through the impact", f"{100.0 * error:.2f} %",
                                    f"≤ {100 * GUT_ERROR_IMPACT:g} %", error <= GUT_ERROR_IMPACT)]))
        print(f"wrote {_written_list(out_folder, out.written)}")
    return EXIT_OK


#: test scenarios of ``tidal simulate --scenario``, by name
_SCENARIOS: dict[str, Callable[[argparse.Namespace, float, list[str]], int]] = {"impact": _run_impact}


SKIN_FILE, CLIP_FILE, SKIN_PLOT_FILE = "skin.npz", "clip.npz", "skin_change.png"
SKIN_NURBS_FILE, SKIN_METRICS_FILE = "skin_rest_nurbs.json", "skin_metrics.json"
SECONDARY_FILE = "secondary.npz"  #: written by tidal run's secondary stage only


def _cmd_skin(args: argparse.Namespace) -> int:
    for item in args.sets:
        config.parse_override(item)
    sets = list(args.sets)
    if args.fps is not None:
        sets.append(f"offsets.fps={_positive('--fps', args.fps)!r}")
    skin_cfg = config.load_skin_config(args.skin_config, sets)
    recording = _load_recording(args.recording)
    out_folder = Path(args.out) if args.out else Path(args.recording).parent
    with OutputDir(out_folder) as out:
        from skinning.nurbs import save_geomdl_json
        from skinning.stage import check_recording, make_skin

        from .plots import plot_skin_change

        check_recording(recording)
        started = time.perf_counter()
        result = _unless_diverged(make_skin, recording, skin_cfg, progress=not args.quiet)
        metrics, seconds = result.metrics, time.perf_counter() - started
        result.skin.save_npz(out.path(SKIN_FILE))
        result.clip.save_npz(out.path(CLIP_FILE))
        plot_skin_change(result.clip, out.path(SKIN_PLOT_FILE))
        save_geomdl_json(result.rest_control_net, result.layout, out.path(SKIN_NURBS_FILE))
        out.write_json(SKIN_METRICS_FILE, metrics)
    if not args.quiet:
        print(f"skin: secondary layer, skin and offsets in {seconds:.1f} s")
        _print_clip_summary(result.metrics, skin_cfg.fps)
        m = result.metrics
        from skinning.stage import skin_target_rows

        print(format_target_table(skin_target_rows(m, result.clip.meta["style"]["name"])))
        print(f"wrote {_written_list(out_folder, out.written)}")
    return EXIT_OK


EXPORT_FORMATS = ("usd", "vat", "gltf")
EXPORT_MANIFEST = "export_manifest.json"  #: what tidal export wrote (with hashes): only those it replaces


def _export_targets(formats: Sequence[str], binary_usd: bool) -> list[str]:
    names = []
    if "usd" in formats:
        names += ["breath.usdc" if binary_usd else "breath.usda", "breath_points.usdc"]
    if "vat" in formats:
        names += ["vat/offsets.exr", "vat/normals.exr", "vat/vat.json", "vat/mesh.glb", "vat/mesh.usda"]
    if "gltf" in formats:
        names += ["breath.glb"]
    return names


def _export_manifest_files(folder: Path) -> dict[str, str]:
    """The files (name → SHA-256) an earlier tidal export recorded in ``folder``; {} when none."""
    import json

    path = folder / EXPORT_MANIFEST
    try:
        files = json.loads(path.read_text()).get("files", {}) if path.is_file() else {}
    except (ValueError, AttributeError):
        files = {}
    return files if isinstance(files, dict) else {}


def _check_not_foreign(folder: Path, names: Sequence[str]) -> None:
    """Refuse to replace a file tidal export did not write: one not listed in the folder's export
    manifest (which is moved into place before the files it lists, so a run cut short still owns
    what it had begun to write)."""
    listed = _export_manifest_files(folder)
    for name in names:
        target = folder / name
        if target.exists() and (name not in listed or not target.is_file()):
            raise ConfigError("--out", "not hold files tidal export did not write (move or delete it)",
                              target.as_posix())


def _cmd_export(args: argparse.Namespace) -> int:
    import hashlib

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    if not formats or any(f not in EXPORT_FORMATS for f in formats):
        raise ConfigError("--formats", "be a comma-separated list of " + ", ".join(EXPORT_FORMATS), args.formats)
    if args.units not in ("m", "cm"):
        raise ConfigError("--units", "be m or cm", args.units)
    if args.vat_space not in ("object", "tangent"):
        raise ConfigError("--vat-space", "be object or tangent", args.vat_space)
    if not 1 <= args.vat_max_width <= 8192:
        raise ConfigError("--vat-max-width", "be in [1, 8192]", args.vat_max_width)
    clip = _load_clip(args.clip)
    out_folder = Path(args.out) if args.out else Path(args.clip).parent
    names = _export_targets(formats, args.usd_binary)
    _check_not_foreign(out_folder, names)
    with OutputDir(out_folder, publish_first=(EXPORT_MANIFEST,)) as out:
        from exporters import check_clip

        check_clip(clip)
        started = time.perf_counter()
        if "usd" in formats:
            from exporters.usd import write_point_cache, write_usd

            write_usd(clip, out.path(names[0]), units=args.units, binary=args.usd_binary)
            write_point_cache(clip, out.path("breath_points.usdc"), units=args.units)
        if "vat" in formats:
            from exporters.vat import write_vat

            write_vat(clip, out.root, space=args.vat_space, max_width=args.vat_max_width)
        if "gltf" in formats:
            from exporters.gltf import write_gltf

            write_gltf(clip, out.path("breath.glb"))
        seconds = time.perf_counter() - started
        staged = {n: out.root / n for n in names}
        missing = [n for n, p in staged.items() if not p.is_file()]
        if missing:
            raise CommandFailed(1, f"export did not write {', '.join(missing)}")
        files = {n: d for n, d in _export_manifest_files(out_folder).items() if (out_folder / n).is_file()}
        files.update({n: hashlib.sha256(p.read_bytes()).hexdigest() for n, p in staged.items()})
        out.write_json(EXPORT_MANIFEST, {"clip": Path(args.clip).name, "formats": formats,
                                         "files": dict(sorted(files.items()))})
    if not args.quiet:
        sizes = ", ".join(f"{n} {(out_folder / n).stat().st_size / 1e6:.2f} MB" for n in names)
        print(f"exported {clip.frame_count} frames, {clip.basis.shape[0]} shapes in {seconds:.2f} s: {sizes}")
        print(f"wrote {_written_list(out_folder, out.written)}")
    return EXIT_OK


def _load_npz_value(kind: type, path: str, flag: str, name: str) -> Any:
    """``kind.load_npz(path)``; a missing, foreign or incomplete file is bad input (exit 2)."""
    source = Path(path)
    if not source.is_file():
        raise ConfigError(flag, f"be an existing {name} file", path)
    try:
        return kind.load_npz(source)
    except (ValueError, OSError, KeyError) as err:
        raise ConfigError(flag, f"be a {name} of this version of tidal ({err})", path) from None


def _load_recording(path: str) -> Any:
    from sim.recording import Recording

    return _load_npz_value(Recording, path, "--recording", "recording.npz")


def _load_clip(path: str) -> Any:
    from skinning.clip import BreathClip

    return _load_npz_value(BreathClip, path, "--clip", "clip.npz")


def _cmd_inspect(args: argparse.Namespace) -> int:
    from .inspect import describe

    print("\n".join(describe(args.file)))
    return EXIT_OK


def _cmd_styles(args: argparse.Namespace) -> int:
    styles = [config.load_style(name) for name in config.preset_names()]
    header = ("style", "rate [b/min]", "inhale:exhale", "diaphragm r", "intercostals r", "rectus r")
    rows = [(s.name, f"{s.rate_bpm:g}", f"{s.inhale_exhale_ratio:.2f}",
             f"{s.diaphragm_r:.2f} ({s.diaphragm_waveform})",
             f"{s.intercostal_r_mean:.2f} ± {s.intercostal_r_amplitude:.2f} ({s.intercostal_waveform})",
             "off" if s.rectus_r is None else f"{s.rectus_r:.2f} (exhale)") for s in styles]
    print(_format_table(header, rows))
    for style in styles:
        print(f"  {style.name}: {style.description}")
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# Helpers


def _check_recording_size(style: Any, anatomy: Any, seconds: float, fps: float) -> None:
    """Frames must land on simulation steps, and a recording must hold a whole breath to be measured."""
    from sim.simulate import steps_per_frame

    rate = 1.0 / float(anatomy.data["timestep"])
    if fps > rate or steps_per_frame(1.0 / rate, fps) is None:
        raise ConfigError("--fps", f"divide the simulation's step rate of {rate:g} Hz (e.g. 30, 60, 120)", fps)
    if seconds + 1e-9 < style.period_s:
        raise ConfigError("--seconds", f"cover at least one breath of {style.name} ({style.period_s:g} s)", seconds)


def _positive(flag: str, value: float) -> float:
    """``value`` if it is a finite number > 0, else ConfigError naming ``flag``."""
    if not math.isfinite(value):
        raise ConfigError(flag, "be a finite number", value)
    if value <= 0:
        raise ConfigError(flag, "be positive", value)
    return value


def _non_negative(flag: str, value: float) -> float:
    """``value`` if it is a finite number >= 0, else ConfigError naming ``flag``."""
    if not math.isfinite(value):
        raise ConfigError(flag, "be a finite number", value)
    if value < 0:
        raise ConfigError(flag, "be non-negative", value)
    return value


def _build_model(anatomy_path: str | None, anatomy_sets: list[str]) -> Any:
    """Validate the anatomy config, then build the torso model (which checks it further)."""
    anatomy = config.load_anatomy(anatomy_path, anatomy_sets)
    from sim.anatomy import build_torso

    return build_torso(anatomy)


def _unless_diverged(run: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Call a simulation; a divergence becomes a one-line CommandFailed with exit status 3."""
    from sim.simulate import SimulationDiverged

    try:
        return run(*args, **kwargs)
    except SimulationDiverged as err:
        message = str(err)
        if not message.startswith("simulation diverged"):  # say when and where, once
            message = f"simulation diverged at t = {err.time_s:.3f} s in {err.group}: {message}"
        raise CommandFailed(EXIT_DIVERGED, message) from err


def _folder_name(style_name: str) -> str:
    # A user style may be named anything; keep the default folder a single safe path component.
    return _UNSAFE_FOLDER_CHARS.sub("_", style_name).strip("._") or "style"


def _run_summary(style_name: str, metrics: dict[str, Any]) -> str:
    return (f"{style_name}: {metrics['sim_seconds']:.1f} s simulated in {metrics['wall_seconds']:.1f} s "
            f"({metrics['real_time_factor']:.2f}x real time)")


def format_target_table(rows: Sequence[tuple[str, str, str, bool | None]]) -> str:
    """Target rows (quantity, measured, target, met) as an aligned text table.

    ``met`` True/False prints as ``met``/``NOT met``; None (no target, for information) as ``-``.
    """
    verdicts = {True: "met", False: "NOT met", None: "-"}
    return _format_table(("quantity", "measured", "target", "verdict"),
                         [(quantity, measured, target, verdicts[met])
                          for quantity, measured, target, met in rows])


def _format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(row[i])) for row in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(str(cell).ljust(width) for cell, width in zip(row, widths)).rstrip()
             for row in [header, *rows]]
    return "\n".join(lines)


def _written_list(folder: Path, written: Sequence[Path]) -> str:
    names = ", ".join(path.relative_to(folder).as_posix() for path in written)
    return f"{folder.as_posix()}/: {names}"


if __name__ == "__main__":
    raise SystemExit(main())
