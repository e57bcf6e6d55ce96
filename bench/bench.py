"""Speed benchmark of the coupled simulation, the skin stage, the exporters, apply and the library
(``make bench``).

Everything runs on the default anatomy (``configs/anatomy/adult.toml``) with the ``casual`` breath
style. The process is pinned to the first CPU it may use and numba/OpenMP/BLAS get one thread, so
the numbers describe one core; only the library figures (last; ``TIDAL_BENCH_LIBRARY=0`` skips
them) use both, from processes it starts with their affinity reset. Every line on stdout is
``name: value`` (an optional first line, starting with ``#``, says what ran); ``_us`` values are
microseconds, ``_s`` seconds. Each speed is printed beside its baseline measured in the same run
(geomdl per frame for the NURBS fit, the numpy kernel for the numba one, one run alone for the
library). Micro-timings are the best of 5 repetitions (``time.perf_counter``), printed with 4
significant digits. How each figure is measured: ``docs/bench.md``.
"""
import os

# One core: set before numpy or numba are imported, so their thread pools start with one thread.
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import gc  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from tidal.pipeline.config import load_anatomy, load_style  # noqa: E402
from tidal.sim.anatomy import build_torso  # noqa: E402
from tidal.sim.measure import SPEED_TARGET  # noqa: E402
from tidal.sim.muscles import anchor_forces_to_bodies, anchor_kinematics, element_forces, element_forces_numpy  # noqa: E402
from tidal.sim.simulate import MUJOCO_STEPS, Simulator, simulate  # noqa: E402
from tidal.sim.skeleton import skeleton_step  # noqa: E402
from tidal.sim.soft import integrate_gut, pressure_forces  # noqa: E402

STYLE = "casual"
RTF_SECONDS = 30.0       #: recorded seconds of the real-time-factor run
RTF_FPS = 60.0
RTF_WARM_REPEATS = 2     #: runs after the first for real_time_factor_warm
WARM_STEPS = 1000        #: steps run before the step timings start
STEPS = 5000             #: steps per repetition of the full-step timing
KERNEL_CALLS = 3000      #: calls per repetition of a kernel timing
NUMPY_CALLS = 300        #: calls per repetition of the numpy reference (much slower per call)
REPEATS = 5
AGREEMENT_RTOL = 1e-9


