from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

from capture2mesh.mesh import cleanup
from capture2mesh.mesh.cleanup import DETAIL_BUDGETS, open_edges, repair_and_decimate
from capture2mesh.mesh.export import srgb_to_linear, to_export_frame, unit_normals, write
from stages.cleanup import CleanupParams
from tests.helpers import glb_vertex_colours, one_sided_floor

_STAGE = CleanupParams()
isolate_object = functools.partial(cleanup.isolate_object, centre_radius=_STAGE.centre_radius,
                                   ground_band=_STAGE.ground_band, close_bottom=_STAGE.close_bottom)


def coloured_sphere(subdivisions=6, radius=0.4, centre=(0, 0, 0.1)) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    mesh.apply_translation(centre)
    colours = np.zeros((len(mesh.vertices), 4), np.uint8)
    colours[:, 3] = 255
    colours[:, 0] = np.where(mesh.vertices[:, 2] > centre[2], 220, 20)  # red top, dark bottom
    colours[:, 2] = 90
    mesh.visual.vertex_colors = colours
    return mesh


def test_isolation_keeps_the_object_and_drops_ground_floaters_and_shell():
    obj = coloured_sphere()
    ground = trimesh.creation.box(extents=[1.6, 1.6, 0.01])
    ground.apply_translation([0, 0, -0.35])
    floater = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    floater.apply_translation([0.1, 0.0, 0.6])  # near the centre but tiny
    shell = trimesh.creation.icosphere(subdivisions=3, radius=0.99)
    far = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    far.apply_translation([0.8, 0, 0.1])  # a thing in the room, off-centre
    scene = trimesh.util.concatenate([obj, ground, floater, shell, far])
    kept, stats = isolate_object(scene, ground_height=-0.35, centre_radius=0.5)
    assert len(kept.faces) == len(obj.faces)
    assert np.allclose(kept.bounds, obj.bounds)
    assert stats.ground_faces_removed >= len(ground.faces)  # the ground, and the shell below it


@pytest.mark.parametrize("detail", sorted(DETAIL_BUDGETS))
def test_decimation_hits_the_budget_and_keeps_colours(detail):
    budget = DETAIL_BUDGETS[detail]
    mesh = coloured_sphere(subdivisions=6 if budget < 60_000 else 7)  # 81,920 or 327,680 faces
    result = repair_and_decimate(mesh, budget)
    assert abs(len(result.faces) - budget) <= 0.05 * budget
    top = result.vertices[:, 2] > 0.2
    colours = np.asarray(result.visual.vertex_colors)
    assert (colours[top, 0] == 220).all() and (colours[result.vertices[:, 2] < 0.0, 0] == 20).all()


def test_glb_is_y_up_on_the_ground_with_normals_and_linear_colours(tmp_path):
    mesh = coloured_sphere(subdivisions=3)
    exported = to_export_frame(mesh, metres_per_unit=0.25)
    path = tmp_path / "toy.glb"
    write(exported, path)
    loaded, colours = glb_vertex_colours(path)
    assert abs(loaded.bounds[0][1]) < 1e-6  # standing on y = 0
    assert np.isclose(loaded.extents[1], 0.8 * 0.25, rtol=0.02)  # metres
    assert "vertex_normals" in loaded._cache or loaded.vertex_normals.shape == loaded.vertices.shape
    top = loaded.vertices[:, 1] > 0.75 * loaded.bounds[1][1]
    red = colours[top, 0]
    assert np.all(np.abs(red.astype(int) - round(srgb_to_linear(220 / 255) * 255)) <= 1)
    with open(path, "rb") as handle:
        content = handle.read()
    assert b"NORMAL" in content and b"COLOR_0" in content and b'"baseColorFactor":[1.0,1.0,1.0,1.0]' in content


def test_isolation_removes_a_raised_floor_patch_but_keeps_the_objects_walls():
    leg = trimesh.creation.cylinder(radius=0.05, height=0.6, sections=24)
    leg.apply_translation([0, 0, -0.36 + 0.3])  # stands on the floor
    mound = [one_sided_floor(-0.36 + 0.004 * step, 0.6 - 0.05 * step) for step in range(1, 6)]
    scene = trimesh.util.concatenate([one_sided_floor(-0.36, 1.4), *mound, leg])
    kept, _ = isolate_object(scene, ground_height=-0.39)
    assert kept.bounds[0][2] < -0.33  # the leg's walls reach down near the floor
    flat_low = (np.abs(kept.face_normals[:, 2]) > 0.9) & (kept.triangles_center[:, 2] < -0.3)
    assert not flat_low.any()  # no floor left, raised or not


