from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from capture2mesh.mesh.usdz import validation_errors, write_usdz


def _box(textured: bool) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(0.2, 0.4, 0.1))
    box.apply_translation([0, 0.2, 0])
    if not textured:
        box.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(box.vertices), 1)).astype(np.uint8)
        return box
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.new("RGB", (64, 64), (10, 200, 10)))
    uv = np.column_stack([box.vertices[:, 0] + 0.5, box.vertices[:, 1]])
    box.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return box


@pytest.mark.parametrize("textured", [True, False])
def test_usdz_opens_validates_and_keeps_extent_units_and_material(tmp_path, textured):
    from pxr import Usd, UsdGeom, UsdShade

    box = _box(textured)
    path = tmp_path / "model.usdz"
    write_usdz(box, path, metres_per_unit=0.01)
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Model/Mesh"))
    extent = np.array(mesh.GetExtentAttr().Get())
    np.testing.assert_allclose(extent, box.bounds, atol=1e-6)
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == len(box.faces)
    material, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
    assert material
    texture = stage.GetPrimAtPath("/Model/Materials/Albedo/Texture")
    if textured:
        assert texture.IsValid()
        assert UsdShade.Shader(texture).GetInput("file").Get().path.endswith("albedo.png")
    else:
        assert not texture.IsValid()
        assert UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor").Get() is not None
