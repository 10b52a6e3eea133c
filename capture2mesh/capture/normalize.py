"""Object-centric normalization without masks: where the object is, which way is up, how big.

1. Centre: the point closest to all cameras' optical axes (the object the photographer orbits).
2. Up: the normal of the plane the camera centres lie on (an orbit), signed to agree with the
   cameras' own mean up direction (phones are held upright); where the orbit is degenerate (a
   straight pass, a short arc), the direction square to every camera's level right axis; the mean
   camera up when its plane is more than 40° off it (an object on a wall, filmed from the front).
3. Ground: a RANSAC plane through the sparse points, within 20° of that up, below the centre,
   refined by least squares on its inliers, with few points under it beyond its own fit's noise
   (else it is part of the object — a base's top, a step, a ledge — and the support is sought
   under it), and no camera under it (else the capture has no support: filmed from below too).
   Where it is wide enough its normal becomes up: gravity for an object on a support.
   An orbit need not be level (the example's, its elevation swinging between 20° and 35°, has
   its plane 3.4–4.1° off the vertical), and a tilted up tilts the export and the ground cut.
4. Object: sparse points above the ground inside the look-at region; centre and radius from their
   robust percentiles, so the unit sphere holds the object with a margin, not the whole room.
   A small object filmed over a short arc has a few hundred points amid scatter that spans the
   whole region (a table's noise): where leaving the scattered points out (far from their
   neighbours) shrinks the extent by over a fifth, the object is sized without them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Normalization:
    centre: np.ndarray
    up: np.ndarray
    radius: float
    rotation: np.ndarray
    """World → aligned world (up becomes +z)."""
    ground_height: float | None
    """Height of the ground plane in normalized coordinates (z), if one was found."""
    object_points: int
    """Sparse points the object's centre and radius come from."""
    scattered_points: int = 0
    """Points above the ground in the look-at region left out as scattered (`clustered`, `SCATTER_SHRINK`)."""
    up_from: str = "orbit"
    """Where up came from: the ground's normal ("ground"), the orbit ("orbit"), or the capture ("given")."""
    ground_tilt_deg: float | None = None
    """Angle between the orbit's plane normal and the ground's normal, where a ground was found."""

    def world_to_unit(self) -> np.ndarray:
        """4×4: x_unit = R (x − centre) / radius."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation / self.radius
        matrix[:3, 3] = -self.rotation @ self.centre / self.radius
        return matrix


def closest_point_to_axes(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to the lines c_i + t d_i: Σ (I − d dᵀ)(x − c_i) = 0."""
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    projectors = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    lhs = projectors.sum(axis=0)
    rhs = np.einsum("nij,nj->i", projectors, centres)
    return np.linalg.lstsq(lhs, rhs, rcond=None)[0]


def photo_ups(rotations: np.ndarray, turned: np.ndarray) -> np.ndarray:
    """Each photo's up in world coordinates (rotations: cam_from_world, N × 3 × 3): camera −y
    (OpenCV's y points down), or camera +x for a photo turned a quarter clockwise before posing
    (`turned`, N bools): its top edge became its right."""
    return np.where(turned[:, None], rotations[:, 0, :], -rotations[:, 1, :])


def orbit_up(centres: np.ndarray, camera_ups: np.ndarray, camera_rights: np.ndarray | None = None) -> np.ndarray:
    """Normal of the camera centres' plane, signed by the mean camera up. Where that plane is
    ill-defined (a straight pass, a short arc), the upright-camera up: a phone is held without roll,
    so its right axis is level and up is the direction square to every camera's right (the mean
    camera up tilts with the cameras' pitch); the mean camera up where the rights do not pin it down."""
    mean_up = camera_ups.mean(axis=0)
    mean_up /= np.linalg.norm(mean_up)
    offsets = centres - centres.mean(axis=0)
    _, singular, vt = np.linalg.svd(offsets, full_matrices=False)
    if len(centres) < 4 or singular[1] < 0.2 * singular[0]:
        return _upright_up(camera_rights, mean_up) if camera_rights is not None else mean_up
    normal = vt[2] if vt[2] @ mean_up > 0 else -vt[2]
    if normal @ mean_up < np.cos(np.radians(40.0)):
        # The cameras' plane is not the ground's: e.g. an object on a wall, filmed from the front.
        return mean_up
    return normal