def pin_to_one_core() -> int | None:
    """Pin this process to the first CPU it may run on; returns that CPU (None if not supported)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def best_of(run, reset=None, repeats: int = REPEATS) -> float:
    """Minimum wall time [s] of ``run()`` over ``repeats`` runs; ``reset()`` (untimed) before each."""
    best = float("inf")
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            if reset is not None:
                reset()
            started = time.perf_counter()
            run()
            best = min(best, time.perf_counter() - started)
    finally:
        if gc_was_enabled:
            gc.enable()
    return best


def per_call_us(fn, args: tuple, calls: int, reset=None) -> float:
    """Best-of-5 time of one ``fn(*args)`` call [us], from loops of ``calls`` calls."""
    def run():
        for _ in range(calls):
            fn(*args)
    fn(*args)  # compile (or load from numba's cache) before timing
    return best_of(run, reset) / calls * 1e6


def real_time_factor(model, style) -> tuple[float, float, float]:
    """Simulated seconds per wall second of simulate()'s step loop for the 30 s casual run: the first
    such run in the process, and the best of RTF_WARM_REPEATS more (their recordings' memory reused
    from the run before: on a virtual machine that hands freed memory back to its host, the first
    run's fresh pages cost it up to a fifth of its time); and the wall time of the whole first
    simulate() call [s] (the simulate stage's own time)."""
    simulate(model, style, seconds=1.0, fps=RTF_FPS, warmup_s=0.25)  # warm numba's cache

    def one_run() -> tuple[float, float]:
        started = time.perf_counter()
        rec = simulate(model, style, seconds=RTF_SECONDS, fps=RTF_FPS)
        stage_s = time.perf_counter() - started
        simulated = float(rec.meta["warmup_s"]) + float(rec.meta["seconds"])
        return simulated / float(rec.timing["loop_wall_seconds"]), stage_s

    first, stage_s = one_run()
    warm = max(one_run()[0] for _ in range(RTF_WARM_REPEATS))
    return first, warm, stage_s


def step_timings(model, style) -> dict[str, float]:
    """Full coupled step and its parts [us], from a state after WARM_STEPS steps of ``style``."""
    sim = Simulator(model)
    state = sim.initial_state()
    m, d = sim.mj, state.data
    dt = model.timestep
    t = np.arange(WARM_STEPS + STEPS) * dt
    activation, contraction = style.signals_with_activation_dynamics(t, model.activation_rise_s,
                                                                     model.activation_fall_s)
    for n in range(WARM_STEPS):
        sim.step(state, activation, contraction, n)
    sim.check_finite(state)

    # Snapshot of the running state, restored before every repetition so each one steps the same way.
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    mj_state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, mj_state, spec)
    node_pos0, node_vel0 = state.node_pos.copy(), state.node_vel.copy()

    def restore():
        mujoco.mj_setState(m, d, mj_state, spec)
        state.node_pos[:] = node_pos0
        state.node_vel[:] = node_vel0

    begin, step2, forces, finish = sim.begin_step, mujoco.mj_step2, sim.forces_and_soft_step, sim.finish_step
    steps = range(WARM_STEPS, WARM_STEPS + STEPS)

    def full_steps():
        for n in steps:
            begin(state)
            forces(state, activation, contraction, n)
            finish(state)

    # MuJoCo's part of the step: mj_step1 and mj_step2, or with the skeleton step the part of mj_step1
    # it needs (its other MuJoCo calls are timed with it, below)
    def mujoco_steps():
        for _ in steps:
            begin(state)
            if sim.skeleton is None:
                step2(m, d)

    out = {"total": best_of(full_steps, restore) / STEPS * 1e6}
    sim.check_finite(state)
    out["mujoco"] = best_of(mujoco_steps, restore) / STEPS * 1e6

    # Realistic kernel inputs: the running state just after the step's begin, and each kernel's inputs
    # as the coupled step produces them (copies, so the timings never disturb one another).
    restore()
    begin(state)
    n = WARM_STEPS
    a_count = model.anchor_count
    xpos, xmat, cvel = d.xpos.copy(), d.xmat.copy(), d.cvel.copy()
    subtree_com, xipos, xfrc = d.subtree_com.copy(), d.xipos.copy(), d.xfrc_applied.copy()
    arrays = sim.kernel_arrays(state)   # the kernels' own inputs: the model's tree, the gut's faces
    rootid = arrays.mujoco.body_rootid
    node_pos, node_vel = state.node_pos.copy(), state.node_vel.copy()
    active = model.active_anchor_count  # the anchors a step moves (the rest only measure)
    anchor_args = (xpos, xmat, cvel, subtree_com, rootid, model.anchor_body, model.anchor_local,
                   node_pos, node_vel, active)
    anchor_kinematics(*anchor_args)
    node_force = np.zeros_like(node_pos)
    damp_jac = np.zeros((model.gut_vertex_count, 3, 3))
    muscle_inputs = (node_pos, node_vel, model.element_i, model.element_j, model.element_rest_length,
                     model.element_kac, model.element_kpe, model.element_b, model.element_channel,
                     model.element_tension_only, activation[n], contraction[n])
    stiff_dt = sim.implicit_dt
    element_forces(*muscle_inputs, node_force, a_count, damp_jac, stiff_dt)
    reference = element_forces_numpy(*muscle_inputs, stiff_dt=stiff_dt)
    scale = float(np.max(np.abs(reference)))
    np.testing.assert_allclose(node_force, reference, rtol=AGREEMENT_RTOL, atol=AGREEMENT_RTOL * scale,
                               err_msg="element_forces (numba) and element_forces_numpy disagree")

    gut_pos, gut_vel = node_pos[a_count:], node_vel[a_count:]
    gut_force = node_force[a_count:].copy()
    gut_force += sim.external_force
    grad6 = np.zeros_like(gut_pos)
    pressure_args = (gut_pos, arrays.gut.faces, model.gut_rest_volume, model.kappa, gut_force, grad6)
    _, _, pressure_stiffness = pressure_forces(*pressure_args)
    node_force[a_count:] = gut_force

    out["anchor_kinematics"] = per_call_us(anchor_kinematics, anchor_args, KERNEL_CALLS)
    out["muscle_forces"] = per_call_us(element_forces, muscle_inputs + (node_force.copy(), a_count,
                                                                         damp_jac.copy(), stiff_dt), KERNEL_CALLS)
    out["muscle_numpy"] = per_call_us(element_forces_numpy, muscle_inputs, NUMPY_CALLS)
    out["pressure"] = per_call_us(pressure_forces, pressure_args[:4] + (gut_force.copy(), grad6.copy()),
                                  KERNEL_CALLS)

    # Integration advances the vertices in place: work on copies, reset before every repetition.
    int_pos, int_vel = gut_pos.copy(), gut_vel.copy()
    free, mass, viscosity, gravity = arrays.gut.free, model.gut_vertex_mass, model.gut_viscosity, model.gut_gravity
    anchor_body = model.anchor_body

    def reset_vertices():
        int_pos[:] = gut_pos
        int_vel[:] = gut_vel

    solved = np.zeros((len(gut_pos), 6))

    def integration():
        for _ in range(KERNEL_CALLS):
            integrate_gut(int_pos, int_vel, gut_force, damp_jac, free, mass, viscosity, gravity, dt, grad6,
                          pressure_stiffness, stiff_dt, solved)
            anchor_forces_to_bodies(node_pos, node_force, anchor_body, xipos, xfrc, active)

    reset_vertices()
    integration()
    out["integration"] = best_of(integration, reset_vertices) / KERNEL_CALLS * 1e6

    # The skeleton's implicit step (sim.skeleton), which ends the step in place of mj_step2, from
    # the state just after this step's forces (restored before every repetition: it advances it).
    sk = sim.skeleton
    if sk is None or MUJOCO_STEPS is None:
        out["skeleton"] = 0.0
        return out
    d.xfrc_applied[:] = xfrc
    after_forces = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, after_forces, spec)
    skeleton_args = sim.skeleton_kernel_arguments(state)   # finish_step's

    def skeleton_steps():
        for _ in range(KERNEL_CALLS):
            skeleton_step(*skeleton_args)

    skeleton_steps()
    out["skeleton"] = best_of(skeleton_steps, lambda: mujoco.mj_setState(m, d, after_forces, spec)) / KERNEL_CALLS * 1e6
    return out


