from __future__ import annotations

import functools

import numpy as np

from capture2mesh.capture import normalize
from capture2mesh.capture.alignment import rotation_angle_deg, similarity
from capture2mesh.capture.normalize import closest_point_to_axes, orbit_up, rotation_to_z
from stages.normalize import NormalizeParams

normalize_scene = functools.partial(normalize.normalize_scene, margin=NormalizeParams().margin,
                                    look_at_fraction=NormalizeParams().look_at_fraction)


def _orbit(n=36, radius=3.0, elevation_deg=30.0, target=(0.2, -0.1, 0.5), up=(0, 0, 1)):
    """Cameras on a tilted ring looking at `target`; returns centres, forward and up vectors."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    rotation = rotation_to_z(up).T  # z → up
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    e = np.radians(elevation_deg)
    local = np.stack([np.cos(e) * np.cos(angles), np.cos(e) * np.sin(angles), np.full(n, np.sin(e))], 1)
    centres = radius * local @ rotation.T + target
    forward = np.asarray(target) - centres
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    camera_up = np.cross(right, forward)
    return centres, forward, camera_up


def test_closest_point_to_axes_is_the_common_target():
    centres, forward, _ = _orbit()
    assert np.allclose(closest_point_to_axes(centres, forward), [0.2, -0.1, 0.5], atol=1e-9)


def test_orbit_up_follows_the_ring_not_the_world_axes():
    tilted = np.array([0.3, -0.2, 1.0])
    centres, _, camera_up = _orbit(up=tilted)
    up = orbit_up(centres, camera_up)
    assert np.allclose(up, tilted / np.linalg.norm(tilted), atol=1e-9)


def test_object_on_a_ground_plane_fills_the_unit_sphere():
    rng = np.random.default_rng(0)
    centres, forward, camera_up = _orbit(target=(0, 0, 0.5))
    obj = rng.normal(size=(800, 3)) * [0.3, 0.3, 0.25] + [0, 0, 0.5]
    obj = obj[obj[:, 2] > 0]
    ground = np.column_stack([rng.uniform(-3, 3, (3000, 2)), np.zeros(3000)])
    far_wall = rng.uniform(-1, 1, (500, 3)) + [9, 0, 1]
    result = normalize_scene(centres, forward, camera_up, np.vstack([obj, ground, far_wall]))
    unit = obj @ result.world_to_unit()[:3, :3].T + result.world_to_unit()[:3, 3]
    radius = np.linalg.norm(unit, axis=1)
    assert np.percentile(radius, 99) < 1.0 and radius.max() < 1.2
    assert np.ptp(unit[:, 0]) > 0.7  # spans the sphere, not a speck in a room-sized sphere
    assert result.ground_height is not None
    assert abs(result.ground_height - (0 - result.centre[2]) / result.radius) < 0.05
    assert np.allclose(result.up, [0, 0, 1], atol=1e-3)  # the ground fit: a level orbit over a level table



def test_a_small_object_amid_scattered_points_fills_the_sphere_not_the_scatter():
    """A few hundred points of a small object and a hundred stray points over the whole look-at
    region (a table's noise above its plane): the sphere is sized by the object."""
    rng = np.random.default_rng(1)
    centres, forward, camera_up = _orbit(target=(0, 0, 0.15), radius=3.0, elevation_deg=45)
    obj = rng.normal(size=(300, 3)) * 0.08 + [0.1, 0.0, 0.15]
    obj = obj[obj[:, 2] > 0.05]
    ground = np.column_stack([rng.uniform(-2, 2, (4000, 2)), rng.normal(0, 0.005, 4000)])
    stray = np.column_stack([rng.uniform(-1.5, 1.5, (100, 2)), rng.uniform(0.06, 0.4, 100)])
    result = normalize_scene(centres, forward, camera_up, np.vstack([obj, ground, stray]))
    unit = obj @ result.world_to_unit()[:3, :3].T + result.world_to_unit()[:3, 3]
    assert np.percentile(np.linalg.norm(unit, axis=1), 99) < 1.0
    assert np.ptp(unit[:, 0]) > 0.6  # the object spans the sphere (sized by the stray points: under 0.2)
    assert result.scattered_points > 50 and result.object_points >= 0.9 * len(obj)


def test_the_clustered_points_are_all_points_of_an_evenly_sampled_object():
    rng = np.random.default_rng(2)
    surface = rng.normal(size=(2000, 3))
    surface /= np.linalg.norm(surface, axis=1, keepdims=True)
    assert normalize.clustered(surface).mean() > 0.97
    assert normalize.clustered(surface[:10]).all()  # too few to judge: all count

def test_similarity_recovers_scale_rotation_translation():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(50, 3))
    rotation = rotation_to_z(np.array([1.0, 2.0, 3.0]))
    moved = 2.5 * points @ rotation.T + [1, 2, 3]
    scale, estimated, translation = similarity(points, moved)
    assert abs(scale - 2.5) < 1e-9 and rotation_angle_deg(estimated, rotation) < 1e-5
    assert np.allclose(translation, [1, 2, 3])


