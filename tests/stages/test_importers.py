from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from capture2mesh.cli import app
from tests.conftest import requires_shared

runner = CliRunner()


def run(source: Path, work: Path):
    result = runner.invoke(app, ["run", str(source), "--work", str(work), "--until", "normalize"])
    status = json.loads(runner.invoke(app, ["status", "--work", str(work), "--json"]).output) \
        if result.exit_code == 0 else None
    return result, ({row["stage"]: row for row in status["stages"]} if status else None)


def test_transforms_folder_skips_colmap_and_keeps_the_given_poses(tiny_example, tmp_path):
    capture = tmp_path / "capture"
    shutil.copytree(tiny_example, capture, ignore=shutil.ignore_patterns("video.mp4"))
    (capture / "images" / "frame_00005.png").unlink()  # listed, but missing
    result, stages = run(capture, tmp_path / "work")
    assert result.exit_code == 0, result.output
    assert "frame_00005.png is listed in transforms.json but missing" in " ".join(result.output.split())
    assert stages["frames"]["figures"]["skipped_missing"] == 1
    assert stages["poses"]["figures"]["poses_given_by"] == "transforms"
    poses = json.loads((Path(stages["poses"]["folder"]) / "poses.json").read_text())
    truth = json.loads((tiny_example / "transforms.json").read_text())
    by_name = {Path(f["file_path"]).name: np.asarray(f["transform_matrix"]) for f in truth["frames"]}
    assert len(poses["frames"]) == 23
    for frame in poses["frames"]:
        world_to_camera = np.vstack([frame["cam_from_world"], [0, 0, 0, 1]])
        camera_to_world = np.linalg.inv(world_to_camera) @ np.diag([1.0, -1, -1, 1])
        assert np.allclose(camera_to_world, by_name[Path(frame["file"]).name], atol=1e-9)
        assert np.isclose(frame["K"][0][0], truth["fl_x"])
    masks = list((Path(stages["frames"]["folder"]) / "masks").glob("*.png"))
    assert len(masks) == 23  # kept for evaluation


def _hull_coverage(cameras: np.lib.npyio.NpzFile, masks: list[np.ndarray], resolution: int = 80) -> list[float]:
    """Carve a voxel hull from all masks, project it back: the share of each mask it covers."""
    axis = np.linspace(-1, 1, resolution)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    points = np.column_stack([points, np.ones(len(points))])
    projections = [cameras[f"world_mat_{i}"] @ cameras[f"scale_mat_{i}"] for i in range(len(masks))]
    inside = np.ones(len(points), bool)
    pixels = []
    for P, mask in zip(projections, masks):
        uvw = points @ P[:3].T
        uv = np.round(uvw[:, :2] / uvw[:, 2:3]).astype(int)
        h, w = mask.shape
        visible = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        hit = np.ones(len(points), bool)  # out of the image counts as inside
        hit[visible] = mask[uv[visible, 1], uv[visible, 0]]
        inside &= hit
        pixels.append((uv, visible))
    coverage = []
    for (uv, visible), mask in zip(pixels, masks):
        drawn = np.zeros(mask.shape, np.uint8)
        chosen = inside & visible
        drawn[uv[chosen, 1], uv[chosen, 0]] = 1
        drawn = cv2.dilate(drawn, np.ones((7, 7), np.uint8))
        coverage.append(float((drawn.astype(bool) & mask).sum() / mask.sum()))
    return coverage


def test_dtu_folder_cameras_agree_with_its_masks(tmp_path):
    scan = requires_shared("data/dtu_scan24")
    result, stages = run(scan, tmp_path / "work")
    assert result.exit_code == 0, result.output
    assert stages["frames"]["figures"]["masks"] == 49
    folder = Path(stages["normalize"]["folder"])
    cameras = np.load(folder / "cameras_sphere.npz")
    mask_dir = Path(stages["frames"]["folder"]) / "masks"
    masks = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127 for p in sorted(mask_dir.glob("*.png"))]
    coverage = _hull_coverage(cameras, masks)
    assert min(coverage) > 0.9, coverage

    # The check notices wrong cameras: the 3×3 part of every P transposed (a decoding mistake).
    wrong = {k: cameras[k].copy() for k in cameras.files}
    for i in range(len(masks)):
        wrong[f"world_mat_{i}"][:3, :3] = wrong[f"world_mat_{i}"][:3, :3].T
    assert min(_hull_coverage(wrong, masks)) < 0.5


@pytest.mark.parametrize("damage, message", [
    (lambda frame: frame.pop("transform_matrix"), "has no file_path or no transform_matrix"),
    (lambda frame: frame.update(transform_matrix=[[1, 0], [0, 1]]), "not an invertible 4×4"),
    (lambda frame: frame.update(transform_matrix="identity"), "not an invertible 4×4"),
])
def test_a_bad_frame_in_transforms_json_is_named_with_exit_2(tiny_example, tmp_path, damage, message):
    capture = tmp_path / "capture"
    shutil.copytree(tiny_example, capture, ignore=shutil.ignore_patterns("video.mp4"))
    data = json.loads((capture / "transforms.json").read_text())
    damage(data["frames"][3])
    (capture / "transforms.json").write_text(json.dumps(data))
    result, _ = run(capture, tmp_path / "work")
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert "Frame 3 of" in text and message in text and "Traceback" not in text
