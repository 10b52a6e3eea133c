"""Small normal-map renders of a held-out view while training: how the surface takes shape."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from capture2mesh.neural.config import RenderConfig
from capture2mesh.neural.data import View
from capture2mesh.neural.fields import Fields
from capture2mesh.neural.rendering import render_rays


def normal_map(fields: Fields, view: View, render: RenderConfig, chunk: int = 4096) -> np.ndarray:
    """World-space normals composited with the rendering weights, as RGB (n/2 + 1/2); white where
    the foreground is transparent. uint8, H × W × 3."""
    generator = torch.Generator(view.origins.device).manual_seed(0)  # jitter that never touches the training RNG
    normals, opacity = [], []
    for o, d in zip(view.origins.split(chunk), view.directions.split(chunk)):
        out = render_rays(fields, o, d, render, 1.0, generator, create_graph=False)
        unit = out.gradients / out.gradients.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        crossing = (out.weights[..., None] * unit).sum(1).detach()
        normals.append(torch.zeros_like(o).index_copy(0, out.crossing.nonzero().squeeze(1), crossing))
        opacity.append(out.opacity.detach())
    normal, alpha = torch.cat(normals), torch.cat(opacity)[:, None].clamp(0, 1)
    colour = (normal * 0.5 + 0.5) * alpha + (1 - alpha)
    h, w = view.rgb.shape[:2]
    return (colour.clamp(0, 1) * 255).round().to(torch.uint8).reshape(h, w, 3).cpu().numpy()


def save_normal_map(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image[:, :, ::-1])
