"""Render the example capture: a hand-held 360° orbit video plus the ground truth to grade it.

Cameras follow OpenCV's convention internally (x right, y down, z forward); `transforms.json` is
written in nerfstudio's (camera-to-world, OpenGL axes: x right, y up, z back), frame i ↔
`frame_{i:05d}`. Rays are cast with Embree through trimesh; shading is Lambertian (view
independent, like the surfaces NeuS models best), antialiased by supersampling.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import trimesh

from capture2mesh.cameras import OPENCV_TO_OPENGL
from capture2mesh.synthetic.scene import ScenePart, build_scene, load_user_mesh, procedural_object_mesh


@dataclass
class ExampleSpec:
    frames: int = 60
    width: int = 320
    height: int = 240
    seed: int = 0
    elevation_deg: tuple[float, float] = (20.0, 35.0)
    orbit_radius: float = 2.2
    horizontal_fov_deg: float = 60.0
    jitter: float = 0.02
    supersample: int = 2
    fps: int = 5
    mesh: str | None = None
    """A textured mesh to render instead of the procedural object (scaled to 1 unit high)."""
    mesh_up: str = "y"
    """The mesh file's up axis: "y" or "z"."""
    marker_size: float = 0.0
    """Side of a printed marker on the ground beside the object, in scene units (0: none)."""
    marker_pattern: str = "aruco4x4"
    marker_id: int = 0


def orbit_cameras(spec: ExampleSpec, target_height: float, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world matrices (OpenCV axes) for a full orbit with hand-held jitter."""
    t = np.arange(spec.frames) / spec.frames
    low, high = np.radians(spec.elevation_deg)
    elevation = low + (high - low) * (0.5 - 0.5 * np.cos(2 * np.pi * 1.5 * t))
    azimuth = 2 * np.pi * t

    def smooth_noise(scale: float, dims: int) -> np.ndarray:
        walk = np.cumsum(rng.normal(size=(spec.frames, dims)), axis=0)
        walk -= np.linspace(walk[0], walk[-1], spec.frames)  # returns to its start: a closed loop
        return scale * walk / max(np.abs(walk).max(), 1e-9)

    radius = spec.orbit_radius * (1 + smooth_noise(spec.jitter * 2, 1)[:, 0])
    target = np.array([0.0, 0.0, target_height]) + smooth_noise(spec.jitter, 3)
    roll = np.radians(2.0) * smooth_noise(1.0, 1)[:, 0]
    cameras = np.zeros((spec.frames, 4, 4))
    for i in range(spec.frames):
        centre = radius[i] * np.array([
            math.cos(elevation[i]) * math.cos(azimuth[i]),
            math.cos(elevation[i]) * math.sin(azimuth[i]),
            math.sin(elevation[i]),
        ]) + [0, 0, target_height]
        forward = target[i] - centre
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        c, s = math.cos(roll[i]), math.sin(roll[i])
        right, down = c * right + s * down, -s * right + c * down
        cameras[i, :3, :3] = np.stack([right, down, forward], axis=1)
        cameras[i, :3, 3] = centre
        cameras[i, 3, 3] = 1.0
    return cameras


def intrinsics(spec: ExampleSpec) -> np.ndarray:
    focal = 0.5 * spec.width / math.tan(math.radians(spec.horizontal_fov_deg) / 2)
    return np.array([[focal, 0, spec.width / 2], [0, focal, spec.height / 2], [0, 0, 1.0]])


class Renderer:
    """Casts rays into the scene parts; returns linear colour and the object's coverage."""

    def __init__(self, parts: list[ScenePart]):
        self.parts = parts
        self.scene = trimesh.util.concatenate([part.mesh for part in parts])
        self.intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(self.scene)
        counts = [len(part.mesh.faces) for part in parts]
        self.part_of_face = np.repeat(np.arange(len(parts)), counts)
        self.first_face = np.concatenate([[0], np.cumsum(counts)[:-1]])

    def render(self, camera_to_world: np.ndarray, K: np.ndarray, width: int, height: int,
               supersample: int) -> tuple[np.ndarray, np.ndarray]:
        s = supersample
        offsets = (np.arange(s) + 0.5) / s
        us = (np.arange(width)[:, None] + offsets[None, :]).reshape(-1)
        vs = (np.arange(height)[:, None] + offsets[None, :]).reshape(-1)
        u, v = np.meshgrid(us, vs)
        directions = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        directions = directions.reshape(-1, 3) @ camera_to_world[:3, :3].T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        origins = np.broadcast_to(camera_to_world[:3, 3], directions.shape)
        faces, rays, points = self.intersector.intersects_id(
            origins, directions, multiple_hits=False, return_locations=True)
        colour = np.zeros((len(directions), 3))
        is_object = np.zeros(len(directions))
        part_index = self.part_of_face[faces]
        for index, part in enumerate(self.parts):
            chosen = part_index == index
            local_faces = faces[chosen] - self.first_face[index]
            albedo = part.colour(points[chosen], local_faces)
            if part.shaded:
                normals = _smooth_normals(part.mesh, local_faces, points[chosen])
                facing = np.sign(-(normals * directions[rays[chosen]]).sum(1, keepdims=True))
                albedo = lit(albedo, normals * facing)
            colour[rays[chosen]] = albedo
            if part.name == "object":
                is_object[rays[chosen]] = 1.0
        colour = colour.reshape(height, s, width, s, 3).mean(axis=(1, 3))
        coverage = is_object.reshape(height, s, width, s).mean(axis=(1, 3))
        return colour, coverage


LIGHT = np.array([0.4, -0.3, 0.87]) / np.linalg.norm([0.4, -0.3, 0.87])
"""The direction the light of every rendered capture comes from (scene coordinates, z up)."""


def lit(albedo: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Linear colour of surface `albedo` (N×3) with `normals` (N×3, towards the viewer): an ambient
    0.35 plus 0.75 of the Lambert term of LIGHT."""
    return albedo * (0.35 + 0.75 * np.clip(normals @ LIGHT, 0.0, 1.0)[:, None])


def _smooth_normals(mesh: trimesh.Trimesh, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Vertex normals interpolated at the hit points (Phong normals: no faceting on coarse meshes)."""
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[faces], points)
    normals = np.einsum("nk,nkj->nj", bary, mesh.vertex_normals[mesh.faces[faces]])
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    linear = np.clip(linear, 0.0, 1.0)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.uint8)


