"""Export for Blender and headsets: +Y up, standing on y = 0, metres when known; GLB/PLY/OBJ."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

FORMATS = (".glb", ".ply", ".obj")
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    srgb = np.asarray(srgb, dtype=np.float64)
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)


def to_export_frame(mesh: trimesh.Trimesh, metres_per_unit: float | None) -> trimesh.Trimesh:
    """z-up unit-sphere mesh → y-up, centred on its ground contact, scaled to metres if known."""
    result = mesh.copy()
    result.apply_transform(Z_UP_TO_Y_UP)
    lo, hi = result.bounds
    result.apply_translation([-(lo[0] + hi[0]) / 2, -lo[1], -(lo[2] + hi[2]) / 2])
    if metres_per_unit:
        result.apply_scale(metres_per_unit)
    return result


def write(mesh: trimesh.Trimesh, path: Path) -> None:
    """Write by suffix. GLB: smooth normals; COLOR_0 linear (glTF's rule), from sRGB vertex colours."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"unsupported format {suffix}")
    if suffix != ".glb":
        mesh.export(path)
        return
    glb = mesh.copy()
    if mesh.visual.kind == "vertex":
        srgb = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        linear = np.round(srgb_to_linear(srgb) * 255).astype(np.uint8)
        alpha = np.full((len(linear), 1), 255, np.uint8)
        glb.visual = trimesh.visual.ColorVisuals(glb, vertex_colors=np.hstack([linear, alpha]))
    data = trimesh.exchange.gltf.export_glb(trimesh.Scene(glb), include_normals=True)
    path.write_bytes(data)