def _object_on_ground(rng, ground_half_width=3.0, ground_points=3000):
    obj = rng.normal(size=(800, 3)) * [0.3, 0.3, 0.25] + [0, 0, 0.5]
    obj = obj[obj[:, 2] > 0]
    ground = np.column_stack([rng.uniform(-ground_half_width, ground_half_width, (ground_points, 2)),
                              rng.normal(0, 0.003, ground_points)])
    return np.vstack([obj, ground])


def test_up_is_the_grounds_normal_when_the_orbit_is_tilted():
    """A hand-held orbit rising on one side: its plane is tilted 5°, the table is level."""
    rng = np.random.default_rng(2)
    tilted = np.array([np.sin(np.radians(5.0)), 0.0, np.cos(np.radians(5.0))])
    centres, forward, camera_up = _orbit(target=(0, 0, 0.5), up=tilted)
    assert np.degrees(np.arccos(orbit_up(centres, camera_up) @ [0, 0, 1])) > 4.9
    result = normalize_scene(centres, forward, camera_up, _object_on_ground(rng))
    assert result.up_from == "ground"
    assert np.degrees(np.arccos(np.clip(result.up @ [0, 0, 1], -1, 1))) < 0.3
    assert abs(result.ground_tilt_deg - 5.0) < 0.3
    assert abs(result.ground_height - (0 - result.centre[2]) / result.radius) < 0.01


def test_a_small_ground_patch_leaves_up_to_the_orbit():
    """A few square centimetres of table round the foot give no trustworthy normal."""
    rng = np.random.default_rng(3)
    tilted = np.array([np.sin(np.radians(5.0)), 0.0, np.cos(np.radians(5.0))])
    centres, forward, camera_up = _orbit(target=(0, 0, 0.5), up=tilted)
    result = normalize_scene(centres, forward, camera_up, _object_on_ground(rng, ground_half_width=0.1,
                                                                            ground_points=400))
    assert result.up_from == "orbit" and result.ground_height is not None
    assert np.allclose(result.up, tilted, atol=1e-6)


def test_a_ledge_of_the_object_is_not_a_ground():
    """A wall clock filmed from the front: the top of its lower case is a dense horizontal band of
    points below the centre, but the case goes on below it; no ground may be cut there."""
    rng = np.random.default_rng(4)
    centres, forward, camera_up = _orbit(target=(0, 0, 0.5), elevation_deg=10.0)
    angles = rng.uniform(0, 2 * np.pi, 1500)
    case = np.column_stack([0.3 * np.cos(angles), 0.3 * np.sin(angles), rng.uniform(-0.2, 1.0, 1500)])
    ledge = np.column_stack([rng.uniform(-0.35, 0.35, (400, 2)), rng.normal(0.3, 0.002, 400)])
    result = normalize_scene(centres, forward, camera_up, np.vstack([case, ledge]))
    assert result.ground_height is None and result.up_from == "orbit"
    unit = case @ result.world_to_unit()[:3, :3].T + result.world_to_unit()[:3, 3]
    assert np.percentile(unit[:, 2], 2) < -0.6  # the case below the ledge stays inside the sphere


def test_the_top_of_a_flat_box_is_not_the_ground_the_table_is():
    """A book on a table: its top holds more points than the table round it, but the table
    goes on below it, so the table is the ground."""
    rng = np.random.default_rng(5)
    centres, forward, camera_up = _orbit(target=(0, 0, 0.3))
    top = np.column_stack([rng.uniform(-0.5, 0.5, (2000, 2)), np.full(2000, 0.2)])
    table = np.column_stack([rng.uniform(-3, 3, (3000, 2)), rng.normal(0, 0.003, 3000)])
    table = table[np.abs(table[:, :2]).max(axis=1) > 0.5]  # under the book: unseen
    result = normalize_scene(centres, forward, camera_up, np.vstack([top, table]))
    assert result.ground_height is not None
    assert abs(result.ground_height - (0 - result.centre[2]) / result.radius) < 0.01


