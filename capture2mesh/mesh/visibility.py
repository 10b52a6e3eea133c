"""Which parts of a surface the cameras saw, and colour for the parts they did not.

No view constrains the colour of a surface no camera saw (an object's underside, the inside of
a handle): the colour network extrapolates there, often to a pale mean. Such surface takes a smooth
blend of the seen surface that bounds it instead.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from capture2mesh.cameras import projections

FACING = 0.3
"""A camera sees a surface well enough to trust its colour within acos(0.3) = 72.5° of its normal; at
grazing angles the colour network gives the background's colour there (docs/decisions.md)."""
TRUSTED_FACING = 0.6
"""The seen surface whose colour is spread into unseen surface: seen within acos(0.6) = 53° of its
normal. Nearer grazing, the colour network blends in the background past the object's edge, and a
fill from there spreads that pale band over the whole unseen region (docs/decisions.md)."""
OFFSET = 1e-3
"""How far (capture units) a ray starts off the surface, so that it does not hit its own face."""


def view_cosines(mesh: trimesh.Trimesh, transforms: dict) -> np.ndarray:
    """Per vertex, the largest cos(view, normal) of the cameras of `transforms` (a transforms.json in
    the mesh's coordinates: camera-to-world, OpenGL axes) that have it in frame with no surface in
    between; 0 where no camera faces it."""
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    points, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    starts = points + OFFSET * normals
    best = np.zeros(len(points))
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
        cosines = np.einsum("ij,ij->i", normals, directions)
        candidates = np.flatnonzero((cosines > best) & (depth > 0) & (u >= 0) & (u < width) & (v >= 0)
                                    & (v < height))
        if len(candidates) == 0:
            continue
        locations, rays, _ = intersector.intersects_location(starts[candidates], directions[candidates],
                                                            multiple_hits=False)
        blocked = np.zeros(len(candidates), bool)
        hit_distance = np.linalg.norm(locations - starts[candidates][rays], axis=1)
        blocked[rays[hit_distance < distance[candidates][rays]]] = True
        best[candidates[~blocked]] = cosines[candidates[~blocked]]
    return best


NEIGHBOURS = 16
"""How many of the nearest seen points a point takes the mean colour of where no seen surface joins it
(a loose piece of mesh): a smooth blend of the seen surface round it, not one neighbour's colour."""


def _adjacency(vertex_count: int, faces: np.ndarray) -> sp.csr_matrix:
    """The mesh's edges as a symmetric 0/1 matrix, vertex by vertex."""
    faces = np.asarray(faces, np.int64)
    starts, ends = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    adjacency = sp.coo_matrix((np.ones(2 * len(starts)), (np.r_[starts, ends], np.r_[ends, starts])),
                              shape=(vertex_count, vertex_count)).tocsr()
    adjacency.data[:] = 1.0  # an edge shared by two faces counts once
    return adjacency


def fill_unseen(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray, seen: np.ndarray,
                trusted: np.ndarray | None = None) -> np.ndarray:
    """`colours` (per vertex) with each unseen vertex's replaced by a smooth blend of the trusted seen
    colours round it (`trusted`: the seen vertices seen nearly head-on; all seen ones if none is, or
    where not given): every other vertex is solved as the mean of its neighbours along the mesh's
    edges (a harmonic fill), so an unseen region blends the whole rim that bounds it, without seams
    where the nearest rim changes. Seen vertices keep their colour. Unseen vertices no edge path
    joins to a source take the mean of their NEIGHBOURS nearest sources; nothing changes where
    nothing, or everything, was seen."""
    if seen.all() or not seen.any():
        return colours
    source = seen & trusted if trusted is not None and (seen & trusted).any() else seen
    adjacency = _adjacency(len(vertices), faces)
    _, component = connected_components(adjacency, directed=False)
    joined = np.isin(component, np.unique(component[source]))
    solved = np.asarray(colours, np.float64).copy()
    unknown, known = np.flatnonzero(~source & joined), np.flatnonzero(source)
    if len(unknown):
        laplacian = (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
        right = -(laplacian[unknown][:, known] @ solved[known])
        solved[unknown] = np.asarray(spsolve(laplacian[unknown][:, unknown].tocsc(), right)).reshape(len(unknown), -1)
    loose = np.flatnonzero(~source & ~joined)
    if len(loose):
        _, nearest = cKDTree(vertices[source]).query(vertices[loose], k=min(NEIGHBOURS, len(known)))
        solved[loose] = solved[known][nearest.reshape(len(loose), -1)].mean(axis=1)
    filled = np.asarray(colours).copy()
    filled[~seen] = np.round(solved[~seen]).astype(filled.dtype)
    return filled
