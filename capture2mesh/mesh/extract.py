"""Marching cubes on an SDF, evaluated sparsely: a coarse grid first, then full resolution only in
the coarse cells the zero level set can reach. For a 1-Lipschitz SDF the result equals the dense
extraction; unevaluated fine points take the sign of their coarse cell, so no surface appears there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh
from skimage.measure import marching_cubes

SdfFn = Callable[[np.ndarray], np.ndarray]
"""Points (N×3, float32) → signed distances (N,), negative inside."""


@dataclass
class ExtractionStats:
    resolution: int
    coarse_resolution: int
    evaluated_points: int
    dense_points: int


def _evaluate(sdf: SdfFn, points: np.ndarray, chunk: int) -> np.ndarray:
    out = np.empty(len(points), np.float32)
    for start in range(0, len(points), chunk):
        out[start:start + chunk] = sdf(points[start:start + chunk])
    return out


def extract_mesh(sdf: SdfFn, resolution: int, *, block: int, bound: float = 1.0,
                 chunk: int = 262144, margin: float = 1.5) -> tuple[trimesh.Trimesh, ExtractionStats]:
    """Zero level set of `sdf` in the cube [−bound, bound]³ at `resolution`³ samples.

    The fine grid is split into blocks of `block`³ cells; a block is evaluated when the SDF at its
    coarse corners is within `margin` × (block diagonal) of zero, i.e. when the surface may pass.
    """
    cells = resolution - 1
    if cells % block:
        raise ValueError(f"resolution − 1 ({cells}) must be a multiple of block ({block})")
    step = 2 * bound / cells
    coarse_n = cells // block + 1
    coarse_axis = np.linspace(-bound, bound, coarse_n, dtype=np.float32)
    coarse_points = np.stack(np.meshgrid(coarse_axis, coarse_axis, coarse_axis, indexing="ij"), -1)
    coarse = _evaluate(sdf, coarse_points.reshape(-1, 3), chunk).reshape((coarse_n,) * 3)
    reach = margin * np.sqrt(3) * block * step
    near = np.abs(coarse) < reach
    # A block is near when any of its 8 coarse corners is near the surface.
    active = np.zeros((coarse_n - 1,) * 3, bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                active |= near[dx:coarse_n - 1 + dx, dy:coarse_n - 1 + dy, dz:coarse_n - 1 + dz]
    # Fine volume: start from the coarse signs (upsampled by nearest corner), large magnitude.
    index = np.minimum(np.round(np.arange(resolution) / block).astype(int), coarse_n - 1)
    volume = np.where(coarse[np.ix_(index, index, index)] < 0, -1.0, 1.0).astype(np.float32) * reach * 4
    offsets = np.stack(np.meshgrid(*(np.arange(block + 1),) * 3, indexing="ij"), -1).reshape(-1, 3)
    blocks = np.argwhere(active)
    evaluated = 0
    for start in range(0, len(blocks), max(1, chunk // len(offsets))):
        group = blocks[start:start + max(1, chunk // len(offsets))]
        fine_index = (group[:, None, :] * block + offsets[None]).reshape(-1, 3)
        values = _evaluate(sdf, (fine_index * step - bound).astype(np.float32), chunk)
        volume[fine_index[:, 0], fine_index[:, 1], fine_index[:, 2]] = values
        evaluated += len(fine_index)
    stats = ExtractionStats(resolution, coarse_n, evaluated + coarse.size, resolution ** 3)
    if volume.min() >= 0 or volume.max() <= 0:
        return trimesh.Trimesh(), stats
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(step, step, step))
    mesh = trimesh.Trimesh(vertices - bound, faces, process=False)  # skimage winds normals outward (+SDF)
    return mesh, stats


def extract_dense(sdf: SdfFn, resolution: int, bound: float = 1.0, chunk: int = 262144) -> trimesh.Trimesh:
    """The reference: every grid point evaluated (slow for neural fields; for tests)."""
    axis = np.linspace(-bound, bound, resolution, dtype=np.float32)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    volume = _evaluate(sdf, points, chunk).reshape((resolution,) * 3)
    step = 2 * bound / (resolution - 1)
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(step, step, step))
    return trimesh.Trimesh(vertices - bound, faces, process=False)
