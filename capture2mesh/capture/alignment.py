"""Similarity alignment of two point sets (Umeyama 1991), to grade poses against ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture2mesh.cameras import OPENCV_TO_OPENGL


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale s, rotation R, translation t minimizing Σ |s R source_i + t − target_i|²."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    covariance = xt.T @ xs / len(source)
    u, d, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / (xs ** 2).sum(axis=1).mean())
    return scale, rotation, mu_t - scale * rotation @ mu_s


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation taking a to b (3×3 rotations)."""
    cosine = (np.trace(a.T @ b) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def pose_errors(truth_transforms: Path, estimated_transforms: Path) -> dict[str, float]:
    """Grade estimated poses (nerfstudio transforms.json) against the truth, frames matched by
    name: after a similarity alignment of the camera centres, the largest centre error as a
    percentage of the orbit radius and the largest rotation error in degrees."""
    truth, ours = _camera_poses(truth_transforms), _camera_poses(estimated_transforms)
    names = sorted(set(truth) & set(ours))
    a, b = np.array([ours[n][:3, 3] for n in names]), np.array([truth[n][:3, 3] for n in names])
    scale, rotation, translation = similarity(a, b)
    radius = np.median(np.linalg.norm(b - b.mean(axis=0), axis=1))
    error = np.linalg.norm(scale * a @ rotation.T + translation - b, axis=1) / radius
    angles = [rotation_angle_deg(rotation @ ours[n][:3, :3], truth[n][:3, :3]) for n in names]
    return {"frames": len(names), "centre_error_max_pct_of_orbit": 100 * float(error.max()),
            "rotation_error_max_deg": max(angles), "scale": scale, "rotation": rotation.tolist(),
            "translation": translation.tolist()}


def _camera_poses(path: Path) -> dict[str, np.ndarray]:
    """Camera-to-world matrices (OpenCV axes) of a nerfstudio transforms.json, by frame name."""
    data = json.loads(path.read_text())
    return {Path(f["file_path"]).stem: np.asarray(f["transform_matrix"]) @ OPENCV_TO_OPENGL
            for f in data["frames"]}
