"""Texture bake: a UV atlas from xatlas (in a child process: it can segfault on large meshes),
then an albedo texture filled texel by texel from a colour function on the surface.

UV convention: trimesh's and USD's (v = 0 at the image's bottom row); trimesh flips for glTF.
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from capture2mesh.engine.lock import die_with_parent

ColourFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(surface points N×3, their atlas faces N, barycentric weights N×3) → sRGB uint8 N×3."""

GUTTER_TEXELS = 4  # colour bled past each chart's border, so that filtering never reads background


@dataclass
class Atlas:
    vertices: np.ndarray  # V'×3, original vertices duplicated along chart seams
    faces: np.ndarray  # F×3 into `vertices`
    uvs: np.ndarray  # V'×2 in [0, 1]
    source_vertex: np.ndarray  # V' → index of the original vertex


class AtlasFailed(RuntimeError):
    pass


def _atlas_worker(mesh_npz: str, atlas_npz: str) -> None:
    import xatlas

    data = np.load(mesh_npz)
    source_vertex, faces, uvs = xatlas.parametrize(data["vertices"], data["faces"])
    np.savez(atlas_npz, source_vertex=source_vertex, faces=faces, uvs=uvs)


def _run_with_parent(worker: Callable[[str, str], None], parent_pid: int, *paths: str) -> None:
    """The atlas child: killed by the kernel if the stage that started it dies."""
    die_with_parent(parent_pid)
    worker(*paths)


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, timeout_s: float = 300.0,
             worker: Callable[[str, str], None] = _atlas_worker) -> Atlas:
    """Charts and packs the mesh with xatlas in a child process; AtlasFailed if it crashes, is
    killed or runs past `timeout_s` (the caller then falls back to vertex colours)."""
    with tempfile.TemporaryDirectory(prefix="c2m-atlas-") as scratch:
        mesh_npz, atlas_npz = Path(scratch) / "mesh.npz", Path(scratch) / "atlas.npz"
        np.savez(mesh_npz, vertices=np.asarray(vertices, np.float32), faces=np.asarray(faces, np.uint32))
        child = multiprocessing.get_context("spawn").Process(
            target=_run_with_parent, args=(worker, os.getpid(), str(mesh_npz), str(atlas_npz)))
        child.start()
        child.join(timeout_s)
        if child.is_alive():
            child.kill()
            child.join()
            raise AtlasFailed(f"xatlas ran past {timeout_s:g} s")
        if child.exitcode != 0 or not atlas_npz.exists():
            raise AtlasFailed(f"xatlas exited with code {child.exitcode}")
        data = np.load(atlas_npz)
        source_vertex = data["source_vertex"].astype(np.int64)
        return Atlas(vertices=np.asarray(vertices)[source_vertex], faces=data["faces"].astype(np.int64),
                     uvs=data["uvs"].astype(np.float64), source_vertex=source_vertex)


