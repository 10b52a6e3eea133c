"""Debian's COLMAP 3.8 command line on a folder of frames: the reference our poses stage is timed against."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path


def available() -> bool:
    return shutil.which("colmap") is not None


def run_colmap(images: Path, work: Path, exhaustive: bool) -> dict:
    """feature_extractor → sequential/exhaustive matcher → mapper, one SIMPLE_RADIAL camera, CPU."""
    work.mkdir(parents=True, exist_ok=True)
    database, sparse = work / "database.db", work / "sparse"
    sparse.mkdir(exist_ok=True)
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    steps = [
        ["feature_extractor", "--database_path", database, "--image_path", images,
         "--ImageReader.single_camera", "1", "--ImageReader.camera_model", "SIMPLE_RADIAL",
         "--SiftExtraction.use_gpu", "0"],
        ["exhaustive_matcher" if exhaustive else "sequential_matcher", "--database_path", database,
         "--SiftMatching.use_gpu", "0"],
        ["mapper", "--database_path", database, "--image_path", images, "--output_path", sparse],
    ]
    timings = {}
    with open(work / "colmap.log", "w") as log:
        for step in steps:
            start = time.perf_counter()
            subprocess.run(["colmap", *map(str, step)], check=True, stdout=log, stderr=log, env=env)
            timings[f"{step[0]}_s"] = round(time.perf_counter() - start, 2)
    import pycolmap  # only to read the models COLMAP wrote

    registered = max((pycolmap.Reconstruction(model).num_reg_images() for model in sparse.iterdir()),
                     default=0)
    return {"registered": registered, "seconds": round(sum(timings.values()), 2), **timings}
