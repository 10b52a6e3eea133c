"""full: sized for one GPU (the default when CUDA is available)."""

from capture2mesh.pipelines.common import mesh_pipeline

PIPELINE = mesh_pipeline(
    "full", "GPU-sized: ~150 frames at up to 1600 px.",
    frames={"target_frames": 150, "max_side": 1600},
    train={
        "steps": 20000, "rays_per_step": 4096, "grid_levels": 16, "grid_log2_table": 19,
        "grid_max_resolution": 2048, "coarse_samples": 64, "fine_samples": 64,
        "background_samples": 32, "anneal_steps": 5000, "geo_start": 5000, "geo_reverse": 1.0,  # eq. 6 as written
        "image_max_side": 1600,
        "gradient": "analytic", "activation": "softplus",  # the CUDA path: autograd, no CPU kernel
    },
    extract={"resolution": 512},
    cleanup={"detail": "full"},
    bake={"texture_size": 2048},
)