def _upright_up(camera_rights: np.ndarray, mean_up: np.ndarray) -> np.ndarray:
    """The unit vector most nearly square to all camera right axes, signed by `mean_up`; `mean_up`
    when the rights barely turn (their second spread under 5 % of the first) or leave it loose."""
    _, singular, vt = np.linalg.svd(camera_rights, full_matrices=False)
    if len(camera_rights) < 3 or singular[1] < 0.05 * singular[0] or singular[2] > 0.2 * singular[1]:
        return mean_up
    return vt[2] if vt[2] @ mean_up > 0 else -vt[2]


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation taking `up` to +z (Rodrigues; the identity when already aligned)."""
    up = up / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up, z)
    sine, cosine = np.linalg.norm(axis), float(up @ z)
    if sine < 1e-9:
        return np.eye(3) if cosine > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sine
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sine * cross + (1 - cosine) * cross @ cross


@dataclass
class GroundPlane:
    normal: np.ndarray
    """Unit normal in the frame of the points given, pointing up (+z side)."""
    height: float
    """normal · x on the plane (median over its inlier points)."""
    spread: float
    """Standard deviation of the inliers along the plane's narrower in-plane axis."""


def ground_plane(points: np.ndarray, tolerance: float, rng: np.random.Generator,
                 max_tilt_deg: float = 20.0, refinements: int = 2, max_below_share: float = 0.1,
                 cameras: np.ndarray | None = None) -> GroundPlane | None:
    """The support: the dominant near-horizontal plane through the points below the centre (z < 0)
    with nothing under it. A plane with more points below it than `max_below_share` of its inliers
    — over three of its own fit's noise (σ from its inliers' spread) — is a part of the object: the
    top of a base or a stand's step, a book on the table, a wall clock's ledge. Then the support is
    looked for under that plane; with none, None. No camera can
    stand under a support either (`cameras`: their centres): a capture filmed from below too (a
    skull on a stand, photographed from under its jaw) has none."""
    points = points[points[:, 2] < 0]
    searched = points
    for _ in range(4):
        plane = _dominant_plane(searched, tolerance, rng, max_tilt_deg, refinements, max_below_share)
        if plane is None:
            return None
        if cameras is not None and (cameras @ plane.normal - plane.height < -tolerance).any():
            return None  # a camera under it: neither it nor any plane under it is a support
        offsets = points @ plane.normal - plane.height
        on_plane = np.abs(offsets) < tolerance
        spread = 1.4826 * float(np.median(np.abs(offsets[on_plane] - np.median(offsets[on_plane]))))
        under = offsets < -3 * max(spread, 0.25 * tolerance)
        if under.sum() <= max_below_share * on_plane.sum():
            return plane
        searched = points[under]  # the plane is part of the object: the support lies lower
    return None


def _dominant_plane(points: np.ndarray, tolerance: float, rng: np.random.Generator, max_tilt_deg: float,
                    refinements: int, max_below_share: float) -> GroundPlane | None:
    """RANSAC on point triples for the near-horizontal plane with the most inliers and few points
    over three tolerances under it, then a least-squares plane through the inliers, re-selected and
    refitted `refinements` times (a triple's plane is tilted by its points' noise; the fit over
    hundreds of inliers is not)."""
    if len(points) < 30:
        return None
    best_inliers, best = 0, None
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    for _ in range(300):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-12 or abs(normal[2]) / norm < cos_tilt:
            continue
        normal = normal / norm if normal[2] > 0 else -normal / norm
        offsets = (points - a) @ normal
        inliers = np.abs(offsets) < tolerance
        if inliers.sum() > best_inliers and _nothing_under(offsets, inliers.sum(), tolerance, max_below_share):
            best_inliers, best = int(inliers.sum()), inliers
    if best is None or best_inliers < max(30, 0.1 * len(points)):
        return None
    inliers, normal = best, np.array([0.0, 0.0, 1.0])
    spread = 0.0
    for _ in range(refinements):
        centred = points[inliers] - points[inliers].mean(axis=0)
        _, singular, vt = np.linalg.svd(centred, full_matrices=False)
        fitted = vt[2] if vt[2][2] > 0 else -vt[2]
        if fitted[2] < cos_tilt:
            break
        normal, spread = fitted, float(singular[1] / np.sqrt(inliers.sum()))
        offset = float(np.median(points[inliers] @ normal))
        refit = np.abs(points @ normal - offset) < tolerance
        if refit.sum() < 30:
            break
        inliers = refit
    height = float(np.median(points[inliers] @ normal))
    if not _nothing_under(points @ normal - height, inliers.sum(), tolerance, max_below_share):
        return None
    return GroundPlane(normal, height, spread)


def _nothing_under(offsets: np.ndarray, on_plane: int, tolerance: float, max_share: float) -> bool:
    """Whether at most `max_share` × `on_plane` points lie over three tolerances below a plane
    (`offsets`: signed heights above it)."""
    return (offsets < -3 * tolerance).sum() <= max_share * on_plane


