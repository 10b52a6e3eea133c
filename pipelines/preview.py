"""preview: sized for a 2-core CPU (the default without a GPU)."""

from capture2mesh.pipelines.common import mesh_pipeline

PIPELINE = mesh_pipeline(
    "preview", "CPU-sized: ~60 frames at up to 960 px.",
    frames={"target_frames": 60, "max_side": 960},
    extract={"resolution": 256},
    cleanup={"detail": "preview"},
    bake={"texture_size": 1024},
)
