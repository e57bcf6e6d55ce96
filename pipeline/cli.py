"""The ``tidal`` command line: flags, help texts and exit codes over the Python API (``tidal.api``).

Commands: ``tidal run`` (the default job: simulate, skin and export a style into ``out/<style>/``,
cached per stage), ``tidal simulate`` (one style or one test scenario), ``tidal skin`` (a recording
into a skin and a looping clip), ``tidal export`` (a clip into USD, EXR vertex textures and glTF),
``tidal apply`` (the breath on a user's character), ``tidal library`` (many runs on Dask),
``tidal inspect`` (what a file is) and ``tidal styles`` (the shipped presets). Each parses its
flags, calls the API function of its name, and prints what it returns; the API checks the input,
builds the configs and runs the plan.

Exit status: 0 on success; 2 on bad input (a flag, a config file, a config value, an input file,
an output folder) with one line ``tidal: error: <field> must <rule>, got <value>`` on stderr and
no files written (an API argument is named by its flag, ``FLAG_OF_FIELD``); 3 when a simulation
diverges, again with one line and no files; 4 when the machine refuses (disk full, no
permission, a folder another tidal command is writing); 130 when interrupted, 143 on SIGTERM.
Input is checked before any stage runs, so mistakes are reported at once, and a command that
fails late puts back every file it had published (``tidal.pipeline.outputs``); 1 and a traceback
are left for tidal's own bugs.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import threading
from pathlib import Path
from typing import NoReturn, Sequence

from tidal import api
from tidal.api import AUTO_BREATH, DEFAULT_FPS, DEFAULT_IMPACT_SECONDS, DEFAULT_SECONDS, DEFAULT_STYLE, SCENARIOS
from tidal.core.errors import EnvironmentProblem, InputError
from tidal.core.limits import MAX_FRAMES, MAX_SIMULATED_S, MIN_FPS

from . import config
from .logs import console
from .tables import format_table

PROG = "tidal"
EXIT_OK = 0
EXIT_BAD_INPUT = 2  #: the status argparse and most Unix tools give a usage error
EXIT_DIVERGED = 3
EXIT_ENVIRONMENT = 4  #: the machine refused: disk full, no permission, a folder another command is writing
EXIT_INTERRUPTED = 130  #: 128 + SIGINT, as shells report it
EXIT_TERMINATED = 143  #: 128 + SIGTERM
EXIT_BROKEN_PIPE = 141  #: 128 + SIGPIPE: what a Unix tool killed by a closed pipe reports

#: the API's arguments (tidal.api), named in its errors, that this command line sets by a flag
FLAG_OF_FIELD = {"scenario": "--scenario", "workers": "--workers", "preset": "--preset", "scheduler": "--scheduler",
                 "seconds": "--seconds", "fps": "--fps", "warmup": "--warmup", "out": "--out",
                 "recording": "--recording", "clip": "--clip", "formats": "--formats", "units": "--units",
                 "vat_space": "--vat-space", "vat_max_width": "--vat-max-width", "character": "--character",
                 "character.rig": "--rig", "character.weights": "--weights", "motion": "--motion",
                 "joint_map": "--joint-map", "breath": "--breath", "motion_units": "--motion-units",
                 "preview_scale": "--preview-scale", "animation": "--animation", "events": "--events",
                 "speech": "--speech"}
#: files whose errors name a part of them after the argument (``events event[3] (sigh at 12 s)``)
FLAG_OF_PREFIX = {"events": "--events", "speech": "--speech"}



class UsageError(Exception):
    """A command-line mistake found by argparse (unknown flag, value not a number, ...)."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a mistake becomes one ``tidal: error:`` line instead of usage text and exit."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


