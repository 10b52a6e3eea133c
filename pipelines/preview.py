"""preview: sized for a 2-core CPU (the default without a GPU)."""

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

PIPELINE = Pipeline(
    name="preview",
    description="CPU-sized: ~60 frames at up to 960 px.",
    steps=(
        Step(FramesStage, {"target_frames": 60, "max_side": 960}),
        Step(PosesStage),
        Step(NormalizeStage),
        Step(ScaleStage),
        Step(TrainStage),
        Step(ExtractStage, {"resolution": 256}),
        Step(CleanupStage, {"detail": "preview"}),
        Step(BakeStage, {"texture_size": 1024}),
        Step(ExportStage),
    ),
    products={".glb": ("export", "model.glb"), ".usdz": ("export", "model.usdz"), ".ply": ("export", "model.ply"), ".obj": ("export", "model.obj")},
)
