"""Mask-free cleanup: keep the object the capture orbits, drop ground, floaters and background
shell; repair; decimate to a face budget keeping vertex colours."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from capture2mesh.capture.normalize import rotation_to_z
from capture2mesh.mesh.ground import Floor, GroundPlane, find_floor, ground_remnants

DETAIL_BUDGETS = {"xr": 10_000, "preview": 25_000, "reduced": 50_000, "medium": 100_000, "full": 250_000}
"""Face budgets of the detail presets (Apple Object Capture's levels; headsets want ≤ 10k–50k)."""
OBJECT_POINT_RADIUS = 0.03
"""A raised ground face this close (unit radii) to a sparse point of the object is the object's."""


@dataclass
class IsolationStats:
    components: int
    kept_components: int
    ground_faces_removed: int
    faces_removed: int
    cut_at_shell: bool = False  # the object was joined to the background shell and cut from it
    contact_loops: int = 0  # open loops left where the ground was cut from the object's foot
    contact_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # their vertices, on the floor
    hidden_vertices_lowered: int = 0  # vertices of the unseen bottom set onto the floor (`hidden_underside`)


def isolate_object(mesh: trimesh.Trimesh, ground_height: float | None, *, centre_radius: float, ground_band: float,
                   close_bottom: bool, shell_radius: float = 0.97, min_fraction: float = 0.01,
                   camera_centres: np.ndarray | None = None, cut_raised_ground: bool = True,
                   object_points: np.ndarray | None = None, min_object_share: float = 0.02,
                   ) -> tuple[trimesh.Trimesh, IsolationStats]:
    """In unit-sphere coordinates (z up): the components near the centre, above the ground.

    - faces with all vertices within `ground_band` of the ground plane (or below it) go, the plane
      found on the mesh's own floor (`find_floor`); with `cut_raised_ground`, so do flat faces of
      its raised patches and the low bumps of the ground outside the object's footprint
      (`ground_remnants`), which a plaque on a wall or a mat under the object would be too; a
      raised face within `OBJECT_POINT_RADIUS` of one of `object_points` (sparse points off the
      ground, the object's own) stays: a base's step is raised ground that SfM saw;
    - components reaching past `shell_radius` (the background shell) go; if that leaves nothing
      but parts under `min_object_share` of the faces while a component joined to the shell comes
      near the centre (the object is joined to the shell), the mesh is cut at `shell_radius` instead;
    - of the rest, a component is kept when it comes within `centre_radius` of the centre and has at
      least `min_fraction` of the largest such component's faces (floaters are small or far);
    - with `close_bottom`, the loops the ground cut leaves at the object's foot are lowered onto the
      ground (`foot_loops`); `repair_and_decimate(fill_vertices=...)` then caps them;
    - with `camera_centres` (same coordinates as the mesh), the bottom that neither the cameras
      nor the floor under it are seen by is set onto the ground (`hidden_underside`).
    The foot goes to `ground_height`, the plane the ground's sparse points (or the mesh plane) give,
    not to the learned floor the mesh is cut at, which can lie below the true ground and would add
    the gap to the object's height (docs/decisions.md).
    """
    faces_before = len(mesh.faces)
    ground_removed = 0
    floor, open_floor = None, None
    if ground_height is not None:
        floor = find_floor(mesh, ground_height)
        if not cut_raised_ground:
            floor = Floor(floor.height, floor.height)
        low = mesh.vertices[:, 2] < floor.height + ground_band
        on_ground = low[mesh.faces].all(axis=1)
        # Raised floor patches go too, but only their flat faces: the object's walls stay.
        near_top = (mesh.vertices[:, 2] < floor.top + ground_band)[mesh.faces].all(axis=1)
        raised = near_top & (np.abs(mesh.face_normals[:, 2]) > 0.7)
        if cut_raised_ground:
            raised |= ground_remnants(mesh, floor.top)
        if object_points is not None and len(object_points) and raised.any():
            candidates = np.flatnonzero(raised)
            near, _ = cKDTree(object_points).query(mesh.triangles_center[candidates],
                                                   distance_upper_bound=OBJECT_POINT_RADIUS)
            raised[candidates[np.isfinite(near)]] = False
        on_ground |= raised
        ground_removed = int(on_ground.sum())
        if close_bottom:
            seen = on_ground & (mesh.face_normals[:, 2] > 0.9)  # the floor's top, not a slab's underside
            open_floor = (mesh.triangles_center[seen, :2], mesh.area_faces[seen])
        mesh = mesh.submesh([np.flatnonzero(~on_ground)], append=True) if (~on_ground).any() else trimesh.Trimesh()
    parts = mesh.split(only_watertight=False) if len(mesh.faces) else []
    candidates = _near_centre(parts, centre_radius, shell_radius)
    cut_at_shell = False
    if _joined_to_shell(parts, candidates, centre_radius, shell_radius, min_object_share * len(mesh.faces)):
        # The object is joined to the shell (no ground cut them apart), and what stays clear of the
        # shell near the centre is at most a floater: cut at the shell instead.
        inside = (np.linalg.norm(mesh.vertices, axis=1) < shell_radius)[mesh.faces].all(axis=1)
        if inside.any():
            parts = mesh.submesh([np.flatnonzero(inside)], append=True).split(only_watertight=False)
            candidates, cut_at_shell = _near_centre(parts, centre_radius, shell_radius), True
    if not candidates:
        return trimesh.Trimesh(), IsolationStats(len(parts), 0, ground_removed, faces_before)
    largest = max(len(part.faces) for part in candidates)
    kept = [part for part in candidates if len(part.faces) >= min_fraction * largest]
    result = trimesh.util.concatenate(kept)
    stats = IsolationStats(len(parts), len(kept), ground_removed, faces_before - len(result.faces), cut_at_shell)
    if close_bottom and floor is not None:
        loops = foot_loops(result, floor.top + 2 * ground_band, open_floor)
        if loops:
            stats.contact_loops, stats.contact_vertices = len(loops), np.concatenate(loops)
            _set_on_floor(result, stats.contact_vertices, ground_height)  # where the cut ground stood
    if camera_centres is not None and floor is not None:
        hidden = hidden_underside(result, floor.height, camera_centres)
        _set_on_floor(result, hidden, ground_height)
        stats.hidden_vertices_lowered = len(hidden)
    return result, stats


def _set_on_floor(mesh: trimesh.Trimesh, vertices: np.ndarray, height: float) -> None:
    lowered = mesh.vertices.copy()
    lowered[vertices, 2] = height
    mesh.vertices = lowered


def foot_loops(mesh: trimesh.Trimesh, below: float, open_floor: tuple[np.ndarray, np.ndarray] | None = None,
               low_share: float = 0.9, max_open_share: float = 0.25) -> list[np.ndarray]:
    """The open boundary loops (their vertex indices) round the foot of an object standing on
    the ground: at least `low_share` of their vertices below the height `below`, and with little
    open floor inside. Cutting the ground away leaves such a loop where the object met it; a hole
    higher up is not one. `open_floor` (xy centres and areas of the removed ground's upward-facing
    faces) is floor the cameras saw: a loop holding more than `max_open_share` of its area of it
    rings a gap under the object (between legs, under a belly), not a foot, and is left open. A
    rim that touches itself is judged by its convex outline."""
    from matplotlib.path import Path
    from scipy.spatial import ConvexHull, QhullError

    loops, simple = [], {}
    for curve in mesh.outline().entities if len(mesh.faces) else []:
        if curve.closed and len(curve.points) >= 4:
            simple[frozenset(np.asarray(curve.points).tolist())] = np.asarray(curve.points)
    for rim, _ in boundary_rims(mesh):
        if len(rim) < 3 or (mesh.vertices[rim, 2] < below).mean() < low_share:
            continue
        loop = simple.get(frozenset(rim.tolist()))
        if loop is not None:
            ring = mesh.vertices[loop, :2]
        else:
            try:
                hull = ConvexHull(mesh.vertices[rim, :2])
            except QhullError:
                continue
            ring = mesh.vertices[rim[np.append(hull.vertices, hull.vertices[0])], :2]
        area = 0.5 * abs(np.dot(ring[:-1, 0], ring[1:, 1]) - np.dot(ring[1:, 0], ring[:-1, 1]))
        if open_floor is not None and len(open_floor[0]):
            inside = Path(ring).contains_points(open_floor[0])
            if open_floor[1][inside].sum() > max_open_share * area:
                continue
        loops.append(rim)
    return loops


def boundary_rims(mesh: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each connected set of open edges: its vertices and its edges, directed as their one face runs."""
    boundary = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
    if len(boundary) == 0:
        return []
    directed = mesh.edges[boundary]
    _, labels = connected_components(
        coo_matrix((np.ones(len(directed)), (directed[:, 0], directed[:, 1])), shape=(len(mesh.vertices),) * 2),
        directed=False)
    edge_labels = labels[directed[:, 0]]
    return [(np.unique(directed[edge_labels == label]), directed[edge_labels == label])
            for label in np.unique(edge_labels)]


def hidden_underside(mesh: trimesh.Trimesh, floor: float, camera_centres: np.ndarray, max_height: float = 0.12,
                     min_downward: float = 0.8, offset: float = 2e-3) -> np.ndarray:
    """The vertices of an object's unseen bottom: facing down (normal's z below −`min_downward`),
    within `max_height` (a share of the object's height) above the floor, seen by no camera, and
    over floor that no camera sees either. No view constrains an object's bottom, and L_geo carves
    what no view supports, so the bottom of an object standing on the ground comes out rounded
    off above the floor. Seen floor rules a vertex out: below a belly or an arch, or round the
    rim of a bottom where the body curves up away from the floor, the object does not rest."""
    heights = mesh.vertices[:, 2] - floor
    if len(mesh.faces) == 0 or heights.max() <= 0 or len(camera_centres) == 0:
        return np.zeros(0, np.int64)
    normals = mesh.vertex_normals
    candidates = np.flatnonzero((heights < max_height * float(heights.max())) & (normals[:, 2] < -min_downward))
    below = mesh.vertices[candidates].copy()
    below[:, 2] = floor + offset
    hidden = ~_seen(mesh, mesh.vertices[candidates] + offset * normals[candidates], normals[candidates],
                    camera_centres)
    hidden[hidden] = ~_seen(mesh, below[hidden], np.tile([0.0, 0.0, 1.0], (int(hidden.sum()), 1)), camera_centres)
    return candidates[hidden]


def _seen(mesh: trimesh.Trimesh, points: np.ndarray, normals: np.ndarray, camera_centres: np.ndarray) -> np.ndarray:
    """Which points some camera sees: facing it, with no part of `mesh` on the way. The image's
    bounds are not checked (an orbit keeps the object in frame); that errs towards seen."""
    seen = np.zeros(len(points), bool)
    for centre in camera_centres:
        towards = centre - points
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        rows = np.flatnonzero(~seen & (np.einsum("ij,ij->i", towards, normals) > 0))
        if len(rows):
            seen[rows] = ~mesh.ray.intersects_any(points[rows], towards[rows])
    return seen


def _joined_to_shell(parts: list[trimesh.Trimesh], candidates: list[trimesh.Trimesh], centre_radius: float,
                     shell_radius: float, min_object_faces: float) -> bool:
    """Whether the object is part of a component that reaches the shell: no candidate clear of the
    shell is object-sized, and some component past the shell comes within `centre_radius`."""
    if any(len(part.faces) >= min_object_faces for part in candidates):
        return False
    return any(np.linalg.norm(part.vertices, axis=1).max() > shell_radius
               and np.linalg.norm(part.vertices, axis=1).min() <= centre_radius for part in parts)


def _near_centre(parts: list[trimesh.Trimesh], centre_radius: float, shell_radius: float) -> list[trimesh.Trimesh]:
    """The components that come within `centre_radius` of the centre and stay inside the shell."""
    candidates = []
    for part in parts:
        radius = np.linalg.norm(part.vertices, axis=1)
        if radius.max() <= shell_radius and radius.min() <= centre_radius:
            candidates.append(part)
    return candidates


def isolate_on_plane(mesh: trimesh.Trimesh, plane: GroundPlane,
                     **options) -> tuple[trimesh.Trimesh, IsolationStats]:
    """isolate_object for a ground that is not horizontal in unit coordinates: rotate its normal
    (and the camera centres with it) to +z about the centre, isolate, rotate back."""
    rotation = np.eye(4)
    rotation[:3, :3] = rotation_to_z(plane.normal)
    upright = mesh.copy()
    upright.apply_transform(rotation)
    for key in ("camera_centres", "object_points"):
        if options.get(key) is not None:
            options[key] = options[key] @ rotation[:3, :3].T
    kept, stats = isolate_object(upright, plane.height, **options)
    if len(kept.faces):
        kept.apply_transform(rotation.T)
    return kept, stats


def transfer_colours(target: trimesh.Trimesh, source: trimesh.Trimesh) -> None:
    """Give `target` the vertex colours of the nearest `source` vertices (after decimation)."""
    colours = np.asarray(source.visual.vertex_colors)
    _, nearest = cKDTree(source.vertices).query(target.vertices, workers=-1)
    target.visual.vertex_colors = colours[nearest]


def _cap_marked_loops(meshset, largest: int) -> None:
    """Close every hole whose rim has a vertex marked in the quality array (q = 1: the foot's loops)."""
    import pymeshlab

    # Closing the small holes can leave edges with three faces, which the cap's filter refuses.
    meshset.meshing_repair_non_manifold_edges()
    meshset.compute_selection_by_condition_per_vertex(condselect="q > 0.5")
    meshset.compute_selection_transfer_vertex_to_face(inclusive=False)
    # The loops lie flat on the floor with the whole object above it: the cap cannot cut the
    # object, and the self-intersection guard would leave slivers of a loop open.
    try:
        meshset.meshing_close_holes(maxholesize=largest, selected=True, selfintersection=False)
    except pymeshlab.PyMeshLabException:
        pass  # the foot stays open: fan_cap closes it


def fan_cap(mesh: trimesh.Trimesh, marked: np.ndarray) -> trimesh.Trimesh:
    """Close each hole with a marked vertex on its rim that pymeshlab left open (a rim that touches
    itself, which its filter refuses) with a fan from the rim's centroid."""
    vertices, faces = [mesh.vertices], [mesh.faces]
    for rim, edges in boundary_rims(mesh):
        if marked[rim].any():  # the cap's faces run against the rim's faces
            faces.append(np.column_stack([edges[:, 1], edges[:, 0], np.full(len(edges), sum(map(len, vertices)))]))
            vertices.append(mesh.vertices[rim].mean(axis=0, keepdims=True))
    if len(vertices) == 1:
        return mesh
    return trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=False)


SMALL_HOLE_EDGES = 30
"""Holes with up to this many boundary edges are closed before and after decimation: pinholes of the
neural surface and of the collapses, never an opening the object has (those are far larger)."""


def open_edges(mesh: trimesh.Trimesh) -> int:
    """Edges with one face: 0 for a closed (watertight) surface."""
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))