def fmt(value: float) -> str:
    return f"{value:.4g}"


def main() -> None:
    cpu = pin_to_one_core()
    model = build_torso(load_anatomy())
    style = load_style(STYLE)

    rtf, rtf_warm, simulate_stage_s = real_time_factor(model, style)
    us = step_timings(model, style)
    parts = ("mujoco", "anchor_kinematics", "muscle_forces", "pressure", "integration", "skeleton")
    overhead = us["total"] - sum(us[p] for p in parts)

    core = "unpinned" if cpu is None else f"pinned to cpu {cpu}"
    print(f"# tidal bench: {STYLE} style, default anatomy, one core ({core})")
    lines = [
        ("real_time_factor", fmt(rtf)),
        ("real_time_factor_warm", fmt(rtf_warm)),
        ("simulate_stage_s", fmt(simulate_stage_s)),
        ("real_time_factor_target", fmt(SPEED_TARGET)),
        ("real_time_factor_goal", fmt(REAL_TIME_FACTOR_GOAL)),
        ("step_us_total", fmt(us["total"])),
        *((f"step_us_{p}", fmt(us[p])) for p in parts),
        ("step_us_python_overhead", fmt(overhead)),
        ("muscle_kernel_us_numba", fmt(us["muscle_forces"])),
        ("muscle_kernel_us_numpy", fmt(us["muscle_numpy"])),
        ("muscle_kernel_speedup_vs_numpy", fmt(us["muscle_numpy"] / us["muscle_forces"])),
        ("elements", str(model.element_count)),
        ("anchors", str(model.anchor_count)),
        ("gut_vertices", str(model.gut_vertex_count)),
        ("timestep_s", fmt(model.timestep)),
    ]
    lines += skin_lines(model, style)
    lines += apply_lines(model, style)
    lines += process_lines(model, style)
    lines += shot_lines()
    lines += memory_lines()
    for name, value in lines:
        print(f"{name}: {value}")
    sys.stdout.flush()   # the figures so far, before the library's minutes
    for name, value in library_lines():
        print(f"{name}: {value}", flush=True)


PROCESS_REPEATS = 3                 #: whole processes timed per figure (the median is printed)
PROCESS_SECONDS = (10.0, 60.0)      #: recorded seconds of the two tidal simulate runs
SIMULATE_WALL_RTF_TARGET = 35
RUN_WALL_TARGET_S = 8
STARTUP_TARGET_S = 1
REAL_TIME_FACTOR_GOAL = 50         #: of the stepping loop, one core


def _timed_process(args: list[str], folder: Path) -> float:
    """Wall time [s] of one whole process (this one's CPU pinning inherited), which must succeed."""
    import subprocess

    started = time.perf_counter()
    subprocess.run(args, check=True, cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def process_lines(model, style) -> list[tuple[str, str]]:
    """Whole commands timed from outside, on the bench's one core, each the median of 3 fresh runs.

    simulate_wall_s_10, simulate_wall_s_60, simulate_wall_rtf
        ``tidal simulate --style casual --seconds S`` into a new folder; ``simulate_wall_rtf`` is the
        marginal cost of a simulated second, 50 / (wall(60) - wall(10)): start-up, the warm-up and
        everything a run pays once cancel. Target 35.
    simulate_fixed_s
        What a run pays besides its simulated seconds: wall(10) minus (10 s + the casual warm-up)
        at the marginal rate (imports, model build, kernels loaded from numba's cache, plots, files).
    startup_import_s, startup_kernels_s
        In a fresh process: importing the command line and the simulation; then loading every
        simulation kernel from numba's cache (a first step of the torso). Target for both together: 1 s.
    run_wall_s, run_stage_s_<stage>
        ``tidal run --style casual`` (default length) into a new folder, first run, and each stage's
        time from its run.log line. Target 8 s.
    sims_per_process_overhead_s
        In this process, a second torso build and ``simulate()`` of the same 10 s after a first (what
        a library worker does per run): its wall time minus its stepping loop's (model build,
        control signals, recording; no imports or compilation).
    """
    import re
    import statistics
    import subprocess
    import tempfile

    from tidal.sim.simulate import default_warmup

    tidal = str(Path(sys.executable).parent / "tidal")
    out: list[tuple[str, str]] = []
    with tempfile.TemporaryDirectory(prefix="tidal-bench-process-") as tmp:
        root = Path(tmp)
        walls = {}
        for seconds in PROCESS_SECONDS:
            times = [_timed_process([tidal, "simulate", "--style", STYLE, "--seconds", f"{seconds:g}", "--out",
                                     str(root / f"sim{seconds:g}-{k}"), "--quiet"], root)
                     for k in range(PROCESS_REPEATS)]
            walls[seconds] = statistics.median(times)
            out.append((f"simulate_wall_s_{seconds:g}", fmt(walls[seconds])))
        short, long = PROCESS_SECONDS
        marginal = (walls[long] - walls[short]) / (long - short)
        out.append(("simulate_wall_rtf", fmt(1.0 / marginal)))
        out.append(("simulate_wall_rtf_target", str(SIMULATE_WALL_RTF_TARGET)))
        out.append(("simulate_fixed_s", fmt(walls[short] - (short + default_warmup(style)) * marginal)))
        probe = ("import time; t = time.perf_counter(); import tidal.pipeline.cli, tidal.sim.simulate; "
                 "from tidal.pipeline.config import load_anatomy; from tidal.sim.anatomy import build_torso; "
                 "a = time.perf_counter(); m = build_torso(load_anatomy()); s = tidal.sim.simulate.Simulator(m); "
                 "st = s.initial_state(); import numpy as np; z = np.zeros((2, 4)); b = time.perf_counter(); "
                 "s.step(st, z, z + 1, 0); s.run_steps(st, z, z + 1, 1, 2); s.lung_volume(st); "
                 "c = time.perf_counter(); print(a - t, c - b)")
        runs = [subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True,
                               cwd=root).stdout.split() for _ in range(PROCESS_REPEATS)]
        imports = statistics.median(float(r[0]) for r in runs)
        kernels = statistics.median(float(r[1]) for r in runs)
        out += [("startup_import_s", fmt(imports)), ("startup_kernels_s", fmt(kernels)),
                ("startup_s", fmt(imports + kernels)), ("startup_s_target", str(STARTUP_TARGET_S))]
        run_walls, stage_times = [], {}
        for k in range(PROCESS_REPEATS):
            folder = root / f"run-{k}"
            run_walls.append(_timed_process([tidal, "run", "--style", STYLE, "--out", str(folder), "--quiet"], root))
            for line in (folder / "run.log").read_text().splitlines():
                found = re.match(r"(\w+): wrote .*\(([0-9.]+) s\)$", line)
                if found:
                    stage_times.setdefault(found.group(1), []).append(float(found.group(2)))
        out += [("run_wall_s", fmt(statistics.median(run_walls))), ("run_wall_s_target", str(RUN_WALL_TARGET_S))]
        out += [(f"run_stage_s_{name}", fmt(statistics.median(v))) for name, v in stage_times.items()]
    simulate(build_torso(load_anatomy()), style, seconds=short, fps=RTF_FPS)
    started = time.perf_counter()
    again = simulate(build_torso(load_anatomy()), style, seconds=short, fps=RTF_FPS)
    total = time.perf_counter() - started
    out.append(("sims_per_process_overhead_s", fmt(total - again.timing["loop_wall_seconds"])))
    return out


