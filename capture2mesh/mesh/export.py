"""Export for Blender and headsets: +Y up, standing on y = 0, metres when known; GLB/PLY/OBJ
(USDZ: usdz.py)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import trimesh

FORMATS = (".glb", ".ply", ".obj")
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    srgb = np.asarray(srgb, dtype=np.float64)
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)


def load_baked(mesh_npz: Path, albedo: Path) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The bake stage's mesh (textured when the bake made an atlas, else with vertex colours) and
    its vertex colours (RGBA uint8), which PLY and OBJ carry instead of the texture."""
    from PIL import Image

    data = np.load(mesh_npz)
    colours = np.hstack([data["colours"], np.full((len(data["colours"]), 1), 255)]).astype(np.uint8)
    if len(data["uvs"]) and albedo.is_file():
        material = trimesh.visual.material.PBRMaterial(
            baseColorTexture=Image.open(albedo).convert("RGB"), baseColorFactor=[255, 255, 255, 255],
            metallicFactor=0.0, roughnessFactor=0.8)
        visual = trimesh.visual.TextureVisuals(uv=data["uvs"], material=material)
        mesh = trimesh.Trimesh(data["vertices"], data["faces"], visual=visual, process=False)
    else:
        mesh = trimesh.Trimesh(data["vertices"], data["faces"], vertex_colors=colours, process=False)
    return mesh, colours


def vertex_coloured(mesh: trimesh.Trimesh, colours: np.ndarray) -> trimesh.Trimesh:
    """The same geometry with vertex colours only (for PLY/OBJ, which carry no PBR material)."""
    if mesh.visual.kind == "vertex":
        return mesh
    plain = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=colours, process=False)
    plain.merge_vertices()  # the atlas split vertices along chart seams; without UVs they are one again
    return plain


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
    """Write by suffix. GLB: unit smooth normals, COLOR_0 linear (glTF's rule) from sRGB vertex colours,
    buffer-view targets set; OBJ: with vertex normals."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"unsupported format {suffix}")
    if suffix == ".obj":
        mesh.export(path, include_normals=True)
        return
    if suffix != ".glb":
        mesh.export(path)
        return
    glb = mesh.copy()
    if mesh.visual.kind == "vertex":
        srgb = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        linear = np.round(srgb_to_linear(srgb) * 255).astype(np.uint8)
        alpha = np.full((len(linear), 1), 255, np.uint8)
        glb.visual = trimesh.visual.ColorVisuals(glb, vertex_colors=np.hstack([linear, alpha]))
    glb.vertex_normals = unit_normals(mesh)
    data = trimesh.exchange.gltf.export_glb(trimesh.Scene(glb), include_normals=True)
    path.write_bytes(_finished(data, white_material=mesh.visual.kind == "vertex"))


def unit_normals(mesh: trimesh.Trimesh) -> np.ndarray:
    """Vertex normals of unit length: a vertex of zero-area faces only takes its neighbours' mean (glTF
    requires unit normals)."""
    normals = np.array(mesh.vertex_normals, dtype=np.float64)
    for vertex in np.flatnonzero(np.linalg.norm(normals, axis=1) < 0.5):
        around = normals[mesh.vertex_neighbors[vertex]].sum(axis=0)
        length = np.linalg.norm(around)
        normals[vertex] = around / length if length > 1e-9 else (0.0, 1.0, 0.0)
    return normals


ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


def _finished(glb: bytes, white_material: bool) -> bytes:
    """Set each buffer view's target (vertex data or indices), and with `white_material` give
    material-less primitives a white, rough PBR material: glTF multiplies COLOR_0 by the base
    colour, but clients such as Blender only wire vertex colours into a material that exists."""
    json_length = struct.unpack_from("<I", glb, 12)[0]
    document = json.loads(glb[20:20 + json_length])
    rest = glb[20 + json_length:]  # the binary chunk, untouched
    views, accessors = document.get("bufferViews", []), document.get("accessors", [])
    if white_material:
        materials = document.setdefault("materials", [])
        materials.append({"name": "vertex_colours", "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}})
    for mesh in document.get("meshes", []):
        for primitive in mesh["primitives"]:
            if white_material:
                primitive.setdefault("material", len(document["materials"]) - 1)
            for accessor in primitive.get("attributes", {}).values():
                views[accessors[accessor]["bufferView"]]["target"] = ARRAY_BUFFER
            if "indices" in primitive:
                views[accessors[primitive["indices"]]["bufferView"]]["target"] = ELEMENT_ARRAY_BUFFER
    encoded = json.dumps(document, separators=(",", ":")).encode()
    encoded += b" " * (-len(encoded) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    chunk = struct.pack("<II", len(encoded), 0x4E4F534A) + encoded
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunk) + len(rest)) + chunk + rest
