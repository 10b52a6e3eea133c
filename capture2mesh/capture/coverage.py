"""How the cameras cover the object: azimuth × elevation of each camera seen from the object's centre.

Measured after the poses, in the normalized frame (object at the origin, z up), so that a capture
that leaves a side or the top unseen is told before training spends minutes on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SECTOR_DEG = 30.0
"""A camera counts as seeing the sides within half this of its azimuth."""
GAP_WARN_DEG = 90.0
"""An arc of sides this wide or wider with no camera is named in a warning."""
TOP_WARN_DEG = 10.0
"""With no camera above this elevation the top is unseen."""


@dataclass
class Coverage:
    azimuth_seen_percent: float  # share of the circle around the up axis within 15° of a camera's azimuth
    largest_gap_deg: float  # the widest arc of azimuths with no camera
    gap_from_first_view_deg: float  # where that arc's middle lies, round from the first camera
    elevation_min_deg: float
    elevation_max_deg: float
    view_spacing_deg: float  # median angle, seen from the centre, from a camera to its nearest neighbour
    azimuth_deg: np.ndarray = field(repr=False)
    elevation_deg: np.ndarray = field(repr=False)

    def figures(self) -> dict:
        return {"azimuth_seen_percent": round(self.azimuth_seen_percent, 1),
                "largest_unseen_arc_deg": round(self.largest_gap_deg, 1),
                "elevation_min_deg": round(self.elevation_min_deg, 1),
                "elevation_max_deg": round(self.elevation_max_deg, 1),
                "view_spacing_deg": round(self.view_spacing_deg, 1)}

    def warnings(self) -> list[str]:
        """What a user should film again, in words; empty when the cameras go all round and see the top."""
        said = []
        if self.largest_gap_deg >= GAP_WARN_DEG:
            said.append(f"no camera saw a {self.largest_gap_deg:.0f}° arc of the object's sides (centred "
                        f"{self.gap_from_first_view_deg:.0f}° round from the first view): that side will be "
                        "guessed; walk the whole way round the object")
        if self.elevation_max_deg < TOP_WARN_DEG:
            said.append(f"the top is unseen (no camera above {self.elevation_max_deg:.0f}° of elevation): film a "
                        "higher ring, looking down at the object")
        return said


def camera_coverage(unit_centres: np.ndarray) -> Coverage:
    """Coverage of camera centres given in the unit frame (object at the origin, z up)."""
    c = np.asarray(unit_centres, dtype=np.float64)
    azimuth = np.degrees(np.arctan2(c[:, 1], c[:, 0])) % 360.0
    elevation = np.degrees(np.arcsin(np.clip(c[:, 2] / np.maximum(np.linalg.norm(c, axis=1), 1e-12), -1, 1)))
    ordered = np.sort(azimuth)
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 360.0]))  # from each camera to the next, round
    widest = int(np.argmax(gaps))
    middle = (ordered[widest] + gaps[widest] / 2) % 360.0
    return Coverage(azimuth_seen_percent=100.0 * float(np.minimum(gaps, SECTOR_DEG).sum()) / 360.0,
                    largest_gap_deg=float(gaps[widest]), gap_from_first_view_deg=float((middle - azimuth[0]) % 360.0),
                    elevation_min_deg=float(elevation.min()), elevation_max_deg=float(elevation.max()),
                    view_spacing_deg=view_spacing(c), azimuth_deg=azimuth, elevation_deg=elevation)


def view_spacing(centres: np.ndarray) -> float:
    """Median angle (degrees), seen from the origin, between a camera and its nearest neighbour."""
    if len(centres) < 2:
        return 180.0
    directions = centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)
    cosines = directions @ directions.T
    np.fill_diagonal(cosines, -1.0)
    return float(np.median(np.degrees(np.arccos(np.clip(cosines.max(axis=1), -1, 1)))))


def plot_coverage(path: Path, coverage: Coverage) -> None:
    """Azimuth × elevation of every camera, the seen sectors shaded: where the capture has no view."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, ax = plt.subplots(figsize=(8, 3.4))
    around = np.arange(0.0, 360.5, 0.5)
    apart = np.abs((around[:, None] - coverage.azimuth_deg[None, :] + 180.0) % 360.0 - 180.0).min(axis=1)
    ax.fill_between(around, -90, 90, where=apart <= SECTOR_DEG / 2, color="tab:green", alpha=0.15, lw=0,
                    label="sides seen")
    ax.plot(coverage.azimuth_deg, coverage.elevation_deg, "o", ms=4, color="tab:red", label="cameras")
    ax.plot(coverage.azimuth_deg[:1], coverage.elevation_deg[:1], "*", ms=12, color="black", label="first view")
    ax.set_xlim(0, 360)
    ax.set_ylim(-90, 90)
    ax.set_xticks(range(0, 361, 60))
    ax.set_yticks(range(-90, 91, 30))
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("azimuth around the object (°)")
    ax.set_ylabel("elevation (°)")
    ax.set_title(f"camera coverage: {coverage.azimuth_seen_percent:.0f} % of the sides, "
                 f"elevation {coverage.elevation_min_deg:.0f}° to {coverage.elevation_max_deg:.0f}°")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