# --------------------------------------------------------------------------------------------
# Entry point


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tidal`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit status."""
    from tidal.sim.simulate import SimulationDiverged

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        return _fail(EXIT_BAD_INPUT, str(err))
    except SystemExit as done:  # --help prints and exits through argparse
        return done.code if isinstance(done.code, int) else EXIT_OK
    previous_handlers = _install_signal_handlers()
    try:
        # the API makes each command all or nothing (a library resumes instead: its runs stay)
        with console(sys.stdout, quiet=bool(getattr(args, "quiet", False))):
            return args.handler(args)
    except EnvironmentProblem as err:
        return _fail(EXIT_ENVIRONMENT, str(err))
    except InputError as err:
        flag = FLAG_OF_FIELD.get(err.field)
        head = err.field.split(" ", 1)[0]
        if flag is None and head in FLAG_OF_PREFIX:   # an event or a cue of the file: --events event[3] ...
            flag = FLAG_OF_PREFIX[head] + err.field[len(head):]
        return _fail(EXIT_BAD_INPUT, str(err.renamed(flag) if flag else err))
    except SimulationDiverged as err:
        message = str(err)
        if not message.startswith("simulation diverged"):  # say when and where, once
            message = f"simulation diverged at t = {err.time_s:.3f} s in {err.group}: {message}"
        return _fail(EXIT_DIVERGED, message)
    except Terminated:
        return _fail(EXIT_TERMINATED, "terminated (SIGTERM)")
    except KeyboardInterrupt:
        return _fail(EXIT_INTERRUPTED, "interrupted")
    except BrokenPipeError:   # the reader left (``tidal inspect x | head``): end quietly, as Unix tools do
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as err:   # the disk or the file system, not tidal: full, read-only, no permission
        return _fail(EXIT_ENVIRONMENT, _environment_message(err))
    except MemoryError:
        return _fail(EXIT_ENVIRONMENT, "memory must suffice for the request (the machine ran out), got "
                                       "a MemoryError")
    finally:
        for signum, handler in previous_handlers.items():
            signal.signal(signum, handler)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so every ``with`` block cleans up as for Ctrl-C."""


def _install_signal_handlers() -> dict:
    """While a command runs (main thread only): SIGTERM raises :class:`Terminated` and SIGINT
    ``KeyboardInterrupt``, both through ``pipeline.outputs.interrupt``, which holds them back while a
    failed command puts its files back. Returns the handlers replaced."""
    from .outputs import interrupt

    if threading.current_thread() is not threading.main_thread():
        return {}

    def on_sigterm(signum, frame):
        interrupt(Terminated())

    def on_sigint(signum, frame):
        interrupt(KeyboardInterrupt())

    return {signal.SIGTERM: signal.signal(signal.SIGTERM, on_sigterm),
            signal.SIGINT: signal.signal(signal.SIGINT, on_sigint)}


def _environment_message(err: OSError) -> str:
    """One line for an OSError: what the machine refused, on which path."""
    where = err.filename if err.filename is not None else "a file"
    reason = err.strerror or str(err)
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk must have room for {where} ({reason})"
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{where} must be writable by this user ({reason})"
    return f"{where} must be accessible ({reason})"


def _fail(status: int, message: str) -> int:
    # Exactly one line, whatever the message holds, so scripts can grep it and humans read it.
    print(f"{PROG}: error: {' '.join(message.splitlines())}", file=sys.stderr)
    return status


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of all ``tidal`` commands."""
    from tidal.exporters import FORMATS

    parser = _Parser(prog=PROG, description="Physically based human breathing, turned into "
                                             "breath offsets for characters.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = commands.add_parser("run", help="simulate, skin and export the casual breath into out/casual/",
                              description="The default job: simulate a breath style (casual unless "
                                          "--style says otherwise; all: every preset), skin it into a "
                                          "looping clip and export USD, EXR vertex textures and glTF, "
                                          "all into one folder, with a report.")
    _add_simulation_flags(run)
    run.add_argument("--force", action="store_true", help="rerun every stage even when nothing changed")
    run.set_defaults(handler=_cmd_run)

    simulate = commands.add_parser("simulate", help="simulate one breath style or a test scenario",
                                   description="Simulate a breath style and write recording.npz, "
                                               "metrics.json, volume.png and ribs.png.")
    _add_simulation_flags(simulate)
    simulate.add_argument("--scenario", choices=SCENARIOS,
                          help="run a test scenario instead of a breath: impact (a blow to the "
                               "belly; writes impact.json into out/impact/ unless --out is given; "
                               "uses --seconds, --anatomy and --set only)")
    simulate.add_argument("--force", action="store_true",
                          help="replace output files even when they changed since tidal wrote them")
    simulate.set_defaults(handler=_cmd_simulate)

    skin = commands.add_parser("skin", help="turn a recording into a skin and a looping breath clip",
                               description="Skin a torso recording: secondary layer, NURBS skin with fat, "
                                           "looping pose-independent offsets. Writes secondary.npz, skin.npz, "
                                           "clip.npz, skin_change.png, skin_rest_nurbs.json and "
                                           "skin_metrics.json.")
    skin.add_argument("--recording", required=True, metavar="FILE.npz", help="a recording.npz of tidal simulate")
    skin.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the recording's)")
    skin.add_argument("--fps", type=float, default=None, metavar="N",
                      help="frame rate of the skin and the clip (default 30, from the skin config)")
    skin.add_argument("--skin-config", default=None, metavar="FILE.toml",
                      help="skin config (default: the shipped skin.toml)")
    skin.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                      help="override a skin config value (fat.thickness=6, mesh.u_resolution=96); repeatable")
    skin.add_argument("--quiet", action="store_true", help="print nothing on success")
    skin.add_argument("--force", action="store_true",
                      help="replace output files even when they changed since tidal wrote them")
    skin.set_defaults(handler=_cmd_skin)

    export = commands.add_parser("export", help="write a breath clip as USD, EXR vertex textures and glTF",
                                 description="Export clip.npz: USD blend shapes (breath.usda) and a point "
                                             "cache (breath_points.usdc), EXR vertex-animation textures "
                                             "(vat/), glTF morph targets (breath.glb).")
    export.add_argument("--clip", required=True, metavar="FILE.npz", help="a clip.npz of tidal skin")
    export.add_argument("--formats", default=",".join(FORMATS), metavar="LIST",
                        help=f"comma-separated, any of {', '.join(FORMATS)} (default: all)")
    export.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the clip's)")
    export.add_argument("--units", default="m", metavar="m|cm",
                        help="USD units: metres or centimetres (points and metersPerUnit together)")
    export.add_argument("--usd-binary", action="store_true", help="write breath.usdc instead of breath.usda")
    export.add_argument("--vat-space", default="object", metavar="object|tangent",
                        help="offsets in the rest (object) frame or each vertex's tangent frame")
    export.add_argument("--vat-max-width", type=int, default=4096, metavar="N",
                        help="widest vertex texture (texels); rows wrap beyond it (default 4096, at most 8192)")
    export.add_argument("--force", action="store_true",
                        help="replace exported files even when they changed since tidal wrote them")
    export.add_argument("--quiet", action="store_true", help="print nothing on success")
    export.set_defaults(handler=_cmd_export)

    apply = commands.add_parser("apply", help="make a character of your own breathe while its motion plays",
                                description="Carry tidal's breath onto a skinned character (glTF, UsdSkel, or "
                                            "a MakeHuman OBJ with its rig and weights JSON) playing a BVH "
                                            "motion, its own animation, or its bind pose. Writes "
                                            "character.usda, character.glb, vat/, apply.json and pictures.")
    apply.add_argument("--character", required=True, metavar="CHAR",
                       help="the character: .glb, .gltf, .usd/.usda/.usdc/.usdz, or a MakeHuman .obj "
                            "(rig*.json and weights*.json beside it)")
    apply.add_argument("--rig", default=None, metavar="RIG.json", help="a MakeHuman OBJ's rig, when not beside it")
    apply.add_argument("--weights", default=None, metavar="WEIGHTS.json",
                       help="a MakeHuman OBJ's skin weights, when not beside it")
    apply.add_argument("--motion", default=None, metavar="MOTION.bvh",
                       help="a BVH motion, retargeted onto the character (default: its own animation, else "
                            "its bind pose)")
    apply.add_argument("--breath", default=AUTO_BREATH, metavar="auto|loops|STYLE|FILE.toml|CLIP.npz",
                       help="the breath: auto (the shot's own: the torso simulated over the motion, its breaths "
                            "following its activity, events and speech), loops (looping calm, walking and "
                            "running breaths blended by the activity, one rhythm), one style preset or file for "
                            "the whole motion (simulated and cached in OUT/breath/), or a clip.npz of tidal skin "
                            "(default auto)")
    apply.add_argument("--events", default=None, metavar="EVENTS.toml",
                       help="breath events of the shot: [[event]] tables of kind hold, exhale_hold, sigh, gasp "
                            "or keys, each at time_s (with --breath auto)")
    apply.add_argument("--speech", default=None, metavar="LINES.srt",
                       help="the shot's dialogue as SubRip subtitles: each cue a phrase, spoken on one exhale "
                            "(with --breath auto)")
    apply.add_argument("--joint-map", default=None, metavar="MAP.toml",
                       help="roles of the character's (and the motion's) joints, for names tidal does not know")
    apply.add_argument("--formats", default="usd,gltf,vat", metavar="LIST",
                       help="comma-separated: usd, gltf, vat (default all)")
    apply.add_argument("--fps", type=float, default=30.0, metavar="N", help="frame rate of the result (default 30)")
    apply.add_argument("--usd-binary", action="store_true", help="write character.usdc instead of character.usda")
    apply.add_argument("--usd-flatten", action="store_true",
                       help="write one self-contained flattened USD instead of a layer over the character's file")
    apply.add_argument("--animation", default=None, metavar="NAME|all",
                       help="the character's animation to play (default: the first named idle, else the first); "
                            "all: each gets its own breath")
    apply.add_argument("--motion-units", default=None, metavar="m|cm|mm|in|ft|FACTOR",
                       help="the BVH's units, or metres per unit (default: read from the posed motion)")
    apply.add_argument("--preview-scale", type=float, default=1.0, metavar="K",
                       help="draw the breath K times larger in preview.gif (default 1: the real offsets)")
    apply.add_argument("--out", default=None, metavar="DIR", help="output folder (default out/apply/<character>)")
    apply.add_argument("--force", action="store_true", help="rerun every stage even when nothing changed")
    apply.add_argument("--quiet", action="store_true", help="print nothing on success, no progress bar")
    apply.set_defaults(handler=_cmd_apply)

    library = commands.add_parser("library", help="run a library of breath styles or grids on a Dask cluster",
                                  description="Run every entry of a library spec (named styles, grids over style "
                                              "and anatomy fields) on a Dask cluster: each run in "
                                              "DIR/runs/<entry>/<run>, cached per stage, and DIR/index.json. A "
                                              "failed run is recorded and the others go on.")
    library.add_argument("spec", nargs="?", default=None, metavar="SPEC.toml", help="the library spec")
    library.add_argument("--preset", default=None, metavar="NAME",
                         help="a shipped library instead of a spec (breath_space: the paper's Fig. 7)")
    library.add_argument("--out", default=None, metavar="DIR", help="output folder (default out/library/<name>)")
    library.add_argument("--workers", type=int, default=None, metavar="N",
                         help="worker processes of the local cluster (default: the CPU count)")
    library.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                         help="an existing Dask scheduler instead of a local cluster")
    library.add_argument("--force", action="store_true", help="rerun every stage even when nothing changed")
    library.add_argument("--quiet", action="store_true", help="print nothing on success, no progress bar")
    library.set_defaults(handler=_cmd_library)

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
                             f"{DEFAULT_IMPACT_SECONDS:g} for --scenario impact; at most {MAX_SIMULATED_S:g} "
                             f"with the warm-up, and {MAX_FRAMES} frames)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, metavar="N",
                        help=f"recorded frames per second (default {DEFAULT_FPS:g}; at least {MIN_FPS:g}, "
                             "dividing the simulation's step rate)")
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
                             "the breath style (style.rate_bpm=20); tidal run also takes skin. "
                             "(skin.fat.thickness=6)")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success, no progress bar")


# --------------------------------------------------------------------------------------------
# Config building


def _simulation_flags(args: argparse.Namespace) -> dict:
    return {"seconds": args.seconds, "fps": args.fps, "warmup": args.warmup, "anatomy": args.anatomy,
            "sets": tuple(args.sets), "force": args.force, "progress": not args.quiet}


# --------------------------------------------------------------------------------------------
# Commands: each parses nothing more, calls the API (tidal.api) and prints


def _cmd_run(args: argparse.Namespace) -> int:
    """simulate → secondary → skin → offsets → export → report for one style (or every preset with
    --style all), each stage skipped when its key is unchanged."""
    api.run(args.style, out=args.out, **_simulation_flags(args))
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    api.simulate(args.style, scenario=args.scenario, out=args.out, **_simulation_flags(args))
    return EXIT_OK


def _cmd_skin(args: argparse.Namespace) -> int:
    api.skin(args.recording, out=args.out, skin_config=args.skin_config, fps=args.fps, sets=tuple(args.sets),
             force=args.force, progress=not args.quiet)
    return EXIT_OK


def _cmd_export(args: argparse.Namespace) -> int:
    api.export(args.clip, formats=args.formats, units=args.units, usd_binary=args.usd_binary,
               vat_space=args.vat_space, vat_max_width=args.vat_max_width, out=args.out, force=args.force)
    return EXIT_OK


def _cmd_apply(args: argparse.Namespace) -> int:
    api.apply(args.character, rig=args.rig, weights=args.weights, motion=args.motion, breath=args.breath,
              joint_map=args.joint_map, formats=args.formats, fps=args.fps, usd_binary=args.usd_binary,
              usd_flatten=args.usd_flatten, animation=args.animation, motion_units=args.motion_units,
              preview_scale=args.preview_scale, events=args.events, speech=args.speech, out=args.out,
              force=args.force, progress=not args.quiet)
    return EXIT_OK


def _cmd_library(args: argparse.Namespace) -> int:
    """Every run of a library spec on a Dask cluster; exit 0 when all succeeded, else 3 (only
    divergences) or 2, with one line naming the failed runs."""
    def started(dashboard: str, runs: int, out: Path) -> None:
        if not args.quiet:
            print(f"dask dashboard: {dashboard} ({runs} runs into {out.as_posix()}/)")

    done = api.library(args.spec, preset=args.preset, out=args.out, workers=args.workers,
                       scheduler=args.scheduler, force=args.force, progress=not args.quiet, on_start=started)
    if not args.quiet:
        shared = done.metrics.get("library")
        print(f"{done.runs_ok} of {done.runs} runs ok ({done.tasks_ran} tasks ran)"
              + (f"; {len(shared['clips'])} clips on {shared.get('shapes')} shared blend shapes"
                 if shared and shared["status"] == "ok" else "")
              + f"; wrote {done.index.as_posix()} and {done.sheet.as_posix()}")
    if done.failure is not None:
        return _fail(EXIT_DIVERGED if done.diverged else EXIT_BAD_INPUT, done.failure)
    return EXIT_OK


def _cmd_inspect(args: argparse.Namespace) -> int:
    print("\n".join(api.inspect(args.file).lines))
    return EXIT_OK


def _cmd_styles(args: argparse.Namespace) -> int:
    styles = [config.load_style(name) for name in config.preset_names()]
    header = ("style", "rate [b/min]", "inhale:exhale", "diaphragm r", "intercostals r", "rectus r")
    rows = [(s.name, f"{s.rate_bpm:g}", f"{s.inhale_exhale_ratio:.2f}",
             f"{s.diaphragm_r:.2f} ({s.diaphragm_waveform})",
             f"{s.intercostal_r_mean:.2f} ± {s.intercostal_r_amplitude:.2f} ({s.intercostal_waveform})",
             "off" if s.rectus_r is None else f"{s.rectus_r:.2f} (exhale)") for s in styles]
    print(format_table(header, rows))
    for style in styles:
        print(f"  {style.name}: {style.description}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
