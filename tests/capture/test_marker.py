"""The printed marker: found in rendered frames, triangulated to its true side, and its sheet printable."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from capture2mesh.cameras import projections
from capture2mesh.capture.marker import (
    PATTERNS,
    detect,
    fit,
    write_sheet,
)
from tests.helpers import marker_example


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    return marker_example(tmp_path_factory.mktemp("marker-example"), 30, 0.37, "aruco5x5", 11)


def test_a_marker_in_the_frames_is_triangulated_to_its_printed_side(capture):
    transforms = json.loads((capture / "transforms.json").read_text())
    sightings = detect([capture / frame["file_path"] for frame in transforms["frames"]])
    assert [(s.pattern, s.marker_id) for s in sightings] == [("aruco5x5", 11)]  # no other pattern mistaken
    result = fit(sightings[0], projections(transforms))
    assert result is not None and len(result.frames) >= 3
    assert result.side_unit == pytest.approx(0.37, rel=0.01)  # the scene's units are metres
    assert result.residual_px < 1.0 and result.square_error < 0.02
    assert np.allclose(result.corners_unit[:, 2], 0.0, atol=0.01)  # flat on the ground


def test_a_marker_seen_in_too_few_frames_gives_no_fit(capture):
    transforms = json.loads((capture / "transforms.json").read_text())
    (sighting,) = detect([capture / frame["file_path"] for frame in transforms["frames"]])
    sighting.corners = dict(list(sighting.corners.items())[:2])
    assert fit(sighting, projections(transforms)) is None


def test_frames_without_a_marker_have_none(tiny_example):
    assert detect(sorted((tiny_example / "images").glob("*.png"))[:6]) == []


@pytest.mark.parametrize("pattern", sorted(PATTERNS))
def test_the_sheet_is_an_a4_pdf(tmp_path, pattern):
    path = tmp_path / "marker.pdf"
    write_sheet(path, pattern, 3, 0.12)
    data = path.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox \[\s*([\d. ]+)\]", data).group(1).split()]
    assert box[2:] == pytest.approx([595.3, 841.9], abs=1.0)  # A4 in points: printed at 100 %, the size holds
