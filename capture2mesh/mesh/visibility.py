"""Which parts of a surface the cameras saw, and colour for the parts they did not.

No view constrains the colour of a surface no camera saw (an object's underside, the inside of
a handle): the colour network extrapolates there, often to a pale mean. Such surface takes the
colour of the nearest seen surface instead.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from capture2mesh.cameras import projections

FACING = 0.3
"""A camera sees a surface well enough to trust its colour within acos(0.3) = 72.5° of its normal; at
grazing angles the colour network gives the background's colour there (docs/decisions.md)."""
OFFSET = 1e-3
"""How far (capture units) a ray starts off the surface, so that it does not hit its own face."""


def seen_vertices(mesh: trimesh.Trimesh, transforms: dict, facing: float = FACING) -> np.ndarray:
    """Per vertex, whether some camera of `transforms` (a transforms.json in the mesh's coordinates:
    camera-to-world, OpenGL axes) has it in frame, with cos(view, normal) above `facing`, with no
    surface in between."""
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    points, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    starts = points + OFFSET * normals
    seen = np.zeros(len(points), bool)
    width, height = transforms["w"], transforms["h"]
    for frame, projection in zip(transforms["frames"], projections(transforms)):
        centre = np.asarray(frame["transform_matrix"])[:3, 3]
        to_camera = centre - starts
        distance = np.linalg.norm(to_camera, axis=1)
        directions = to_camera / distance[:, None].clip(1e-12)
        pixels = starts @ projection[:, :3].T + projection[:, 3]
        depth = pixels[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = pixels[:, 0] / depth, pixels[:, 1] / depth
        candidates = np.flatnonzero(~seen & (depth > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
                                    & (np.einsum("ij,ij->i", normals, directions) > facing))
        if len(candidates) == 0:
            continue
        locations, rays, _ = intersector.intersects_location(starts[candidates], directions[candidates],
                                                            multiple_hits=False)
        blocked = np.zeros(len(candidates), bool)
        hit_distance = np.linalg.norm(locations - starts[candidates][rays], axis=1)
        blocked[rays[hit_distance < distance[candidates][rays]]] = True
        seen[candidates[~blocked]] = True
    return seen


NEIGHBOURS = 16
"""How many of the nearest seen points an unseen point's colour is the mean of: a smooth blend of the
seen surface round it, not one neighbour's texel."""


def fill_from_nearest_seen(points: np.ndarray, colours: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """`colours` with each unseen point's replaced by the mean of its NEIGHBOURS nearest seen points'
    (unchanged where nothing, or everything, was seen)."""
    if seen.all() or not seen.any():
        return colours
    filled = colours.copy()
    _, nearest = cKDTree(points[seen]).query(points[~seen], k=min(NEIGHBOURS, int(seen.sum())))
    nearest = nearest.reshape(int((~seen).sum()), -1)
    filled[~seen] = np.round(colours[seen][nearest].astype(np.float64).mean(axis=1)).astype(colours.dtype)
    return filled
