from __future__ import annotations

import json

import cv2
import numpy as np
import trimesh

from capture2mesh.synthetic.render import OPENCV_TO_OPENGL, ExampleSpec, render_example


def test_outputs_follow_the_pipeline_layout(tiny_example):
    transforms = json.loads((tiny_example / "transforms.json").read_text())
    assert len(transforms["frames"]) == 24
    assert transforms["frames"][7]["file_path"] == "images/frame_00007.png"
    for name in ("video.mp4", "object.ply", "ground.ply", "masks/frame_00023.png"):
        assert (tiny_example / name).exists()
    capture = cv2.VideoCapture(str(tiny_example / "video.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 24
    ok, frame = capture.read()
    assert ok and frame.shape == (120, 160, 3)
    source = cv2.imread(str(tiny_example / "images" / "frame_00000.png"))
    mse = np.mean((frame.astype(float) - source) ** 2)
    assert 10 * np.log10(255 ** 2 / mse) > 30  # high quality (mp4v gave ~26 dB); 4:2:0 chroma limits it at 160×120


def test_same_seed_same_capture_other_seed_other_path(tmp_path):
    spec = ExampleSpec(frames=3, width=64, height=48, supersample=1, seed=3)
    render_example(tmp_path / "a", spec)
    render_example(tmp_path / "b", spec)
    render_example(tmp_path / "c", ExampleSpec(frames=3, width=64, height=48, supersample=1, seed=4))
    for i in range(3):
        name = f"images/frame_{i:05d}.png"
        assert np.array_equal(cv2.imread(str(tmp_path / "a" / name)), cv2.imread(str(tmp_path / "b" / name)))
    assert (tmp_path / "a/transforms.json").read_text() == (tmp_path / "b/transforms.json").read_text()
    assert (tmp_path / "a/transforms.json").read_text() != (tmp_path / "c/transforms.json").read_text()


def _silhouette(mesh: trimesh.Trimesh, transform: list, t: dict) -> np.ndarray:
    """The object's projection, filled triangle by triangle (independent of the ray caster)."""
    camera_to_world = np.asarray(transform) @ OPENCV_TO_OPENGL
    world_to_camera = np.linalg.inv(camera_to_world)
    camera = mesh.vertices @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    pixels = np.stack([t["fl_x"] * camera[:, 0] / camera[:, 2] + t["cx"],
                       t["fl_y"] * camera[:, 1] / camera[:, 2] + t["cy"]], axis=1)
    canvas = np.zeros((t["h"], t["w"]), np.uint8)
    triangles = np.round(pixels[mesh.faces] * 16).astype(np.int32)  # 4 bits of sub-pixel precision
    for triangle in triangles:
        cv2.fillConvexPoly(canvas, triangle, 255, lineType=cv2.LINE_8, shift=4)
    return canvas > 0


def test_masks_agree_with_the_object_projection(tiny_example):
    mesh = trimesh.load(tiny_example / "object.ply")
    transforms = json.loads((tiny_example / "transforms.json").read_text())
    for frame in transforms["frames"][::6]:
        mask = cv2.imread(str(tiny_example / frame["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127
        projected = _silhouette(mesh, frame["transform_matrix"], transforms)
        kernel = np.ones((3, 3), np.uint8)
        as_u8 = mask.astype(np.uint8)
        boundary_band = cv2.dilate(as_u8, kernel).astype(bool) & ~cv2.erode(as_u8, kernel).astype(bool)
        disagreement = mask ^ projected
        # Rasterizing and ray casting differ only at the silhouette's edge pixels.
        assert (disagreement & ~boundary_band).sum() <= 0.002 * mask.sum(), frame["file_path"]
        assert (mask & projected).sum() / (mask | projected).sum() > 0.85
        assert 0.01 < mask.mean() < 0.6  # the object is in view and does not fill it


def test_object_stands_on_the_ground_inside_the_orbit(tiny_example):
    mesh = trimesh.load(tiny_example / "object.ply")
    assert mesh.is_watertight
    assert abs(mesh.bounds[0][2]) < 0.02
    transforms = json.loads((tiny_example / "transforms.json").read_text())
    centres = np.array([np.asarray(f["transform_matrix"])[:3, 3] for f in transforms["frames"]])
    elevation = np.degrees(np.arctan2(centres[:, 2] - 0.55 * mesh.bounds[1][2],
                                      np.hypot(centres[:, 0], centres[:, 1])))
    assert 18 <= elevation.min() and elevation.max() <= 37
    azimuth = np.unwrap(np.arctan2(centres[:, 1], centres[:, 0]))
    assert abs(azimuth[-1] - azimuth[0]) > np.radians(330)  # a full orbit


def test_renders_a_textured_mesh_from_shared_data(tmp_path):
    from tests.conftest import requires_shared

    duck = requires_shared("data/meshes/duck/duck.obj")
    render_example(tmp_path, ExampleSpec(frames=2, width=96, height=72, supersample=1, mesh=str(duck)))
    mesh = trimesh.load(tmp_path / "object.ply")
    assert abs(mesh.bounds[1][2] - mesh.bounds[0][2] - 1.0) < 1e-6  # scaled to one unit high
    image = cv2.imread(str(tmp_path / "images/frame_00000.png"))
    mask = cv2.imread(str(tmp_path / "masks/frame_00000.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert mask.mean() > 0.02
    duck_colour = image[mask].mean(axis=0)  # BGR: the duck texture is yellow
    assert duck_colour[2] > 1.3 * duck_colour[0] and duck_colour[1] > 1.3 * duck_colour[0]
