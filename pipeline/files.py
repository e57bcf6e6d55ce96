"""The names of every file a stage reads or writes, each spelled once.

A module of names only, importing nothing: a stage's step imports its file names from here, so
its code key (``tidal.pipeline.stage_graph.code_modules``) holds no more than the step runs (the
stage graph itself imports every exporter, to list what the export stage writes).
"""

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "tidal.manifest/1"

# ---- file names, each declared once ------------------------------------------------------------
RECORDING_FILE = "recording.npz"
METRICS_FILE = "metrics.json"
BREATH_SCORE_FILE = "breath_score.json"   #: a shot's score (what the torso was asked to do)
VOLUME_PLOT_FILE = "volume.png"
RIBS_PLOT_FILE = "ribs.png"
SECONDARY_FILE = "secondary.npz"
SKIN_FILE = "skin.npz"
SKIN_NURBS_FILE = "skin_rest_nurbs.json"
CLIP_FILE = "clip.npz"
SKIN_PLOT_FILE = "skin_change.png"
SKIN_METRICS_FILE = "skin_metrics.json"
TORSO_PLOT_FILE = "torso.png"
REPORT_FILE = "report.html"
ALL_VOLUMES_PLOT_FILE = "volume_all_styles.png"
IMPACT_FILE = "impact.json"
RUN_LOG_FILE = "run.log"
CHARACTER_USD_FILE, CHARACTER_USD_BINARY_FILE = "character.usda", "character.usdc"
CHARACTER_GLTF_FILE = "character.glb"
APPLY_FILE = "apply.json"
CHARACTER_PLOT_FILE = "character_breath.png"
PREVIEW_FILE = "preview.gif"
SCHEDULE_PLOT_FILE = "breath_schedule.png"
CHARACTER_USDZ_FILE = "character.usdz"
BREATH_SCHEDULE_FILE = "vat/breath_schedule.json"
LIBRARY_BASIS_FILE = "library_basis.npz"
LIBRARY_USD_FILE = "library.usda"
LIBRARY_GLTF_FILE = "library.glb"
LIBRARY_SUMMARY_FILE = "library.json"
LIBRARY_CARD_FORMAT = "sheet/{}.png"   #: a clip's contact-sheet card, by clip name
