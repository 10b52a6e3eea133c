import numpy as np
import pytest

from capture2mesh.capture.coverage import camera_coverage, plot_coverage


def ring(count: int, elevation_deg: float, start_deg: float = 0.0, span_deg: float = 360.0) -> np.ndarray:
    azimuth = np.radians(start_deg + span_deg * np.arange(count) / count)
    elevation = np.radians(elevation_deg)
    return 3.0 * np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                  np.full(count, np.sin(elevation))])


def test_a_full_ring_looking_down_covers_every_side_and_the_top():
    coverage = camera_coverage(ring(40, 30.0))
    assert coverage.azimuth_seen_percent == 100 and coverage.largest_gap_deg == pytest.approx(9.0)
    assert coverage.elevation_max_deg == pytest.approx(30.0) and coverage.warnings() == []


def test_the_view_spacing_is_the_angle_to_the_nearest_camera():
    assert camera_coverage(ring(40, 0.0)).view_spacing_deg == pytest.approx(9.0)
    assert camera_coverage(ring(20, 0.0)).view_spacing_deg == pytest.approx(18.0)
    two_rings = np.concatenate([ring(20, 0.0), ring(20, 0.0, start_deg=9.0)])  # the second ring between the first's
    assert camera_coverage(two_rings).view_spacing_deg == pytest.approx(9.0)
    assert camera_coverage(ring(40, 60.0)).view_spacing_deg < 5  # near the pole a ring's cameras are closer


def test_a_half_orbit_names_the_unseen_arc_behind_the_first_view():
    coverage = camera_coverage(ring(20, 25.0, start_deg=-90.0, span_deg=180.0))  # the front half only
    assert 50 < coverage.azimuth_seen_percent < 60  # 171° between the end cameras, 15° beyond each
    (warning,) = coverage.warnings()
    assert "arc of the object's sides" in warning and "walk the whole way round" in warning
    assert 170 < coverage.largest_gap_deg < 200
    assert abs(coverage.gap_from_first_view_deg - 270.0) < 10  # the first view at −90°, the gap centred at 180°


def test_a_ring_at_the_objects_height_says_the_top_is_unseen():
    warnings = camera_coverage(ring(30, 2.0)).warnings()
    assert len(warnings) == 1 and "the top is unseen" in warnings[0] and "higher ring" in warnings[0]


def test_the_picture_is_written(tmp_path):
    plot_coverage(tmp_path / "coverage.png", camera_coverage(ring(12, 20.0)))
    assert (tmp_path / "coverage.png").stat().st_size > 5_000