MEMORY_SECONDS = (10.0, 600.0)   #: recorded seconds of the start-up and the long peak-memory runs


# Runs a command as its child and writes the child's max RSS (``os.wait4``) into a file. A process
# forked from the bench itself would count the bench's own resident pages (hundreds of MB by then)
# in its max RSS, since the fork shares them until the exec; forked from this small launcher, the
# child's peak is its own. SIGTERM to the launcher stops the child too.
PEAK_LAUNCHER = (
    "import os, signal, subprocess, sys\n"
    "proc = subprocess.Popen(sys.argv[2:])\n"
    "signal.signal(signal.SIGTERM, lambda *_: proc.kill())\n"
    "_, status, usage = os.wait4(proc.pid, 0)\n"
    "open(sys.argv[1], 'w').write(str(usage.ru_maxrss))\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n")


def with_peak_report(args: list[str], report: Path) -> list[str]:
    """``args`` run through :data:`PEAK_LAUNCHER`, which writes their max RSS into ``report``."""
    return [sys.executable, "-c", PEAK_LAUNCHER, str(report), *args]


def peak_mib(report: Path) -> float:
    """The max RSS [MiB] a :func:`with_peak_report` run wrote (``ru_maxrss``: KiB on Linux, bytes on macOS)."""
    return int(report.read_text()) / (1024 * 1024 if sys.platform == "darwin" else 1024)


def _peak_process_mib(args: list[str], folder: Path) -> float:
    """Peak memory [MiB] of one whole process, which must succeed."""
    import subprocess

    report = folder / "peak-rss.txt"
    proc = subprocess.run(with_peak_report(args, report), cwd=folder, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, args)
    return peak_mib(report)


def memory_lines() -> list[tuple[str, str]]:
    """Peak memory of whole ``tidal simulate`` processes against the recording they write, one run each.

    simulate_10s_peak_mib
        The peak memory (max RSS, MiB, from ``os.wait4`` in a small launcher) of ``tidal simulate --style casual
        --seconds 10`` into a new folder: the start-up baseline (imports, model, kernels, a small
        recording).
    simulate_600s_peak_mib, simulate_600s_file_mib
        The same for ``--seconds 600`` (about 30 s of wall time, so run once), and the size of the
        recording.npz it writes [MiB].
    simulate_peak_growth_vs_file
        (peak(600) - peak(10)) / (file(600) - file(10)): the memory the extra simulated seconds cost
        per byte they add to the recording. 1 is the frames held once; above it, copies of them or
        rows per step grow with the run. The .npz writer adds a few hundredths that do not grow:
        numpy's ``write_array`` copies up to 16 MiB of a member at a time, more than the 10 s run's
        largest member.
    """
    import tempfile

    from tidal.pipeline.files import RECORDING_FILE

    tidal = str(Path(sys.executable).parent / "tidal")
    peak, size = {}, {}
    with tempfile.TemporaryDirectory(prefix="tidal-bench-memory-") as tmp:
        root = Path(tmp)
        for seconds in MEMORY_SECONDS:
            folder = root / f"sim{seconds:g}"
            peak[seconds] = _peak_process_mib([tidal, "simulate", "--style", STYLE, "--seconds", f"{seconds:g}",
                                               "--out", str(folder), "--quiet"], root)
            size[seconds] = (folder / RECORDING_FILE).stat().st_size / 2**20
    short, long = MEMORY_SECONDS
    return [
        (f"simulate_{short:g}s_peak_mib", fmt(peak[short])),
        (f"simulate_{long:g}s_peak_mib", fmt(peak[long])),
        (f"simulate_{long:g}s_file_mib", fmt(size[long])),
        ("simulate_peak_growth_vs_file", fmt((peak[long] - peak[short]) / (size[long] - size[short]))),
    ]


