from __future__ import annotations

import io
import json
import logging
import os
import signal
import time
import zipfile

import numpy as np
import pytest
import trimesh
from rich.console import Console

from capture2mesh.engine.context import StageContext
from capture2mesh.mesh import bake
from capture2mesh.mesh.bake import (
    AtlasFailed,
    bake_texture,
    uv_atlas,
    vertex_colour_function,
)
from capture2mesh.stages.bake import BakeParams, BakeStage
from capture2mesh.stages.export import ExportParams, ExportStage
from tests.helpers import glb_vertex_colours


def coloured_sphere() -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=3)
    colours = np.round((sphere.vertices * 0.5 + 0.5) * 255).astype(np.uint8)
    return trimesh.Trimesh(sphere.vertices, sphere.faces, vertex_colors=colours, process=False)


def test_atlas_charts_every_face_inside_the_unit_square():
    sphere = coloured_sphere()
    atlas = uv_atlas(sphere.vertices, sphere.faces)
    assert len(atlas.faces) == len(sphere.faces)
    assert atlas.uvs.min() >= 0 and atlas.uvs.max() <= 1
    np.testing.assert_allclose(atlas.vertices, sphere.vertices[atlas.source_vertex])
    # the atlas keeps the surface: same faces, up to the seam duplicates
    np.testing.assert_allclose(trimesh.Trimesh(atlas.vertices, atlas.faces).area, sphere.area, rtol=1e-6)


def test_baked_texture_reproduces_the_vertex_colours():
    sphere = coloured_sphere()
    atlas = uv_atlas(sphere.vertices, sphere.faces)
    size = 512
    image, coverage = bake_texture(atlas, size, vertex_colour_function(atlas, sphere.visual.vertex_colors))
    assert coverage > 0.3
    # sample the texture at each face centre's UV: it must match the mean of the face's vertex colours
    centre_uv = atlas.uvs[atlas.faces].mean(axis=1)
    rows = np.clip(((1 - centre_uv[:, 1]) * size).astype(int), 0, size - 1)
    columns = np.clip((centre_uv[:, 0] * size).astype(int), 0, size - 1)
    expected = np.asarray(sphere.visual.vertex_colors)[atlas.source_vertex][atlas.faces][..., :3].mean(axis=1)
    error = np.abs(image[rows, columns].astype(float) - expected)
    assert np.median(error) < 4 and np.percentile(error, 95) < 20


def _crash(mesh_npz: str, atlas_npz: str) -> None:
    os.kill(os.getpid(), signal.SIGSEGV)


def _hang(mesh_npz: str, atlas_npz: str) -> None:
    time.sleep(60)


@pytest.mark.parametrize("worker, timeout, words", [(_crash, 60.0, "exited with code"), (_hang, 2.0, "ran past")])
def test_a_crashing_or_hanging_atlas_process_is_reported_not_fatal(worker, timeout, words):
    sphere = coloured_sphere()
    started = time.monotonic()
    with pytest.raises(AtlasFailed, match=words):
        uv_atlas(sphere.vertices, sphere.faces, timeout_s=timeout, worker=worker)
    assert time.monotonic() - started < 30


def _context(stage: str, out, upstream) -> StageContext:
    return StageContext(stage=stage, out=out, log=logging.getLogger(f"test.{stage}"),
                        console=Console(file=io.StringIO()), upstream=upstream, show_progress=False)


def ring_of_cameras(count: int = 12, radius: float = 4.0, elevation_deg: float = 30.0) -> dict:
    """A transforms.json (OpenGL axes) of cameras in a ring above the origin, looking at it: the
    bottom of a unit sphere there is seen by none."""
    frames = []
    for azimuth in np.linspace(0, 2 * np.pi, count, endpoint=False):
        elevation = np.radians(elevation_deg)
        centre = radius * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                    np.sin(elevation)])
        back = centre / np.linalg.norm(centre)  # OpenGL: the camera looks along −z
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        matrix = np.eye(4)
        matrix[:3, :3] = np.column_stack([right, np.cross(back, right), back])
        matrix[:3, 3] = centre
        frames.append({"file_path": "images/x.png", "transform_matrix": matrix.tolist()})
    return {"w": 200, "h": 200, "fl_x": 200.0, "fl_y": 200.0, "cx": 100.0, "cy": 100.0, "frames": frames}


