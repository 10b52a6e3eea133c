from __future__ import annotations

import numpy as np
import pytest

from capture2mesh.batch.discover import discover
from capture2mesh.errors import InputError


def test_finds_every_kind_of_capture_and_nothing_else(tmp_path):
    (tmp_path / "toy.mp4").write_bytes(b"x")
    (tmp_path / "mug.MOV").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("not a capture")
    (tmp_path / ".hidden.mp4").write_bytes(b"x")
    (tmp_path / "empty").mkdir()
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.jpg").write_bytes(b"x")
    (tmp_path / "toy").mkdir()  # same stem as toy.mp4
    (tmp_path / "toy" / "b.png").write_bytes(b"x")
    (tmp_path / "nerf").mkdir()
    (tmp_path / "nerf" / "transforms.json").write_text("{}")
    (tmp_path / "dtu scan 24").mkdir()
    np.savez(tmp_path / "dtu scan 24" / "cameras_sphere.npz", x=np.zeros(1))
    found = {c.name: c.kind for c in discover(tmp_path)}
    assert found == {"dtu_scan_24": "neus", "mug": "video", "nerf": "transforms", "photos": "images",
                     "toy": "images", "toy-2": "video"}  # names follow sorted paths: toy/ < toy.mp4


def test_output_folder_inside_the_input_folder_is_not_a_capture(tmp_path):
    (tmp_path / "toy.mp4").write_bytes(b"x")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "frame.png").write_bytes(b"x")
    assert [c.name for c in discover(tmp_path, skip=(tmp_path / "out",))] == ["toy"]


@pytest.mark.parametrize("make", ["missing", "empty", "file"])
def test_a_folder_without_captures_is_a_clear_error(tmp_path, make):
    target = tmp_path / "captures"
    if make == "empty":
        target.mkdir()
    elif make == "file":
        target.write_text("x")
    with pytest.raises(InputError) as caught:
        discover(target)
    assert "captures" in caught.value.paragraph()
