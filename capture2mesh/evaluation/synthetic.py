"""Grading a reconstruction of a rendered capture (the bundled example, or a mesh rendered with
`capture2mesh example --mesh`), whose ground truth is exact: object.ply, masks/, transforms.json.

The reconstruction lives in our unit sphere; a similarity fitted on the camera centres (ours vs
the truth's) moves it into the truth's world. Then, without any mask having been used to make it:
- unmasked Chamfer: the whole mesh against the object (distances beyond 20 % of the diagonal are
  dropped, as DTU drops those beyond 20 mm), as a percentage of the object's bounding-box diagonal;
- Noise%: faces outside the object's visual hull (all views, dilated masks), by count and area;
- masked Chamfer: the same inside the visual hull (the ground is not counted against the object);
- completeness: the share of GT surface points within 1 % of the diagonal of the mesh; and the
  same over the GT points some camera sees (`completeness_seen_1pct`: the underside an object
  stands on is in no image, as the DTU scans hold only what the scanner saw).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import trimesh

from capture2mesh.capture.alignment import pose_errors
from capture2mesh.evaluation.metrics import (
    chamfer,
    cull_by_visual_hull,
    dense_surface,
    projections_of,
    sample_surface,
    seen_points,
)


def _cameras_and_masks(capture: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    transforms = json.loads((capture / "transforms.json").read_text())
    projections, masks = [], []
    for frame, projection in zip(transforms["frames"], projections_of(transforms)):
        projections.append(projection)
        masks.append(cv2.imread(str(capture / frame["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127)
    return projections, masks


def unit_to_truth(capture: Path, normalized_transforms: Path) -> np.ndarray:
    """4×4 similarity from our unit sphere to the truth's world, fitted on the camera centres."""
    errors = pose_errors(capture / "transforms.json", normalized_transforms)
    matrix = np.eye(4)
    matrix[:3, :3] = errors["scale"] * np.asarray(errors["rotation"])
    matrix[:3, 3] = errors["translation"]
    return matrix


def _seen_truth(capture: Path, truth: trimesh.Trimesh, points: np.ndarray, projections: list[np.ndarray],
                offset: float) -> np.ndarray:
    """GT points some camera of the capture sees past the object and its ground."""
    transforms = json.loads((capture / "transforms.json").read_text())
    ground = capture / "ground.ply"
    scene = trimesh.util.concatenate([truth, trimesh.load(ground, process=False)]) if ground.exists() else truth
    return seen_points(points, scene, projections, (int(transforms["w"]), int(transforms["h"])), offset)


def grade(mesh_unit: trimesh.Trimesh, capture: Path, normalized_transforms: Path,
          dilation_px: int = 4, samples_per_diagonal: int = 500) -> dict[str, float]:
    truth = trimesh.load(capture / "object.ply", process=False)
    diagonal = float(np.linalg.norm(truth.extents))
    mesh = mesh_unit.copy()
    mesh.apply_transform(unit_to_truth(capture, normalized_transforms))
    projections, masks = _cameras_and_masks(capture)
    culled = cull_by_visual_hull(mesh, projections, masks, dilation_px)
    spacing = diagonal / samples_per_diagonal
    truth_points = dense_surface(truth, spacing)
    unmasked = chamfer(sample_surface(mesh, spacing), truth_points, max_dist=0.2 * diagonal, tau=0.01 * diagonal)
    result = {"faces": culled.faces, "noise_percent": round(culled.noise_percent, 3),
              "noise_percent_area": round(culled.noise_percent_area, 3), "diagonal": round(diagonal, 4),
              "unmasked_chamfer_pct_diagonal": round(100 * unmasked.overall / diagonal, 3)}
    if len(culled.kept.faces) == 0:
        return result | {"masked_chamfer_pct_diagonal": float("nan"), "completeness_1pct": 0.0,
                         "completeness_seen_1pct": 0.0}
    predicted = sample_surface(culled.kept, spacing)
    scores = chamfer(predicted, truth_points, max_dist=0.2 * diagonal, tau=0.01 * diagonal)
    seen = _seen_truth(capture, truth, truth_points, projections, offset=2 * spacing)
    seen_scores = chamfer(predicted, truth_points[seen], max_dist=0.2 * diagonal, tau=0.01 * diagonal)
    return result | {
        "masked_chamfer_pct_diagonal": round(100 * scores.overall / diagonal, 3),
        "accuracy_pct_diagonal": round(100 * scores.accuracy / diagonal, 3),
        "completeness_pct_diagonal": round(100 * scores.completeness / diagonal, 3),
        "completeness_1pct": round(scores.recall, 4),
        "completeness_seen_1pct": round(seen_scores.recall, 4),
        "truth_seen_fraction": round(float(seen.mean()), 4),
        "precision_1pct": round(scores.precision, 4),
    }
