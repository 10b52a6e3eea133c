"""The pipeline on real-sized captures: the bundled example and the shared watch photos (slow)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import trimesh
from typer.testing import CliRunner

from capture2mesh.capture.alignment import pose_errors
from capture2mesh.cli import app
from capture2mesh.mesh.size import dimensions
from capture2mesh.mesh.usdz import validation_errors
from tests.clients.browser import ARTIFACTS, CHROMIUM, images_loaded
from tests.conftest import requires_shared

runner = CliRunner()
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def default_example(tmp_path_factory) -> Path:
    example = tmp_path_factory.mktemp("e2e") / "example"
    assert runner.invoke(app, ["example", str(example)]).exit_code == 0
    return example


def run_to_normalize(source: Path, work: Path) -> dict:
    result = runner.invoke(app, ["run", str(source), "--work", str(work), "--until", "normalize"])
    assert result.exit_code == 0, result.output
    status = json.loads(runner.invoke(app, ["status", "--work", str(work), "--json"]).output)
    return {row["stage"]: row for row in status["stages"]}


def test_example_capture_is_posed_exactly_repeatably_and_normalized_around_the_object(default_example, tmp_path):
    stages = run_to_normalize(default_example / "video.mp4", tmp_path / "work")
    poses = stages["poses"]["figures"]
    assert poses["registered"] == poses["total"] == stages["frames"]["figures"]["kept"] >= 55

    model = pycolmap.Reconstruction(Path(stages["poses"]["folder"]) / "sparse" / "0")  # where 3DGS looks
    assert model.num_reg_images() == poses["registered"]
    transforms = json.loads((Path(stages["normalize"]["folder"]) / "transforms.json").read_text())
    assert transforms["fl_x"] == transforms["frames"][0]["fl_x"]  # shared intrinsics on top too (one camera)
    errors = pose_errors(default_example / "transforms.json",
                         Path(stages["normalize"]["folder"]) / "transforms.json")
    assert errors["frames"] == poses["registered"]
    assert errors["centre_error_max_pct_of_orbit"] < 0.5
    assert errors["rotation_error_max_deg"] < 0.3
    scale = errors["scale"]
    rotation, translation = np.asarray(errors["rotation"]), np.asarray(errors["translation"])

    gt_object = trimesh.load(default_example / "object.ply").vertices
    in_unit = (gt_object - translation) @ rotation / scale
    assert np.linalg.norm(in_unit, axis=1).max() < 1.0
    assert np.ptp(in_unit, axis=0).max() / 2 >= 0.35

    second = runner.invoke(app, ["run", str(default_example / "video.mp4"), "--work", str(tmp_path / "work"),
                                 "--until", "normalize"])
    assert second.exit_code == 0 and second.output.count("cached") == 3

    # COLMAP again, on one thread instead of all: the very same poses, so nothing after it re-runs.
    posed = Path(stages["poses"]["folder"])
    before = {name: (posed / name).read_bytes() for name in ("poses.json", "points.npz")}
    again = runner.invoke(app, ["run", str(default_example / "video.mp4"), "--work", str(tmp_path / "work"),
                                "--until", "normalize", "--force", "poses", "--set", "poses.threads=1"])
    assert again.exit_code == 0, again.output
    assert {name: (posed / name).read_bytes() for name in before} == before
    assert again.output.count("cached") == 2  # frames and normalize


def test_example_capture_becomes_a_glb(default_example, tmp_path):
    """The whole pipeline, as `make run` runs it, with a shortened training."""
    out = tmp_path / "toy.glb"
    result = runner.invoke(app, ["run", str(default_example / "video.mp4"), "--work", str(tmp_path / "work"),
                                 "--out", str(out), "--formats", "glb,usdz", "--set", "train.steps=200"])
    assert result.exit_code == 0, result.output
    assert "Size unknown: exported with its longest side 0.30 m" in " ".join(result.output.split())
    scene = trimesh.load(out)
    mesh = next(iter(scene.geometry.values()))
    assert 1000 < len(mesh.faces) <= 25_000 * 1.05  # the preview detail budget
    z_up = mesh.vertices[:, [0, 2, 1]]
    assert max(dimensions(z_up).values()) == pytest.approx(0.3, rel=1e-3)  # the default size, in metres
    assert abs(mesh.bounds[0][1]) < 1e-6  # +Y up, standing on y = 0
    assert mesh.visual.kind == "texture"
    albedo = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
    covered = albedo.reshape(-1, 3)[albedo.reshape(-1, 3).sum(axis=1) > 0]
    assert len(covered) > 0.3 * albedo.shape[0] * albedo.shape[1] and covered.std(axis=0).max() > 5
    assert validation_errors(tmp_path / "toy.usdz") == []
    held_out = runner.invoke(app, ["psnr", "--work", str(tmp_path / "work"), "--masks",
                                   str(default_example / "masks"), "--max-side", "80", "--json"])
    assert held_out.exit_code == 0, held_out.output
    scores = json.loads(held_out.output)
    assert scores["held_out_views"] == scores["masked_views"] >= 5
    assert 15 < scores["psnr"] < 60 and 10 < scores["psnr_masked"] < 60 and scores["psnr"] != scores["psnr_masked"]
    report = tmp_path / "work" / "report.html"
    assert "report:" in result.output and report.is_file()
    page = report.read_text()
    assert "as exported, 30°" in page and "normals, 300°" in page and "/model.glb</td>" in page
    assert "psnr_holdout=" in page and not re.search(r"=\d+\.\d{4,}", page)  # figures rounded for reading
    assert "bought=+" in page or "bought=-" in page  # what the last quarter of training added
    train = json.loads(next((tmp_path / "work" / "train").glob("*/manifest.json")).read_text())["figures"]
    darkest, brightest = train["exposure_gain_range"]  # the example's frames share one exposure
    assert 0.9 < darkest <= 1.0 <= brightest < 1.1 and len(train["exposure_gains"]) > 40
    assert train["psnr_holdout_exposure_matched"] > 15
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make system-deps`)")
    loaded, total = images_loaded(report, "example-report.png")
    assert loaded == total >= 11  # frames, cameras, curves, 4 × (normals, colour)
    assert (ARTIFACTS / "example-report.png").stat().st_size > 50_000


def test_the_example_with_a_marker_exports_closed_at_its_true_height(tmp_path):
    """A 0.4 m marker on the ground: the export is in metres, the object as tall as its ground truth."""
    example = tmp_path / "example"
    made = runner.invoke(app, ["example", str(example), "--frames", "48", "--marker-size", "0.4",
                               "--marker-pattern", "aruco6x6", "--marker-id", "5"])
    assert made.exit_code == 0, made.output
    out = tmp_path / "toy.glb"
    result = runner.invoke(app, ["run", str(example / "video.mp4"), "--work", str(tmp_path / "work"), "--out",
                                 str(out), "--marker-size", "0.4", "--set", "train.steps=800"])
    assert result.exit_code == 0, result.output
    status = json.loads(runner.invoke(app, ["status", "--work", str(tmp_path / "work"), "--json"]).output)
    figures = {row["stage"]: row["figures"] for row in status["stages"]}
    assert figures["scale"]["source"] == "marker" and figures["export"]["size_from"] == "marker"
    marker = figures["scale"]["marker"]
    assert (marker["pattern"], marker["id"]) == ("aruco6x6", 5) and len(marker["frames"]) >= 3
    truth = np.asarray(json.loads((example / "scene.json").read_text())["object_bounds"])
    mesh = trimesh.load(out, force="mesh")
    assert mesh.extents[1] == pytest.approx(truth[1, 2] - truth[0, 2], rel=0.02)  # +Y up, metres
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # the atlas splits vertices along its seams
    assert mesh.is_watertight and figures["cleanup"]["open_edges"] == 0
    seen, unseen = (np.array(figures["bake"][f"{name}_mean_colour"]) for name in ("seen", "unseen"))
    assert figures["bake"]["unseen_texel_percent"] > 1  # the underside, the inside of the handle
    assert np.abs(unseen - seen).max() <= 0.15 * seen.mean()  # not the pale guess of the colour network


def _watch_video(tmp_path: Path, portrait_hevc: bool) -> Path:
    import imageio_ffmpeg

    photos = requires_shared("data/watch_photos")
    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    frames = ["-framerate", "4", "-pattern_type", "glob", "-i", str(photos / "*.jpg")]
    if not portrait_hevc:
        video = tmp_path / "watch.mp4"
        subprocess.run([ffmpeg, "-y", "-loglevel", "error", *frames, "-c:v", "libx264", "-crf", "14",
                        "-pix_fmt", "yuv420p", str(video)], check=True)
        return video
    # A phone held upright stores landscape pixels and a rotation flag: do the same.
    landscape = tmp_path / "landscape.mov"
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", *frames, "-vf", "transpose=2", "-c:v", "libx265",
                    "-x265-params", "log-level=error:crf=18", "-pix_fmt", "yuv420p", "-tag:v", "hvc1",
                    str(landscape)], check=True)
    video = tmp_path / "watch_portrait.mov"
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", "-display_rotation", "-90", "-i", str(landscape),
                    "-c", "copy", str(video)], check=True)
    return video


@pytest.mark.parametrize("kind", ["image_folder", "h264_video", "portrait_hevc_mov"])
def test_real_phone_photos_are_posed(tmp_path, kind):
    if kind == "image_folder":
        source = requires_shared("data/watch_photos")
    else:
        source = _watch_video(tmp_path, portrait_hevc=kind == "portrait_hevc_mov")
    stages = run_to_normalize(source, tmp_path / "work")
    frames, poses = stages["frames"]["figures"], stages["poses"]["figures"]
    assert frames["size"][1] > frames["size"][0]  # upright portrait frames
    assert poses["registered"] >= 0.9 * poses["total"]
    assert poses["mean_reprojection_error_px"] < 1.0
    # A wall clock: no ground may be found with the clock's lower case under it (it was cut away).
    normalized = Path(stages["normalize"]["folder"])
    ground = json.loads((normalized / "normalization.json").read_text())["ground_height_unit"]
    points = np.load(normalized / "points_unit.npz")["xyz"]
    points = points[np.linalg.norm(points, axis=1) < 1]
    if ground is not None:
        assert (points[:, 2] < ground - 0.03).mean() < 0.05


@pytest.mark.slow
def test_photos_held_upright_among_landscape_ones_are_all_posed_and_keep_the_scene_upright(tmp_path):
    from capture2mesh.cameras import OPENCV_TO_OPENGL
    from capture2mesh.capture.frames import TURN
    from capture2mesh.synthetic.render import ExampleSpec
    from tests.helpers import example_photos_some_upright

    assert TURN == cv2.ROTATE_90_CLOCKWISE  # the quarter below
    upright = {2, 7, 13, 19, 26}
    truth = example_photos_some_upright(tmp_path / "photos", ExampleSpec(frames=30), upright)
    result = runner.invoke(app, ["run", str(tmp_path / "photos"), "--work", str(tmp_path / "w"), "--until",
                                 "normalize"])
    assert result.exit_code == 0, result.output
    poses = json.loads(next((tmp_path / "w" / "poses").glob("*/poses.json")).read_text())
    assert len(poses["frames"]) == 30 and {int(f["file"][-7:-4]) for f in poses["frames"] if f.get("turned")} == upright
    quarter = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])  # camera axes before the turn → after it
    transforms = json.loads(next((tmp_path / "w" / "normalize").glob("*/transforms.json")).read_text())
    for frame in transforms["frames"]:
        index = int(frame["file_path"][-7:-4])
        found = (np.asarray(frame["transform_matrix"]) @ OPENCV_TO_OPENGL)[:3, :3].T @ [0, 0, 1.0]  # camera axes
        true = truth[index][:3, :3].T @ [0, 0, 1.0]
        true = quarter @ true if index in upright else true
        assert np.degrees(np.arccos(np.clip(found @ true, -1, 1))) < 3.0, index


def test_a_posed_capture_with_masks_reports_noise_without_using_the_masks(tiny_example, tmp_path):
    """transforms.json input (poses given, COLMAP skipped); its masks only grade the result."""
    result = runner.invoke(app, ["run", str(tiny_example), "--work", str(tmp_path / "work"), "--until", "cleanup",
                                 "--set", "train.steps=60", "--set", "train.rays_per_step=128",
                                 "--set", "train.image_max_side=120", "--set", "extract.resolution=48"])
    assert result.exit_code == 0, result.output
    status = json.loads(runner.invoke(app, ["status", "--work", str(tmp_path / "work"), "--json"]).output)
    cleanup = next(row for row in status["stages"] if row["stage"] == "cleanup")["figures"]
    assert cleanup["masked_views"] == 24
    assert 0 <= cleanup["noise_percent"] <= cleanup["noise_percent_raw"] <= 100