def skin_lines(model, style) -> list[tuple[str, str]]:
    """The skin stage: the batched NURBS fit against geomdl-based per-frame fitting (same data, a
    10 s clip at 30 fps), and the whole stage on a 30 s casual recording."""
    from tidal.pipeline.config import load_skin_config
    from tidal.sim.secondary import secondary_for_recording
    from tidal.skinning.nurbs import benchmark_fit
    from tidal.skinning.skin_stage import make_clip, make_surface

    fit = benchmark_fit(frames=300, repeats=2)
    recording = simulate(model, style, seconds=30.0, fps=30.0)
    cfg = load_skin_config()
    started = time.perf_counter()
    secondary = secondary_for_recording(recording)
    secondary_s = time.perf_counter() - started
    surface = make_surface(recording, secondary, cfg)
    surface_s = time.perf_counter() - started - secondary_s
    clip = make_clip(surface.skin, cfg)
    stage_s = time.perf_counter() - started
    export = export_lines(clip)
    return [
        ("skin_fit_batched_s", fmt(fit["skin_fit_batched_s"])),
        ("skin_fit_geomdl_per_frame_s", fmt(fit["skin_fit_geomdl_per_frame_s"])),
        ("skin_fit_speedup_vs_geomdl", fmt(fit["skin_fit_speedup_vs_geomdl"])),
        ("skin_fit_speedup_vs_cached_solve", fmt(fit["skin_fit_speedup_vs_cached_solve"])),
        ("skin_fit_speedup_target", "500"),
        ("secondary_stage_s", fmt(secondary_s)),
        ("skin_surface_stage_s", fmt(surface_s)),
        ("offsets_stage_s", fmt(stage_s - secondary_s - surface_s)),
        ("skin_stage_s", fmt(stage_s)),
        ("skin_stage_frames", str(surface.skin.frames.shape[0])),
        ("skin_vertices", str(surface.skin.frames.shape[1])),
        *export,
    ]


def export_lines(clip) -> list[tuple[str, str]]:
    """Time of each exporter on the casual clip, and the size of what it writes [MB]."""
    import tempfile

    from tidal.exporters import EXPORTERS, ExportOptions, check_clip

    out = []
    options = ExportOptions()
    checked = check_clip(clip)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        total = 0.0
        for name, exporter in EXPORTERS.items():
            started = time.perf_counter()
            exporter.write(checked, folder, options)
            seconds = time.perf_counter() - started
            total += seconds
            out.append((f"export_{name}_s", fmt(seconds)))
            size = sum((folder / n).stat().st_size for n in exporter.files(options))
            out.append((f"export_{name}_mb", fmt(size / 1e6)))
        out.append(("export_stage_s", fmt(total)))
        from tidal.pipeline.report import plot_torso

        started = time.perf_counter()
        plot_torso(clip, folder / "torso.png")
        out.append(("report_torso_picture_s", fmt(time.perf_counter() - started)))
    return out


#: the real character and mocap ``apply_lines`` measures on (not part of the project; absent: skipped)
SHARED_DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
APPLY_MOTION_S = 10.0    #: seconds of motion: CMU 131_01 (8.28 s) held on its last, standing frame to 10 s
APPLY_FPS = 30.0
APPLY_REPEATS = 3


