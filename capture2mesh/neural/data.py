"""Training rays from a normalized capture (the normalize stage's transforms.json and images/)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from capture2mesh.cameras import OPENCV_TO_OPENGL as OPENGL_TO_OPENCV  # its own inverse
from capture2mesh.errors import StageFailed
from capture2mesh.neural.rendering import sphere_interval


@dataclass
class View:
    name: str
    rgb: torch.Tensor  # H, W, 3 in [0, 1] (sRGB values, as the camera stored them)
    origins: torch.Tensor  # H·W, 3
    directions: torch.Tensor  # H·W, 3, unit length


def load_views(folder: Path, max_side: int, device: torch.device) -> list[View]:
    transforms = json.loads((folder / "transforms.json").read_text())
    views = []
    for frame in transforms["frames"]:
        image = cv2.imread(str(folder / frame["file_path"]), cv2.IMREAD_COLOR)[:, :, ::-1]
        height, width = image.shape[:2]
        scale = min(1.0, max_side / max(height, width))
        if scale < 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        h, w = image.shape[:2]
        sx, sy = w / width, h / height
        fx, fy = frame.get("fl_x", transforms.get("fl_x")) * sx, frame.get("fl_y", transforms.get("fl_y")) * sy
        cx, cy = frame.get("cx", transforms.get("cx")) * sx, frame.get("cy", transforms.get("cy")) * sy
        camera_to_world = np.asarray(frame["transform_matrix"]) @ OPENGL_TO_OPENCV
        v, u = np.mgrid[:h, :w].astype(np.float64)
        local = np.stack([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
        directions = local @ camera_to_world[:3, :3].T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        origins = np.broadcast_to(camera_to_world[:3, 3], directions.shape)
        views.append(View(
            Path(frame["file_path"]).stem,
            torch.from_numpy(np.ascontiguousarray(image)).to(device, torch.float32) / 255.0,
            torch.from_numpy(np.ascontiguousarray(origins)).to(device, torch.float32),
            torch.from_numpy(directions).to(device, torch.float32),
        ))
    return views


class RayBank:
    """All training pixels of all training views; random batches across views each step.

    A batch holds `count` rays that cross the unit sphere, drawn uniformly among those, and rays
    that miss it (background only, no SDF sample) in the share they have among all pixels: every
    pixel is as likely as any other to be drawn, and each step evaluates the SDF on the same
    number of samples whatever part of the frames the sphere fills (30 % of the example's pixels
    miss it, 2 % of DTU 24's)."""

    def __init__(self, views: list[View]):
        self.origins = torch.cat([v.origins for v in views])
        self.directions = torch.cat([v.directions for v in views])
        self.rgb = torch.cat([v.rgb.reshape(-1, 3) for v in views])
        self.photo = torch.cat([torch.full((v.rgb.shape[0] * v.rgb.shape[1],), i, dtype=torch.int32,
                                           device=v.rgb.device) for i, v in enumerate(views)])
        crossing = sphere_interval(self.origins, self.directions)[2]
        self.crossing, self.missing = crossing.nonzero().squeeze(1), (~crossing).nonzero().squeeze(1)
        if len(self.crossing) == 0:
            raise StageFailed("No camera ray crosses the unit sphere the capture was normalized into.",
                              "Check the normalize stage's output (transforms.json): the cameras should face its "
                              "centre.")
        self.misses_per_crossing = len(self.missing) / len(self.crossing)

    def sample(self, count: int, generator: torch.Generator
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """`count` crossing rays, then round(count × misses per crossing ray) missing ones: their
        origins, directions, colours and the index of the view each comes from."""
        device = self.rgb.device
        index = self.crossing[torch.randint(len(self.crossing), (count,), device=device, generator=generator)]
        misses = round(count * self.misses_per_crossing)
        if misses:
            drawn = torch.randint(len(self.missing), (misses,), device=device, generator=generator)
            index = torch.cat([index, self.missing[drawn]])
        return tuple(t.index_select(0, index) for t in (self.origins, self.directions, self.rgb, self.photo))


def split_views(views: list[View], holdout_every: int) -> tuple[list[View], list[View]]:
    """Every n-th view is held out for PSNR (never trained on); n ≤ 0 holds out none."""
    if holdout_every <= 0 or len(views) < 2 * holdout_every:
        return views, []
    held = {i for i in range(len(views)) if i % holdout_every == holdout_every // 2}
    return [v for i, v in enumerate(views) if i not in held], [v for i, v in enumerate(views) if i in held]