def _tilted_scene(tilt_deg: float):
    """An object on a table whose normal is tilted `tilt_deg` from +z, cameras on an arc above it."""
    from capture2mesh.capture.normalize import rotation_to_z

    body = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    table = one_sided_floor(-0.35, 1.4).subdivide()
    scene = trimesh.util.concatenate([table, body])
    angle = np.radians(tilt_deg)
    normal = np.array([np.sin(angle), 0.0, np.cos(angle)])
    tilt = np.eye(4)
    tilt[:3, :3] = rotation_to_z(normal).T  # +z → normal
    scene.apply_transform(tilt)
    azimuth = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    cameras = np.stack([2.5 * np.cos(azimuth), 2.5 * np.sin(azimuth), np.full(12, 1.2)], -1) @ tilt[:3, :3].T
    return scene, body, normal, cameras


def test_a_capture_without_sparse_points_finds_its_tilted_table_on_the_mesh():
    from capture2mesh.mesh.cleanup import isolate_on_plane
    from capture2mesh.mesh.ground import find_ground_plane

    scene, body, normal, cameras = _tilted_scene(35.0)
    plane = find_ground_plane(scene, cameras)
    assert plane is not None
    assert np.degrees(np.arccos(plane.normal @ normal)) < 1.0 and abs(plane.height - (-0.35)) < 0.005
    kept, stats = isolate_on_plane(scene, plane, **isolate_object.keywords)
    assert len(kept.faces) == len(body.faces)  # the table is gone, the whole object is kept
    assert stats.ground_faces_removed >= len(scene.faces) - len(body.faces)


def test_an_object_joined_to_the_background_shell_is_cut_from_it():
    body = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    spike = int(np.argmax(body.vertices[:, 2]))
    body.vertices[spike] = [0, 0, 1.2]  # one component reaching out past the shell
    spiked_faces = int((body.faces == spike).any(axis=1).sum())
    kept, stats = isolate_object(body, ground_height=None)
    assert stats.cut_at_shell and len(kept.faces) == len(body.faces) - spiked_faces
    # a floater clear of the shell near the centre is not taken for the object
    floater = trimesh.creation.icosphere(subdivisions=1, radius=0.02)
    floater.apply_translation([0.0, 0.0, -0.4])
    kept, stats = isolate_object(trimesh.util.concatenate([body, floater]), ground_height=None)
    assert stats.cut_at_shell and len(kept.faces) == len(body.faces) - spiked_faces + len(floater.faces)
    # an object clear of the shell is kept whole, with nothing cut
    whole, clear = isolate_object(trimesh.creation.icosphere(subdivisions=4, radius=0.3), ground_height=None)
    assert not clear.cut_at_shell and len(whole.faces) == 5120


def test_a_mesh_with_small_holes_is_still_decimated_to_the_budget():
    mesh = coloured_sphere(subdivisions=6)  # 81,920 faces
    mesh.update_faces(np.setdiff1d(np.arange(len(mesh.faces)), [10, 500, 9000]))  # three small holes
    result = repair_and_decimate(mesh, DETAIL_BUDGETS["preview"])
    assert abs(len(result.faces) - DETAIL_BUDGETS["preview"]) <= 0.05 * DETAIL_BUDGETS["preview"]
    assert open_edges(result) == 0 and result.is_watertight