def apply_lines(model, style) -> list[tuple[str, str]]:
    """``tidal apply`` on MakeHuman (base.obj, its CMU-named rig and weights) with 10 s of motion at 30 fps.

    The motion is CMU 131_01 ("start, walk, stop", 994 frames at 120 fps, 8.28 s), written to a
    temporary BVH with its last frame (the subject standing still) held to 10.0 s: 1200 frames, 300
    at 30 fps. The casual clip is made first and saved, untimed (``simulate`` 30 s at 30 fps, then
    ``make_skin``, as ``tests/conftest.py`` does), so the command finds it cached (``--breath CLIP``).

    apply_s
        Wall time of the whole command, ``pipeline.cli.main(["apply", ..., "--breath", CLIP,
        "--force"])``, best of 2: reading and checking the inputs, the apply stage with every format
        it writes and its pictures, the manifest. ``apply_s_target`` is 10.
    apply_read_s, apply_retarget_s, apply_correspondence_s, apply_offsets_s, apply_export_usd_s, apply_export_gltf_s
        The library calls the stage makes, each timed alone (best of 3): ``read_character`` +
        ``read_motion``; ``recognise_skeleton`` + ``torso_joints_from_roles`` + ``recognise_motion`` +
        ``retarget`` + the motion resampled to 30 fps (``animate`` less ``breath_on_character``);
        the torso frame, weights and mapping on the welded meshes (``characters.torso``:
        ``torso_frame``, ``map_character_torso``); the blend shapes and weights (``breath_on_character`` less that
        correspondence, plus ``fixed_style_weights``); ``write_character_usd``;
        ``write_character_gltf``.
    apply_rest_s
        ``apply_s`` less the sum of those parts: what the command does beyond them (its input check
        reads the character and motion a second time, the vertex textures, the pictures, hashing).
    """
    if not (SHARED_DATA / "characters" / "makehuman" / "base.obj").is_file():
        return [("apply_skipped", f"{SHARED_DATA} is absent")]
    import json
    import tempfile

    from tidal.characters.animate import animate
    from tidal.characters.breathing import breath_on_character, fixed_style_weights, torso_joints_from_roles
    from tidal.characters.model import motion_local_transforms, resample_motion
    from tidal.characters.read import read_character, read_motion
    from tidal.characters.retarget import retarget
    from tidal.characters.skeletons import recognise_motion, recognise_skeleton
    from tidal.characters.torso import map_character_torso, torso_frame
    from tidal.exporters.character_gltf import write_character_gltf
    from tidal.exporters.character_usd import write_character_usd
    from tidal.pipeline.cli import main as tidal
    from tidal.pipeline.config import load_skin_config
    from tidal.sim.secondary import secondary_for_recording
    from tidal.skinning.skin_stage import make_skin

    obj = SHARED_DATA / "characters" / "makehuman" / "base.obj"
    recording = simulate(model, style, seconds=30.0, fps=30.0)
    clip = make_skin(recording, secondary_for_recording(recording), load_skin_config()).clip
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clip_path = folder / "clip.npz"
        clip.save_npz(clip_path)
        head, _, data = (SHARED_DATA / "mocap" / "cmu" / "131_01.bvh").read_text().partition("MOTION")
        lines = data.strip().splitlines()
        frame_time = float(lines[1].split(":")[1])
        frames = [line for line in lines[2:] if line.strip()]
        frames += [frames[-1]] * (int(round(APPLY_MOTION_S / frame_time)) - len(frames))
        bvh = folder / "131_01_10s.bvh"
        bvh.write_text(f"{head}MOTION\nFrames: {len(frames)}\n{lines[1]}\n" + "\n".join(frames) + "\n")

        def timed(fn):
            result = []
            seconds = best_of(lambda: result.append(fn()), repeats=APPLY_REPEATS)
            return seconds, result[-1]

        read_s, (character, source) = timed(lambda: (read_character(obj), read_motion(bvh)))

        def recognise_and_retarget():
            roles = recognise_skeleton(character.skeleton, None)
            joints = torso_joints_from_roles(character, roles)
            return joints, retarget(source, recognise_motion(source, None), character, roles)

        retarget_s, (joints, motion) = timed(recognise_and_retarget)
        resample_s, _ = timed(lambda: motion_local_transforms(resample_motion(motion, APPLY_FPS)))

        def correspondence():
            frame = torso_frame(character.skeleton, joints.hips, joints.neck, joints.left, joints.right)
            map_character_torso(list(character.meshes), frame, joints.torso, clip)

        correspondence_s, _ = timed(correspondence)
        breath_s, _ = timed(lambda: breath_on_character(character, joints, clip))
        times = np.arange(int(round(APPLY_MOTION_S * APPLY_FPS))) / APPLY_FPS
        weights_s, _ = timed(lambda: fixed_style_weights(clip, times))
        animated = animate(character, joints, [clip], motion=motion, fps=APPLY_FPS).animated
        usd_s, _ = timed(lambda: write_character_usd(animated, folder / "character.usda"))
        gltf_s, _ = timed(lambda: write_character_gltf(animated, folder / "character.glb"))

        argv = ["apply", "--character", str(obj), "--motion", str(bvh), "--breath", str(clip_path),
                "--out", str(folder / "out"), "--quiet", "--force"]
        status = []
        apply_s = best_of(lambda: status.append(tidal(argv)), repeats=2)
        if any(s != 0 for s in status):
            raise RuntimeError(f"tidal apply exited {status}")
        summary = (folder / "out" / "apply.json").read_text()
    parts = {"read": read_s, "retarget": retarget_s + resample_s, "correspondence": correspondence_s,
             "offsets": breath_s - correspondence_s + weights_s, "export_usd": usd_s, "export_gltf": gltf_s}
    written = json.loads(summary)
    return [
        ("apply_s", fmt(apply_s)),
        ("apply_s_target", "10"),
        *((f"apply_{name}_s", fmt(seconds)) for name, seconds in parts.items()),
        ("apply_rest_s", fmt(apply_s - sum(parts.values()))),
        ("apply_frames", str(written["frames"])),
        ("apply_vertices", str(sum(m.vertex_count for m in character.meshes))),
        ("apply_torso_vertices", str(sum(written["torso_vertices"].values()))),
    ]


SHOT_SEGMENTS = (("stand", 20.0), ("run", 20.0), ("stand", 20.0))   #: the shot: 60 s of a synthesized take
SHOT_TARGET_S = 30.0
SHOT_CHANGE_TARGET_S = 8.0