def normalize_scene(camera_centres: np.ndarray, viewing_directions: np.ndarray, camera_ups: np.ndarray,
                    points: np.ndarray, *, margin: float, look_at_fraction: float,
                    seed: int = 0, min_ground_spread: float = 0.05) -> Normalization:
    """Compute the world → unit-sphere similarity (see the module docstring). The ground's normal
    becomes up when its inliers spread at least `min_ground_spread` × the camera distance along
    both in-plane axes (a small patch gives a poorly defined normal)."""
    rng = np.random.default_rng(seed)
    look_at = closest_point_to_axes(camera_centres, viewing_directions)
    up = orbit_up(camera_centres, camera_ups, np.cross(viewing_directions, camera_ups))
    rotation = rotation_to_z(up)
    distance = float(np.median(np.linalg.norm(camera_centres - look_at, axis=1)))
    local = (points - look_at) @ rotation.T
    region = np.linalg.norm(local, axis=1) < look_at_fraction * distance
    plane = ground_plane(local[region], tolerance=0.01 * distance, rng=rng,
                         cameras=(camera_centres - look_at) @ rotation.T)
    ground, up_from, tilt = None, "orbit", None
    if plane is not None:
        ground, tilt = plane.height, float(np.degrees(np.arccos(np.clip(plane.normal[2], -1.0, 1.0))))
        if plane.spread >= min_ground_spread * distance:
            up_from = "ground"
            # Gravity: the support's normal, not the orbit's (an orbit need not be level).
            up = rotation.T @ plane.normal
            rotation = rotation_to_z(up)
            local = (points - look_at) @ rotation.T
    local = local[region]
    above = local[:, 2] > ground + 0.02 * distance if ground is not None else np.ones(len(local), bool)
    candidates = local[above]
    centre_local, half = _extent(candidates, ground, 0.5 * look_at_fraction * distance)
    crowded = clustered(candidates)
    centre_crowded, half_crowded = _extent(candidates[crowded], ground, half)
    scattered = 0
    if half_crowded < (1 - SCATTER_SHRINK) * half:  # the scatter, not the object, set the size
        centre_local, half, scattered = centre_crowded, half_crowded, int((~crowded).sum())
    radius = margin * half
    centre = look_at + rotation.T @ centre_local
    ground_unit = (ground - centre_local[2]) / radius if ground is not None else None
    return Normalization(centre, up, radius, rotation, ground_unit, len(candidates) - scattered, scattered,
                         up_from, tilt)


SCATTER_SHRINK = 0.2
"""The object is sized without its scattered points only where that shrinks it by more than this share:
the scatter then spans the region (a small object over a large table); elsewhere a few stray points
move the robust extent by a few percent, and the extent of all points stands."""


def _extent(points: np.ndarray, ground: float | None, fallback_half: float) -> tuple[np.ndarray, float]:
    """Centre and half-size of the object's points (robust percentiles; down to the ground where
    there is one); with under 20 points, the look-at point and `fallback_half`."""
    if len(points) < 20:
        return np.zeros(3), fallback_half
    lo, hi = np.percentile(points, 2, axis=0), np.percentile(points, 98, axis=0)
    if ground is not None:
        lo[2] = ground  # the object stands on the ground: include its foot
    centre = (lo + hi) / 2
    half = float(np.percentile(np.linalg.norm(points - centre, axis=1), 98))
    return centre, max(half, float(np.linalg.norm(hi - lo)) / 2)


def clustered(points: np.ndarray, neighbours: int = 8, spread: float = 3.0) -> np.ndarray:
    """Which points lie among others: the distance to their `neighbours`-th nearest point is at most
    `spread` × that distance's median over all points. The object's points crowd together, noise
    and stray scenery points stand alone; with too few points, all count."""
    if len(points) <= 2 * neighbours:
        return np.ones(len(points), bool)
    from scipy.spatial import cKDTree

    distance = cKDTree(points).query(points, neighbours + 1)[0][:, -1]
    return distance <= spread * float(np.median(distance))


def given_normalization(unit_from_world: np.ndarray) -> Normalization:
    """A normalization shipped with the capture (NeuS's scale_mat⁻¹: uniform scale + translation)."""
    radius = 1.0 / float(np.cbrt(np.linalg.det(unit_from_world[:3, :3])))
    centre = -radius * unit_from_world[:3, 3]
    return Normalization(centre, np.array([0.0, 0.0, 1.0]), radius, np.eye(3), None, 0, up_from="given")
