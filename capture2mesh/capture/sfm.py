"""Structure from motion with pycolmap 4.2.1: SIFT, matching suited to the capture, incremental
mapping, the largest model, undistortion to a pinhole camera.

Must not run in a process that imported torch (colmap issue 3477): the poses stage is isolated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pycolmap


@dataclass
class SfmOptions:
    camera_model: str = "SIMPLE_RADIAL"
    ordered: bool = True
    """Frames in capture order (a video): sequential matching plus loop-closure pairs."""
    overlap: int = 10
    loop_pairs: int = 8
    """The first and last `loop_pairs` frames are matched with each other, closing a 360° orbit."""
    exhaustive_below: int = 60
    """Unordered sets with fewer images are matched exhaustively; larger ones sequentially."""
    max_features: int = 8192
    domain_size_pooling: bool = True
    """DSP-SIFT: more matches on weakly textured objects (watch photos: 37 → 42 of 44 posed)."""
    min_pose_inliers: int = 15
    """Inliers needed to register one more image (COLMAP: 30); low-texture captures need fewer."""
    min_init_inliers: int = 50
    """Inliers needed for the initial image pair (COLMAP: 100)."""
    retry_below: float = 0.9
    """Ordered captures with fewer frames posed than this fraction are matched exhaustively too."""
    exhaustive_retry_max: int = 200
    """…when they have at most this many frames (exhaustive matching grows with the square)."""
    threads: int = -1
    reproducible: bool = True
    """Matching (with its RANSAC verification) and mapping on one thread, extraction on `threads`:
    the same poses on every run, whatever the thread count. Verified on several threads, a few
    pairs' inliers change from run to run (2 of the example's 361 in one of 3 runs), and the poses
    with them."""
    seed: int = 0

    @property
    def solver_threads(self) -> int:
        """Threads for matching and mapping."""
        return 1 if self.reproducible else self.threads


@dataclass
class SfmResult:
    reconstruction: pycolmap.Reconstruction
    models: int
    registered: list[str]
    unregistered: list[str]
    timings: dict[str, float] = field(default_factory=dict)
    matching: str = ""


def _loop_closure_pairs(names: list[str], count: int) -> list[tuple[str, str]]:
    count = min(count, len(names) // 4)
    head, tail = names[:count], names[-count:]
    return [(a, b) for a in head for b in tail if a != b]


def reconstruct(images: Path, names: list[str], work: Path, options: SfmOptions,
                on_registered: Callable[[int], None] | None = None) -> SfmResult:
    """Run SfM on `names` (files in `images`) and return the largest model.

    SIFT runs on the GPU when a CUDA build of pycolmap (pycolmap-cuda12) is installed, else the CPU.
    """
    work.mkdir(parents=True, exist_ok=True)
    database = work / "database.db"
    database.unlink(missing_ok=True)
    timings: dict[str, float] = {}

    start = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    extraction.sift.max_num_features = options.max_features
    extraction.sift.domain_size_pooling = options.domain_size_pooling
    # Images enter the database one by one in `names` order first, so each gets the same id on
    # every run: extraction alone writes them as its threads finish, and the mapper's result
    # depends on the ids (on the example two threaded runs swapped ids 3 and 4, keypoints equal).
    pycolmap.Database.open(database).close()
    pycolmap.import_images(database, images, camera_mode=pycolmap.CameraMode.SINGLE, image_names=names,
                           options=reader)
    pycolmap.extract_features(database, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.auto)
    timings["extract_s"] = time.perf_counter() - start

    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.solver_threads
    verification = _verification(options.seed)
    start = time.perf_counter()
    exhaustive = not options.ordered and len(names) < options.exhaustive_below
    if exhaustive:
        pycolmap.match_exhaustive(database, matching_options=matching, verification_options=verification,
                                  device=pycolmap.Device.auto)
    else:
        _match_sequential_with_loop(database, names, work, matching, verification, options)
    timings["match_s"] = time.perf_counter() - start
    models = _map(database, images, work / "sparse", options, on_registered, timings)
    strategy = "exhaustive" if exhaustive else "sequential+loop"
    if not exhaustive and len(names) <= options.exhaustive_retry_max and \
            _largest(models) < options.retry_below * len(names):
        # The order did not hold (frames jump around): match every pair too and map again.
        start = time.perf_counter()
        pycolmap.match_exhaustive(database, matching_options=matching, verification_options=verification,
                                  device=pycolmap.Device.auto)
        timings["match_retry_s"] = time.perf_counter() - start
        models = _map(database, images, work / "sparse_retry", options, on_registered, timings)
        strategy = "sequential+loop, then exhaustive"
    if not models:
        return SfmResult(pycolmap.Reconstruction(), 0, [], list(names), timings, strategy)
    best = max(models.values(), key=lambda model: model.num_reg_images())
    registered = sorted(image.name for image in best.images.values() if image.has_pose)
    unregistered = sorted(set(names) - set(registered))
    return SfmResult(best, len(models), registered, unregistered, timings, strategy)


def _verification(seed: int) -> pycolmap.TwoViewGeometryOptions:
    """Two-view geometric verification with its RANSAC seeded (COLMAP's default, -1, is unseeded).
    Threaded verification still varies with the threads' timing: see SfmOptions.reproducible."""
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    return verification


def _largest(models: dict) -> int:
    return max((model.num_reg_images() for model in models.values()), default=0)


def _match_sequential_with_loop(database: Path, names: list[str], work: Path,
                                matching: pycolmap.FeatureMatchingOptions,
                                verification: pycolmap.TwoViewGeometryOptions, options: SfmOptions) -> None:
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = options.overlap
    pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing,
                              verification_options=verification, device=pycolmap.Device.auto)
    pairs = _loop_closure_pairs(names, options.loop_pairs)
    if pairs:
        pair_file = work / "loop_pairs.txt"
        pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        imported = pycolmap.ImportedPairingOptions()
        imported.match_list_path = str(pair_file)
        pycolmap.match_image_pairs(database, matching_options=matching, pairing_options=imported,
                                   verification_options=verification, device=pycolmap.Device.auto)


