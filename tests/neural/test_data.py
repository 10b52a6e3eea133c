from __future__ import annotations

import pytest
import torch

from capture2mesh.errors import StageFailed
from capture2mesh.neural.data import RayBank, View
from capture2mesh.neural.rendering import sphere_interval


def _view(offsets: list[float], first: int = 0) -> View:
    """One row of pixels looking along +z from z = −3, shifted sideways by `offsets`; each pixel's
    value is its number, counted from `first`."""
    origins = torch.tensor([[x, 0.0, -3.0] for x in offsets])
    rgb = torch.arange(first, first + len(offsets), dtype=torch.float32)[:, None].repeat(1, 3)[None]
    return View("row", rgb, origins, torch.tensor([[0.0, 0.0, 1.0]]).repeat(len(offsets), 1))


def test_a_batch_holds_its_count_of_crossing_rays_and_the_misses_in_their_share():
    bank = RayBank([_view([-0.5, 0.0, 0.5, 0.9]), _view([1.5, 2.0], first=4)])  # 4 pixels cross the sphere, 2 miss
    origins, directions, rgb, photo = bank.sample(8, torch.Generator().manual_seed(0))
    crossing = sphere_interval(origins, directions)[2]
    assert len(origins) == 12 and crossing[:8].all() and not crossing[8:].any()
    assert torch.equal(photo, (rgb[:, 0] >= 4).to(photo.dtype))  # pixels 4 and 5 are the second view's
    seen = set()
    for seed in range(20):
        seen |= {int(v) for v in bank.sample(8, torch.Generator().manual_seed(seed))[2][:, 0]}
    assert seen == {0, 1, 2, 3, 4, 5}  # every pixel gets drawn


def test_a_capture_whose_rays_all_miss_the_sphere_stops_with_the_cause():
    with pytest.raises(StageFailed, match="No camera ray crosses"):
        RayBank([_view([1.5, 2.0])])
