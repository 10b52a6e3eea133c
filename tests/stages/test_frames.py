from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from capture2mesh.cli import app
from tests.conftest import requires_shared
from tests.helpers import example_images, folder_from, hdr_video_from, video_from

runner = CliRunner()


def run_frames(source, work, *sets):
    args = ["run", str(source), "--work", str(work), "--until", "frames"]
    for value in sets:
        args += ["--set", value]
    return runner.invoke(app, args)


def frames_folder(work):
    folders = [p for p in (work / "frames").iterdir() if not p.name.startswith(("failed-", "."))]
    assert len(folders) == 1
    return folders[0]


def no_stage_done(work) -> bool:
    return not any(
        json.loads(m.read_text()).get("state") == "SUCCESS" for m in work.glob("*/*/manifest.json")
    )


def test_video_frames_are_spread_and_named_by_source_index(tiny_example, tmp_path):
    result = run_frames(tiny_example / "video.mp4", tmp_path / "w",
                        "frames.target_frames=8", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    record = json.loads((folder / "frames.json").read_text())
    indices = [f["source_index"] for f in record["frames"]]
    assert len(indices) == 8
    assert indices == sorted(indices) and indices[0] < 3 and indices[-1] > 20  # whole capture
    assert all((folder / f"images/frame_{i:05d}.png").exists() for i in indices)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["figures"]["source_frames"] == 24 and manifest["figures"]["kept"] == 8
    assert (folder / "contact_sheet.jpg").stat().st_size > 0


def test_blurred_and_repeated_frames_are_rejected(tiny_example, tmp_path):
    images = example_images(tiny_example)
    capture = []
    for i, image in enumerate(images[:12]):
        capture.append(cv2.GaussianBlur(image, (0, 0), 3) if i % 4 == 1 else image)
        if i % 4 == 2:
            capture.append(image.copy())  # the camera stood still for a frame
    source = folder_from(tmp_path / "imgs", capture)
    result = run_frames(source, tmp_path / "w", "frames.target_frames=100", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    figures = json.loads((frames_folder(tmp_path / "w") / "manifest.json").read_text())["figures"]
    assert figures["rejected"]["blurred"] == 3
    assert figures["rejected"]["duplicate"] == 3
    assert figures["kept"] == 15 - 6


@pytest.mark.parametrize("case", ["empty", "text", "black", "one_second", "uniform", "two_images", "mixed_sizes",
                                  "raw_only", "photos_in_folders"])
def test_bad_input_is_a_clear_error_and_caches_nothing(tiny_example, tmp_path, case):
    images = example_images(tiny_example)
    expected = {"empty": "empty", "text": "Cannot read", "black": "underexposed",
                "two_images": "holds 2 images; at least 20 are needed", "mixed_sizes": "mixed sizes",
                "one_second": "only 1.0 s long", "uniform": "blurred or featureless",
                "raw_only": "holds no images it can read (it holds 3 × .cr2)",
                "photos_in_folders": "its photos are in 2 folders inside it: 100APPLE, 101APPLE"}[case]
    if case == "empty":
        source = tmp_path / "empty.mp4"
        source.write_bytes(b"")
    elif case == "text":
        source = tmp_path / "notes.mp4"
        source.write_text("this is not a video\n" * 50)
    elif case == "black":
        source = video_from(tmp_path / "black.mp4", [np.zeros_like(images[0])] * 30)
    elif case == "one_second":
        source = video_from(tmp_path / "short.mp4", images[:10], fps=10)
    elif case == "uniform":
        source = video_from(tmp_path / "grey.mp4", [np.full_like(images[0], 128)] * 30)
    elif case == "two_images":
        source = folder_from(tmp_path / "two", images[:2])
    elif case == "raw_only":  # camera RAW files, which are not read
        source = tmp_path / "raw"
        source.mkdir()
        for i in range(3):
            (source / f"IMG_{i}.CR2").write_bytes(b"II*\x00CR" + bytes(64))
    elif case == "photos_in_folders":  # a phone's DCIM folder, given instead of one capture's folder
        source = tmp_path / "DCIM"
        folder_from(source / "100APPLE", images[:3])
        folder_from(source / "101APPLE", images[3:6])
    else:
        source = folder_from(tmp_path / "mixed", [images[0], cv2.resize(images[1], (80, 60)), images[2]])
    result = run_frames(source, tmp_path / "w", *(["frames.min_frames=2"] if case == "mixed_sizes" else []))
    assert result.exit_code == 2, result.output
    assert expected in " ".join(result.output.split())
    assert "Traceback" not in result.output
    assert no_stage_done(tmp_path / "w")


def test_portrait_hevc_with_rotation_flag_comes_out_upright(tiny_example, tmp_path):
    import subprocess

    import imageio_ffmpeg

    landscape = tmp_path / "landscape.mov"
    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", "-framerate", "5", "-i",
                    str(tiny_example / "images" / "frame_%05d.png"), "-c:v", "libx265",
                    "-x265-params", "log-level=error", "-pix_fmt", "yuv420p", "-tag:v", "hvc1",
                    str(landscape)], check=True)
    portrait = tmp_path / "portrait.mov"  # as a phone held upright writes it: a rotation flag
    subprocess.run([ffmpeg, "-y", "-loglevel", "error", "-display_rotation", "90", "-i",
                    str(landscape), "-c", "copy", str(portrait)], check=True)
    result = run_frames(portrait, tmp_path / "w", "frames.target_frames=8", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    image = cv2.imread(str(next((folder / "images").iterdir())))
    assert image.shape[:2] == (160, 120)  # upright: taller than wide
    source = cv2.imread(str(tiny_example / "images" / "frame_00000.png"))
    first = cv2.imread(str(folder / "images" / "frame_00000.png"))
    turned = cv2.rotate(source, cv2.ROTATE_90_COUNTERCLOCKWISE)
    assert np.abs(first.astype(float) - turned).mean() < 12  # turned the way the flag says


def test_heic_photos_are_read_upright_and_a_truncated_one_is_rejected_as_corrupt(tiny_example, tmp_path):
    import pillow_heif
    from PIL import Image

    source = tmp_path / "iphone"
    source.mkdir()
    images = example_images(tiny_example)[:6]
    for i, image in enumerate(images):  # as an iPhone held upright saves them: a quarter turn (irot) to apply
        heif = pillow_heif.from_pillow(Image.fromarray(image[:, :, ::-1]))
        exif = Image.Exif()
        exif[0x0112] = 6  # orientation: turn 90° clockwise to view; written as the HEIF's rotation
        heif.info["exif"] = exif.tobytes()
        heif.save(source / f"IMG_{i:04d}.HEIC", quality=95)
    whole = (source / "IMG_0005.HEIC").read_bytes()
    (source / "IMG_0005.HEIC").write_bytes(whole[: len(whole) // 2])
    result = run_frames(source, tmp_path / "w", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    figures = json.loads((folder / "manifest.json").read_text())["figures"]
    assert figures["kept"] == 5 and figures["corrupt"] == 1 and figures["size"] == [120, 160]
    for i in range(5):
        read = cv2.imread(str(folder / "images" / f"IMG_{i:04d}.png")).astype(float)
        assert np.abs(read - cv2.rotate(images[i], cv2.ROTATE_90_CLOCKWISE)).mean() < 4  # upright, as shot


def test_a_truncated_or_unreadable_image_is_rejected_as_corrupt_and_named(tiny_example, tmp_path):
    source = folder_from(tmp_path / "imgs", example_images(tiny_example)[:12], suffix=".jpg")
    whole = (source / "img_004.jpg").read_bytes()
    (source / "img_004.jpg").write_bytes(whole[: len(whole) * 2 // 5])  # a copy cut short: bottom 60 % lost
    (source / "img_007.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    result = run_frames(source, tmp_path / "w", "frames.target_frames=100", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["figures"]["corrupt"] == 2 and manifest["figures"]["rejected"]["corrupt"] == 2
    assert manifest["figures"]["kept"] == 10
    assert any("corrupt" in w and "img_004.jpg" in w for w in manifest["warnings"])
    record = json.loads((folder / "frames.json").read_text())
    assert {"file": "img_004.jpg", "reason": "corrupt"} in record["rejected"]
    assert not (folder / "images" / "img_004.png").exists()


def test_an_image_folder_keeps_every_usable_photo_and_crops_slightly_different_sizes(tiny_example, tmp_path):
    images = example_images(tiny_example)[:14]
    images = [image[: 120 - (i % 3), : 160 - (i % 2)] for i, image in enumerate(images)]  # crops of one video
    source = folder_from(tmp_path / "imgs", images)
    result = run_frames(source, tmp_path / "w", "frames.target_frames=6", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    figures = json.loads((folder / "manifest.json").read_text())["figures"]
    assert figures["kept"] == 14 and figures["rejected"]["not_chosen"] == 0  # target_frames is for videos
    assert figures["cropped_to"] == [159, 118] and figures["size"] == [159, 118]
    assert "centre-cropped to 159×118" in " ".join(result.output.split())


def test_a_bright_object_on_black_is_not_taken_for_a_badly_exposed_frame(tiny_example, tmp_path):
    images = []
    for image in example_images(tiny_example)[:8]:
        dark = np.zeros_like(image)
        dark[30:90, 50:110] = image[30:90, 50:110]  # the object lit, the rest of the frame black
        images.append(dark)
    source = folder_from(tmp_path / "imgs", images)
    result = run_frames(source, tmp_path / "w", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    figures = json.loads((frames_folder(tmp_path / "w") / "manifest.json").read_text())["figures"]
    assert figures["rejected"]["underexposed"] == figures["rejected"]["overexposed"] == 0


def _frames_figures(work) -> dict:
    return json.loads((frames_folder(work) / "manifest.json").read_text())["figures"]


def test_a_ten_frame_phone_capture_is_refused_with_the_count_it_needs(tmp_path):
    images = requires_shared("data/real/co3d/chair/images")
    result = run_frames(images, tmp_path / "w")
    assert result.exit_code == 2
    assert "holds 10 images" in result.output and "at least 20" in result.output
    assert "Traceback" not in result.output and no_stage_done(tmp_path / "w")


def test_a_bright_object_on_black_keeps_every_photo(tmp_path):
    """The temple: a plaster model lit on a black cloth; exposure is judged on the object's pixels."""
    images = requires_shared("data/real/temple_ring/images")
    result = run_frames(images, tmp_path / "w")
    assert result.exit_code == 0, result.output
    figures = _frames_figures(tmp_path / "w")
    assert figures["kept"] == figures["source_frames"] == 47
    assert figures["rejected"]["overexposed"] == figures["rejected"]["underexposed"] == 0


def test_a_real_phone_video_gives_its_frames(tmp_path):
    video = requires_shared("data/real/apple_video/apple.mp4")
    result = run_frames(video, tmp_path / "w")
    assert result.exit_code == 0, result.output
    figures = _frames_figures(tmp_path / "w")
    assert figures["source_kind"] == "video" and figures["kept"] >= 45
    assert figures["size"][0] > figures["size"][1]  # landscape, as filmed


def test_an_hlg_phone_video_is_mapped_to_the_srgb_colours_it_was_filmed_in(tiny_example, tmp_path):
    """An iPhone films HDR (HEVC, 10 bits, HLG), held upright: OpenCV alone reads it dark and dull."""
    import subprocess

    import imageio_ffmpeg

    images = [cv2.rotate(image, cv2.ROTATE_90_COUNTERCLOCKWISE) for image in example_images(tiny_example)]
    landscape = hdr_video_from(tmp_path / "landscape.mov", [cv2.rotate(image, cv2.ROTATE_90_CLOCKWISE)
                                                           for image in images], "HLG", fps=5)
    video = tmp_path / "iphone.mov"  # the pixels stored landscape, with the rotation flag a phone writes
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-display_rotation", "90", "-i",
                    str(landscape), "-c", "copy", str(video)], check=True)
    result = run_frames(video, tmp_path / "w", "frames.target_frames=8", "frames.min_frames=4")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")

    def colour_error(image, source):  # blurred: the codec's noise averages out, a shift of colour stays
        return np.abs(cv2.GaussianBlur(image.astype(np.float32), (0, 0), 3)
                      - cv2.GaussianBlur(source.astype(np.float32), (0, 0), 3)).mean()

    frames = json.loads((folder / "frames.json").read_text())["frames"]
    errors = [colour_error(cv2.imread(str(folder / frame["file"])), images[frame["source_index"]]) for frame in frames]
    as_sdr = colour_error(cv2.VideoCapture(str(video)).read()[1], images[0])  # levels off (0–255)
    assert max(errors) < 2.5 and as_sdr > 2 * max(errors), (errors, as_sdr)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["figures"]["hdr"].startswith("HLG")


def test_photos_held_the_other_way_are_turned_to_match_the_rest(tiny_example, tmp_path):
    images = example_images(tiny_example)  # landscape, 160×120
    turns = {3: cv2.ROTATE_90_COUNTERCLOCKWISE, 9: cv2.ROTATE_90_COUNTERCLOCKWISE,  # the phone held upright for
             15: cv2.ROTATE_90_CLOCKWISE, 21: cv2.ROTATE_90_CLOCKWISE}  # these: portrait photos, either way round
    photos = [cv2.rotate(image, turns[i]) if i in turns else image for i, image in enumerate(images)]
    source = folder_from(tmp_path / "mixed", photos)
    result = run_frames(source, tmp_path / "w")
    assert result.exit_code == 0, result.output
    folder = frames_folder(tmp_path / "w")
    frames = json.loads((folder / "frames.json").read_text())["frames"]
    assert len(frames) == len(images)
    assert {frame["source_index"] for frame in frames if frame.get("turned")} == set(turns)
    for frame in frames:  # all one size; a turned photo is what was filmed, rolled by a half turn at most
        kept = cv2.imread(str(folder / frame["file"]))
        filmed = images[frame["source_index"]]
        rolled = turns.get(frame["source_index"]) == cv2.ROTATE_90_CLOCKWISE
        assert np.array_equal(kept, cv2.rotate(filmed, cv2.ROTATE_180) if rolled else filmed)


def test_photos_taken_at_two_zooms_are_named_before_posing(tiny_example, tmp_path):
    from PIL import Image

    source = tmp_path / "zooms"
    source.mkdir()
    for i, image in enumerate(example_images(tiny_example)):
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0x920A] = 6.9 if i % 4 == 0 else 4.2  # FocalLength, mm: the 2× lens for every fourth
        Image.fromarray(image[:, :, ::-1]).save(source / f"IMG_{i:04d}.jpg", exif=exif, quality=95)
    result = run_frames(source, tmp_path / "w")
    assert result.exit_code == 0, result.output
    manifest = json.loads((frames_folder(tmp_path / "w") / "manifest.json").read_text())
    assert manifest["figures"]["focal_lengths_mm"] == {"4.2": 18, "6.9": 6}
    assert "2 focal lengths (18 at 4.2 mm, 6 at 6.9 mm)" in " ".join(result.output.split())
