"""The export's real size: marker first, then a measured dimension, else a default that says so."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from capture2mesh.mesh.size import dimensions, real_size


def _box(extents=(0.4, 0.1, 0.2), turned_deg=30.0) -> np.ndarray:
    box = trimesh.creation.box(extents)
    box.apply_transform(trimesh.transformations.rotation_matrix(np.radians(turned_deg), [0, 0, 1]))
    return np.asarray(box.vertices)


def test_width_and_depth_are_the_footprint_sides_whatever_its_turn():
    sizes = dimensions(_box())
    assert sizes == pytest.approx({"height": 0.2, "width": 0.4, "depth": 0.1}, rel=1e-4)


def test_a_measured_dimension_scales_the_export():
    assert real_size(_box(), None, {"height": 0.5}, 0.3).metres_per_unit == pytest.approx(2.5)
    size = real_size(_box(), None, {"height": 0, "depth": 0.05}, 0.3)
    assert size.source == "depth" and size.metres_per_unit == pytest.approx(0.5) and size.note is None


def test_the_marker_wins_and_a_disagreeing_measurement_is_said():
    size = real_size(_box(), 2.0, {"height": 0.4}, 0.3)
    assert (size.source, size.metres_per_unit, size.note) == ("marker", 2.0, None)
    size = real_size(_box(), 2.0, {"height": 0.5}, 0.3)
    assert size.source == "marker" and "0.400 m, not the 0.500 m given" in size.note


def test_without_a_size_the_default_is_used_and_said():
    size = real_size(_box(), None, {"height": 0.0}, 0.3)
    assert size.source == "default" and not size.known
    assert size.metres_per_unit == pytest.approx(0.75)  # the longest side, 0.4, becomes 0.3 m
    assert "size unknown" in size.note and "--height" in size.note and "capture2mesh marker" in size.note
