"""quality: preview's sizes with about 15 minutes of training on this machine (a CPU's best)."""

from capture2mesh.pipelines.common import mesh_pipeline
from capture2mesh.pipelines.preview import PIPELINE as PREVIEW

PIPELINE = mesh_pipeline(
    "quality", "CPU-sized like preview, the training fitted to 15 minutes on this machine, on a finer grid.",
    **{step.stage.name: step.params for step in PREVIEW.steps if step.params},
    # the finer grid: a closer surface in the same 15 minutes (docs/decisions.md)
    train={"minutes": 15.0, "grid_max_resolution": 512, "grid_log2_table": 18},
)
