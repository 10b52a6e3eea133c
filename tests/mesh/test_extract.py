from __future__ import annotations

import numpy as np

from capture2mesh.mesh.extract import extract_dense, extract_mesh


def torus_and_sphere(points: np.ndarray) -> np.ndarray:
    """An analytic SDF with two components, a hole and a thin part."""
    q = points - [0.2, 0.0, 0.0]
    torus = np.hypot(np.hypot(q[:, 0], q[:, 1]) - 0.45, q[:, 2]) - 0.08
    ball = np.linalg.norm(points - [-0.55, 0.3, 0.2], axis=1) - 0.25
    return np.minimum(torus, ball).astype(np.float32)


def test_sparse_extraction_equals_dense():
    sparse, stats = extract_mesh(torus_and_sphere, resolution=129, block=8)
    dense = extract_dense(torus_and_sphere, resolution=129)
    assert len(sparse.faces) == len(dense.faces) > 1000
    order_s = np.lexsort(sparse.vertices.T)
    order_d = np.lexsort(dense.vertices.T)
    assert np.abs(sparse.vertices[order_s] - dense.vertices[order_d]).max() < 1e-5
    assert stats.evaluated_points < 0.5 * stats.dense_points  # it really is sparse


def test_extracted_surface_lies_on_the_zero_level_set_with_outward_normals():
    mesh, _ = extract_mesh(torus_and_sphere, resolution=97, block=8)
    assert np.abs(torus_and_sphere(mesh.vertices.astype(np.float32))).max() < 2 / 96
    outward = mesh.vertices + 0.01 * mesh.vertex_normals
    inside_out = torus_and_sphere(outward.astype(np.float32)) > torus_and_sphere(mesh.vertices.astype(np.float32))
    assert inside_out.mean() > 0.99
    assert len(mesh.split(only_watertight=False)) == 2
