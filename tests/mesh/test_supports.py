from __future__ import annotations

import numpy as np
import trimesh

from capture2mesh.mesh.cleanup import GroundPlane
from capture2mesh.mesh.supports import Support, candidate_supports, choose, isolate, support_points
from stages.cleanup import CleanupParams

_STAGE = CleanupParams()
OPTIONS = {"centre_radius": _STAGE.centre_radius, "ground_band": _STAGE.ground_band,
           "close_bottom": _STAGE.close_bottom}


def _union_mesh(*distances, resolution: int = 96) -> trimesh.Trimesh:
    """The surface of the union of solids given as signed-distance functions, in [-1, 1]³: one
    connected mesh, as a reconstruction joins an object to what it stands on."""
    from skimage.measure import marching_cubes

    axis = np.linspace(-1, 1, resolution)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    sdf = np.min([distance(grid) for distance in distances], axis=0).reshape((resolution,) * 3)
    vertices, faces, _, _ = marching_cubes(sdf, 0.0, spacing=(axis[1] - axis[0],) * 3)
    return trimesh.Trimesh(vertices - 1.0, faces, process=True)


def _box(centre, half):
    def distance(x):
        q = np.abs(x - centre) - half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    return distance


def _ball(centre, radius):
    return lambda x: np.linalg.norm(x - centre, axis=1) - radius


