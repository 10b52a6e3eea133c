"""The exported GLB in a real client: Debian's Blender, headless, File › Import › glTF."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from capture2mesh.mesh.bake import bake_texture, uv_atlas, vertex_colour_function
from capture2mesh.mesh.export import to_export_frame, write

BLENDER = shutil.which("blender")
INSPECT = Path(__file__).with_name("blender_inspect.py")
pytestmark = pytest.mark.skipif(BLENDER is None, reason="Debian's blender is not installed (`make system-deps`)")


def _object_z_up() -> trimesh.Trimesh:
    """A coloured ellipsoid in the unit sphere's z-up frame, 0.6 tall."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    sphere.apply_scale([0.2, 0.3, 0.3])
    colours = np.round((sphere.vertices / 0.6 + 0.5).clip(0, 1) * 255).astype(np.uint8)
    return trimesh.Trimesh(sphere.vertices, sphere.faces, vertex_colors=colours, process=False)


def _textured(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    atlas = uv_atlas(mesh.vertices, mesh.faces)
    image, _ = bake_texture(atlas, 256, vertex_colour_function(atlas, mesh.visual.vertex_colors))
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(image),
                                                   baseColorFactor=[255, 255, 255, 255])
    return trimesh.Trimesh(atlas.vertices, atlas.faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=atlas.uvs, material=material))


def _inspect_in_blender(glb: Path, tmp_path: Path) -> dict:
    report = tmp_path / "blender.json"
    subprocess.run([BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(INSPECT),
                    "--", str(glb), str(report)], check=True, capture_output=True, timeout=300)
    return json.loads(report.read_text())


@pytest.mark.parametrize("textured", [True, False])
def test_blender_imports_faces_colours_smooth_normals_and_size(tmp_path, textured):
    source = _object_z_up()
    mesh = _textured(source) if textured else source
    exported = to_export_frame(mesh, metres_per_unit=0.5)  # 0.6 units tall → 0.3 m
    glb = tmp_path / "model.glb"
    write(exported, glb)
    seen = _inspect_in_blender(glb, tmp_path)
    assert seen["objects"] == 1 and seen["faces"] == len(mesh.faces) and seen["triangles"]
    assert seen["custom_normals"] and seen["smooth_fraction"] > 0.99
    if textured:
        assert seen["base_colour_from"] == "TEX_IMAGE" and seen["image_size"] == [256, 256]
    else:
        assert seen["colour_attributes"] and seen["base_colour_from"] in ("VERTEX_COLOR", "ATTRIBUTE")
    # Blender is z-up: glTF's (x, y, z) extents arrive as (x, z, y); the object stands on z = 0
    x, y, z = exported.extents
    np.testing.assert_allclose(seen["dimensions"], [x, z, y], rtol=1e-4)
    np.testing.assert_allclose(seen["dimensions"][2], 0.3, rtol=1e-3)
    assert abs(seen["min_z"]) < 1e-4