def shot_lines() -> list[tuple[str, str]]:
    """``tidal apply --breath auto`` simulating a shot: 60 s of a synthesized take (standing,
    running, standing; ``tidal.bench.shot_motion``) on MakeHuman at 30 fps, every format.

    Both commands run as processes on both cores (the bench's own pinning undone for them).

    shot_60s_s, shot_stage_s_<stage>
        The whole command from an empty folder (the score, the shot's simulate, secondary, skin and
        offsets stages, the apply stage); each stage's time from its run.log line. Target 30 s.
    shot_character_change_s
        The same shot on CesiumMan into the same folder: the shot's stages re-used, only the
        character's mapping and files made. Target 8 s.
    """
    import os
    import re
    import subprocess
    import tempfile

    from tidal.bench.shot_motion import write_stand_run_stand

    human = SHARED_DATA / "characters" / "makehuman" / "base.obj"
    cesium = SHARED_DATA / "characters" / "cesium_man" / "CesiumMan.glb"
    if not (human.is_file() and cesium.is_file()):
        return [("shot_skipped", f"{SHARED_DATA} is absent")]
    tidal = str(Path(sys.executable).parent / "tidal")
    every_core = set(range(os.cpu_count() or 1))

    def timed(args: list[str], folder: Path) -> float:
        started = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True, cwd=folder,
                       preexec_fn=lambda: os.sched_setaffinity(0, every_core))
        return time.perf_counter() - started

    out: list[tuple[str, str]] = []
    with tempfile.TemporaryDirectory(prefix="tidal-bench-shot-") as tmp:
        root = Path(tmp)
        take = write_stand_run_stand(root / "shot.bvh", SHOT_SEGMENTS)
        folder = root / "out"
        base = ["apply", "--motion", str(take), "--fps", "30", "--out", str(folder), "--quiet"]
        out.append(("shot_60s_s", fmt(timed([tidal, *base, "--character", str(human)], root))))
        out.append(("shot_60s_s_target", fmt(SHOT_TARGET_S)))
        for line in (folder / "run.log").read_text().splitlines():
            found = re.match(r"(\w+): wrote .*\(([0-9.]+) s\)$", line)
            if found:
                out.append((f"shot_stage_s_{found.group(1)}", found.group(2)))
        out.append(("shot_character_change_s", fmt(timed([tidal, *base, "--character", str(cesium)], root))))
        out.append(("shot_character_change_s_target", fmt(SHOT_CHANGE_TARGET_S)))
    return out


#: the library figures (``library_lines``): TIDAL_BENCH_LIBRARY=0 skips them
LIBRARY_ENV = "TIDAL_BENCH_LIBRARY"
LIBRARY_PRESET = "breath_space"
LIBRARY_WORKERS = 2
LIBRARY_TARGET_S = 300
LIBRARY_EFFICIENCY_TARGET = 0.8
SINGLE_RUN_REPEATS = 3
CLUSTER_START_TIMEOUT_S = 120.0
LIBRARY_TIMEOUT_S = 3600.0   #: the library's client is killed after this long (a hung cluster)


def _all_cpus() -> None:
    """``preexec_fn`` of every process the library figures start: undo this process's pinning."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def _spec_run(spec_path: Path) -> tuple[str, float, float]:
    """(style, seconds, fps) of a library spec's runs: its ``[breath_space]`` entry (else its first)."""
    import tomllib

    spec = tomllib.loads(spec_path.read_text())
    entries = spec["entry"]
    wanted = spec.get("breath_space", {}).get("entry")
    entry = next((e for e in entries if e.get("name") == wanted), entries[0])
    from tidal.pipeline.library_runs import DEFAULT_FPS, DEFAULT_SECONDS

    return (str(entry.get("base", entry.get("style"))), float(entry.get("seconds", DEFAULT_SECONDS)),
            float(entry.get("fps", DEFAULT_FPS)))