def texel_samples(atlas: Atlas, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The texels that charts cover: (rows, columns) of each, its face, and its barycentric weights."""
    pixels = np.column_stack([atlas.uvs[:, 0] * size, (1.0 - atlas.uvs[:, 1]) * size])
    shift = 4  # sub-pixel precision of the rasteriser
    corners = np.round((pixels - 0.5) * (1 << shift)).astype(np.int32)
    face_ids = np.zeros((size, size), np.int32)  # 0 = no face, else face index + 1
    for index, face in enumerate(atlas.faces):
        cv2.fillConvexPoly(face_ids, corners[face], index + 1, lineType=cv2.LINE_8, shift=shift)
    rows, columns = np.nonzero(face_ids)
    faces = face_ids[rows, columns] - 1
    a, b, c = (pixels[atlas.faces[faces, k]] for k in range(3))
    p = np.column_stack([columns + 0.5, rows + 0.5])
    # Barycentric weights of p in triangle abc, from the signed areas of the sub-triangles.
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    area = np.where(np.abs(area) < 1e-12, 1e-12, area)
    w_b = ((p[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (p[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / area
    w_c = ((b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[:, 0] - a[:, 0])) / area
    weights = np.clip(np.column_stack([1.0 - w_b - w_c, w_b, w_c]), 0.0, 1.0)
    weights /= weights.sum(axis=1, keepdims=True).clip(1e-12)
    return np.column_stack([rows, columns]), faces, weights


def fill_gutters(image: np.ndarray, covered: np.ndarray, texels: int = GUTTER_TEXELS) -> np.ndarray:
    """Grow each chart's colours outwards by `texels`, so that mip-mapping does not bleed black."""
    image, covered = image.copy(), covered.copy()
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(texels):
        grown = cv2.dilate(covered.astype(np.uint8), kernel).astype(bool) & ~covered
        if not grown.any():
            break
        total = cv2.blur(image.astype(np.float32) * covered[..., None], (3, 3))
        count = cv2.blur(covered.astype(np.float32), (3, 3))
        image[grown] = np.round(total[grown] / count[grown, None]).astype(np.uint8)
        covered |= grown
    return image


def bake_texture(atlas: Atlas, size: int, colour: ColourFunction) -> tuple[np.ndarray, float]:
    """An sRGB albedo image (size×size×3, uint8) and the fraction of texels the charts cover."""
    positions, faces, weights = texel_samples(atlas, size)
    corners = atlas.vertices[atlas.faces[faces]]  # N×3×3
    points = np.einsum("nk,nkd->nd", weights, corners)
    image = np.zeros((size, size, 3), np.uint8)
    covered = np.zeros((size, size), bool)
    if len(points):
        image[positions[:, 0], positions[:, 1]] = colour(points, faces, weights)
        covered[positions[:, 0], positions[:, 1]] = True
    return fill_gutters(image, covered), float(covered.mean())


def vertex_colour_function(atlas: Atlas, vertex_colours: np.ndarray) -> ColourFunction:
    """Colours interpolated from the original mesh's vertex colours (when no model is at hand)."""
    per_atlas_vertex = np.asarray(vertex_colours)[atlas.source_vertex, :3].astype(np.float64)

    def colour(points: np.ndarray, faces: np.ndarray, weights: np.ndarray) -> np.ndarray:
        corner_colours = per_atlas_vertex[atlas.faces[faces]]  # N×3 corners×3 channels
        return np.round(np.einsum("nk,nkc->nc", weights, corner_colours)).astype(np.uint8)
    return colour


def seen_colours_only(colour: ColourFunction, atlas: Atlas, seen: np.ndarray, filled_colours: np.ndarray,
                      figures: dict) -> ColourFunction:
    """`colour`, with the texels on surface no camera saw (their face's weighted vertices mostly
    unseen; `seen` per original vertex) interpolated from `filled_colours`, the original vertices'
    colours with the unseen ones filled from the seen surface round them (`visibility.fill_unseen`).
    Puts the unseen share of the texels and the mean sRGB colours of the seen and unseen ones into
    `figures`."""
    seen_corners = seen[atlas.source_vertex].astype(np.float64)
    corner_colours = np.asarray(filled_colours)[atlas.source_vertex, :3].astype(np.float64)

    def filled(points: np.ndarray, faces: np.ndarray, weights: np.ndarray) -> np.ndarray:
        result = colour(points, faces, weights)
        texel_seen = np.einsum("nk,nk->n", weights, seen_corners[atlas.faces[faces]]) > 0.5
        unseen = ~texel_seen
        result[unseen] = np.round(np.einsum("nk,nkc->nc", weights[unseen],
                                            corner_colours[atlas.faces[faces[unseen]]])).astype(result.dtype)
        figures["unseen_texel_percent"] = round(100 * float(unseen.mean()), 2) if len(points) else 0.0
        for name, texels in (("seen", texel_seen), ("unseen", unseen)):
            figures[f"{name}_mean_colour"] = (np.round(result[texels].mean(axis=0), 1).tolist()
                                              if texels.any() else None)
        return result
    return filled
