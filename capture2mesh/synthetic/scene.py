"""The bundled example's scene: a procedural object standing on textured ground, in a backdrop.

World frame: z up, the ground is the plane z = 0, the object stands on it centred on the z axis.
The object is an analytic SDF (a body with a groove and a dimple, three thin legs, a ring handle:
concavities, thin parts and a hole) turned into a watertight mesh by marching cubes, so the ground
truth (`object.ply`) is exact. Colours are procedural and high-frequency so SIFT finds features.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
from skimage.measure import marching_cubes

ColourFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(hit points N×3, face indices N) → linear RGB N×3 in [0, 1]."""


@dataclass
class ScenePart:
    name: str
    mesh: trimesh.Trimesh
    colour: ColourFn
    shaded: bool = True


def _smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _smooth_subtract(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """a minus b."""
    return -_smooth_union(-a, b, k)


def procedural_object_sdf(p: np.ndarray) -> np.ndarray:
    """Signed distance (approximately) of the example object at points p (N×3), z up."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    body = np.linalg.norm(p - [0.0, 0.0, 0.72], axis=1) - 0.40
    groove_ring = np.hypot(np.hypot(x, y) - 0.42, z - 0.70) - 0.07  # concave band
    body = _smooth_subtract(body, groove_ring, 0.03)
    dimple = np.linalg.norm(p - [0.0, 0.0, 1.18], axis=1) - 0.16  # bowl on top
    body = _smooth_subtract(body, dimple, 0.03)
    legs = np.full(len(p), np.inf)
    for angle in (0.0, 2.0944, 4.1888):
        foot = np.array([0.30 * np.cos(angle), 0.30 * np.sin(angle)])
        radial = np.hypot(x - foot[0] * (1 - z / 0.9), y - foot[1] * (1 - z / 0.9))
        leg = np.maximum(radial - 0.045, z - 0.6)  # slanted thin leg below the body
        legs = np.minimum(legs, leg)
    handle_centre = np.array([0.0, 0.52, 0.80])
    q = p - handle_centre  # ring in the y–z plane, sticking out sideways: a hole to see through
    handle = np.hypot(np.hypot(q[:, 1], q[:, 2]) - 0.20, q[:, 0]) - 0.05
    shape = _smooth_union(_smooth_union(body, legs, 0.05), handle, 0.04)
    return np.maximum(shape, -z)  # cut flat at the ground so it stands on z = 0


def procedural_object_mesh(resolution: int = 160) -> trimesh.Trimesh:
    lo, hi = np.array([-0.75, -0.8, -0.02]), np.array([0.75, 0.8, 1.30])
    axes = [np.linspace(lo[i], hi[i], resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = procedural_object_sdf(grid).reshape((resolution,) * 3)
    spacing = (hi - lo) / (resolution - 1)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=tuple(spacing))
    mesh = trimesh.Trimesh(verts + lo, faces[:, ::-1], process=True)
    mesh.fix_normals()
    return mesh


class NoiseTexture:
    """A 3D procedural pattern: sums of random plane waves, sharpened into colour blotches."""

    def __init__(self, rng: np.random.Generator, palette: np.ndarray, scale: float, waves: int = 24):
        directions = rng.normal(size=(3, waves, 3))
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        frequencies = scale * rng.uniform(0.5, 2.0, size=(3, waves, 1))
        # float32 halves the cost of the sines, most of the example's rendering time
        self.waves = (directions * frequencies).reshape(-1, 3).T.astype(np.float32)  # 3 × (3·waves)
        self.phases = rng.uniform(0, 2 * np.pi, size=3 * waves).astype(np.float32)
        self.count = waves
        self.palette = np.asarray(palette, dtype=np.float64)

    def __call__(self, points: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
        waves = np.sin(points.astype(np.float32) @ self.waves + self.phases)
        fields = [waves[:, i * self.count:(i + 1) * self.count].mean(axis=1, dtype=np.float64) for i in range(3)]
        a, b, c = (np.tanh(6.0 * f) * 0.5 + 0.5 for f in fields)  # sharp blotch edges
        p0, p1, p2, p3 = self.palette
        colour = (p0 * (1 - a)[:, None] + p1 * a[:, None]) * (1 - b)[:, None] + p2 * b[:, None]
        colour = colour * (1 - 0.5 * c)[:, None] + p3 * (0.5 * c)[:, None]
        return np.clip(colour, 0.0, 1.0)


class UvTexture:
    """Colour from a mesh's UV map and texture image (bilinear lookup)."""

    def __init__(self, mesh: trimesh.Trimesh):
        visual = mesh.visual
        image = np.asarray(visual.material.image.convert("RGB"), dtype=np.float64) / 255.0
        self.image = image ** 2.2  # sRGB → linear (approximately) for shading
        self.uv = np.asarray(visual.uv, dtype=np.float64)
        self.mesh = mesh

    def __call__(self, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
        triangles = self.mesh.triangles[faces]
        bary = trimesh.triangles.points_to_barycentric(triangles, points)
        uv = np.einsum("nk,nkj->nj", bary, self.uv[self.mesh.faces[faces]])
        height, width = self.image.shape[:2]
        u = np.mod(uv[:, 0], 1.0) * (width - 1)
        v = (1.0 - np.mod(uv[:, 1], 1.0)) * (height - 1)
        u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
        u1, v1 = np.minimum(u0 + 1, width - 1), np.minimum(v0 + 1, height - 1)
        fu, fv = (u - u0)[:, None], (v - v0)[:, None]
        top = self.image[v0, u0] * (1 - fu) + self.image[v0, u1] * fu
        bottom = self.image[v1, u0] * (1 - fu) + self.image[v1, u1] * fu
        return top * (1 - fv) + bottom * fv


class MarkerOnGround:
    """A printed square marker lying flat on the ground (centre (x, y), side in scene units, a white
    margin of one marker cell around it), over another colour function elsewhere."""

    def __init__(self, image: np.ndarray, centre: tuple[float, float], side: float, elsewhere: ColourFn):
        self.cells = image.astype(np.float64) / 255.0  # row 0 at the marker's +y edge, as seen from above
        self.centre, self.side, self.elsewhere = np.asarray(centre, np.float64), side, elsewhere
        self.margin = side / 6  # a 4×4 pattern is 6 cells with its border: one more cell of white

    def __call__(self, points: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
        colour = self.elsewhere(points, faces)
        local = points[:, :2] - self.centre + self.side / 2  # 0 … side over the black square
        paper = np.all((local >= -self.margin) & (local <= self.side + self.margin), axis=1)
        square = paper & np.all((local >= 0) & (local < self.side), axis=1)
        colour[paper] = 0.85
        n = len(self.cells)
        rows = np.clip(((self.side - local[square, 1]) / self.side * n).astype(int), 0, n - 1)
        columns = np.clip((local[square, 0] / self.side * n).astype(int), 0, n - 1)
        colour[square] = 0.02 + 0.83 * self.cells[rows, columns][:, None]
        return colour


MESH_UP_AXES = ("y", "z")
"""The up axes a mesh file may have: y (glTF, OBJ from most tools) or z (many scans)."""


def load_user_mesh(path: Path, height: float = 1.0, up: str = "y") -> tuple[trimesh.Trimesh, ColourFn | None]:
    """A textured mesh scaled to `height`, turned z-up, standing on z = 0 at the origin. `up`: the
    file's up axis, "y" (glTF, OBJ from most tools) or "z" (scans such as the Stanford bunny here)."""
    if up not in MESH_UP_AXES:
        raise ValueError(f"up must be 'y' or 'z', not {up!r}")
    loaded = trimesh.load(path, force="mesh", process=False)
    mesh = loaded.copy()
    if up == "y":
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh.apply_scale(height / (hi[2] - lo[2]))
    has_texture = hasattr(mesh.visual, "uv") and getattr(mesh.visual, "material", None) is not None \
        and getattr(mesh.visual.material, "image", None) is not None
    return mesh, (UvTexture(mesh) if has_texture else None)


def build_scene(rng: np.random.Generator, object_mesh: trimesh.Trimesh, object_colour: ColourFn | None,
                marker: tuple[np.ndarray, tuple[float, float], float] | None = None) -> list[ScenePart]:
    """Object + ground square (with a marker: its image, centre and side) + backdrop sphere, each
    with its colour function."""
    object_palette = [[0.75, 0.15, 0.10], [0.95, 0.80, 0.20], [0.10, 0.35, 0.70], [0.05, 0.05, 0.05]]
    ground_palette = [[0.45, 0.35, 0.25], [0.75, 0.70, 0.60], [0.20, 0.40, 0.20], [0.90, 0.90, 0.85]]
    backdrop_palette = [[0.30, 0.45, 0.60], [0.80, 0.75, 0.65], [0.55, 0.25, 0.35], [0.95, 0.95, 0.95]]
    colour = object_colour or NoiseTexture(rng, object_palette, scale=45.0)
    half = 4.0  # a flat square of ground: two triangles facing up
    ground = trimesh.Trimesh(
        vertices=[[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]],
        faces=[[0, 1, 2], [0, 2, 3]], process=False)
    backdrop = trimesh.creation.icosphere(subdivisions=4, radius=7.0)
    backdrop.invert()
    ground_colour: ColourFn = NoiseTexture(rng, ground_palette, scale=30.0)
    if marker is not None:
        ground_colour = MarkerOnGround(*marker, elsewhere=ground_colour)
    return [
        ScenePart("object", object_mesh, colour),
        ScenePart("ground", ground, ground_colour),
        ScenePart("backdrop", backdrop, NoiseTexture(rng, backdrop_palette, scale=5.0), shaded=False),
    ]