def _cpu_s(pid: int) -> float | None:
    """CPU time (user + system) a running process has used so far [s], from /proc (None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stop(proc) -> None:
    """End a process this bench started (SIGTERM, then SIGKILL after 30 s)."""
    import subprocess

    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def library_lines(spec: str | Path | None = None) -> list[tuple[str, str]]:
    """``tidal library --preset breath_space`` on a 2-worker Dask cluster this bench starts (see the
    module docstring), and one such run alone; ``spec`` runs a spec file instead of the preset (a
    quick check of the mechanics)."""
    if os.environ.get(LIBRARY_ENV, "1") == "0":
        return [("library_skipped", f"{LIBRARY_ENV}=0")]
    import json
    import statistics
    import subprocess
    import tempfile
    import threading

    import distributed

    from tidal.pipeline.executors import run_task
    from tidal.pipeline.plans import check_simulation, with_baseline
    from tidal.pipeline.stage_graph import RunConfig, task

    root = Path(__file__).resolve().parent.parent
    spec_path = Path(spec) if spec is not None else root / "configs" / "libraries" / f"{LIBRARY_PRESET}.toml"
    source = ["--preset", LIBRARY_PRESET] if spec is None else [str(Path(spec).resolve())]
    style_name, seconds, fps = _spec_run(spec_path)
    bin_dir = Path(sys.executable).parent
    tidal = [str(bin_dir / "tidal")] if (bin_dir / "tidal").is_file() else [sys.executable, "-m", "tidal.pipeline.cli"]
    dask = str(bin_dir / "dask")
    env = dict(os.environ)

    with tempfile.TemporaryDirectory(prefix="tidal-bench-library-") as tmp:
        folder = Path(tmp)

        def start(argv: list[str], log: str) -> subprocess.Popen:
            with open(folder / log, "wb") as out:
                return subprocess.Popen(argv, cwd=folder, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                        stderr=subprocess.STDOUT, preexec_fn=_all_cpus)

        def log_tail(log: str) -> str:
            return (folder / log).read_text(errors="replace")[-3000:]

        # One run alone: the whole `tidal simulate` process, then the warm in-process task.
        single = []
        for n in range(SINGLE_RUN_REPEATS):
            started = time.perf_counter()
            proc = start([*tidal, "simulate", "--style", style_name, "--seconds", f"{seconds:g}", "--fps",
                          f"{fps:g}", "--out", str(folder / f"single-{n}"), "--quiet"], "single.log")
            if proc.wait() != 0:
                raise RuntimeError(f"tidal simulate exited {proc.returncode}:\n{log_tail('single.log')}")
            single.append(time.perf_counter() - started)
        t_single = statistics.median(single)
        cfg = with_baseline(RunConfig(style=load_style(style_name), anatomy=load_anatomy(), seconds=seconds,
                                      fps=fps))
        check_simulation(cfg.style, cfg.anatomy, seconds, fps)
        run_task(task("simulate", folder / "warm-0", cfg))
        started = time.perf_counter()
        run_task(task("simulate", folder / "warm-1", cfg))
        t_warm = time.perf_counter() - started

        # The cluster: a scheduler and two single-threaded workers, all unpinned.
        scheduler_file = folder / "scheduler.json"
        procs = []
        try:
            started = time.perf_counter()
            procs.append(start([dask, "scheduler", "--scheduler-file", str(scheduler_file), "--host", "127.0.0.1",
                                "--port", "0", "--no-dashboard"], "scheduler.log"))
            while not scheduler_file.is_file():
                if procs[0].poll() is not None or time.perf_counter() - started > CLUSTER_START_TIMEOUT_S:
                    raise RuntimeError(f"dask scheduler did not start:\n{log_tail('scheduler.log')}")
                time.sleep(0.01)
            address = None
            while address is None:   # the file may be seen before it is whole
                try:
                    address = json.loads(scheduler_file.read_text())["address"]
                except (ValueError, KeyError):
                    time.sleep(0.01)
            for n in range(LIBRARY_WORKERS):
                procs.append(start([dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                    "--host", "127.0.0.1", "--local-directory", str(folder / f"worker-{n}")],
                                   f"worker-{n}.log"))
            with distributed.Client(address, timeout=CLUSTER_START_TIMEOUT_S) as client:
                client.wait_for_workers(LIBRARY_WORKERS, timeout=CLUSTER_START_TIMEOUT_S)
                cluster_start_s = time.perf_counter() - started

            # The library's client, timed from outside; its own max RSS from wait4.
            out = folder / "library"
            workers_cpu = [_cpu_s(p.pid) for p in procs[1:]]
            started = time.perf_counter()
            proc = start(with_peak_report([*tidal, "library", *source, "--scheduler", address, "--out", str(out),
                                           "--quiet"], folder / "library-peak-rss.txt"), "library.log")
            watchdog = threading.Timer(LIBRARY_TIMEOUT_S, proc.terminate)
            watchdog.start()
            try:
                _, status, _ = os.wait4(proc.pid, 0)
            finally:
                watchdog.cancel()
            library_s = time.perf_counter() - started
            proc.returncode = os.waitstatus_to_exitcode(status)
            workers_cpu = [None if a is None or b is None else b - a
                           for a, b in zip(workers_cpu, (_cpu_s(p.pid) for p in procs[1:]))]
        finally:
            for proc_ in reversed(procs):   # workers first, then the scheduler
                _stop(proc_)
        index = out / "index.json"
        if not index.is_file():
            raise RuntimeError(f"tidal library exited {proc.returncode} without {index}:\n{log_tail('library.log')}")
        rows = json.loads(index.read_text())["runs"]
        runs = len(rows)
        failed = sum(1 for row in rows if row["status"] == "failed")
        no_volume = sum(1 for row in rows if (row.get("metrics") or {}).get("tidal_volume_l") is None)
        client_peak_mib = peak_mib(folder / "library-peak-rss.txt")

    per_worker = LIBRARY_WORKERS * library_s
    busy = [] if None in workers_cpu else [("library_workers_busy", fmt(sum(workers_cpu) / per_worker))]
    return [
        ("breath_space_s", fmt(library_s)),
        ("breath_space_s_target", str(LIBRARY_TARGET_S)),
        ("breath_space_runs", str(runs)),
        ("breath_space_failed", str(failed)),
        ("breath_space_no_volume", str(no_volume)),
        ("library_cluster_start_s", fmt(cluster_start_s)),
        ("library_peak_client_mib", fmt(client_peak_mib)),
        ("library_single_run_s", fmt(t_single)),
        ("library_warm_run_s", fmt(t_warm)),
        ("library_efficiency", fmt(runs * t_single / per_worker)),
        ("library_efficiency_vs_warm_run", fmt(runs * t_warm / per_worker)),
        ("library_efficiency_target", fmt(LIBRARY_EFFICIENCY_TARGET)),
        *busy,
    ]


if __name__ == "__main__":
    main()
