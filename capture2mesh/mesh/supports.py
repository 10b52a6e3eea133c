"""The supports a capture may stand or hang on, and the mask-free choice of which one to cut.

Candidates: the ground the sparse points gave (normalize), the plane of the mesh holding the most
area with every camera on one side of it (a table, a floor, a wall: any orientation), each cut
with its raised patches and bumps or as the plane alone (a plaque or a mat on it stays), and no
support at all. Each is cut away (`cleanup.isolate_object`), then scored without masks:

- support kept: of the sparse points the raw mesh explains, off every candidate plane (those are
  the supports' own points), the share the isolated object still explains; a cut through the
  object, or a plaque taken for the wall, loses them;
- spread: the isolated surface's area-weighted mean distance from the centre of interest; a
  sheet of table or wall kept with the object spreads it.

The choice: of the candidates within `SUPPORT_TOLERANCE` points of the best support kept, the
first, unless a later one is clearly more compact and keeps as much support (`SPREAD_TIE`). Where
that leaves the support uncut, a cut that keeps `SUPPORT_ENOUGH` of the support and is far more
compact (`SPREAD_CLEAR`) is taken instead: what the cut lost is a few points at its edge, what it
removed a sheet of support. A capture without sparse points (given poses) has nothing to judge by
and takes the first plane found, cut with its raised patches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from capture2mesh.evaluation.metrics import near_surface
from capture2mesh.mesh.cleanup import IsolationStats, isolate_object, isolate_on_plane
from capture2mesh.mesh.ground import GroundPlane, find_ground_plane

SUPPORT_DISTANCE = 0.02
"""A sparse point within this distance (unit radii) of a mesh counts as explained by it; points as
close to a candidate support plane are that support's own and left out of the score."""
SUPPORT_UNDER = 0.1
"""Sparse points up to this far (unit radii) under a candidate plane are its own noise too: nothing of an
object standing on a support lies under it, and a table's points scatter under its surface. A false
support through the object still loses the object's points farther under it."""
SUPPORT_TOLERANCE = 2.0
"""Candidates keeping within this many percentage points of the best support kept are equals,
told apart by compactness (sparse points near a cut's edge come and go by about this)."""
SPREAD_TIE, SUPPORT_STEP = 0.03, 0.5
"""A candidate later in the order of preference is taken over an earlier one only when it is more
compact by this share and keeps its sparse support within this many points."""
SUPPORT_ENOUGH, SPREAD_CLEAR = 95.0, 0.1
"""A cut keeping at least this share (percent, the level cleanup warns below) of the sparse support and
more compact by this share than no cut at all is taken over no cut, however much more the uncut mesh keeps."""
SAME_PLANE_DEG, SAME_PLANE_DISTANCE = 10.0, 0.05
"""A mesh plane this close in angle and height (unit radii) to the sparse points' ground is that ground."""


@dataclass
class Support:
    name: str  # "sparse points", "mesh plane" or "none"
    plane: GroundPlane | None  # unit normal towards the cameras and height, in unit coordinates
    cut_raised: bool = True  # the raised patches and bumps of the ground go too, not the plane alone

    def figures(self) -> dict:
        if self.plane is None:
            return {}
        tilt = float(np.degrees(np.arccos(np.clip(self.plane.normal[2], -1, 1))))
        figures = {"cut": "plane and raised ground" if self.cut_raised else "plane only",
                   "normal": np.round(self.plane.normal, 3).tolist(), "height": round(float(self.plane.height), 3),
                   "tilt_from_up_deg": round(tilt, 1)}
        if self.name == "mesh plane":  # the share of the raw mesh's area on it
            figures["area_percent"] = round(100 * self.plane.area_fraction, 1)
        return figures


@dataclass
class Isolation:
    support: Support
    mesh: trimesh.Trimesh
    stats: IsolationStats
    support_kept_percent: float | None  # None: no sparse point to judge by
    spread: float  # unit radii

    def figures(self) -> dict:
        return {"support": self.support.name, **self.support.figures(),
                "sparse_support_kept_percent": self.support_kept_percent, "spread": round(self.spread, 4),
                "faces": int(len(self.mesh.faces))}


def candidate_supports(raw: trimesh.Trimesh, cameras: np.ndarray, sparse_ground: float | None) -> list[Support]:
    """The sparse points' ground (horizontal at `sparse_ground`), the mesh's own support plane
    unless it is that same ground, each cut with its raised patches and as the plane alone, and no
    support; in this order of preference."""
    planes = []
    if sparse_ground is not None:
        planes.append(("sparse points", GroundPlane(np.array([0.0, 0.0, 1.0]), sparse_ground, 0.0)))
    plane = find_ground_plane(raw, cameras)
    if plane is not None and not (planes and _same_plane(plane, planes[0][1])):
        planes.append(("mesh plane", plane))
    return [*(Support(name, plane, cut) for name, plane in planes for cut in (True, False)), Support("none", None)]


