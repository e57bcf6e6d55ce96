"""The ``offsets`` stage: skin.npz → clip.npz (one looping breath and its blend shapes), its picture, metrics."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from tidal.pipeline.files import CLIP_FILE, SKIN_FILE, SKIN_METRICS_FILE, SKIN_PLOT_FILE
from tidal.pipeline.logs import stage_logger
from tidal.pipeline.outputs import OutputDir
from tidal.pipeline.plots import plot_skin_change
from tidal.pipeline.steps import load_input
from tidal.pipeline.tables import format_target_table
from tidal.skinning.clip import SkinFrames
from tidal.skinning.skin_stage import make_clip, skin_metrics, skin_target_rows

# RunConfig for the hints only: the stage graph imports every exporter (to list the export's files),
# and importing it here would put them all in this stage's code key
if TYPE_CHECKING:
    from tidal.pipeline.stage_graph import RunConfig

log = stage_logger("offsets")


def run(config: RunConfig, inputs: Mapping[str, Path], out: OutputDir, progress: bool) -> None:
    """Cut the loop, take its offsets and basis (``config.skin``), draw Fig. 8, measure the landmarks."""
    skin = load_input(SkinFrames, inputs[SKIN_FILE], "skin", SKIN_FILE)
    clip = make_clip(skin, config.skin)
    metrics = skin_metrics(clip)
    clip.save_npz(out.path(CLIP_FILE))
    plot_skin_change(clip, out.path(SKIN_PLOT_FILE))
    out.write_json(SKIN_METRICS_FILE, metrics)
    m = metrics
    played = (f"loop of {m['frames']} frames at {config.skin.fps:g} fps (seam {m['loop_seam_mm']:.3f} mm)"
              if m.get("looping", True) else f"shot of {m['frames']} frames at {config.skin.fps:g} fps (plays once)")
    log.info(f"offsets: {m['vertices']} vertices, {played}, {m['basis_components']} basis components in "
             f"{m['basis_shapes']} shapes (largest error {m['basis_max_error_mm']:.3f} mm)")
    log.info(format_target_table(skin_target_rows(m, clip.meta["style"]["name"])))
