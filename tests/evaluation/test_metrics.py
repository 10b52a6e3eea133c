from __future__ import annotations

import json

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from typer.testing import CliRunner

from capture2mesh.cli import app
from capture2mesh.evaluation.metrics import chamfer, cull_by_visual_hull, near_surface, sample_surface

runner = CliRunner()


def sphere(radius: float, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.apply_translation(centre)
    return mesh


def test_concentric_spheres_give_their_gap():
    gap = 0.05
    inner, outer = sample_surface(sphere(1.0), 0.01), sample_surface(sphere(1.0 + gap), 0.01)
    result = chamfer(inner, outer, max_dist=1.0, tau=0.5 * gap)
    assert abs(result.accuracy - gap) < 0.003 and abs(result.completeness - gap) < 0.003
    assert abs(result.overall - gap) < 0.003
    assert result.fscore == 0.0  # every distance is above tau
    assert chamfer(inner, inner, max_dist=1.0, tau=0.01).overall == 0.0


def test_floaters_beyond_max_dist_leave_cd_alone_but_raise_noise():
    obj = sphere(1.0)
    floater = sphere(0.2, centre=(2.2, 0.0, 0.0))  # in the images, outside the hull
    noisy = trimesh.util.concatenate([obj, floater])
    truth = sample_surface(sphere(1.01), 0.02)
    clean_points = sample_surface(obj, 0.02)
    noisy_points = np.vstack([clean_points, sample_surface(floater, 0.02)])
    clean_cd = chamfer(clean_points, truth, max_dist=0.8, tau=0.05).overall
    noisy_cd = chamfer(noisy_points, truth, max_dist=0.8, tau=0.05).overall
    assert 0 < clean_cd == noisy_cd  # the floater's distances (> max_dist) are dropped

    projections, masks = _orthographic_views(hull_radius=1.3)
    assert cull_by_visual_hull(obj, projections, masks, dilation_px=0).noise_percent == 0.0
    result = cull_by_visual_hull(noisy, projections, masks, dilation_px=0)
    assert result.culled_faces == len(floater.faces)
    assert abs(result.noise_percent - 100 * len(floater.faces) / len(noisy.faces)) < 1e-9


def _orthographic_views(hull_radius: float, size: int = 200, extent: float = 3.0):
    """Three axis-aligned 'cameras' (affine projections) whose masks are discs of `hull_radius`."""
    scale = size / (2 * extent)
    projections = []
    for a, b in ((0, 1), (1, 2), (0, 2)):
        P = np.zeros((3, 4))
        P[0, a] = P[1, b] = scale
        P[0, 3] = P[1, 3] = size / 2
        P[2, 3] = 1.0  # w = 1: an affine camera
        projections.append(P)
    yy, xx = np.mgrid[:size, :size]
    disc = (xx + 0.5 - size / 2) ** 2 + (yy + 0.5 - size / 2) ** 2 < (hull_radius * scale) ** 2
    return projections, [disc] * 3


def test_culling_removes_exactly_the_faces_outside_the_hull():
    inside, outside = sphere(0.5), sphere(0.3, centre=(2.0, 2.0, 0.0))
    straddling = sphere(0.3, centre=(1.1, 0.0, 0.0))  # partly out of the r = 1.3 hull
    mesh = trimesh.util.concatenate([inside, outside, straddling])
    projections, masks = _orthographic_views(hull_radius=1.3)
    result = cull_by_visual_hull(mesh, projections, masks, dilation_px=0)
    centres_kept = result.kept.vertices
    assert np.linalg.norm(centres_kept, axis=1).max() < 1.3 + 0.02
    out_faces = len(outside.faces)
    assert out_faces < result.culled_faces < out_faces + len(straddling.faces)


def test_eval_command_reports_both_cd_and_noise(tmp_path):
    truth, predicted = tmp_path / "gt.ply", tmp_path / "mesh.ply"
    sphere(1.0).export(truth)
    sphere(1.02).export(predicted)
    result = runner.invoke(app, ["eval", str(predicted), "--gt", str(truth), "--downsample", "0.01",
                                 "--max-dist", "0.5", "--tau", "0.05", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert abs(report["unmasked"]["overall"] - 0.02) < 0.003 and report["unmasked"]["fscore"] > 0.99
    missing = runner.invoke(app, ["eval", str(tmp_path / "nope.ply"), "--gt", str(truth)])
    assert missing.exit_code == 2 and "does not exist" in missing.output



def _looking_at_origin(centre: np.ndarray, focal: float = 100.0, size: int = 200) -> np.ndarray:
    """3×4 world → pixel matrix of a pinhole camera at `centre` looking at the origin, z up."""
    forward = -centre / np.linalg.norm(centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # world → camera rows
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1]])
    return K @ np.column_stack([rotation, -rotation @ centre])


def test_the_underside_of_a_box_on_the_ground_is_seen_by_no_camera():
    from capture2mesh.evaluation.metrics import seen_points

    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    box.apply_translation([0, 0, 0.2])  # stands on z = 0
    ground = trimesh.creation.box(extents=(3, 3, 0.01))
    ground.apply_translation([0, 0, -0.005])
    azimuth = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    cameras = [_looking_at_origin(np.array([3 * np.cos(a), 3 * np.sin(a), 1.5])) for a in azimuth]
    top = np.column_stack([np.random.default_rng(0).uniform(-0.18, 0.18, (50, 2)), np.full(50, 0.4)])
    bottom = top * [1, 1, 0]
    side = np.column_stack([np.full(50, 0.2), top[:, 1], np.linspace(0.05, 0.35, 50)])
    seen = seen_points(np.concatenate([top, bottom, side]), trimesh.util.concatenate([box, ground]),
                       cameras, (200, 200), offset=1e-3)
    assert seen[:50].all() and not seen[50:100].any() and seen[100:].all()
    behind = [_looking_at_origin(np.array([-3.0, 0.0, 1.5]))]  # sees the −x side only
    assert not seen_points(side, box, behind, (200, 200), offset=1e-3).any()


def test_sparse_support_drops_when_part_of_the_object_is_cut_away():
    rng = np.random.default_rng(0)
    box = trimesh.creation.box(extents=(1.0, 1.0, 2.0))
    points = trimesh.sample.sample_surface(box, 2000, seed=1)[0] + rng.normal(0, 0.002, (2000, 3))
    assert near_surface(box, points, 0.02).mean() > 0.99
    top_half = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    top_half.apply_translation([0, 0, 0.5])  # the box cut at z = 0, its cut closed
    share = 100 * near_surface(top_half, points, 0.02).mean()
    assert 48 < share < 54  # the upper half's points, half the area, and a thin band below the cut


def test_a_triangle_is_sampled_on_dtus_grid():
    """Legs of 1 at a spacing of 0.1: cells of 0.1, grid points (i + ½, j + ½)/10 with i + j ≤ 8
    (45 of them), plus the three vertices."""
    from capture2mesh.evaluation.metrics import dense_surface

    triangle = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    points = dense_surface(triangle, 0.1)
    assert len(points) == 48
    grid = points[3:, :2] * 10 - 0.5
    assert np.allclose(grid, np.round(grid)) and (np.round(grid).sum(axis=1) <= 8).all()
    assert len(dense_surface(triangle, 2.0)) == 3  # smaller than a cell: the vertices only


def test_the_radius_thinning_keeps_points_apart_and_covers_every_point():
    from capture2mesh.evaluation.metrics import dense_surface, radius_downsample

    dense = dense_surface(sphere(1.0), 0.01)
    kept = radius_downsample(dense, 0.05, chunk=1000)
    closest_other = cKDTree(kept).query(kept, 2)[0][:, 1]
    assert closest_other.min() > 0.05  # no two kept points within the radius
    assert cKDTree(kept).query(dense)[0].max() <= 0.05  # every point within it of a kept one
    assert 0.05 * len(dense) > len(kept) > 0.5 * 4 * np.pi / (np.pi * 0.05 ** 2)  # thinned, and not to a few


def test_a_mesh_graded_against_its_own_dense_points_is_off_by_a_fraction_of_the_spacing():
    from capture2mesh.evaluation.metrics import dense_surface

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=10.0)  # DTU's millimetres, edges of ~1.2 mm
    dense = dense_surface(mesh, 0.2)
    assert len(dense) > 20 * len(mesh.vertices)  # the triangles' grids, not only the vertices
    result = chamfer(sample_surface(mesh, 0.2), dense, max_dist=20.0, tau=1.0)
    assert result.accuracy == 0.0  # the predicted samples are dense points
    assert 0.0 < result.completeness < 0.1  # each dense point is within one spacing of a kept sample
