"""Metrics of the Hi-NeuS paper (Sec. 4, "Evaluation criteria") and the DTU protocol.

- Chamfer distance: sample the prediction's surface as DTUeval-python does (vertices and a grid on
  each triangle, thinned by radius), take the ground truth dense (a scan's points as they are, a
  mesh's vertices and triangle grids), then accuracy =
  mean nearest distance prediction → GT, completeness = GT → prediction, both ignoring (dropping,
  not clamping) distances beyond `max_dist`; overall = the mean of the two.
- Visual-hull culling: project every vertex into every view and sample the (dilated) mask; a vertex
  outside an image counts as inside for that view; keep vertices inside in all views and faces whose
  three vertices are kept. Noise% = 100 × culled faces / all faces (also area-weighted).
- Sparse support (mask-free, for real captures): which sparse SfM points lie near a mesh; of those
  near the raw mesh, a cleanup that cuts away part of the object leaves fewer near the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from capture2mesh.cameras import OPENCV_TO_OPENGL


@dataclass
class ChamferResult:
    accuracy: float
    completeness: float
    overall: float
    precision: float
    recall: float
    fscore: float
    tau: float
    accuracy_histogram: list[int]
    completeness_histogram: list[int]
    histogram_edges: list[float]


def sample_surface(mesh: trimesh.Trimesh, spacing: float, seed: int = 0) -> np.ndarray:
    """Points on a predicted surface, as DTUeval-python samples a mesh: `dense_surface`, then
    thinned so that no two points lie within `spacing` (`radius_downsample`)."""
    return radius_downsample(dense_surface(mesh, spacing), spacing, seed)


def dense_surface(mesh: trimesh.Trimesh, spacing: float) -> np.ndarray:
    """The vertices and, on each triangle a, b, c (v1 = b − a, v2 = c − a), the grid points
    a + (i + ½)/n1 · v1 + (j + ½)/n2 · v2 whose two fractions sum under 1, with
    n_k = ⌊|v_k| / t⌋ and t = `spacing` · √(|v1| |v2| / |v1 × v2|): a cell of about spacing² of
    area. Triangles smaller than a cell give their vertices only. Used as is for a ground-truth
    mesh (a dense scan's equivalent)."""
    triangles = mesh.triangles
    v1, v2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    l1, l2 = np.linalg.norm(v1, axis=1), np.linalg.norm(v2, axis=1)
    doubled_area = np.linalg.norm(np.cross(v1, v2), axis=1)
    cell = np.full(len(triangles), np.inf)
    sized = doubled_area > 0
    cell[sized] = spacing * np.sqrt(l1[sized] * l2[sized] / doubled_area[sized])
    counts = np.stack([np.floor(l1 / cell), np.floor(l2 / cell)], axis=1).astype(np.int64)
    parts = [np.asarray(mesh.vertices, dtype=np.float64)]
    grids, group = np.unique(counts, axis=0, return_inverse=True)
    for index, (n1, n2) in enumerate(grids):
        if n1 == 0 or n2 == 0:
            continue  # the grid's first point already lies past the triangle
        i, j = np.mgrid[:n1 + 1, :n2 + 1]
        k1, k2 = ((i + 0.5) / n1).ravel(), ((j + 0.5) / n2).ravel()
        inside = k1 + k2 < 1
        rows = np.flatnonzero(group.ravel() == index)
        points = (triangles[rows, 0][:, None] + k1[inside][None, :, None] * v1[rows][:, None]
                  + k2[inside][None, :, None] * v2[rows][:, None])
        parts.append(points.reshape(-1, 3))
    return np.concatenate(parts)


def radius_downsample(points: np.ndarray, radius: float, seed: int = 0, chunk: int = 65_536) -> np.ndarray:
    """DTU's thinning: in a shuffled order, keep a point unless a point kept before lies within
    `radius`; so no two kept points are within `radius`, and every point is within it of a kept one."""
    points = points[np.random.default_rng(seed).permutation(len(points))]
    tree = cKDTree(points)
    keep = np.ones(len(points), bool)
    for start in range(0, len(points), chunk):
        for offset, neighbours in enumerate(tree.query_ball_point(points[start:start + chunk], radius, workers=-1)):
            if keep[start + offset]:
                keep[neighbours] = False
                keep[start + offset] = True
    return points[keep]


def chamfer(predicted: np.ndarray, truth: np.ndarray, max_dist: float, tau: float,
            bins: int = 20) -> ChamferResult:
    """Chamfer distance and F-score between two point sets (see the module docstring)."""
    to_truth = cKDTree(truth).query(predicted, workers=-1)[0]
    to_predicted = cKDTree(predicted).query(truth, workers=-1)[0]
    kept_acc, kept_comp = to_truth[to_truth < max_dist], to_predicted[to_predicted < max_dist]
    accuracy = float(kept_acc.mean()) if len(kept_acc) else float("nan")
    completeness = float(kept_comp.mean()) if len(kept_comp) else float("nan")
    precision = float((to_truth < tau).mean())
    recall = float((to_predicted < tau).mean())
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    edges = np.linspace(0.0, max_dist, bins + 1)
    return ChamferResult(
        accuracy, completeness, (accuracy + completeness) / 2, precision, recall, fscore, tau,
        np.histogram(to_truth, edges)[0].tolist(), np.histogram(to_predicted, edges)[0].tolist(),
        edges.tolist(),
    )


@dataclass
class CullResult:
    kept: trimesh.Trimesh
    noise_percent: float
    noise_percent_area: float
    faces: int
    culled_faces: int


def projections_of(transforms: dict) -> list[np.ndarray]:
    """3×4 world → pixel matrices of a nerfstudio transforms.json (per-frame or shared intrinsics)."""
    projections = []
    for frame in transforms["frames"]:
        fx, fy, cx, cy = (frame.get(key, transforms.get(key)) for key in ("fl_x", "fl_y", "cx", "cy"))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        camera_to_world = np.asarray(frame["transform_matrix"]) @ OPENCV_TO_OPENGL
        projections.append(K @ np.linalg.inv(camera_to_world)[:3])
    return projections


def inside_visual_hull(points: np.ndarray, projections: list[np.ndarray], masks: list[np.ndarray],
                       dilation_px: int = 12) -> np.ndarray:
    """Per point: inside every view's dilated mask (a view it projects outside of does not count);
    `projections` are 3×4 (or 4×4) matrices mapping the points' coordinates to pixels."""
    homogeneous = np.column_stack([points, np.ones(len(points))])
    inside = np.ones(len(points), bool)
    kernel = np.ones((2 * dilation_px + 1, 2 * dilation_px + 1), np.uint8)
    for P, mask in zip(projections, masks):
        grown = cv2.dilate(mask.astype(np.uint8), kernel) > 0 if dilation_px else mask.astype(bool)
        uvw = homogeneous @ np.asarray(P)[:3].T
        in_front = uvw[:, 2] > 1e-9
        uv = np.full((len(points), 2), -1, np.int64)
        uv[in_front] = np.floor(uvw[in_front, :2] / uvw[in_front, 2:3]).astype(np.int64)
        h, w = grown.shape
        visible = in_front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        hit = np.ones(len(points), bool)  # outside the image: counts as inside for this view
        hit[visible] = grown[uv[visible, 1], uv[visible, 0]]
        inside &= hit
    return inside


def cull_by_visual_hull(mesh: trimesh.Trimesh, projections: list[np.ndarray], masks: list[np.ndarray],
                        dilation_px: int = 12) -> CullResult:
    """Remove what lies outside the masks' visual hull (faces with a vertex outside it)."""
    inside = inside_visual_hull(np.asarray(mesh.vertices), projections, masks, dilation_px)
    keep_faces = inside[mesh.faces].all(axis=1)
    kept = mesh.submesh([np.flatnonzero(keep_faces)], append=True) if keep_faces.any() else trimesh.Trimesh()
    areas = mesh.area_faces
    total_area = float(areas.sum()) or 1.0
    culled = int((~keep_faces).sum())
    return CullResult(kept, 100.0 * culled / max(len(mesh.faces), 1),
                      100.0 * float(areas[~keep_faces].sum()) / total_area, int(len(mesh.faces)), culled)


def seen_points(points: np.ndarray, occluder: trimesh.Trimesh, projections: list[np.ndarray],
                image_size: tuple[int, int], offset: float) -> np.ndarray:
    """Which points some camera sees: inside its image, in front of it, and with nothing of
    `occluder` between (a ray from the point, started `offset` towards the camera, hits nothing).
    The DTU ground truth holds only what the scanner saw; this is its equivalent for a mesh."""
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(occluder)
    homogeneous = np.column_stack([points, np.ones(len(points))])
    width, height = image_size
    seen = np.zeros(len(points), bool)
    for P in projections:
        P = np.asarray(P)[:3]
        uvw = homogeneous @ P.T
        in_front = uvw[:, 2] > 1e-9
        uv = uvw[:, :2] / np.where(in_front, uvw[:, 2], 1.0)[:, None]
        candidates = np.flatnonzero(~seen & in_front & (uv[:, 0] >= 0) & (uv[:, 0] < width)
                                    & (uv[:, 1] >= 0) & (uv[:, 1] < height))
        if len(candidates) == 0:
            continue
        centre = -np.linalg.solve(P[:, :3], P[:, 3])  # the camera centre: P [c; 1] = 0
        directions = centre - points[candidates]
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        blocked = intersector.intersects_any(points[candidates] + offset * directions, directions)
        seen[candidates[~blocked]] = True
    return seen


def near_surface(mesh: trimesh.Trimesh, points: np.ndarray, distance: float,
                 samples: int = 200_000, seed: int = 0) -> np.ndarray:
    """Per point: within `distance` of the mesh's surface (sampled densely)."""
    if len(points) == 0 or len(mesh.faces) == 0:
        return np.zeros(len(points), bool)
    surface = trimesh.sample.sample_surface(mesh, samples, seed=seed)[0]
    return cKDTree(surface).query(points)[0] < distance
