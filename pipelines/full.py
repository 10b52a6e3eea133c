"""full: sized for one GPU (the default when CUDA is available)."""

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
    name="full",
    description="GPU-sized: ~150 frames at up to 1600 px.",
    steps=(
        Step(FramesStage, {"target_frames": 150, "max_side": 1600}),
        Step(PosesStage),
        Step(NormalizeStage),
        Step(ScaleStage),
        Step(TrainStage, {
            "steps": 20000, "rays_per_step": 4096, "grid_levels": 16, "grid_log2_table": 19,
            "grid_max_resolution": 2048, "coarse_samples": 64, "fine_samples": 64,
            "background_samples": 32, "anneal_steps": 5000, "geo_start": 5000, "geo_reverse": 1.0,  # eq. 7 as written
            "image_max_side": 1600,
            "gradient": "analytic", "activation": "softplus",  # the CUDA path: autograd, no CPU kernel
        }),
        Step(ExtractStage, {"resolution": 512}),
        Step(CleanupStage, {"detail": "full"}),
        Step(BakeStage, {"texture_size": 2048}),
        Step(ExportStage),
    ),
    products={".glb": ("export", "model.glb"), ".usdz": ("export", "model.usdz"), ".ply": ("export", "model.ply"), ".obj": ("export", "model.obj")},
)