def test_the_foot_left_open_by_the_ground_cut_is_capped_on_the_ground():
    body = trimesh.creation.icosphere(subdivisions=5, radius=0.4)  # sunk 0.1 into the ground
    ground = one_sided_floor(-0.3, 1.6).subdivide().subdivide().subdivide()
    outside = np.linalg.norm(ground.triangles_center[:, :2], axis=1) > 0.4  # inside the body is solid
    ground.update_faces(outside)
    kept, stats = isolate_object(trimesh.util.concatenate([ground, body]), ground_height=-0.31)
    assert stats.contact_loops == 1 and open_edges(kept) > 0
    assert np.allclose(kept.vertices[stats.contact_vertices, 2], kept.vertices[:, 2].min())  # lowered onto the ground
    assert kept.vertices[:, 2].min() == pytest.approx(-0.31)  # the sparse points' ground, under the learned floor
    closed = repair_and_decimate(kept, 10_000, fill_vertices=stats.contact_vertices)
    assert closed.is_watertight
    cap = (closed.face_normals[:, 2] < -0.99) & (closed.triangles_center[:, 2] < -0.29)
    footprint = np.pi * (0.4 ** 2 - 0.28 ** 2)  # the sphere's section at the cut, less a margin
    assert closed.area_faces[cap].sum() > footprint
    open_foot = repair_and_decimate(*isolate_object(trimesh.util.concatenate([ground, body]), ground_height=-0.31,
                                                    close_bottom=False)[:1], 10_000)
    assert not open_foot.is_watertight


def test_a_foot_pymeshlab_cannot_cap_is_capped_by_a_fan_not_a_failed_stage(monkeypatch):
    """A trained bunny's foot loops once met pymeshlab's "not 2-manifold edges" refusal after
    the small holes were closed (and a rim that touches itself always does); the foot is then
    closed by a fan from its centre."""
    import pymeshlab

    body = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    ground = one_sided_floor(-0.3, 1.6).subdivide().subdivide().subdivide()
    ground.update_faces(np.linalg.norm(ground.triangles_center[:, :2], axis=1) > 0.4)
    kept, stats = isolate_object(trimesh.util.concatenate([ground, body]), ground_height=-0.31)
    close_holes = pymeshlab.MeshSet.meshing_close_holes

    def refusing_the_cap(meshset, **options):
        if options.get("selected"):
            raise pymeshlab.PyMeshLabException("Mesh has some not 2-manifold edges")
        return close_holes(meshset, **options)

    monkeypatch.setattr(pymeshlab.MeshSet, "meshing_close_holes", refusing_the_cap)
    result = repair_and_decimate(kept, 10_000, fill_vertices=stats.contact_vertices)
    assert len(result.faces) > 0.9 * len(kept.faces) and open_edges(result) == 0 and result.is_watertight
    assert result.vertices[:, 2].min() == pytest.approx(-0.3, abs=0.02)  # the fan lies on the floor


def test_a_wall_round_open_floor_is_not_capped_over_the_floor_the_cameras_saw():
    ring = trimesh.creation.annulus(r_min=0.25, r_max=0.3, height=0.4, sections=64)
    ring.apply_translation([0, 0, -0.3 + 0.2])  # a tube standing on the floor, floor seen inside it
    ground = one_sided_floor(-0.3, 1.6).subdivide().subdivide().subdivide()
    under_wall = np.abs(np.linalg.norm(ground.triangles_center[:, :2], axis=1) - 0.275) < 0.03
    ground.update_faces(~under_wall)
    kept, stats = isolate_object(trimesh.util.concatenate([ground, ring]), ground_height=-0.31)
    assert len(kept.faces) and stats.contact_loops == 0
    closed = repair_and_decimate(kept, 10_000, fill_vertices=stats.contact_vertices)
    assert not ((closed.triangles_center[:, 2] < -0.25) & (np.abs(closed.face_normals[:, 2]) > 0.9)).any()


def _orbit(radius: float = 2.0, elevations_deg=(20.0, 35.0), views: int = 24) -> np.ndarray:
    """Camera centres round the centre, as the bundled example's camera path."""
    azimuth = np.linspace(0, 2 * np.pi, views, endpoint=False)
    elevation = np.radians(np.linspace(*elevations_deg, views))
    return radius * np.column_stack([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation),
                                     np.sin(elevation)])


def _dented_box(floor: float) -> trimesh.Trimesh:
    """A box standing on the floor, its walls down to it, its bottom carved up 0.05 in the middle."""
    body = trimesh.creation.box(extents=(0.6, 0.5, 0.5)).subdivide().subdivide().subdivide().subdivide()
    body.apply_translation([0, 0, floor + 0.25])
    vertices = body.vertices.copy()
    bottom = np.isclose(vertices[:, 2], floor)
    x, y = vertices[bottom, 0] / 0.3, vertices[bottom, 1] / 0.25
    vertices[bottom, 2] += 0.05 * (1 - x**2) * (1 - y**2)
    body.vertices = vertices
    return body


