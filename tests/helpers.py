"""Helpers shared by tests: make videos and image folders from arrays, and simple meshes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from capture2mesh.synthetic.render import write_video


def example_images(example: Path) -> list[np.ndarray]:
    return [cv2.imread(str(p)) for p in sorted((example / "images").glob("*.png"))]


def video_from(path: Path, images_bgr: list[np.ndarray], fps: int = 10) -> Path:
    write_video(path, [image[:, :, ::-1] for image in images_bgr], fps)
    return path


def folder_from(folder: Path, images_bgr: list[np.ndarray], suffix: str = ".png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images_bgr):
        cv2.imwrite(str(folder / f"img_{i:03d}{suffix}"), image)
    return folder


def glb_vertex_colours(path):
    """The one mesh of a GLB and its COLOR_0 (trimesh keeps COLOR_0 as a vertex attribute when
    the primitive has a material, as our vertex-coloured GLBs do)."""
    import trimesh

    mesh = next(iter(trimesh.load(path).geometry.values()))
    if mesh.visual.kind == "vertex":
        return mesh, np.asarray(mesh.visual.vertex_colors)
    return mesh, np.asarray(mesh.visual.vertex_attributes["color"])


def marker_example(folder: Path, frames: int, side: float, pattern: str, marker_id: int) -> Path:
    """The example capture with a printed marker on its ground (scene units: metres), rendered fast."""
    from capture2mesh.synthetic.render import ExampleSpec, render_example

    render_example(folder, ExampleSpec(frames=frames, supersample=1, marker_size=side, marker_pattern=pattern,
                                       marker_id=marker_id))
    return folder


def one_sided_floor(height: float, size: float) -> trimesh.Trimesh:
    """A square floor at `height`, `size` wide, facing up only, as a reconstruction's floor."""
    floor = trimesh.creation.box(extents=(size, size, 0.01)).subdivide()
    floor.apply_translation([0, 0, height - 0.005])
    floor.update_faces(floor.face_normals[:, 2] > 0.9)  # one-sided, as a reconstruction's floor
    return floor