def _same_plane(a: GroundPlane, b: GroundPlane) -> bool:
    angle = np.degrees(np.arccos(np.clip(a.normal @ b.normal, -1, 1)))
    return bool(angle < SAME_PLANE_DEG and abs(a.height - b.height) < SAME_PLANE_DISTANCE)


def support_points(raw: trimesh.Trimesh, points: np.ndarray, supports: list[Support]) -> np.ndarray:
    """The sparse points (unit coordinates) that judge a cut: inside the unit sphere, explained by
    the raw mesh, and off every candidate plane (over it by `SUPPORT_DISTANCE`, under it by
    `SUPPORT_UNDER`)."""
    points = points[np.linalg.norm(points, axis=1) < 1.0]
    for support in supports:
        if support.plane is not None:
            height = points @ support.plane.normal - support.plane.height
            points = points[(height > SUPPORT_DISTANCE) | (height < -SUPPORT_UNDER)]
    return points[near_surface(raw, points, SUPPORT_DISTANCE)]


def kept_percent(mesh: trimesh.Trimesh, points: np.ndarray) -> float | None:
    """Share of `points` within `SUPPORT_DISTANCE` of `mesh`, in percent; None without points."""
    if len(points) == 0:
        return None
    return round(100.0 * float(near_surface(mesh, points, SUPPORT_DISTANCE).mean()), 1)


def spread(mesh: trimesh.Trimesh) -> float:
    """Area-weighted mean distance of the surface from the centre (0 for an empty mesh)."""
    if len(mesh.faces) == 0 or mesh.area <= 0:
        return 0.0
    return float(mesh.area_faces @ np.linalg.norm(mesh.triangles_center, axis=1) / mesh.area)


def isolate(raw: trimesh.Trimesh, support: Support, points: np.ndarray, **options) -> Isolation:
    """Cut `support` away (isolate_object's `options`) and score what is left."""
    options = {**options, "object_points": points}
    if support.plane is None:
        mesh, stats = isolate_object(raw, None, **options)
    elif support.name == "sparse points":
        mesh, stats = isolate_object(raw, support.plane.height, cut_raised_ground=support.cut_raised, **options)
    else:
        mesh, stats = isolate_on_plane(raw, support.plane, cut_raised_ground=support.cut_raised, **options)
    return Isolation(support, mesh, stats, kept_percent(mesh, points), spread(mesh))


def choose(isolations: list[Isolation]) -> tuple[Isolation, str]:
    """The candidate to keep and why (see the module docstring)."""
    judged = [iso for iso in isolations if iso.support_kept_percent is not None and len(iso.mesh.faces)]
    if not judged:
        found = [iso for iso in isolations if len(iso.mesh.faces)] or isolations
        planes = [iso for iso in found if iso.support.plane is not None and iso.support.cut_raised]
        return (planes or found)[0], "no sparse point to judge by: the first plane found, with its raised patches"
    best = max(iso.support_kept_percent for iso in judged)
    equals = [iso for iso in judged if iso.support_kept_percent >= best - SUPPORT_TOLERANCE]
    chosen, reason = equals[0], "it keeps the most sparse support"
    if len(equals) > 1:
        for later in equals[1:]:
            if later.spread < chosen.spread * (1 - SPREAD_TIE) \
                    and later.support_kept_percent >= chosen.support_kept_percent - SUPPORT_STEP:
                chosen = later
        reason = (f"of the cuts within {SUPPORT_TOLERANCE:g} points of the best sparse support, the first that no "
                  f"later one beats by {100 * SPREAD_TIE:g} % in compactness without losing sparse support")
    if chosen.support.plane is None:  # uncut: a sheet of the support may spread the mesh
        compact = [iso for iso in judged if iso.support.plane is not None
                   and iso.support_kept_percent >= SUPPORT_ENOUGH and iso.spread <= chosen.spread * (1 - SPREAD_CLEAR)]
        if compact:
            return compact[0], (f"it keeps {compact[0].support_kept_percent:g} % of the sparse support, and uncut the "
                                f"mesh spreads {100 * (chosen.spread / compact[0].spread - 1):.0f} % farther from the "
                                "centre: a sheet of the support")
    return chosen, reason
