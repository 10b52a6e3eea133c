from __future__ import annotations

import numpy as np
import pytest
import trimesh

from capture2mesh.mesh.cleanup import DETAIL_BUDGETS, isolate_object, refine_ground_height, repair_and_decimate
from capture2mesh.mesh.export import srgb_to_linear, to_export_frame, write
from tests.helpers import glb_vertex_colours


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


@pytest.mark.parametrize("detail", ["xr", "preview"])
def test_decimation_hits_the_budget_and_keeps_colours(detail):
    mesh = coloured_sphere(subdivisions=6)  # 81,920 faces
    budget = DETAIL_BUDGETS[detail]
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


def test_ground_height_is_refined_on_the_meshes_own_floor():
    floor = trimesh.creation.box(extents=(1.4, 1.4, 0.01)).subdivide()
    floor.apply_translation([0, 0, -0.36 - 0.005])
    floor.update_faces(floor.face_normals[:, 2] > 0.9)  # a one-sided floor at z = −0.36, as reconstructed
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    scene = trimesh.util.concatenate([floor, body])
    assert abs(refine_ground_height(scene, estimate=-0.39) - (-0.36)) < 0.005
    # without a floor of any size nearby, the sparse-point estimate stands
    assert refine_ground_height(body, estimate=-0.39) == -0.39
