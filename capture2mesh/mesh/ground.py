"""The ground under a reconstruction: the floor level on the mesh's own flat faces, a support plane in
any orientation with every camera on one side, and the ground's bumps the flat cut misses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree


@dataclass
class Floor:
    height: float  # the reconstructed ground's densest level
    top: float  # the highest level of the floor's contiguous flat layers (raised patches near the object)


def find_floor(mesh: trimesh.Trimesh, estimate: float, search: float = 0.1, bin_size: float = 0.004,
               min_area_fraction: float = 0.02, layer_fraction: float = 0.25, max_rise: float = 0.06) -> Floor:
    """The reconstructed ground near the sparse-point estimate, from the mesh's upward-facing flat
    faces within ±`search` (area-weighted heights): the ground the cameras see faces them, while a
    reconstructed floor is often a slab whose downward-facing underside, which no camera sees, can
    hold more area than its top (Hi-NeuS thins the top). The sparse points' plane sits a little off
    the surface the network learns, and the ground right around the object often comes out a little
    raised: flat layers stacked on the densest one (each ≥ `layer_fraction` of it, up to
    `max_rise`) are floor too."""
    if len(mesh.faces) == 0:
        return Floor(estimate, estimate)
    heights = mesh.triangles_center[:, 2]
    flat = (mesh.face_normals[:, 2] > 0.9) & (np.abs(heights - estimate) < search)
    areas = mesh.area_faces
    if areas[flat].sum() < min_area_fraction * areas.sum():
        return Floor(estimate, estimate)
    edges = np.arange(estimate - search, estimate + search + bin_size, bin_size)
    histogram, _ = np.histogram(heights[flat], edges, weights=areas[flat])
    smoothed = np.convolve(histogram, np.ones(3) / 3, mode="same")
    densest = int(np.argmax(smoothed))
    top = densest
    while (top + 1 < len(smoothed) and smoothed[top + 1] >= layer_fraction * smoothed[densest]
           and edges[top + 2] - edges[densest] <= max_rise):
        top += 1
    return Floor(float((edges[densest] + edges[densest + 1]) / 2), float(edges[top + 1]))


@dataclass
class GroundPlane:
    normal: np.ndarray  # unit vector pointing to the cameras' side
    height: float  # normal · x on the plane
    area_fraction: float  # share of the mesh's area lying on it


def find_ground_plane(mesh: trimesh.Trimesh, camera_centres: np.ndarray, hypotheses: int = 256,
                      band: float = 0.01, min_area_fraction: float = 0.08, min_depth: float = 0.05,
                      sample_faces: int = 60_000, seed: int = 0) -> GroundPlane | None:
    """The supporting surface of a capture that came without sparse points (given poses, e.g. DTU):
    the plane holding the most mesh area (faces within `band` of it, facing along it) that has the
    cameras and the centre of interest on one side, at least `min_depth` below the centre.
    Hypotheses are single faces drawn by area (a face of the table is the table's plane)."""
    if len(mesh.faces) == 0:
        return None
    rng = np.random.default_rng(seed)
    areas = mesh.area_faces
    total = areas.sum()
    if total <= 0:
        return None
    probability = areas / total
    scored = rng.choice(len(areas), size=sample_faces, replace=False) if len(areas) > sample_faces \
        else np.arange(len(areas))
    centres, normals, weights = mesh.triangles_center[scored], mesh.face_normals[scored], areas[scored]
    weights = weights / weights.sum()
    best: GroundPlane | None = None
    for face in rng.choice(len(areas), size=hypotheses, p=probability):
        normal = mesh.face_normals[face]
        height = float(normal @ mesh.triangles_center[face])
        side = camera_centres @ normal - height
        if (side < 0).mean() > 0.5:  # orient it towards the cameras
            normal, height, side = -normal, -height, -side
        if (side <= 0).any() or -height < min_depth:  # a camera below it, or the centre not above it
            continue
        on_plane = (np.abs(centres @ normal - height) < band) & (np.abs(normals @ normal) > 0.9)
        fraction = float(weights[on_plane].sum())
        if best is None or fraction > best.area_fraction:
            best = GroundPlane(normal, height, fraction)
    if best is None or best.area_fraction < min_area_fraction:
        return None
    return _refined(best, centres, normals, weights, band)


def _refined(plane: GroundPlane, centres: np.ndarray, normals: np.ndarray, weights: np.ndarray,
             band: float) -> GroundPlane:
    """Least-squares plane through the inliers (area-weighted), kept on the cameras' side."""
    on_plane = (np.abs(centres @ plane.normal - plane.height) < band) & (np.abs(normals @ plane.normal) > 0.9)
    w = weights[on_plane] / weights[on_plane].sum()
    mean = w @ centres[on_plane]
    spread = (centres[on_plane] - mean) * np.sqrt(w)[:, None]
    normal = np.linalg.svd(spread, full_matrices=False)[2][-1]
    normal = normal if normal @ plane.normal > 0 else -normal
    return GroundPlane(normal, float(normal @ mean), plane.area_fraction)


def ground_remnants(mesh: trimesh.Trimesh, floor_top: float, lift: float = 0.08, margin: float = 0.04) -> np.ndarray:
    """Faces of a bumpy reconstructed ground that the flat-band cut misses: low faces (below
    `floor_top` + `lift`, or a quarter of the object's height if that is less) lying outside the
    object's footprint, i.e. farther than `margin` (horizontally) from every part of the mesh that
    stands higher. Without them the ground's bumps tie the object to the background shell."""
    heights = mesh.vertices[:, 2] - floor_top
    if len(mesh.faces) == 0 or heights.max() <= 0:
        return np.zeros(len(mesh.faces), bool)
    lift = min(lift, 0.25 * float(heights.max()))
    tall = heights > lift
    if not tall.any():
        return np.zeros(len(mesh.faces), bool)
    low_faces = (~tall)[mesh.faces].all(axis=1)
    distance, _ = cKDTree(mesh.vertices[tall, :2]).query(mesh.triangles_center[low_faces, :2], workers=-1)
    remnant = np.zeros(len(mesh.faces), bool)
    remnant[np.flatnonzero(low_faces)[distance > margin]] = True
    # Under an overhang (inside the footprint) only the ground's own faces go: low, flat and facing
    # up (the object's underside faces down).
    flat_and_low = (mesh.face_normals[:, 2] > 0.6) & (heights[mesh.faces].max(axis=1) < 0.5 * lift)
    return remnant | (low_faces & flat_and_low)
