"""The scale stage on the example's frames with their true poses (world units: metres)."""

from __future__ import annotations

import io
import logging
from pathlib import Path

import pytest
from rich.console import Console

from capture2mesh.engine import StageContext
from stages.scale import ScaleParams, ScaleStage
from tests.helpers import marker_example


@pytest.fixture(scope="module")
def marker_capture(tmp_path_factory) -> Path:
    """A stand-in for normalize's folder: images/ and transforms.json, in metres."""
    return marker_example(tmp_path_factory.mktemp("scale-example"), 24, 0.3, "apriltag36h11", 4)


def _scale(capture: Path, tmp_path: Path, size: float) -> tuple[dict, list[str]]:
    context = StageContext(stage="scale", out=tmp_path / "scale", log=logging.getLogger("test.scale"),
                           console=Console(file=io.StringIO()), upstream={"normalize": capture}, show_progress=False)
    figures = ScaleStage().run(context, ScaleParams(marker_size_m=size))
    return figures, context.warnings


def test_a_marker_of_given_size_gives_metres_per_unit(marker_capture, tmp_path):
    figures, warnings = _scale(marker_capture, tmp_path, 0.3)
    assert figures["source"] == "marker" and warnings == []
    assert figures["metres_per_unit"] == pytest.approx(1.0, rel=0.01)
    assert (figures["marker"]["pattern"], figures["marker"]["id"]) == ("apriltag36h11", 4)
    assert (tmp_path / "scale" / "scale.json").is_file()


def test_a_marker_without_its_size_is_named_with_the_flag_to_give(marker_capture, tmp_path):
    figures, warnings = _scale(marker_capture, tmp_path, 0.0)
    assert figures["source"] == "none" and figures["metres_per_unit"] is None
    assert len(warnings) == 1 and "apriltag36h11 marker (id 4)" in warnings[0] and "--marker-size" in warnings[0]


def test_a_size_without_a_marker_in_view_says_so(tiny_example, tmp_path):
    figures, warnings = _scale(tiny_example, tmp_path, 0.1)
    assert figures["source"] == "none" and len(warnings) == 1 and "No usable marker" in warnings[0]
