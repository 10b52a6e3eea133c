"""The exported model's real size: metres per capture unit, from the best source there is.

In order: a printed marker (the scale stage), a dimension the user measured (height, width or
depth), else a default size, said plainly: a guess is never passed off as a measurement.
Height is the upright extent; width and depth are the long and short sides of the object's
smallest upright bounding box (the footprint a tape measure finds).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DISAGREEMENT = 0.05
"""A measured dimension and the marker's size that differ by more than this are both reported."""


@dataclass(frozen=True)
class RealSize:
    metres_per_unit: float
    source: str  # "marker", "height", "width", "depth" or "default"
    note: str | None  # said to the user: the size is a default, or two sources disagree

    @property
    def known(self) -> bool:
        return self.source != "default"


def dimensions(vertices_z_up: np.ndarray) -> dict[str, float]:
    """Height (z extent), width and depth (long and short side of the smallest upright box)."""
    points = np.asarray(vertices_z_up, dtype=np.float64)
    (_, _), (a, b), _ = cv2.minAreaRect(points[:, :2].astype(np.float32))
    return {"height": float(np.ptp(points[:, 2])), "width": float(max(a, b)), "depth": float(min(a, b))}


def real_size(vertices_z_up: np.ndarray, marker_metres_per_unit: float | None, measured: dict[str, float],
              default_longest_m: float) -> RealSize:
    """`measured`: the dimensions the user gave in metres (0 or absent: not given)."""
    sizes = dimensions(vertices_z_up)
    given = [(name, metres / sizes[name]) for name, metres in measured.items() if metres and sizes[name] > 0]
    if marker_metres_per_unit:
        note = None
        for name, scale in given:
            if abs(scale / marker_metres_per_unit - 1) > DISAGREEMENT:
                note = (f"the marker makes the {name} {sizes[name] * marker_metres_per_unit:.3f} m, not the "
                        f"{measured[name]:.3f} m given; the marker's size is used")
        return RealSize(marker_metres_per_unit, "marker", note)
    if given:
        name, scale = given[0]
        return RealSize(scale, name, None)
    longest = max(sizes.values())
    return RealSize(default_longest_m / longest if longest > 0 else 1.0, "default",
                    f"size unknown: exported with its longest side {default_longest_m:.2f} m, a default. For the "
                    "real size pass --height METRES (or --width/--depth), or put a printed marker in view "
                    "(`capture2mesh marker sheet.pdf`) and pass --marker-size")
