"""full: sized for one GPU (the default when CUDA is available)."""

from capture2mesh.engine import Pipeline, Step
from capture2mesh.stages.frames import FramesStage
from capture2mesh.stages.normalize import NormalizeStage
from capture2mesh.stages.poses import PosesStage

PIPELINE = Pipeline(
    name="full",
    description="GPU-sized: ~150 frames at up to 1600 px.",
    steps=(
        Step(FramesStage, {"target_frames": 150, "max_side": 1600}),
        Step(PosesStage),
        Step(NormalizeStage),
    ),
)
