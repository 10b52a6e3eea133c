"""Small pictures of a result mesh for the report: a normal map and a shaded colour render from a
few viewpoints around it (ray casting with embree; no GPU, no window)."""

from __future__ import annotations

import io

import numpy as np
import trimesh
from PIL import Image


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """camera → world rotation (columns: right, down, forward), OpenCV style."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def render_views(mesh: trimesh.Trimesh, size: int = 256, azimuths_deg=(30, 120, 210, 300),
                 elevation_deg: float = 20.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(normal map, colour render) per azimuth, as uint8 RGB; `mesh` is y-up (as exported), its colour
    from its texture or its vertex colours."""
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    centre = mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(mesh.extents)) / 2 or 1.0
    up = np.array([0.0, 1.0, 0.0])
    focal = size / (2 * np.tan(np.radians(20)))  # 40° field of view
    pixels = (np.arange(size) + 0.5 - size / 2) / focal
    u, v = np.meshgrid(pixels, pixels)
    camera_rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
    views = []
    for azimuth in np.radians(azimuths_deg):
        elevation = np.radians(elevation_deg)
        direction = np.array([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                              np.cos(elevation) * np.cos(azimuth)])
        eye = centre + direction * radius * 3.2
        rotation = _look_at(eye, centre, up)
        rays = camera_rays @ rotation.T
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        faces, hits, points = intersector.intersects_id(np.broadcast_to(eye, rays.shape), rays,
                                                        multiple_hits=False, return_locations=True)
        bary = trimesh.triangles.points_to_barycentric(mesh.triangles[faces], points)
        normals = np.einsum("nk,nkj->nj", bary, mesh.vertex_normals[mesh.faces[faces]])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        camera_normals = normals @ rotation  # world → camera axes
        normal_map = np.full((size * size, 3), 255.0)
        normal_map[hits] = (np.column_stack([camera_normals[:, 0], -camera_normals[:, 1], -camera_normals[:, 2]])
                            * 0.5 + 0.5) * 255
        light = -rays[hits] * 0.6 + up * 0.4
        light /= np.linalg.norm(light, axis=1, keepdims=True)
        shade = 0.35 + 0.65 * np.abs((normals * light).sum(axis=1, keepdims=True))
        colour = np.full((size * size, 3), 255.0)
        colour[hits] = surface_colours(mesh, faces, bary) * shade
        views.append(tuple(np.clip(x, 0, 255).astype(np.uint8).reshape(size, size, 3) for x in (normal_map, colour)))
    return views


def surface_colours(mesh: trimesh.Trimesh, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """RGB (0–255, float) at points given by face and barycentric weights: the texture's texel
    where the mesh has one, else its interpolated vertex colours, else light grey."""
    visual = mesh.visual
    if visual.kind == "texture" and getattr(visual, "uv", None) is not None:
        material = visual.material
        texture = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
        if texture is not None:
            image = np.asarray(texture.convert("RGB"), dtype=np.float64)
            uv = np.einsum("nk,nkj->nj", bary, np.asarray(visual.uv)[mesh.faces[faces]])
            height, width = image.shape[:2]
            columns = np.clip(np.round(np.mod(uv[:, 0], 1.0) * (width - 1)), 0, width - 1).astype(int)
            rows = np.clip(np.round((1.0 - np.mod(uv[:, 1], 1.0)) * (height - 1)), 0, height - 1).astype(int)
            return image[rows, columns]
    if visual.kind == "vertex":
        colours = np.asarray(visual.vertex_colors)[:, :3].astype(np.float64)
        return np.einsum("nk,nkc->nc", bary, colours[mesh.faces[faces]])
    return np.full((len(faces), 3), 200.0)


def png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()
