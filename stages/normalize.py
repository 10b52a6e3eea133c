"""normalize: move the posed capture into the unit sphere around the object, z up (no masks)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capture2mesh.cameras import OPENCV_TO_OPENGL
from capture2mesh.capture.coverage import camera_coverage, plot_coverage
from capture2mesh.capture.normalize import given_normalization, normalize_scene, photo_ups
from capture2mesh.capture.plots import plot_cameras
from capture2mesh.engine import Stage, StageContext, setting
from capture2mesh.engine.report import Section, image_file


@dataclass(frozen=True)
class NormalizeParams:
    margin: float = setting(1.15, "Unit-sphere radius over the object's robust radius.", minimum=1, maximum=4)
    look_at_fraction: float = setting(0.6, "Sparse points farther than this × camera distance from the look-at point "
                                           "are scenery.",
                                      minimum=0.05, maximum=10)
    min_track_length: int = setting(3, "Sparse points seen in fewer images are ignored.", minimum=2, maximum=1000)
    use_given_sphere: bool = setting(True,
                                     "Keep the normalization a NeuS/DTU capture ships (its scale_mat) instead of "
                                     "computing one.")


class NormalizeStage(Stage):
    name = "normalize"
    # 6: camera coverage; 7: no support with points or cameras under it; 8: upright up; 9: no size; 10: shared K on top;
    # 11: the object sized without scattered points; 12: only where they inflate it by over a fifth; 13: view spacing;
    # 14: the up of a photo turned a quarter
    version = "14"
    summary = "Centre, orient (z up) and scale the capture so the object fills the unit sphere."
    Params = NormalizeParams
    inputs = ("poses",)
    outputs = ("normalization.json", "cameras_sphere.npz", "transforms.json", "images/",
               "points_unit.npz", "cameras.png", "coverage.png")
    key_figures = ("cameras", "ground_found", "object_points")

    def run(self, ctx: StageContext, params: NormalizeParams) -> dict[str, Any]:
        poses = json.loads(ctx.input("poses", "poses.json").read_text())
        sparse = np.load(ctx.input("poses", "points.npz"))
        keep = sparse["track_length"] >= params.min_track_length
        points, colours = sparse["xyz"][keep], sparse["rgb"][keep]
        cam_from_world = np.array([frame["cam_from_world"] for frame in poses["frames"]])
        rotations, translations = cam_from_world[:, :, :3], cam_from_world[:, :, 3]
        centres = -np.einsum("nji,nj->ni", rotations, translations)  # c = −Rᵀ t
        viewing = rotations[:, 2, :]  # camera +z (forward) in world coordinates
        camera_up = photo_ups(rotations, np.array([bool(frame.get("turned")) for frame in poses["frames"]]))
        given = poses.get("unit_from_world")
        if given is not None and params.use_given_sphere:
            norm = given_normalization(np.asarray(given))
        else:
            norm = normalize_scene(centres, viewing, camera_up, points, margin=params.margin,
                                   look_at_fraction=params.look_at_fraction)
        world_to_unit = norm.world_to_unit()
        intrinsics = [np.asarray(frame.get("K", poses["camera"]["K"])) for frame in poses["frames"]]

        # NeuS layout: world_mat = K [R|t] expressed in the aligned world (rotation only), and
        # scale_mat maps the unit sphere into that aligned world (scale + translation).
        align = np.eye(4)
        align[:3, :3] = norm.rotation
        scale_mat = np.eye(4)  # unit → aligned world: x_a = r x_u + R c
        scale_mat[:3, :3] *= norm.radius
        scale_mat[:3, 3] = norm.rotation @ norm.centre
        unit_centres = centres @ world_to_unit[:3, :3].T + world_to_unit[:3, 3]
        arrays = {}
        frames = []
        for i, (frame, matrix) in enumerate(zip(poses["frames"], cam_from_world)):
            world_mat = np.eye(4)
            world_mat[:3, :4] = intrinsics[i] @ matrix @ align.T  # align.T: aligned world → COLMAP world
            arrays[f"world_mat_{i}"], arrays[f"scale_mat_{i}"] = world_mat, scale_mat
            camera_to_unit = np.eye(4)  # a rigid pose in unit coordinates (rotation stays orthonormal)
            camera_to_unit[:3, :3] = norm.rotation @ matrix[:, :3].T
            camera_to_unit[:3, 3] = unit_centres[i]
            K = intrinsics[i]
            frames.append({"file_path": frame["file"], "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2],
                           "cy": K[1, 2], "transform_matrix": (camera_to_unit @ OPENCV_TO_OPENGL).tolist()})
        np.savez(ctx.output("cameras_sphere.npz"), **arrays)
        camera = poses["camera"]
        transforms = {"camera_model": "PINHOLE", "w": camera["width"], "h": camera["height"]}
        if all(np.allclose(K, intrinsics[0]) for K in intrinsics):  # loaders such as torch-ngp's read only these
            K = intrinsics[0]
            transforms.update(fl_x=K[0, 0], fl_y=K[1, 1], cx=K[0, 2], cy=K[1, 2])
        transforms["frames"] = frames
        ctx.output("transforms.json").write_text(json.dumps(transforms, indent=2))
        shutil.copytree(ctx.input("poses", "images"), ctx.out / "images")
        unit_points = points @ world_to_unit[:3, :3].T + world_to_unit[:3, 3]
        np.savez(ctx.output("points_unit.npz"), xyz=unit_points, rgb=colours)
        plot_cameras(ctx.output("cameras.png"), unit_centres, unit_points, colours)
        coverage = camera_coverage(unit_centres)
        plot_coverage(ctx.output("coverage.png"), coverage)
        for warning in coverage.warnings():  # said before training spends minutes on the capture
            ctx.warn(warning)
        record = {
            "world_to_unit": world_to_unit.tolist(), "up_world": norm.up.tolist(), "up_unit": [0, 0, 1],
            "centre_world": norm.centre.tolist(), "radius_world": norm.radius, "up_from": norm.up_from,
            "ground_height_unit": norm.ground_height, "unit": "capture radius",
        }
        ctx.output("normalization.json").write_text(json.dumps(record, indent=2))
        inside = np.linalg.norm(unit_points, axis=1) < 1
        return {
            "cameras": len(frames),
            "radius_world": round(norm.radius, 4),
            "camera_distance_unit": round(float(np.median(np.linalg.norm(unit_centres, axis=1))), 3),
            "ground_found": norm.ground_height is not None,
            "up_from": norm.up_from,
            "ground_tilt_from_orbit_deg": None if norm.ground_tilt_deg is None else round(norm.ground_tilt_deg, 2),
            "object_points": norm.object_points,
            "scattered_points_left_out": norm.scattered_points,
            "sparse_points_inside_unit_sphere": int(inside.sum()),
            "coverage": coverage.figures(),
        }

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        text = (f"<p>{figures.get('cameras')} cameras; sparse points inside the unit sphere: "
                f"{figures.get('sparse_points_inside_unit_sphere')}; ground found: {figures.get('ground_found')}</p>")
        seen = figures.get("coverage") or {}
        coverage = (f"<p>Camera coverage: {seen.get('azimuth_seen_percent')} % of the sides, elevation "
                    f"{seen.get('elevation_min_deg')}° to {seen.get('elevation_max_deg')}°</p>" if seen else "")
        return [Section("Cameras, sparse points and the unit sphere",
                        text + image_file(folder / "cameras.png", "cameras") + coverage
                        + image_file(folder / "coverage.png", "camera coverage"))]
