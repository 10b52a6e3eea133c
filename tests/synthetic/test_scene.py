from __future__ import annotations

import numpy as np
import pytest
import trimesh

from capture2mesh.synthetic.scene import load_user_mesh


@pytest.fixture
def tall_in_z(tmp_path):
    """A box 1 × 2 × 4 in its file's x, y, z, with its base at z = 3."""
    box = trimesh.creation.box(extents=(1.0, 2.0, 4.0))
    box.apply_translation([5.0, 0.0, 5.0])
    path = tmp_path / "box.ply"
    box.export(path)
    return path


@pytest.mark.parametrize("up, extents", [("z", (0.25, 0.5, 1.0)), ("y", (0.5, 2.0, 1.0))])
def test_the_file_up_axis_becomes_z_and_the_mesh_stands_on_the_origin(tall_in_z, up, extents):
    mesh, colour = load_user_mesh(tall_in_z, up=up)
    assert colour is None  # no texture: the renderer's noise texture is used
    np.testing.assert_allclose(mesh.extents, extents, atol=1e-9)  # one unit high along z
    np.testing.assert_allclose(mesh.bounds[0][2], 0.0, atol=1e-9)
    np.testing.assert_allclose(mesh.bounds.mean(axis=0)[:2], 0.0, atol=1e-9)


def test_an_unknown_up_axis_is_refused(tall_in_z):
    with pytest.raises(ValueError, match="up must be"):
        load_user_mesh(tall_in_z, up="x")
