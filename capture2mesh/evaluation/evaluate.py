"""`capture2mesh eval`: unmasked CD on the raw mesh, masked CD and Noise% after visual-hull culling."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from capture2mesh.errors import InputError
from capture2mesh.evaluation.metrics import chamfer, cull_by_visual_hull, dense_surface, sample_surface


def load_mesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for unreadable files
        raise InputError(f"Cannot read the mesh {path}: {error}.", "Pass a PLY, OBJ, GLB or STL mesh.")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"{path} holds no triangles.", "Pass a triangle mesh (not a point cloud).")
    return mesh


def load_truth_points(path: Path, spacing: float) -> np.ndarray:
    """GT as points, dense as DTU's scans are: a point cloud as it is, a mesh's `dense_surface`."""
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as error:
        raise InputError(f"Cannot read the ground truth {path}: {error}.", "Pass a PLY mesh or point cloud.")
    if isinstance(loaded, trimesh.Scene):
        loaded = loaded.to_geometry()
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
        return dense_surface(loaded, spacing)
    points = np.asarray(getattr(loaded, "vertices", []), dtype=np.float64)
    if len(points) == 0:
        raise InputError(f"{path} holds no points.", "Pass a PLY mesh or point cloud.")
    return points


def load_cameras(path: Path, masks: Path | None) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """(world_mat list, scale_mat, masks) from cameras_sphere.npz or a NeuS/DTU folder."""
    npz = path / "cameras_sphere.npz" if path.is_dir() else path
    if not npz.is_file():
        raise InputError(f"No cameras_sphere.npz at {path}.", "Pass the file or a NeuS/DTU folder holding it.")
    mask_dir = masks or (path / "mask" if path.is_dir() else None)
    if mask_dir is None or not mask_dir.is_dir():
        raise InputError("Masks are needed with --cameras.", "Pass --masks DIR (one mask per camera, name order).")
    cameras = np.load(npz)
    count = len([k for k in cameras.files if k.startswith("world_mat_") and not k.startswith("world_mat_inv")])
    mask_files = sorted(p for p in mask_dir.iterdir() if p.suffix.lower() in (".png", ".jpg"))
    if len(mask_files) != count:
        raise InputError(f"{count} cameras but {len(mask_files)} masks in {mask_dir}.",
                         "Give exactly one mask per camera, in the cameras' order.")
    world_mats = [cameras[f"world_mat_{i}"] for i in range(count)]
    loaded = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127 for p in mask_files]
    return world_mats, cameras["scale_mat_0"], loaded


def evaluate(mesh_path: Path, truth_path: Path, cameras: Path | None, masks: Path | None,
             space: str, downsample: float, max_dist: float, tau: float, dilation: int) -> dict[str, Any]:
    mesh = load_mesh(mesh_path)
    report: dict[str, Any] = {"mesh": str(mesh_path), "gt": str(truth_path), "faces": int(len(mesh.faces)),
                              "downsample": downsample, "max_dist": max_dist}
    culled = None
    if cameras is not None:
        world_mats, scale_mat, mask_images = load_cameras(cameras, masks)
        to_pixels = [P @ scale_mat for P in world_mats] if space == "unit" else world_mats
        culled = cull_by_visual_hull(mesh, to_pixels, mask_images, dilation)
        if space == "unit":  # DTU layout: Chamfer in world units
            mesh = mesh.copy()
            mesh.apply_transform(scale_mat)
            if len(culled.kept.faces):
                culled.kept.apply_transform(scale_mat)
        report.update(noise_percent=culled.noise_percent, noise_percent_area=culled.noise_percent_area,
                      culled_faces=culled.culled_faces)
    truth = load_truth_points(truth_path, downsample)
    predicted = sample_surface(mesh, downsample)
    report["unmasked"] = asdict(chamfer(predicted, truth, max_dist, tau))
    report["points"] = {"predicted": int(len(predicted)), "gt": int(len(truth))}
    if culled is not None:
        report["masked"] = asdict(chamfer(sample_surface(culled.kept, downsample), truth, max_dist, tau)) \
            if len(culled.kept.faces) else None
    return report
