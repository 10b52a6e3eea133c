from __future__ import annotations

import numpy as np
import trimesh

from capture2mesh.mesh.ground import find_floor, find_ground_plane, ground_remnants
from tests.helpers import one_sided_floor


def test_the_floor_is_found_on_the_meshes_own_ground_with_its_raised_patch():
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    mound = [one_sided_floor(-0.36 + 0.004 * step, 0.9 - 0.05 * step) for step in range(1, 7)]  # rises to −0.336
    scene = trimesh.util.concatenate([one_sided_floor(-0.36, 1.4), *mound, body])
    floor = find_floor(scene, estimate=-0.39)
    assert abs(floor.height - (-0.36)) < 0.005 and abs(floor.top - (-0.336)) < 0.006
    # a flat plateau with a gap below it is not floor (the top of a box standing there, say)
    box_top = trimesh.util.concatenate([one_sided_floor(-0.36, 1.4), one_sided_floor(-0.32, 0.5)])
    plateau = find_floor(box_top, estimate=-0.39)
    assert plateau.top < -0.35
    # without a floor of any size nearby, the sparse-point estimate stands
    assert find_floor(body, estimate=-0.39) == type(floor)(-0.39, -0.39)


def test_the_floor_is_the_top_of_a_reconstructed_slab_not_its_larger_underside():
    top = one_sided_floor(-0.36, 0.9)  # the ground the cameras see, thinned (as Hi-NeuS leaves it)
    underside = one_sided_floor(-0.42, 1.4)
    underside.invert()  # faces down: no camera sees it
    floor = find_floor(trimesh.util.concatenate([top, underside]), estimate=-0.39)
    assert abs(floor.height - (-0.36)) < 0.005


def test_no_ground_plane_is_made_up_where_there_is_none():
    body = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    azimuth = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    cameras = np.stack([2.5 * np.cos(azimuth), 2.5 * np.sin(azimuth), np.full(12, 1.2)], -1)
    assert find_ground_plane(body, cameras) is None  # a sphere has no plane of any size
    scene = trimesh.util.concatenate([one_sided_floor(-0.35, 1.4).subdivide(), body])
    assert find_ground_plane(scene, cameras) is not None  # the table, with every camera above it
    below_too = np.concatenate([cameras, cameras * [1, 1, -1]])  # cameras on both sides of the table
    assert find_ground_plane(scene, below_too) is None



def test_a_bumpy_ground_is_cut_away_from_the_object_even_under_its_overhang():
    ground = one_sided_floor(-0.36, 1.8).subdivide().subdivide()
    bumps = 0.03 * np.sin(9 * ground.vertices[:, 0]) * np.cos(7 * ground.vertices[:, 1])
    ground.vertices[:, 2] += np.clip(bumps, 0, None)  # bumps up to 0.03 above the floor
    body = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    body.apply_translation([0, 0, -0.36 + 0.32])  # a round body: its sides overhang the ground
    scene = trimesh.util.concatenate([ground, body])
    remnant = ground_remnants(scene, floor_top=-0.36)
    assert remnant[:len(ground.faces)].mean() > 0.97  # nearly all of the ground, under the body too
    assert remnant[len(ground.faces):].mean() < 0.01  # nearly none of the body
