"""paper: the preview preset's sizes with L_geo as eqs. 6–10 write it (PAPER_HI_NEUS)."""

from capture2mesh.neural.config import PAPER_HI_NEUS
from capture2mesh.pipelines.common import mesh_pipeline
from capture2mesh.pipelines.preview import PIPELINE as PREVIEW

PIPELINE = mesh_pipeline(
    "paper", "CPU-sized like preview; Hi-NeuS's losses as the paper writes them (for comparison).",
    **{step.stage.name: step.params for step in PREVIEW.steps if step.params},
    train=PAPER_HI_NEUS,
)
