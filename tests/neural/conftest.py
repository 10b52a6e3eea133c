from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def unit_capture(tiny_example, tmp_path_factory) -> Path:
    """The tiny example in the normalize stage's layout: cameras moved into a unit-sphere frame."""
    folder = tmp_path_factory.mktemp("unit")
    truth = json.loads((tiny_example / "transforms.json").read_text())
    frames = []
    for frame in truth["frames"]:
        matrix = np.asarray(frame["transform_matrix"])
        matrix[:3, 3] = (matrix[:3, 3] - [0, 0, 0.55]) / 1.4  # object centre at the origin, radius ~1
        frames.append({"file_path": frame["file_path"], "transform_matrix": matrix.tolist()})
    (folder / "images").mkdir()
    for name in os.listdir(tiny_example / "images"):
        (folder / "images" / name).symlink_to(tiny_example / "images" / name)
    keys = ("w", "h", "fl_x", "fl_y", "cx", "cy")
    (folder / "transforms.json").write_text(json.dumps({**{k: truth[k] for k in keys}, "frames": frames}))
    return folder
