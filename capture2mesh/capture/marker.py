"""Real scale from a printed square marker (ArUco or AprilTag, OpenCV's aruco module).

Each posed frame is searched for markers of every supported pattern; a marker seen in at least
MIN_VIEWS frames has its four corners triangulated with the poses (linear least squares, views
that reproject badly dropped once). Its side in capture units against its printed side in metres
gives metres per unit. A marker whose triangulated corners are not a square is not trusted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

PATTERNS = {
    "aruco4x4": cv2.aruco.DICT_4X4_50, "aruco5x5": cv2.aruco.DICT_5X5_100,
    "aruco6x6": cv2.aruco.DICT_6X6_250, "apriltag36h11": cv2.aruco.DICT_APRILTAG_36h11,
}
"""The patterns searched for: the printed sheet's (`capture2mesh marker`) and the common ones."""
MIN_VIEWS = 3
SQUARE_TOLERANCE = 0.05
"""The largest relative spread of the triangulated sides and diagonals that still counts as a square."""
OUTLIER_PX = 3.0
"""A view whose corners reproject farther than this (or 3× the median) is dropped before the final fit."""


@dataclass
class Sighting:
    """One marker (pattern, id) and where it was seen: frame index → 4 × 2 corner pixels."""

    pattern: str
    marker_id: int
    corners: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class MarkerFit:
    pattern: str
    marker_id: int
    frames: list[int]
    corners_unit: np.ndarray  # 4 × 3, in capture units
    side_unit: float
    residual_px: float
    square_error: float

    def figures(self, names: list[str]) -> dict:
        return {"pattern": self.pattern, "id": self.marker_id, "frames": [names[i] for i in self.frames],
                "side_unit": round(self.side_unit, 5), "residual_px": round(self.residual_px, 3),
                "square_error_percent": round(100 * self.square_error, 2)}


_SRGB = np.arange(256) / 255
SRGB_TO_LINEAR = np.round(255 * np.where(_SRGB <= 0.04045, _SRGB / 12.92,
                                         ((_SRGB + 0.055) / 1.055) ** 2.4)).astype(np.uint8)
"""sRGB level → linear-light level. Corners are found in linear light: in the sRGB-encoded image a
blurred edge's steepest gradient lies on its dark side, inside the black square, which shortens the
triangulated side (docs/decisions.md)."""


def _detectors() -> dict[str, cv2.aruco.ArucoDetector]:
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG  # the least biased here (decisions.md)
    return {name: cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(code), parameters)
            for name, code in PATTERNS.items()}


def detect(images: list[Path]) -> list[Sighting]:
    """Every marker seen, with its corners per frame (image index)."""
    detectors = _detectors()
    found: dict[tuple[str, int], Sighting] = {}
    for index, path in enumerate(images):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            continue
        grey = cv2.LUT(grey, SRGB_TO_LINEAR)
        for pattern, detector in detectors.items():
            corners, ids, _ = detector.detectMarkers(grey)
            for marker_corners, marker_id in zip(corners, [] if ids is None else ids.ravel()):
                sighting = found.setdefault((pattern, int(marker_id)), Sighting(pattern, int(marker_id)))
                sighting.corners[index] = marker_corners.reshape(4, 2).astype(np.float64)
    return sorted(found.values(), key=lambda s: -len(s.corners))


def _triangulate(projections: list[np.ndarray], pixels: list[np.ndarray]) -> np.ndarray:
    rows = []
    for P, (u, v) in zip(projections, pixels):
        rows += [u * P[2] - P[0], v * P[2] - P[1]]
    _, _, vt = np.linalg.svd(np.asarray(rows))
    point = vt[-1]
    return point[:3] / point[3]


def _reprojection_px(P: np.ndarray, point: np.ndarray, pixel: np.ndarray) -> float:
    projected = P @ np.append(point, 1.0)
    return float(np.linalg.norm(projected[:2] / projected[2] - pixel))


def _fit_corners(sighting: Sighting, projections: list[np.ndarray], views: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Corners 4 × 3 from `views`, and each view's RMS reprojection error."""
    corners = np.array([_triangulate([projections[v] for v in views], [sighting.corners[v][k] for v in views])
                        for k in range(4)])
    errors = np.array([np.sqrt(np.mean([_reprojection_px(projections[v], corners[k], sighting.corners[v][k]) ** 2
                                        for k in range(4)])) for v in views])
    return corners, errors


def fit(sighting: Sighting, projections: list[np.ndarray]) -> MarkerFit | None:
    """The marker's corners in capture units, or None if it was seen in too few frames.
    `projections`: per frame, the 3 × 4 matrix K [R | t] from capture units to pixels."""
    views = sorted(sighting.corners)
    if len(views) < MIN_VIEWS:
        return None
    corners, errors = _fit_corners(sighting, projections, views)
    kept = [v for v, e in zip(views, errors) if e <= max(OUTLIER_PX, 3 * float(np.median(errors)))]
    if MIN_VIEWS <= len(kept) < len(views):
        views = kept
        corners, errors = _fit_corners(sighting, projections, views)
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    diagonals = np.linalg.norm(corners[:2] - corners[2:], axis=1) / np.sqrt(2)
    lengths = np.concatenate([sides, diagonals])
    side = float(np.mean(sides))
    return MarkerFit(sighting.pattern, sighting.marker_id, views, corners, side,
                     float(np.sqrt(np.mean(errors ** 2))), float((lengths.max() - lengths.min()) / max(side, 1e-12)))


def marker_image(pattern: str, marker_id: int, pixels: int) -> np.ndarray:
    """The marker's black-and-white square (uint8, `pixels` wide), without its white margin."""
    dictionary = cv2.aruco.getPredefinedDictionary(PATTERNS[pattern])
    return cv2.aruco.generateImageMarker(dictionary, marker_id, pixels)


A4_MM = (210.0, 297.0)
SHEET_DPI = 300


def write_sheet(path: Path, pattern: str, marker_id: int, side_m: float) -> None:
    """An A4 PDF with the marker's black square `side_m` wide at 100 % print size, and its size and
    pattern printed under it."""
    from PIL import Image, ImageDraw, ImageFont

    dots_per_mm = SHEET_DPI / 25.4
    page = Image.new("L", tuple(round(mm * dots_per_mm) for mm in A4_MM), 255)
    side = round(side_m * 1000 * dots_per_mm)
    square = cv2.resize(marker_image(pattern, marker_id, 600), (side, side), interpolation=cv2.INTER_NEAREST)
    left, top = (page.width - side) // 2, round(25 * dots_per_mm)
    page.paste(Image.fromarray(square), (left, top))
    draw, font = ImageDraw.Draw(page), ImageFont.load_default(size=round(4 * dots_per_mm))
    lines = [f"capture2mesh marker: {pattern}, id {marker_id}, black square {side_m * 1000:.1f} mm",
             "Print at 100 % (no fit-to-page); measure the black square and pass its side in metres:",
             f"capture2mesh run video.mp4 --marker-size {side_m:g}",
             "Lay it flat beside the object, keep it uncovered and in view in several frames."]
    for number, line in enumerate(lines):
        draw.text((round(15 * dots_per_mm), top + side + round((12 + 7 * number) * dots_per_mm)), line, fill=0,
                  font=font)
    page.save(path, "PDF", resolution=SHEET_DPI)