def _surface_points(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> np.ndarray:
    return trimesh.sample.sample_surface(mesh, count, seed=seed)[0]


def _ring(count: int = 12, radius: float = 2.5, height: float = 1.2) -> np.ndarray:
    azimuth = np.linspace(0, 2 * np.pi, count, endpoint=False)
    return np.stack([radius * np.cos(azimuth), radius * np.sin(azimuth), np.full(count, height)], -1)


def _isolations(raw, points, cameras, sparse_ground):
    supports = candidate_supports(raw, cameras, sparse_ground)
    judged = support_points(raw, points, supports)
    return [isolate(raw, support, judged, **OPTIONS) for support in supports]


def test_an_object_on_a_table_is_cut_from_the_table():
    """The table a slab joined to the object, as a reconstruction makes it; some of its sparse points
    scatter under its surface, near the slab's underside: they are the table's, not the object's."""
    raw = _union_mesh(_box([0, 0, -0.39], [2, 2, 0.04]), _ball([0, 0, -0.07], 0.3))
    raw = raw.submesh([np.flatnonzero(np.linalg.norm(raw.triangles_center, axis=1) < 0.99)], append=True)
    rng = np.random.default_rng(3)
    under = np.column_stack([rng.uniform(-0.6, 0.6, (80, 2)), rng.uniform(-0.44, -0.42, 80)])
    points = np.vstack([raw.vertices[::8], under])
    isolations = _isolations(raw, points, _ring(), sparse_ground=-0.35)
    chosen, _ = choose(isolations)
    assert chosen.support.name == "sparse points"
    assert np.abs(chosen.mesh.vertices[:, :2]).max() < 0.31  # the table is gone
    assert chosen.mesh.vertices[:, 2].max() > 0.22  # the object is kept (its top at 0.23)
    none = next(iso for iso in isolations if iso.support.name == "none")
    assert none.spread > 1.2 * chosen.spread  # with no cut, the table stays


def test_a_plaque_on_a_wall_is_kept_and_the_wall_cut():
    """Photographed from the front half: no ground in the sparse points, the wall is the mesh's
    largest plane with every camera on one side, and the plaque is flat on it, 0.05 proud."""
    wall, plaque = _box([-1.0, 0, 0], [0.55, 2, 2]), _box([-0.425, 0, 0], [0.025, 0.35, 0.25])
    raw = _union_mesh(wall, plaque, _ball([-0.2, 0, 0], 0.2))
    raw = raw.submesh([np.flatnonzero(np.linalg.norm(raw.triangles_center, axis=1) < 0.99)], append=True)
    front = raw.vertices[:, 0] > -0.44  # the plaque's face and the object: what the sparse points hold
    points = np.vstack([raw.vertices[front], raw.vertices[~front][::4]])
    azimuth = np.radians(np.linspace(-60, 60, 9))
    cameras = np.stack([2.5 * np.cos(azimuth), 2.5 * np.sin(azimuth), np.full(9, 0.3)], -1)
    isolations = _isolations(raw, points, cameras, sparse_ground=None)
    chosen, _ = choose(isolations)
    assert chosen.support.name == "mesh plane" and abs(chosen.support.plane.normal[0]) > 0.99
    kept = chosen.mesh.vertices
    assert kept[:, 0].min() > -0.45 - 0.005  # not the wall
    assert np.abs(kept[:, 1]).max() > 0.33 and np.abs(kept[:, 1]).max() < 0.4  # the plaque whole, its edges kept
    none = next(iso for iso in isolations if iso.support.name == "none")
    assert none.spread > chosen.spread  # with no cut, the wall stays and spreads the mesh


def test_a_false_ground_through_the_object_is_not_cut():
    """A ground found at a ledge halfway up the object: cutting it loses the sparse points below."""
    body = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    raw = body
    points = _surface_points(body, 600)
    isolations = _isolations(raw, points, _ring(height=0.2), sparse_ground=-0.1)
    chosen, reason = choose(isolations)
    cut = next(iso for iso in isolations if iso.support.name == "sparse points")
    assert cut.support_kept_percent < 80
    assert chosen.support.name == "none" and chosen.support_kept_percent > 99 and "most sparse support" in reason


def test_without_sparse_points_the_first_support_found_is_cut():
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    plane = GroundPlane(np.array([0.0, 0.0, 1.0]), -0.2, 0.3)
    isolations = [isolate(body, support, np.zeros((0, 3)), **OPTIONS)
                  for support in (Support("mesh plane", plane, False), Support("mesh plane", plane, True),
                                  Support("none", None))]
    chosen, reason = choose(isolations)
    assert chosen is isolations[1] and chosen.support_kept_percent is None
    assert "first plane found" in reason


def test_a_later_cut_must_be_clearly_more_compact_and_keep_the_support():
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    points = body.vertices[::3]
    plane = GroundPlane(np.array([0.0, 0.0, 1.0]), -0.5, 0.3)
    first, second = (isolate(body, Support("sparse points", plane, cut), points, **OPTIONS) for cut in (False, True))
    second.spread *= 0.99  # a few faces more compact
    assert choose([first, second])[0] is first
    second.spread = first.spread * 0.9
    assert choose([first, second])[0] is second
    second.support_kept_percent = first.support_kept_percent - 1.0  # it cut a part holding sparse points
    assert choose([first, second])[0] is first


def test_a_cut_keeping_enough_support_beats_an_uncut_sheet_of_support():
    """A cut that loses a few sparse points at its edge, past the tolerance, against no cut, which keeps
    them and a sheet of table that spreads the mesh."""
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    points = body.vertices[::3]
    plane = GroundPlane(np.array([0.0, 0.0, 1.0]), -0.5, 0.3)
    cut = isolate(body, Support("sparse points", plane, True), points, **OPTIONS)
    uncut = isolate(body, Support("none", None), points, **OPTIONS)
    cut.support_kept_percent, uncut.support_kept_percent = 96.4, 99.9
    cut.spread, uncut.spread = 0.52, 0.63
    chosen, reason = choose([cut, uncut])
    assert chosen is cut and "sheet of the support" in reason and "21 %" in reason
    uncut.spread = 0.55  # hardly more spread: what the cut lost decides
    assert choose([cut, uncut])[0] is uncut
    uncut.spread, cut.support_kept_percent = 0.63, 90.0  # a cut through the object
    assert choose([cut, uncut])[0] is uncut


def test_a_base_step_with_sparse_points_is_kept_with_the_object():
    """A body on a wider, low base step (0.06 over the floor, 0.15 proud of the body) on a floor slab:
    the step is low and outside the body's footprint, like a bump of the ground, but SfM saw it."""
    floor, step = _box([0, 0, -0.39], [2, 2, 0.04]), _box([0, 0, -0.32], [0.45, 0.45, 0.03])
    raw = _union_mesh(floor, step, _box([0, 0, -0.05], [0.3, 0.3, 0.25]))
    raw = raw.submesh([np.flatnonzero(np.linalg.norm(raw.triangles_center, axis=1) < 0.99)], append=True)
    isolations = _isolations(raw, raw.vertices[::4], _ring(), sparse_ground=-0.35)
    chosen, _ = choose(isolations)
    assert chosen.support.name == "sparse points" and chosen.support.cut_raised
    reach = np.abs(chosen.mesh.vertices[:, :2]).max(axis=0)
    assert (reach > 0.43).all() and (reach < 0.5).all()  # the step whole (its edge at 0.45), the floor gone
    assert chosen.support_kept_percent > 99