def test_an_unseen_bottom_dented_up_off_the_floor_is_set_back_onto_it():
    floor = -0.3
    body = _dented_box(floor)
    kept, stats = isolate_object(body.copy(), ground_height=floor, camera_centres=_orbit())
    closed = repair_and_decimate(kept, 10_000, fill_vertices=stats.contact_vertices)
    underside = closed.face_normals[:, 2] < -0.9
    assert stats.hidden_vertices_lowered > 0
    assert np.abs(closed.triangles_center[underside, 2] - floor).max() < 0.005
    assert closed.area_faces[underside].sum() > 0.9 * 0.6 * 0.5
    assert np.allclose(np.sort(closed.vertices[:, 2])[-10:], floor + 0.5)  # the top stays where it was
    dented, _ = isolate_object(body.copy(), ground_height=floor)  # no cameras: the dent stays
    assert (dented.vertices[:, 2] - floor).max(initial=0, where=dented.vertex_normals[:, 2] < -0.9) > 0.04


def test_a_ball_keeps_its_round_bottom_where_the_cameras_see_the_floor_under_it():
    floor, radius = -0.3, 0.3
    ball = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    ball.apply_translation([0, 0, floor + radius + 0.025])  # clear of the ground cut's band
    kept, stats = isolate_object(ball.copy(), ground_height=floor, camera_centres=_orbit())
    moved = np.abs(kept.vertices[:, 2] - ball.vertices[:, 2]) > 1e-9
    assert len(kept.vertices) == len(ball.vertices)
    # The cameras, 20–35° up, see the floor under a ball from about a quarter of its radius off the
    # contact point outwards; its downward-facing bottom reaches out to 0.6 of its radius.
    downward = ball.vertex_normals[:, 2] < -0.8
    assert np.linalg.norm(ball.vertices[downward, :2], axis=1).max() > 0.55 * radius
    assert 0 < np.linalg.norm(kept.vertices[moved, :2], axis=1).max(initial=0) < 0.35 * radius
    assert stats.hidden_vertices_lowered == int(moved.sum())


def test_the_unseen_bottom_goes_onto_a_tilted_table_found_on_the_mesh():
    from capture2mesh.capture.normalize import rotation_to_z
    from capture2mesh.mesh.cleanup import isolate_on_plane
    from capture2mesh.mesh.ground import find_ground_plane

    normal = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
    tilt = np.eye(4)
    tilt[:3, :3] = rotation_to_z(normal).T  # +z → normal
    scene = trimesh.util.concatenate([one_sided_floor(-0.3, 1.6).subdivide(), _dented_box(-0.3)])
    scene.apply_transform(tilt)
    cameras = _orbit() @ tilt[:3, :3].T
    plane = find_ground_plane(scene, cameras)
    assert plane is not None
    kept, stats = isolate_on_plane(scene, plane, camera_centres=cameras, **isolate_object.keywords)
    underside = kept.vertex_normals @ plane.normal < -0.9
    assert stats.hidden_vertices_lowered > 0
    # On the floor that isolate_object finds on the mesh's table, to its 0.004-high bins.
    assert np.abs(kept.vertices[underside] @ plane.normal - plane.height).max() < 0.01


def test_every_glb_normal_has_unit_length_even_on_a_zero_area_face(tmp_path):
    box = trimesh.creation.box()
    a, b = box.edges_unique[0]
    middle = len(box.vertices)  # on the edge a–b: the face (a, b, middle) has no area, its vertex no normal
    mesh = trimesh.Trimesh(np.vstack([box.vertices, (box.vertices[a] + box.vertices[b]) / 2]),
                           np.vstack([box.faces, [[a, b, middle]]]), process=False)
    assert np.linalg.norm(mesh.vertex_normals[middle]) < 0.5
    assert np.allclose(np.linalg.norm(unit_normals(mesh), axis=1), 1.0)
    write(mesh, tmp_path / "model.obj")
    assert (tmp_path / "model.obj").read_text().count("\nvn ") == len(mesh.vertices)  # OBJ with its normals