def write_video(path: Path, frames_rgb: list[np.ndarray], fps: int) -> None:
    """H.264 at high quality (OpenCV's mp4v cost ~26 dB PSNR here) via imageio-ffmpeg's binary."""
    import imageio_ffmpeg

    height, width = frames_rgb[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(path), (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
        output_params=["-crf", "12", "-preset", "medium", "-threads", "1"], macro_block_size=1,
    )
    writer.send(None)
    for frame in frames_rgb:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def render_example(out: Path, spec: ExampleSpec,
                   on_frame: Callable[[int], None] | None = None) -> dict:
    """Write video.mp4, images/, masks/, transforms.json, object.ply, ground.ply, scene.json."""
    rng = np.random.default_rng(spec.seed)
    if spec.mesh:
        object_mesh, object_colour = load_user_mesh(Path(spec.mesh), up=spec.mesh_up)
    else:
        object_mesh, object_colour = procedural_object_mesh(), None
    marker = None
    if spec.marker_size > 0:
        from capture2mesh.capture.marker import marker_image

        reach = float(np.abs(object_mesh.bounds[:, :2]).max())  # beside the object, inside the orbit
        centre = (reach + 0.1 + spec.marker_size / 2, 0.0)
        marker = (marker_image(spec.marker_pattern, spec.marker_id, 240), centre, spec.marker_size)
    parts = build_scene(rng, object_mesh, object_colour, marker)
    target_height = 0.55 * float(object_mesh.bounds[1][2])
    cameras = orbit_cameras(spec, target_height, rng)
    K = intrinsics(spec)
    renderer = Renderer(parts)
    for folder in ("images", "masks"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    frames_rgb, records = [], []
    for i, camera in enumerate(cameras):
        colour, coverage = renderer.render(camera, K, spec.width, spec.height, spec.supersample)
        rgb = to_srgb8(colour)
        name = f"frame_{i:05d}"
        cv2.imwrite(str(out / "images" / f"{name}.png"), rgb[:, :, ::-1])
        cv2.imwrite(str(out / "masks" / f"{name}.png"), np.where(coverage >= 0.5, 255, 0).astype(np.uint8))
        frames_rgb.append(rgb)
        records.append({"file_path": f"images/{name}.png", "mask_path": f"masks/{name}.png",
                        "transform_matrix": (camera @ OPENCV_TO_OPENGL).tolist()})
        if on_frame:
            on_frame(i)
    write_video(out / "video.mp4", frames_rgb, spec.fps)
    transforms = {
        "camera_model": "OPENCV", "w": spec.width, "h": spec.height,
        "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "frames": records,
    }
    (out / "transforms.json").write_text(json.dumps(transforms, indent=2))
    object_mesh.export(out / "object.ply")
    parts[1].mesh.export(out / "ground.ply")
    summary = {"spec": asdict(spec), "world_up": [0, 0, 1],
               "object_bounds": object_mesh.bounds.tolist(),
               "object_faces": int(len(object_mesh.faces))}
    if marker is not None:
        summary["marker"] = {"pattern": spec.marker_pattern, "id": spec.marker_id, "side": spec.marker_size,
                             "centre": list(marker[1])}
    (out / "scene.json").write_text(json.dumps(summary, indent=2))
    return summary
