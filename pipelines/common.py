"""What every preset shares: the stages in order and the products `--out` can name. A preset
module calls `mesh_pipeline` with its own values for the stages it sizes."""

from __future__ import annotations

from typing import Any

from capture2mesh.engine import Pipeline, Step
from capture2mesh.stages.bake import BakeStage
from capture2mesh.stages.cleanup import CleanupStage
from capture2mesh.stages.export import ExportStage
from capture2mesh.stages.extract import ExtractStage
from capture2mesh.stages.frames import FramesStage
from capture2mesh.stages.normalize import NormalizeStage
from capture2mesh.stages.poses import PosesStage
from capture2mesh.stages.scale import ScaleStage
from capture2mesh.stages.train import TrainStage

STAGES = (FramesStage, PosesStage, NormalizeStage, ScaleStage, TrainStage, ExtractStage, CleanupStage, BakeStage,
          ExportStage)

PRODUCTS = {suffix: ("export", f"model{suffix}") for suffix in (".glb", ".usdz", ".ply", ".obj")}
"""Output suffix → (stage, artifact) copied to --out."""


def mesh_pipeline(name: str, description: str, **values: dict[str, Any]) -> Pipeline:
    """The capture-to-mesh pipeline with `values[stage name]` as that stage's preset values."""
    unknown = set(values) - {stage.name for stage in STAGES}
    if unknown:
        raise ValueError(f"Preset '{name}' sets values of unknown stages: {sorted(unknown)}")
    return Pipeline(name=name, description=description,
                    steps=tuple(Step(stage, values.get(stage.name, {})) for stage in STAGES), products=PRODUCTS)
