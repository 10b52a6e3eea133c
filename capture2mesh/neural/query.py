"""Querying trained fields for meshing: SDF values, and colours seen head-on (≈ albedo)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from capture2mesh.neural.config import config_from_dict
from capture2mesh.neural.fields import Fields


def load_fields(model: Path, config_json: Path, device: torch.device) -> Fields:
    config = config_from_dict(json.loads(config_json.read_text()))
    fields = Fields(config.model).to(device)
    state = torch.load(model, map_location=device, weights_only=True)
    fields.load_state_dict(state["fields"])
    return fields.eval()


def sdf_function(fields: Fields, device: torch.device):
    """A numpy → numpy SDF for the extractor (no gradients)."""
    def sdf(points: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return fields.sdf.sdf(torch.from_numpy(points).to(device)).cpu().numpy()
    return sdf


def vertex_colours(fields: Fields, vertices: np.ndarray, device: torch.device, chunk: int = 32768) -> np.ndarray:
    """RGB (uint8, as trained: sRGB values) with view direction = −normal: the surface seen head-on."""
    colours = []
    for part in np.array_split(vertices.astype(np.float32), max(1, len(vertices) // chunk + 1)):
        x = torch.from_numpy(part).to(device)
        _, feature, gradient = fields.sdf.with_gradient(x, create_graph=False)
        normal = gradient / gradient.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        with torch.no_grad():
            rgb = fields.color(x, -normal, normal, feature.detach())
        colours.append((rgb.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy())
    return np.concatenate(colours) if colours else np.zeros((0, 3), np.uint8)
