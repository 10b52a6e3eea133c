from __future__ import annotations

import numpy as np
import trimesh

from capture2mesh.mesh.visibility import fill_unseen, view_cosines

GREY, PALE = (100, 100, 100), (200, 200, 200)


def flat_grid(side: int = 41) -> trimesh.Trimesh:
    """A square of side×side vertices on z = 0, unit spacing, triangulated."""
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float))
    vertices = np.column_stack([x.ravel(), y.ravel(), np.zeros(side * side)])
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel(), index[1:, :-1].ravel()
    return trimesh.Trimesh(vertices, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]),
                           process=False)


def distance_from_centre(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.linalg.norm(mesh.vertices[:, :2] - mesh.vertices[:, :2].mean(axis=0), axis=1)


def test_an_unseen_region_blends_the_whole_rim_that_bounds_it():
    """A disc no camera saw, its rim seen dark on the left and light on the right: the disc grades
    smoothly from one to the other, mid-grey at its centre, with no seam down its middle."""
    grid = flat_grid()
    radius = distance_from_centre(grid)
    seen = radius > 12
    x = grid.vertices[:, 0] - grid.vertices[:, 0].mean()
    colours = np.where((x < 0)[:, None], np.uint8(60), np.uint8(200)).repeat(3, axis=1).astype(np.uint8)
    colours[~seen] = 0  # the colour network's guess, replaced
    filled = fill_unseen(grid.vertices, grid.faces, colours, seen).astype(float)
    assert np.array_equal(filled[seen], colours[seen])  # seen surface keeps its colour
    middle_row = ~seen & (grid.vertices[:, 1] == grid.vertices[:, 1].mean())
    row = filled[middle_row, 0][np.argsort(x[middle_row])]
    assert abs(row[len(row) // 2] - 130) < 5
    assert (np.diff(row) >= 0).all() and np.diff(row).max() < 12  # no jump where the nearest rim changes


def test_unseen_surface_is_filled_from_surface_seen_head_on_not_from_a_grazing_rim():
    """Seen head-on far out (grey), only at a grazing angle next to the unseen disc (pale, as the
    colour network gives a grazing view with the background behind it): the disc takes the grey."""
    grid = flat_grid()
    radius = distance_from_centre(grid)
    seen, trusted = radius > 10, radius > 13
    colours = np.tile(np.array(GREY, np.uint8), (len(grid.vertices), 1))
    colours[seen & ~trusted] = PALE
    colours[~seen] = 0
    from_trusted = fill_unseen(grid.vertices, grid.faces, colours, seen, trusted=trusted).astype(float)
    from_all = fill_unseen(grid.vertices, grid.faces, colours, seen).astype(float)
    assert np.array_equal(from_trusted[seen], colours[seen])  # the grazing rim keeps its own colour
    assert from_trusted[~seen].mean() < GREY[0] + 0.5 * (PALE[0] - GREY[0])
    assert from_all[~seen].mean() > PALE[0] - 5  # from every seen vertex, the disc takes the rim's pale
    nobody_trusted = fill_unseen(grid.vertices, grid.faces, colours, seen, trusted=np.zeros(len(seen), bool))
    assert np.array_equal(nobody_trusted, from_all.astype(np.uint8))  # none head-on: the seen rim is used


def test_a_loose_unseen_piece_takes_the_nearest_seen_colour_and_all_seen_changes_nothing():
    grid = flat_grid(11)
    loose = trimesh.creation.box(extents=(1, 1, 1))
    loose.apply_translation([5.0, 5.0, 30.0])
    mesh = trimesh.util.concatenate([grid, loose])
    colours = np.tile(np.array(GREY, np.uint8), (len(mesh.vertices), 1))
    colours[len(grid.vertices):] = 0
    seen = np.arange(len(mesh.vertices)) < len(grid.vertices)
    filled = fill_unseen(mesh.vertices, mesh.faces, colours, seen)
    assert (filled[~seen] == GREY).all()
    assert fill_unseen(mesh.vertices, mesh.faces, colours, np.ones(len(seen), bool)) is colours


def test_view_cosines_give_the_best_unblocked_view_of_each_vertex():
    """A square facing +z, a camera above it looking down, and a small plate between them over one
    corner: the corner's vertex is blocked; the others see the camera at the cosine of its angle."""
    square = flat_grid(5)  # 0 … 4 in x and y
    plate = trimesh.Trimesh([[-0.5, -0.5, 2], [0.5, -0.5, 2], [0.5, 0.5, 2], [-0.5, 0.5, 2]],
                            [[0, 2, 1], [0, 3, 2]], process=False)  # over the (0, 0) corner
    mesh = trimesh.util.concatenate([square, plate])
    centre = np.array([2.0, 2.0, 10.0])
    camera = np.eye(4)
    camera[:3, 3] = centre  # OpenGL axes: looks down -z
    transforms = {"w": 400, "h": 400, "fl_x": 200.0, "fl_y": 200.0, "cx": 200.0, "cy": 200.0,
                  "frames": [{"file_path": "images/x.png", "transform_matrix": camera.tolist()}]}
    cosines = view_cosines(mesh, transforms)[:len(square.vertices)]
    to_camera = centre - square.vertices
    expected = to_camera[:, 2] / np.linalg.norm(to_camera, axis=1)
    corner = np.all(square.vertices[:, :2] == 0, axis=1)
    assert cosines[corner] == 0
    np.testing.assert_allclose(cosines[~corner], expected[~corner], atol=1e-3)
