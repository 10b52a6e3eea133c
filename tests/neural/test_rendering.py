"""Skipping samples far from any surface (RenderConfig.skip_empty): the same picture and the same
gradients for a fraction of the SDF network's work."""

from __future__ import annotations

from dataclasses import replace

import torch

from capture2mesh.neural import hi_neus
from capture2mesh.neural.config import FieldConfig, GridConfig, HiNeusConfig, RenderConfig
from capture2mesh.neural.fields import Fields
from capture2mesh.neural.rendering import _far_from_surface, render_rays

RENDER = RenderConfig(coarse_samples=24, fine_samples=16, background_samples=4)


def _sphere_and_rays(v: float):
    """The initial sphere (radius 0.5) at sharpness inv_s = exp(10 v), and 64 rays from z = −2.5 at it,
    some of them past its rim."""
    torch.manual_seed(0)
    fields = Fields(FieldConfig(grid=GridConfig(levels=4, log2_table=12, max_resolution=32)))
    with torch.no_grad():
        fields.variance.v.fill_(v)
    origins = torch.tensor([[0.0, 0.0, -2.5]]).repeat(64, 1)
    directions = torch.nn.functional.normalize(torch.randn(64, 3) * 0.2 + torch.tensor([0.0, 0.0, 1.0]), dim=-1)
    return fields, origins, directions


def _sdf_gradients(fields: Fields, loss: torch.Tensor) -> torch.Tensor:
    fields.zero_grad()
    loss.backward()
    return torch.cat([p.grad.flatten() for p in fields.sdf.parameters()])


def test_a_sharp_surface_renders_the_same_from_a_fraction_of_the_sdf_samples():
    fields, origins, directions = _sphere_and_rays(0.5)  # inv_s ≈ 150, as late in a preview run
    full = render_rays(fields, origins, directions, replace(RENDER, skip_empty=False), 1.0,
                       torch.Generator().manual_seed(1))
    skipped = render_rays(fields, origins, directions, RENDER, 1.0, torch.Generator().manual_seed(1))
    assert full.sdf_fraction == 1.0 and skipped.sdf_fraction < 0.6
    assert (full.color - skipped.color).abs().max().item() < 1e-3
    assert (full.opacity - skipped.opacity).abs().max().item() < 1e-3
    # the photometric loss moves the SDF network the same way
    target = torch.full_like(full.color, 0.5)
    full_gradient = _sdf_gradients(fields, (full.color - target).abs().mean())
    skipped_gradient = _sdf_gradients(fields, (skipped.color - target).abs().mean())
    assert torch.nn.functional.cosine_similarity(full_gradient, skipped_gradient, dim=0) > 0.99
    # skipped samples carry a zero gradient and the coarse pass's SDF; every ray keeps one sample anywhere
    evaluated = torch.zeros(skipped.sdf.numel(), dtype=torch.bool)
    evaluated[skipped.evaluated] = True
    assert skipped.gradients.reshape(-1, 3)[~evaluated].eq(0).all()
    assert (skipped.sdf.reshape(-1)[~evaluated].abs() > 0.05).all()  # none near the surface
    assert evaluated[skipped.anywhere].all() and len(skipped.anywhere) == int(skipped.crossing.sum())
    assert len(skipped.evaluated_gradients()) == len(skipped.evaluated)


def test_a_blurry_surface_skips_almost_nothing():
    fields, origins, directions = _sphere_and_rays(0.3)  # inv_s = 20, the start of a run
    out = render_rays(fields, origins, directions, RENDER, 1.0, torch.Generator().manual_seed(1))
    assert out.sdf_fraction > 0.85


def test_an_evaluation_render_keeps_no_sample_anywhere():
    fields, origins, directions = _sphere_and_rays(0.5)
    with torch.no_grad():
        out = render_rays(fields, origins, directions, RENDER, 1.0, torch.Generator().manual_seed(1),
                          create_graph=False)
    assert out.anywhere is None and out.sdf_fraction < 0.6


def test_a_section_is_far_only_when_its_coarse_samples_rule_out_a_surface():
    coarse_t = torch.linspace(0.0, 2.0, 17)[None]  # 0.125 apart
    coarse_sdf = 1.0 - coarse_t  # a plane crossed at t = 1, f > 0 before it
    t = torch.tensor([[0.05, 0.1, 0.65, 0.97, 1.02, 1.3, 1.9]])
    dists = torch.tensor([[0.05, 0.5, 0.05, 0.03, 0.05, 0.05, 0.05]])
    guess, far = _far_from_surface(coarse_t, coarse_sdf, t, dists, inv_s=100.0, margin=20.0)
    torch.testing.assert_close(guess, 1.0 - (t + dists / 2))  # linear between the coarse samples
    # band = 20 / 100 + 2 × 0.0625 = 0.325: only the first section lies that far in front, the last that
    # deep inside; the second is as far, but as long as 4 coarse sections it could hold a surface
    assert far.tolist() == [[True, False, False, False, False, False, True]]
    _, sharper = _far_from_surface(coarse_t, coarse_sdf, t, dists, inv_s=1000.0, margin=20.0)
    # bands 0.145 (0.47 for the long one): a sharper surface lets sections nearer to it go, on both sides
    assert sharper.tolist() == [[True, True, True, False, False, True, True]]


def test_any_sample_queries_come_from_the_evaluated_ones_each_once():
    weights = torch.zeros(400)
    sdf = torch.linspace(-1, 1, 400)
    evaluated = torch.arange(150, 250)
    anywhere = torch.tensor([3, 160, 200, 390])
    generator = torch.Generator().manual_seed(0)
    picked = hi_neus.pick_queries(weights, sdf, HiNeusConfig(geo_points=4), generator, evaluated, anywhere)
    assert sorted(picked.tolist()) == sorted(anywhere.tolist())
    more = hi_neus.pick_queries(weights, sdf, HiNeusConfig(geo_points=20), generator, evaluated, anywhere)
    assert set(more.tolist()) <= set(anywhere.tolist())
    by_weight = hi_neus.pick_queries(weights, sdf, HiNeusConfig(geo_points=200, geo_queries="weights"), generator,
                                     evaluated, anywhere)
    assert ((by_weight >= 150) & (by_weight < 250)).all()  # never a skipped sample