def test_the_top_of_a_stepped_base_is_part_of_the_object_and_the_support_is_under_it():
    """A base of three steps on a featureless floor: the widest, most-pointed step is no ground."""
    from capture2mesh.capture.normalize import ground_plane

    rng = np.random.default_rng(1)
    steps = [np.column_stack([rng.uniform(-w, w, (n, 2)), np.full(n, z) + rng.normal(0, 0.002, n)])
             for w, z, n in ((1.0, -0.34, 400), (0.8, -0.27, 300), (0.6, -0.20, 900))]  # bottom, middle, top
    temple = rng.normal(size=(1500, 3)) * [0.2, 0.2, 0.3] + [0, 0, 0.2]
    temple = temple[temple[:, 2] > 0]  # columns and roof, above the centre
    # The lower steps within three tolerances of the top (the lenient RANSAC test), far beyond its fit's noise.
    plane = ground_plane(np.vstack([*steps, temple]), tolerance=0.05, rng=np.random.default_rng(0))
    assert plane is not None and plane.height < -0.25  # under the top step: the steps belong to the object


def test_no_plane_with_a_camera_under_it_is_a_support():
    """Filmed from below too (a skull on a stand): no ground, whatever plane the points hold."""
    from capture2mesh.capture.normalize import ground_plane

    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(-1, 1, (600, 2)), np.full(600, -0.5) + rng.normal(0, 0.002, 600)])
    above, _, _ = _orbit(target=(0, 0, 0), elevation_deg=30.0)
    below, _, _ = _orbit(n=8, target=(0, 0, 0), elevation_deg=-60.0)
    assert ground_plane(floor, 0.02, np.random.default_rng(0), cameras=above) is not None
    assert ground_plane(floor, 0.02, np.random.default_rng(0), cameras=np.vstack([above, below])) is None


def test_a_short_arc_looking_down_gets_gravity_from_the_level_camera_rights():
    """A 40° pass looking down 45° at the object, the phone held upright (no roll)."""
    centres, forward, camera_up = (a[:11] for a in _orbit(n=100, elevation_deg=45.0, target=(0, 0, 0)))
    right = np.cross(forward, camera_up)
    assert np.degrees(np.arccos(orbit_up(centres, camera_up) @ [0, 0, 1])) > 30  # the pitched mean up
    up = orbit_up(centres, camera_up, right)
    assert np.degrees(np.arccos(np.clip(up @ [0, 0, 1], -1, 1))) < 1.0


def test_the_up_of_a_photo_turned_a_quarter_clockwise_is_its_top_edge():
    """A photo turned as `frames.iter_images` turns it is posed as a rolled camera; `photo_ups` gives
    back the up of the photo as it was taken."""
    import cv2

    from capture2mesh.capture.frames import TURN

    width, height, focal = 40, 30, 30.0
    tilt = np.radians(20)  # an upright camera looking along +y, tilted down by 20°; world up = +z
    right, forward = np.array([1.0, 0, 0]), np.array([0, np.cos(tilt), -np.sin(tilt)])
    down = np.cross(forward, right)
    upright = np.stack([right, down, forward])  # cam_from_world rows: the camera's axes in the world
    point = np.array([0.3, 2.0, 0.1])
    u, v, w = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]]) @ upright @ point
    photo = np.zeros((height, width), np.uint8)
    photo[int(round(v / w)), int(round(u / w))] = 255
    turned_photo = cv2.rotate(photo, TURN)
    quarter = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])  # camera coordinates before the turn → after it
    rolled = quarter @ upright  # the pose SfM finds for the turned photo (same focal and centre)
    turned_K = np.array([[focal, 0, (height - 1) / 2], [0, focal, (width - 1) / 2], [0, 0, 1]])
    u2, v2, w2 = turned_K @ rolled @ point
    assert turned_photo[int(round(v2 / w2)), int(round(u2 / w2))] == 255  # that pose sees the point where cv2 put it
    ups = normalize.photo_ups(np.stack([upright, rolled]), np.array([False, True]))
    assert np.allclose(ups, [[0, np.sin(tilt), np.cos(tilt)]] * 2)  # both: the photo's up, tilted with the camera
