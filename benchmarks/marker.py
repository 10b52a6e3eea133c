"""How true the marker's triangulated side is, per corner refinement of OpenCV's detector, with the
corners found in the sRGB-encoded frames or in linear light (as capture/marker.py finds them), on the
example rendered with a 0.37 m aruco5x5 marker at two resolutions and ground-truth poses.

    python benchmarks/marker.py

Writes benchmarks/results/<date>-<host>-marker-<commit>.md.
"""

from __future__ import annotations

import json
import socket
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import RESULTS, _commit, machine

from capture2mesh.cameras import projections
from capture2mesh.capture import marker
from capture2mesh.synthetic.render import ExampleSpec, render_example

SIDE = 0.37
METHODS = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
           "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}


def side_error(capture: Path, method: int, linear: bool) -> tuple[float, float, int]:
    transforms = json.loads((capture / "transforms.json").read_text())
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = method
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(marker.PATTERNS["aruco5x5"]), parameters)
    sighting = marker.Sighting("aruco5x5", 11)
    for index, frame in enumerate(transforms["frames"]):
        grey = cv2.imread(str(capture / frame["file_path"]), cv2.IMREAD_GRAYSCALE)
        corners, ids, _ = detector.detectMarkers(cv2.LUT(grey, marker.SRGB_TO_LINEAR) if linear else grey)
        for found, marker_id in zip(corners, [] if ids is None else ids.ravel()):
            if marker_id == 11:
                sighting.corners[index] = found.reshape(4, 2).astype(float)
    fit = marker.fit(sighting, projections(transforms))
    return 100 * (fit.side_unit / SIDE - 1), fit.residual_px, len(fit.frames)


def main() -> None:
    commit, rows = _commit(), []
    with tempfile.TemporaryDirectory() as scratch:
        for width, height in ((320, 240), (640, 480)):
            capture = Path(scratch) / f"{width}"
            render_example(capture, ExampleSpec(frames=30, width=width, height=height, marker_size=SIDE,
                                                marker_pattern="aruco5x5", marker_id=11))
            for name, method in METHODS.items():
                for linear in (False, True):
                    error, residual, frames = side_error(capture, method, linear)
                    rows.append(f"| {width}×{height} | {name} | {'linear' if linear else 'sRGB'} | {error:+.2f} % | "
                                f"{residual:.3f} px | {frames} |")
    date = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    lines = [f"# Marker side from triangulated corners, per corner refinement, {date}", "",
             f"- machine: {machine()}", f"- commit: {commit}", f"- command: `python {' '.join(sys.argv)}`",
             f"- the example, 30 frames, supersample 2, a {SIDE} m aruco5x5 marker, ground-truth poses", "",
             "| frames | refinement | levels | side error | residual | views |", "|---|---|---|---|---|---|", *rows]
    path = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-marker-{commit}.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
