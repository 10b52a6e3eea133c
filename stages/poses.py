"""poses: camera poses and a sparse point cloud with COLMAP (pycolmap), largest model, undistorted."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from capture2mesh.engine import Stage, StageContext, runtime, setting
from capture2mesh.errors import InputError


@dataclass(frozen=True)
class PosesParams:
    camera_model: Literal["SIMPLE_RADIAL", "OPENCV", "RADIAL", "PINHOLE"] = setting(
        "SIMPLE_RADIAL", "One camera shared by all frames; undistorted to PINHOLE afterwards.")
    overlap: int = setting(10, "Sequential matching: each frame is matched with this many following ones.",
                           minimum=1, maximum=10000)
    loop_pairs: int = setting(8, "The first and last N frames are matched too, closing a 360° orbit.",
                              minimum=0, maximum=10000)
    exhaustive_below: int = setting(60, "Unordered image sets smaller than this are matched exhaustively.",
                                    minimum=0, maximum=100_000)
    max_features: int = setting(8192, "SIFT features per image at most.", minimum=256, maximum=65536)
    domain_size_pooling: bool = setting(True,
                                        "DSP-SIFT: more matches on weakly textured objects, ~40 % slower extraction.")
    min_pose_inliers: int = setting(15, "Feature inliers needed to register one more frame (COLMAP's default: 30).",
                                    minimum=4, maximum=10000)
    min_init_inliers: int = setting(50, "Inliers needed for the initial frame pair (COLMAP's default: 100).",
                                    minimum=4, maximum=10000)
    min_registered: float = setting(0.4, "Fail when fewer than this fraction of frames get a pose.",
                                    minimum=0, maximum=1)
    warn_registered: float = setting(0.8, "Warn when fewer than this fraction of frames get a pose.",
                                     minimum=0, maximum=1)
    seed: int = setting(0, "Random seed of the mapper.", minimum=0, maximum=2_147_483_647)
    reproducible: bool = setting(
        True, "Match, verify and map on one thread (SIFT extraction uses all): the same poses on every run. "
              "False is faster on many cores, but the poses then vary a little from run to run.")
    threads: int = runtime(-1, "COLMAP threads (-1: the run's --threads, else all cores); with `reproducible`, "
                               "they change no pose.", minimum=-1, maximum=1024)


class PosesStage(Stage):
    name = "poses"
    version = "6"  # 5: the model in sparse/0/; 6: frames turned a quarter say so
    summary = "Estimate camera poses with COLMAP; keep the largest model; undistort."
    Params = PosesParams
    inputs = ("frames",)
    outputs = ("sparse/", "images/", "poses.json", "points.npz")
    key_figures = ("registered", "total", "mean_reprojection_error_px", "points")
    isolated = True  # pycolmap crashes in a process that imported torch; glog goes to the log

    def run(self, ctx: StageContext, params: PosesParams) -> dict[str, Any]:
        from capture2mesh.capture import sfm

        frames = json.loads(ctx.input("frames", "frames.json").read_text())
        if "cam_from_world" in frames["frames"][0]:
            return self._given(ctx, frames)
        names = [entry["file"].split("/", 1)[1] for entry in frames["frames"]]
        images = ctx.input("frames", "images")
        options = sfm.SfmOptions(
            camera_model=params.camera_model, ordered=frames["source_kind"] == "video",
            overlap=params.overlap, loop_pairs=params.loop_pairs,
            exhaustive_below=params.exhaustive_below, max_features=params.max_features,
            domain_size_pooling=params.domain_size_pooling, min_pose_inliers=params.min_pose_inliers,
            min_init_inliers=params.min_init_inliers,
            threads=ctx.threads if params.threads == -1 and ctx.threads > 0 else params.threads,
            reproducible=params.reproducible, seed=params.seed,
        )
        scratch = ctx.out / ".scratch"
        with ctx.progress("registering frames", len(names)) as bar:
            result = sfm.reconstruct(images, names, scratch, options, on_registered=lambda _n: bar.advance())
        ratio = len(result.registered) / len(names)
        ctx.log.info("models: %d; registered %d/%d", result.models, len(result.registered), len(names))
        advice = ("Film a slower orbit with more overlap between frames, in more light, and give a "
                  "plain object some texture around it (a patterned cloth or newspaper).")
        if ratio < params.min_registered:
            raise InputError(
                f"COLMAP could pose only {len(result.registered)} of {len(names)} frames "
                f"({ratio:.0%}; at least {params.min_registered:.0%} are needed).", advice)
        if ratio < params.warn_registered:
            ctx.warn(f"only {len(result.registered)} of {len(names)} frames were posed ({ratio:.0%}); "
                     f"unposed frames are dropped. {advice}")
        undistorted = sfm.undistort(result.reconstruction, images, ctx.out, scratch)
        sparse = ctx.output_dir("sparse/0")  # COLMAP's layout: 3DGS and nerfstudio read it
        undistorted.write_binary(sparse)
        camera = next(iter(undistorted.cameras.values()))
        turned = {entry["file"]: entry["turned"] for entry in frames["frames"] if entry.get("turned")}
        poses = {
            "camera": {"model": camera.model_name, "width": camera.width, "height": camera.height,
                       "K": camera.calibration_matrix().tolist()},
            "frames": [
                {"file": f"images/{image.name}", "K": camera.calibration_matrix().tolist(),
                 "cam_from_world": image.cam_from_world().matrix().tolist(),
                 **({"turned": turned[f"images/{image.name}"]} if f"images/{image.name}" in turned else {})}
                for image in sorted(undistorted.images.values(), key=lambda im: im.name)
            ],
            "unregistered": result.unregistered,
        }
        ctx.output("poses.json").write_text(json.dumps(poses, indent=2))
        points = list(undistorted.points3D.values())
        np.savez(ctx.output("points.npz"),
                 xyz=np.array([p.xyz for p in points], dtype=np.float64).reshape(-1, 3),
                 rgb=np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3),
                 error=np.array([p.error for p in points], dtype=np.float64),
                 track_length=np.array([p.track.length() for p in points], dtype=np.int32))
        shutil.rmtree(scratch)
        original_camera = next(iter(result.reconstruction.cameras.values()))
        return {
            "registered": len(result.registered),
            "total": len(names),
            "registered_ratio": round(ratio, 4),
            "models": result.models,
            "matching": result.matching,
            **{k: round(v, 4) if isinstance(v, float) else v for k, v in sfm.figures(result.reconstruction).items()},
            "camera": {"model": original_camera.model_name, "params": list(map(float, original_camera.params))},
            "timings_s": {k: round(v, 2) for k, v in result.timings.items()},
            "unregistered": result.unregistered,
        }

    def _given(self, ctx: StageContext, frames: dict[str, Any]) -> dict[str, Any]:
        """Poses came with the capture (transforms.json, NeuS/DTU): no COLMAP, no sparse points."""
        import pycolmap

        reconstruction = pycolmap.Reconstruction()
        width, height = frames["width"], frames["height"]
        for index, frame in enumerate(frames["frames"], start=1):
            K = np.asarray(frame["K"])
            reconstruction.add_camera_with_trivial_rig(pycolmap.Camera(
                model="PINHOLE", width=width, height=height, camera_id=index,
                params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]]))
            image = pycolmap.Image(name=frame["file"].split("/", 1)[1], camera_id=index, image_id=index)
            reconstruction.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.asarray(frame["cam_from_world"])))
        reconstruction.write_binary(ctx.output_dir("sparse/0"))
        shutil.copytree(ctx.input("frames", "images"), ctx.out / "images")
        poses = {"camera": {"model": "PINHOLE", "width": width, "height": height, "K": frames["frames"][0]["K"]},
                 "frames": [{k: f[k] for k in ("file", "K", "cam_from_world")} for f in frames["frames"]],
                 "unregistered": [], "unit_from_world": frames.get("unit_from_world")}
        ctx.output("poses.json").write_text(json.dumps(poses, indent=2))
        np.savez(ctx.output("points.npz"), xyz=np.zeros((0, 3)), rgb=np.zeros((0, 3), np.uint8),
                 error=np.zeros(0), track_length=np.zeros(0, np.int32))
        count = len(frames["frames"])
        return {"registered": count, "total": count, "registered_ratio": 1.0, "points": 0,
                "poses_given_by": frames["source_kind"]}
