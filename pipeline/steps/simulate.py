"""The ``simulate`` stage: a breath style on the torso → recording.npz, metrics.json, volume.png, ribs.png.

A breath score (a shot, ``sim.score.BreathScore``) also writes breath_score.json, and its metrics
measure each of its breaths (``sim.measure.score_metrics``).

metrics.json holds no wall-clock figures (the same inputs give the same bytes); the stage's time
and real-time factor are in the log line and the console's target table.

Panting and forced exhale are judged against calm breathing of the same torso, so for them the
stage also simulates a few breaths of ``config.baseline`` (casual) before judging the targets.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from tidal.pipeline.files import BREATH_SCORE_FILE, METRICS_FILE, RECORDING_FILE, RIBS_PLOT_FILE, VOLUME_PLOT_FILE
from tidal.pipeline.logs import stage_logger
from tidal.pipeline.outputs import OutputDir
from tidal.pipeline.plots import plot_ribs, plot_volume
from tidal.pipeline.tables import format_target_table
from tidal.sim.anatomy import build_torso
from tidal.sim.measure import (
    BASELINE_FPS,
    BASELINE_SECONDS_BREATHS,
    compute_metrics,
    score_metrics,
    score_target_rows,
    target_rows,
    without_timings,
)
from tidal.sim.score import BreathScore
from tidal.sim.simulate import simulate

# RunConfig for the hints only: the stage graph imports every exporter (to list the export's files),
# and importing it here would put them all in this stage's code key
if TYPE_CHECKING:
    from tidal.pipeline.stage_graph import RunConfig

log = stage_logger("simulate")


def run(config: RunConfig, inputs: Mapping[str, Path], out: OutputDir, progress: bool) -> None:
    """Simulate ``config.style`` for ``config.seconds`` at ``config.fps`` and judge it against physiology.

    Raises ``sim.simulate.SimulationDiverged`` (with the time and the group) when it blows up.
    """
    style = config.style
    model = build_torso(config.anatomy)
    started = time.perf_counter()
    recording = simulate(model, style, config.seconds, fps=config.fps, warmup_s=config.warmup, progress=progress)
    if isinstance(style, BreathScore):
        _score_outputs(style, recording, model, started, out)
        return
    # wall_seconds and the real-time factor time the stepping loop alone (what the model costs);
    # the whole stage, model building and kernel loading included, is total_wall_seconds.
    metrics = compute_metrics(recording, model, style)
    metrics["total_wall_seconds"] = time.perf_counter() - started
    baseline = None
    if config.baseline is not None:
        casual = config.baseline
        base_rec = simulate(model, casual, BASELINE_SECONDS_BREATHS * casual.period_s, fps=BASELINE_FPS)
        baseline = compute_metrics(base_rec, model, casual)
        metrics["baseline"] = {key: baseline[key] for key in ("style", "tidal_volume_l", "end_expiratory_volume_l")}
    metrics["targets"] = [{"quantity": q, "measured": m, "target": t, "met": ok}
                          for q, m, t, ok in target_rows(metrics, baseline)]

    recording.save_npz(out.path(RECORDING_FILE))
    out.write_json(METRICS_FILE, without_timings(metrics))   # the timings go to the log only
    plot_volume({style.name: recording}, out.path(VOLUME_PLOT_FILE))
    plot_ribs(recording, out.path(RIBS_PLOT_FILE))
    log.info(f"{style.name}: {metrics['sim_seconds']:.1f} s simulated in {metrics['wall_seconds']:.1f} s "
             f"({metrics['real_time_factor']:.2f}x real time)")
    log.info(format_target_table([(r["quantity"], r["measured"], r["target"], r["met"]) for r in metrics["targets"]]))


def _score_outputs(score: BreathScore, recording, model, started: float, out: OutputDir) -> None:
    """A shot's outputs: its recording, ``breath_score.json``, each breath measured (metrics.json)
    and the gut's volume judged."""
    metrics = score_metrics(recording, model, score)
    metrics["total_wall_seconds"] = time.perf_counter() - started
    metrics["targets"] = [{"quantity": q, "measured": m, "target": t, "met": ok}
                          for q, m, t, ok in score_target_rows(metrics)]
    recording.save_npz(out.path(RECORDING_FILE))
    out.write_json(BREATH_SCORE_FILE, score.to_mapping())
    out.write_json(METRICS_FILE, without_timings(metrics))
    plot_volume({score.name: recording}, out.path(VOLUME_PLOT_FILE))
    plot_ribs(recording, out.path(RIBS_PLOT_FILE))
    log.info(f"{score.name}: {len(score.breaths)} breaths, {metrics['sim_seconds']:.1f} s simulated in "
             f"{metrics['wall_seconds']:.1f} s ({metrics['real_time_factor']:.2f}x real time)")
    log.info(format_target_table(score_target_rows(metrics)))