def _bake_then_export(tmp_path, fill_unseen: bool = True):
    cleanup = tmp_path / "cleanup"
    cleanup.mkdir()
    coloured_sphere().export(cleanup / "mesh.ply")
    normalize = tmp_path / "normalize"
    normalize.mkdir()
    (normalize / "transforms.json").write_text(json.dumps(ring_of_cameras()))
    scale = tmp_path / "scale"
    scale.mkdir()
    (scale / "scale.json").write_text(json.dumps({"source": "none", "metres_per_unit": None}))
    bake_context = _context("bake", tmp_path / "bake", {"cleanup": cleanup, "normalize": normalize})
    bake_figures = BakeStage().run(bake_context, BakeParams(texture_size=256, colour_source="vertex",
                                                                   fill_unseen=fill_unseen))
    export_context = _context("export", tmp_path / "export", {"bake": tmp_path / "bake", "scale": scale})
    export_figures = ExportStage().run(export_context, ExportParams(height_m=0.5))
    return bake_context, bake_figures, export_figures


def test_bake_and_export_write_a_textured_glb_and_a_valid_usdz(tmp_path):
    _, bake_figures, export_figures = _bake_then_export(tmp_path)
    assert bake_figures["textured"] and export_figures["textured"]
    glb = trimesh.load(tmp_path / "export" / "model.glb", force="mesh")
    assert glb.visual.kind == "texture" and glb.visual.material.baseColorTexture.size == (256, 256)
    np.testing.assert_allclose(glb.extents[1], 0.5, rtol=1e-3)  # +Y up, metres from the measured height
    with zipfile.ZipFile(tmp_path / "export" / "model.usdz") as package:
        names = package.namelist()
        assert names[0].endswith(".usdc") and any(name.endswith("albedo.png") for name in names)
    ply = trimesh.load(tmp_path / "export" / "model.ply", process=False)
    assert ply.visual.kind == "vertex"


def test_bake_falls_back_to_vertex_colours_when_the_atlas_fails(tmp_path, monkeypatch):
    def failing_atlas(*args, **kwargs):
        raise AtlasFailed("xatlas exited with code -11")

    monkeypatch.setattr(bake, "uv_atlas", failing_atlas)
    bake_context, bake_figures, export_figures = _bake_then_export(tmp_path)
    assert not bake_figures["textured"] and "code -11" in bake_figures["reason"]
    assert any("vertex colours" in w for w in bake_context.warnings)
    assert not export_figures["textured"]
    glb, colours = glb_vertex_colours(tmp_path / "export" / "model.glb")
    assert len(glb.faces) == len(coloured_sphere().faces) and len(colours) == len(glb.vertices)
    assert glb.visual.uv is None  # no atlas: colours only


def test_surface_no_camera_saw_takes_the_colour_of_the_seen_surface_round_it(tmp_path):
    """The sphere's blue channel is its height: 0 at the bottom no camera sees, about 37 where the
    seen surface ends. Filled, the bottom is no darker than that rim; left as it was, it is black."""
    def bottom_blue(folder, fill_unseen: bool) -> tuple[dict, np.ndarray]:
        _, figures, _ = _bake_then_export(folder, fill_unseen)
        ply = trimesh.load(folder / "export" / "model.ply", process=False)
        bottom = ply.vertices[:, 1] < ply.vertices[:, 1].min() + 0.1 * np.ptp(ply.vertices[:, 1])  # +Y up
        return figures, np.asarray(ply.visual.vertex_colors)[bottom, 2].astype(float)

    (tmp_path / "filled").mkdir()
    (tmp_path / "left").mkdir()
    figures, filled = bottom_blue(tmp_path / "filled", True)
    assert 5 < figures["unseen_vertex_percent"] < 50 and 5 < figures["unseen_texel_percent"] < 50
    assert figures["unseen_mean_colour"] and figures["seen_mean_colour"]
    assert filled.min() > 25
    _, left = bottom_blue(tmp_path / "left", False)
    assert left.min() < 10