def repair_and_decimate(mesh: trimesh.Trimesh, target_faces: int, smooth_steps: int = 0,
                        fill_vertices: np.ndarray | None = None) -> trimesh.Trimesh:
    """pymeshlab: duplicates, unreferenced vertices, non-manifold edges, small holes, and any hole
    whose boundary passes through `fill_vertices` (the object's cut foot, `IsolationStats`),
    whatever its size; optional Taubin smoothing; quadric decimation to `target_faces` (if above
    it); colours carried over."""
    import pymeshlab

    to_fill = np.zeros(len(mesh.vertices))
    if fill_vertices is not None:
        to_fill[fill_vertices] = 1.0
    meshset = pymeshlab.MeshSet()
    meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces, v_scalar_array=to_fill))
    meshset.meshing_remove_duplicate_vertices()
    meshset.meshing_remove_duplicate_faces()
    meshset.meshing_remove_unreferenced_vertices()
    meshset.meshing_repair_non_manifold_edges()
    meshset.meshing_close_holes(maxholesize=SMALL_HOLE_EDGES)
    if to_fill.any():  # the quality array travels with the vertices through the repairs above
        _cap_marked_loops(meshset, len(mesh.vertices))
    meshset.set_selection_none()  # close_holes selects the faces it adds; decimation would then touch only those
    if smooth_steps:
        meshset.apply_coord_taubin_smoothing(stepsmoothnum=smooth_steps)
    for preserve_topology in (True, False):
        # Topology-preserving collapses can stall on a noisy neural mesh far above the budget;
        # then the budget wins over the topology.
        if meshset.current_mesh().face_number() <= 1.05 * target_faces:
            break
        meshset.meshing_decimation_quadric_edge_collapse(
            targetfacenum=target_faces, preservenormal=True, preservetopology=preserve_topology,
            qualitythr=0.5)
    # Decimation leaves the odd edge with one face (a collapse it would not make manifold) and can reopen a
    # cap's rim: close those holes again.
    meshset.meshing_repair_non_manifold_edges()
    meshset.meshing_close_holes(maxholesize=SMALL_HOLE_EDGES)
    if to_fill.any():
        _cap_marked_loops(meshset, len(mesh.vertices))
    current = meshset.current_mesh()
    result = trimesh.Trimesh(current.vertex_matrix(), current.face_matrix(), process=False)
    if to_fill.any():
        result = fan_cap(result, current.vertex_scalar_array() > 0.5)
    if mesh.visual.kind == "vertex":
        transfer_colours(result, mesh)
    return result