def _map(database: Path, images: Path, out: Path, options: SfmOptions,
         on_registered: Callable[[int], None] | None, timings: dict[str, float]) -> dict:
    start = time.perf_counter()
    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = options.solver_threads
    pipeline.random_seed = options.seed
    pipeline.mapper.abs_pose_min_num_inliers = options.min_pose_inliers
    pipeline.mapper.abs_pose_min_inlier_ratio = 0.15
    pipeline.mapper.init_min_num_inliers = options.min_init_inliers
    out.mkdir(parents=True, exist_ok=True)
    models = pycolmap.incremental_mapping(database, images, out, options=pipeline,
                                          next_image_callback=(lambda: on_registered(1)) if on_registered else None)
    timings["map_s"] = timings.get("map_s", 0.0) + time.perf_counter() - start
    return models


def undistort(reconstruction: pycolmap.Reconstruction, images: Path, out: Path, work: Path) -> pycolmap.Reconstruction:
    """Undistort to a PINHOLE camera: writes out/images/ and returns the undistorted model."""
    model_dir = work / "best"
    model_dir.mkdir(parents=True, exist_ok=True)
    reconstruction.write(model_dir)
    staging = work / "undistorted"
    pycolmap.undistort_images(staging, model_dir, images)
    (staging / "images").rename(out / "images")
    return pycolmap.Reconstruction(staging / "sparse")


def camera_centres(reconstruction: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    return {image.name: np.asarray(image.projection_center()) for image in reconstruction.images.values()
            if image.has_pose}


def figures(reconstruction: pycolmap.Reconstruction) -> dict[str, float]:
    return {
        "points": int(reconstruction.num_points3D()),
        "mean_reprojection_error_px": float(reconstruction.compute_mean_reprojection_error()),
        "mean_track_length": float(reconstruction.compute_mean_track_length()),
        "mean_observations_per_image": float(reconstruction.compute_mean_observations_per_reg_image()),
    }
