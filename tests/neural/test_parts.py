from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from capture2mesh.neural import hi_neus
from capture2mesh.neural.config import PAPER_HI_NEUS, FieldConfig, GridConfig, HiNeusConfig, RenderConfig
from capture2mesh.neural.encodings import GridEncoding
from capture2mesh.neural.fields import ColorField, Fields, SDFField
from capture2mesh.neural.native import library as native
from capture2mesh.neural.rendering import _background, composite, neus_alpha, render_rays, sphere_interval

PAPER = HiNeusConfig(**PAPER_HI_NEUS)  # L_geo as eqs. 6–10 write it


def test_sdf_starts_as_the_init_sphere():
    torch.manual_seed(0)
    field = SDFField(FieldConfig(init_radius=0.5, grid=GridConfig(levels=4, log2_table=12, max_resolution=32)))
    points = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, -0.9, 0.0]])
    assert torch.allclose(field.sdf(points), torch.tensor([-0.5, 0.0, 0.4]), atol=0.02)
    _, _, gradient = field.with_gradient(torch.tensor([[0.3, 0.4, 0.0]]))
    assert torch.allclose(gradient, torch.tensor([[0.6, 0.8, 0.0]]), atol=0.05)


def test_grid_encoding_interpolates_its_table_trilinearly():
    encoding = GridEncoding(GridConfig(levels=1, features=1, log2_table=12, base_resolution=4, max_resolution=4))
    with torch.no_grad():  # a linear function of the dense corner index: interpolation must reproduce it
        r = 5
        ijk = torch.stack(torch.meshgrid(*[torch.arange(r)] * 3, indexing="ij"), -1).reshape(-1, 3)
        dense_index = ijk[:, 0] + r * (ijk[:, 1] + r * ijk[:, 2])
        encoding.table[dense_index, 0] = ijk.float() @ torch.tensor([1.0, 2.0, 3.0])
    x = torch.rand(100, 3)
    expected = (x * 4) @ torch.tensor([1.0, 2.0, 3.0])
    assert torch.allclose(encoding(x)[:, 0], expected, atol=1e-4)


def test_ray_through_the_centre_spans_the_diameter():
    near, far, hit = sphere_interval(torch.tensor([[0.0, 0.0, -3.0], [0.0, 2.0, -3.0]]),
                                     torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    assert hit.tolist() == [True, False]
    assert math.isclose(near[0].item(), 2.0, abs_tol=1e-6) and math.isclose(far[0].item(), 4.0, abs_tol=1e-6)
    # the miss: its background starts where it passes closest to the centre
    assert math.isclose(near[1].item(), 3.0, abs_tol=1e-6) and math.isclose(far[1].item(), 3.0, abs_tol=1e-6)


def test_a_ray_that_misses_the_sphere_is_background_alone_and_costs_no_sdf_sample():
    torch.manual_seed(0)
    fields = Fields(FieldConfig(grid=GridConfig(levels=4, log2_table=12, max_resolution=32)))
    origins = torch.tensor([[0.0, 0.0, -3.0], [0.0, 2.0, -3.0], [0.3, 0.0, -3.0], [0.0, -1.5, -3.0]])
    directions = torch.tensor([[0.0, 0.0, 1.0]]).repeat(4, 1)
    render = RenderConfig(coarse_samples=8, fine_samples=4, background_samples=4)
    out = render_rays(fields, origins, directions, render, 1.0, torch.Generator().manual_seed(3))
    assert out.crossing.tolist() == [True, False, True, False]
    assert out.weights.shape == (2, 12) and out.points.shape == (2, 12, 3)  # samples of the crossing rays only
    assert out.opacity[~out.crossing].eq(0).all() and out.opacity[out.crossing].gt(0).all()
    _, far, _ = sphere_interval(origins, directions)
    background = _background(fields, origins, directions, far, render, torch.Generator().manual_seed(3))
    assert torch.equal(out.color[~out.crossing], background[~out.crossing])
    out.color[~out.crossing].sum().backward(retain_graph=True)
    assert all(p.grad is None or not p.grad.any() for p in fields.sdf.parameters())  # the misses never reach the SDF
    out.color[out.crossing].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in fields.sdf.parameters())
    assert (out.points.norm(dim=-1) <= 1.0 + 1e-4).all()
    alone = render_rays(fields, origins[1::2], directions[1::2], render, 1.0, torch.Generator().manual_seed(3),
                        create_graph=False)  # a chunk of misses only (an image's top rows)
    assert alone.weights.shape == (0, 12) and alone.opacity.eq(0).all() and alone.color.shape == (2, 3)


def test_sharp_sdf_puts_all_weight_at_the_surface_crossing():
    t = torch.linspace(0.0, 2.0, 201)[None]
    sdf = 1.0 - t  # a plane crossed at t = 1, seen head-on (cos = −1)
    dists = torch.full_like(t, 0.01)
    alpha = neus_alpha(sdf, torch.full_like(t, -1.0), dists, torch.tensor(2000.0))
    weights = composite(alpha)
    assert weights.sum().item() > 0.99 and abs(t[0, weights.argmax()].item() - 1.0) < 0.011


@pytest.mark.parametrize("native", [True, False])
def test_buffer_averages_weights_per_ray_or_per_sample(native, monkeypatch):
    from capture2mesh.neural.native import library as native

    if not native:
        monkeypatch.setattr(native, "load", lambda: None)
    # two rays of four samples, sorted along each; ray 0 puts two samples in a cell ray 1 has one
    # sample in, ray 1 two in a cell of its own
    points = torch.tensor([[[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [-0.9, -0.9, -0.9], [1.5, 0.0, 0.0]],
                           [[0.15, 0.1, 0.1], [0.6, 0.6, 0.6], [0.9, 0.9, 0.9], [1.5, 0.0, 0.0]]])
    weights = torch.tensor([[0.2, 0.6, 1.0, 5.0], [0.4, 0.3, 0.5, 5.0]])
    sdf = torch.tensor([[0.01, 0.03, -0.2, 9.0], [0.05, 0.0, 0.0, 9.0]])
    index, inside = hi_neus.cell_index(points, 4)
    assert inside[:, 3].tolist() == [False, False] and index[0, 0] == index[0, 1] == index[1, 0]
    states = {}
    for average in ("rays", "samples"):
        buffer = hi_neus.GridBuffer(4, torch.device("cpu"), average)
        buffer.record(points, weights, sdf)
        states[average] = buffer.refresh()
        assert buffer.hits.sum().item() == 0 and buffer.ray_hits.sum().item() == 0  # refreshed: empty again
    shared = index[0, 0]
    assert math.isclose(states["rays"].weights[shared].item(), 0.6, rel_tol=1e-6)  # (0.2 + 0.6 + 0.4) / 2 rays
    assert math.isclose(states["samples"].weights[shared].item(), 0.4, rel_tol=1e-6)  # 1.2 / 3 samples
    assert math.isclose(states["rays"].weights[index[1, 1]].item(), 0.8, rel_tol=1e-6)  # one ray, two samples
    assert math.isclose(states["samples"].weights[index[1, 1]].item(), 0.4, rel_tol=1e-6)
    for state in states.values():
        assert math.isclose(state.sdf[shared].item(), 0.03, rel_tol=1e-5)  # per sample either way
        assert int(state.valid.sum()) == 3  # the shared cell, (−0.9…), (0.6…) with (0.9…)
        assert torch.equal(state.cells, state.valid.nonzero().squeeze(1))
        assert int((state.weights != 0).sum()) == 3 and int((state.sdf != 0).sum()) == 2  # the rest stays 0


def test_the_compiled_buffer_record_sums_as_the_pytorch_path(monkeypatch):
    from capture2mesh.neural.native import library as native

    assert native.load() is not None, native.load_error()
    generator = torch.Generator().manual_seed(0)
    points = torch.rand(512, 40, 3, generator=generator) * 2.4 - 1.2  # a fifth of them outside the cube
    weights, sdf = torch.rand(512, 40, generator=generator), torch.randn(512, 40, generator=generator)
    compiled = hi_neus.GridBuffer(16, torch.device("cpu"), "rays")
    compiled.record(points, weights, sdf)
    monkeypatch.setattr(native, "load", lambda: None)
    reference = hi_neus.GridBuffer(16, torch.device("cpu"), "rays")
    reference.record(points, weights, sdf)
    assert 0 < compiled.hits.sum() < points.shape[0] * points.shape[1]
    assert 0 < compiled.ray_hits.sum() < compiled.hits.sum()
    for mine, theirs in ((compiled.weight_sum, reference.weight_sum), (compiled.sdf_sum, reference.sdf_sum),
                         (compiled.hits, reference.hits), (compiled.ray_hits, reference.ray_hits)):
        torch.testing.assert_close(mine, theirs, atol=1e-5, rtol=1e-5)


def test_the_sampler_draws_from_the_valid_cells_above_the_contrast_threshold():
    generator = torch.Generator().manual_seed(1)
    buffer = hi_neus.GridBuffer(16, torch.device("cpu"))
    points = torch.rand(256, 24, 3, generator=generator) * 1.6 - 0.8
    buffer.record(points, torch.rand(256, 24, generator=generator) ** 4, torch.randn(256, 24, generator=generator))
    state = buffer.refresh()
    sampler = hi_neus.TargetSampler(state, 16, 1.0)
    mean = state.weights[state.valid].mean()  # w' > 0 ⇔ w > δ mean / (1 + δ), over the cells some sample reached
    expected = state.valid & (state.weights > mean / 2)
    assert 0 < int(expected.sum()) < int(state.valid.sum())
    assert torch.equal(sampler.support, expected)
    assert torch.equal(sampler.cells, expected.nonzero().squeeze(1))
    rebuilt = hi_neus.TargetSampler(hi_neus.BufferState(state.weights, state.sdf, state.valid), 16,
                                    1.0)  # as from a checkpoint
    assert torch.equal(rebuilt.cdf, sampler.cdf)


def test_contrast_and_resampling_follow_the_weights():
    sharpened = hi_neus.contrast(torch.tensor([0.1, 0.5, 0.9]), 1.0)  # mean 0.5: w + (w − 0.5), clipped at 0
    assert torch.allclose(sharpened, torch.tensor([0.0, 0.5, 1.3]))
    state = hi_neus.BufferState(torch.zeros(8), torch.zeros(8), torch.ones(8, dtype=torch.bool))
    state.weights[7] = 1.0  # only the (+, +, +) cell of a 2³ grid carries weight
    targets = hi_neus.TargetSampler(state, 2, 1.0).draw(500, torch.Generator().manual_seed(0))
    assert (targets > 0).all() and (targets < 1).all()
    nothing = hi_neus.BufferState(torch.zeros(8), torch.zeros(8), torch.ones(8, dtype=torch.bool))
    assert hi_neus.TargetSampler(nothing, 2, 1.0).draw(10, None) is None


def test_pulling_an_exact_sdf_lands_on_the_surface_and_the_loss_sees_it():
    field = SDFField(FieldConfig(init_radius=0.5, grid=GridConfig(levels=2, log2_table=10, max_resolution=8)))
    with torch.no_grad():
        field.net[-1].weight.zero_()  # exactly the sphere of radius 0.5
    queries = torch.randn(300, 3) * 0.4
    sdf, _, gradient = field.with_gradient(queries)
    pulled = hi_neus.pull(queries, sdf, gradient, detach_gradient=False)
    assert torch.allclose(pulled.norm(dim=-1), torch.full((300,), 0.5), atol=1e-4)
    on_sphere = torch.nn.functional.normalize(torch.randn(4000, 3), dim=-1) * 0.5
    far_targets = on_sphere * 1.6  # a sphere of radius 0.8
    state = hi_neus.BufferState(torch.ones(64 ** 3), torch.zeros(64 ** 3), torch.ones(64 ** 3, dtype=torch.bool))
    near, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, on_sphere, state, state.valid, 64, PAPER)
    far, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, far_targets, state, state.valid, 64, PAPER)
    assert near.item() < 0.01 < far.item()


def test_targets_go_onto_the_surface_by_at_most_the_shift():
    field = SDFField(FieldConfig(init_radius=0.5, grid=GridConfig(levels=2, log2_table=10, max_resolution=8)))
    with torch.no_grad():
        field.net[-1].weight.zero_()  # exactly the sphere of radius 0.5
    direction = torch.nn.functional.normalize(torch.randn(300, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    near = direction * (0.5 + torch.linspace(-0.02, 0.02, 300)[:, None])  # within a cell of 1/32
    assert torch.allclose(hi_neus.onto_surface(field, near, 1 / 32).norm(dim=-1), torch.full((300,), 0.5), atol=1e-5)
    far = direction * 0.7  # farther than the shift allows: moved by the shift only
    assert torch.allclose(hi_neus.onto_surface(field, far, 1 / 32).norm(dim=-1), torch.full((300,), 0.7 - 1 / 32),
                          atol=1e-5)


def test_fields_move_to_a_device_as_one_module():
    fields = Fields(FieldConfig(grid=GridConfig(levels=2, log2_table=10, max_resolution=8)))
    assert {p.device.type for p in fields.parameters()} == {"cpu"}
    assert fields.variance.inv_s().item() == torch.exp(torch.tensor(3.0)).item()


def test_queries_are_any_ray_samples_or_drawn_by_weight():
    weights = torch.zeros(1000)
    weights[7] = 1.0  # one visible surface sample
    generator = torch.Generator().manual_seed(0)
    sdf = torch.linspace(-0.5, 0.5, 1000)
    by_weight = hi_neus.pick_queries(weights, sdf, HiNeusConfig(geo_queries="weights", geo_points=500), generator)
    anywhere = hi_neus.pick_queries(weights, sdf, HiNeusConfig(geo_queries="samples", geo_points=500), generator)
    assert (by_weight == 7).float().mean() > 0.95
    assert (anywhere == 7).sum() < 10 and len(anywhere.unique()) > 300  # unseen places get queries too
    banded = hi_neus.pick_queries(weights, sdf,
                                  HiNeusConfig(geo_queries="samples", geo_points=500, geo_band=2,
                                               buffer_resolution=64),
                                    generator)
    assert (sdf[banded].abs() < 2 * 2 / 64).all() and len(banded.unique()) > 40  # within two cells of 1/32, all of them
    nowhere = hi_neus.pick_queries(weights, sdf + 9, HiNeusConfig(geo_points=50, geo_band=2), generator)
    assert len(nowhere) == 50  # no sample in the band: drawn anyway, uniformly


def _pulled_onto_an_exact_sphere(count: int):
    """An SDF field that is exactly the sphere of radius 0.5, `count` queries at radius 0.4 (each
    pulled onto the sphere, along its direction `sphere`), and a buffer valid everywhere."""
    field = SDFField(FieldConfig(init_radius=0.5, grid=GridConfig(levels=2, log2_table=10, max_resolution=8)))
    with torch.no_grad():
        field.net[-1].weight.zero_()
    sphere = torch.nn.functional.normalize(torch.randn(count, 3), dim=-1)
    queries = sphere * 0.4
    sdf, _, gradient = field.with_gradient(queries)
    state = hi_neus.BufferState(torch.ones(64 ** 3), torch.zeros(64 ** 3), torch.ones(64 ** 3, dtype=torch.bool))
    return field, sphere, queries, sdf, gradient, state


def test_the_margin_leaves_points_near_the_pseudo_surface_to_the_photometric_loss():
    field, sphere, queries, sdf, gradient, state = _pulled_onto_an_exact_sphere(4000)
    cell = 2.0 / 64
    half_a_cell_out = sphere * (0.5 + 0.5 * cell)
    three_cells_out = sphere * (0.5 + 3 * cell)
    config = replace(PAPER, geo_margin=1.0)
    near, terms = hi_neus.geometric_loss(field, queries, sdf, gradient, half_a_cell_out, state, state.valid, 64,
                                         config)
    far, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, three_cells_out, state, state.valid, 64, config)
    unhinged, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, half_a_cell_out, state, state.valid, 64, PAPER)
    assert terms["cd"] == 0.0 < unhinged.item()
    assert terms["global"] == 0.0  # the buffer says |f| = 0 there, and within the margin d counts as 0 too
    assert far.item() > 0.5 * (2 * cell) ** 2  # beyond the margin, the distance left still counts


def test_l_surf_and_l_global_at_weight_zero_are_neither_computed_nor_logged():
    field, sphere, queries, sdf, gradient, state = _pulled_onto_an_exact_sphere(500)
    targets = sphere * 0.7
    state.sdf.fill_(0.3)  # L_global = mean | |f| − d | is not 0 here
    alone, terms = hi_neus.geometric_loss(field, queries, sdf, gradient, targets, state, state.valid, 64,
                                          replace(PAPER, w_surf=0.0, w_global=0.0))
    assert set(terms) == {"cd", "valid_fraction"} and alone.item() == terms["cd"] > 0
    full, terms = hi_neus.geometric_loss(field, queries, sdf, gradient, targets, state, state.valid, 64,
                                         PAPER)
    assert terms["global"] > 0 and full.item() == pytest.approx(
        terms["cd"] + 0.1 * terms["surf"] + 0.1 * terms["global"], rel=1e-5)


class _ThinShell:
    """The SDF of a shell 0.04 thick around the sphere of radius 0.5 (a slab's seen top over its unseen side)."""

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return (x.norm(dim=-1) - 0.5).abs() - 0.02


def test_points_on_a_solid_are_spared_and_points_on_a_thin_shell_are_pulled():
    field, sphere, queries, sdf, gradient, state = _pulled_onto_an_exact_sphere(500)
    on_sphere = sphere * 0.5
    assert hi_neus.within_solid(field, on_sphere, sphere, depth=0.3).all()  # the ball is 1.0 deep
    assert not hi_neus.within_solid(field, on_sphere, sphere, depth=1.2).any()  # deeper than its diameter
    assert not hi_neus.within_solid(_ThinShell(), sphere * 0.52, sphere, depth=0.1).any()
    far_targets = sphere * 0.7  # every pulled point is pulled 0.2, past any margin
    config = replace(PAPER, w_surf=0.0, w_global=0.0, geo_reverse=0.0)
    pulled, terms = hi_neus.geometric_loss(field, queries, sdf, gradient, far_targets, state, state.valid, 64, config)
    spared, spared_terms = hi_neus.geometric_loss(field, queries, sdf, gradient, far_targets, state, state.valid, 64,
                                                  replace(config, geo_solid=8.0))  # 8 cells of 1/32: 0.25 deep
    assert pulled.item() > 0.01 and "solid_fraction" not in terms
    assert spared.item() == 0.0 and spared_terms["solid_fraction"] == 1.0


def _shell_cells(radius: float, resolution: int = 64) -> torch.Tensor:
    """R³ bool: the cells whose centres lie within a cell of the sphere of this radius."""
    centres = (torch.arange(resolution) + 0.5) / resolution * 2 - 1
    z, y, x = torch.meshgrid(centres, centres, centres, indexing="ij")  # flat index x + R (y + R z)
    distance = (torch.stack([x, y, z], -1).norm(dim=-1) - radius).abs()
    return (distance < 2.0 / resolution).reshape(-1)


def test_the_support_hinge_spares_points_in_weighted_cells_and_pulls_the_rest_all_the_way():
    field, sphere, queries, sdf, gradient, state = _pulled_onto_an_exact_sphere(4000)
    cell = 2.0 / 64
    support = replace(PAPER, geo_hinge="support", w_global=0.0, geo_reverse=0.0)
    # The surface lies in the support: spared, though each target is half a cell off.
    seen, terms = hi_neus.geometric_loss(field, queries, sdf, gradient, sphere * (0.5 + 0.5 * cell), state,
                                         _shell_cells(0.5), 64, support)
    assert terms["cd"] == 0.0
    # The pseudo-surface lies 1.5 cells out (an unseen underside under its seen top): the whole
    # distance counts, where the 1-cell distance hinge would leave only half a cell of it.
    out = sphere * (0.5 + 1.5 * cell)
    pulled_up, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, out, state, _shell_cells(0.5 + 1.5 * cell),
                                          64, support)
    hinged, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, out, state, state.valid, 64,
                                       replace(PAPER, geo_margin=1.0, w_global=0.0, geo_reverse=0.0))
    assert pulled_up.item() == pytest.approx(0.5 * (1.5 * cell) ** 2, rel=0.1)
    assert hinged.item() < 0.25 * pulled_up.item()


@pytest.mark.parametrize("compiled", [False, True], ids=["pytorch", "kernel"])
def test_nearest_matches_brute_force(compiled):
    assert not compiled or native.load() is not None, native.load_error()
    generator = torch.Generator().manual_seed(0)
    a, b = torch.rand(37, 3, generator=generator), torch.rand(23, 3, generator=generator)  # 23: not a multiple of 8
    a[5] = b[11]  # an exact hit
    squared = ((a[:, None] - b[None]) ** 2).sum(-1)
    torch.testing.assert_close(hi_neus.nearest(a, b, compiled, chunk=8), squared.min(1).values)  # five chunks of a
    torch.testing.assert_close(hi_neus.nearest(b, a, compiled, chunk=8), squared.min(0).values)
    assert hi_neus.nearest(a, b, compiled)[5] == 0.0


def test_a_bfloat16_colour_network_gives_the_float32_colours_to_a_fraction_of_a_grey_level():
    config = FieldConfig(grid=GridConfig(levels=2, log2_table=10, max_resolution=8))
    exact, fast = ColorField(config), ColorField(replace(config, color_precision="bfloat16"))
    fast.load_state_dict(exact.state_dict())
    generator = torch.Generator().manual_seed(0)
    x, d, n = (torch.nn.functional.normalize(torch.randn(2000, 3, generator=generator), dim=-1) for _ in range(3))
    feature = torch.randn(2000, config.geo_features, generator=generator)
    colours = fast(x, d, n, feature)
    assert colours.dtype == torch.float32
    assert (colours - exact(x, d, n, feature)).abs().max() < 0.5 / 255


def test_a_one_sided_chamfer_lets_no_target_drag_points_to_itself():
    field, sphere, queries, sdf, gradient, state = _pulled_onto_an_exact_sphere(2000)
    targets = torch.cat([sphere * 0.5, torch.tensor([[0.0, 0.0, 0.95]])])  # the sphere, and one far target
    both, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, targets, state, state.valid, 64,
                                     replace(PAPER, w_global=0.0))
    one_sided, _ = hi_neus.geometric_loss(field, queries, sdf, gradient, targets, state, state.valid, 64,
                                          replace(PAPER, w_global=0.0, geo_reverse=0.0))
    assert one_sided.item() < 1e-6 < both.item()  # only the far target's pull on the nearest point counted


def test_the_background_takes_one_direction_per_ray_as_the_same_direction_per_point():
    torch.manual_seed(0)
    fields = Fields(FieldConfig(grid=GridConfig(levels=2, log2_table=10, max_resolution=8)))
    directions = torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)
    points = torch.randn(50, 7, 3) * 3  # 7 samples per ray, ray by ray
    per_ray = fields.background(points.reshape(-1, 3), directions)
    per_point = fields.background(points.reshape(-1, 3), directions[:, None].expand(50, 7, 3).reshape(-1, 3))
    for mine, theirs in zip(per_ray, per_point):  # density, colour
        torch.testing.assert_close(mine, theirs)
    # varies along and across rays
    assert per_ray[1][:7].std(0).max() > 0 and (per_point[1][0] != per_point[1][7]).any()


def test_colours_are_skipped_only_where_a_sample_adds_almost_nothing():
    torch.manual_seed(0)
    fields = Fields(FieldConfig(grid=GridConfig(levels=4, log2_table=12, max_resolution=32)))
    with torch.no_grad():
        fields.variance.v.fill_(0.6)  # inv_s ≈ 400: a sharp sphere, opaque behind its surface
    origins = torch.tensor([[0.0, 0.0, -2.5]]).repeat(64, 1)
    directions = torch.nn.functional.normalize(torch.randn(64, 3) * 0.15 + torch.tensor([0.0, 0.0, 1.0]), dim=-1)
    render = RenderConfig(coarse_samples=24, fine_samples=16, background_samples=4)
    full = render_rays(fields, origins, directions, replace(render, color_min_weight=0.0), 1.0,
                       torch.Generator().manual_seed(1))
    skipped = render_rays(fields, origins, directions, render, 1.0, torch.Generator().manual_seed(1))
    assert full.color_fraction == 1.0 and skipped.color_fraction < 0.7
    samples = render.coarse_samples + render.fine_samples
    # each skipped sample had weight ≤ 1e-4 and a colour in [0, 1]
    assert (full.color - skipped.color).abs().max().item() <= samples * render.color_min_weight
    skipped.color.sum().backward()
    assert all(p.grad is not None for p in fields.color.parameters())


def test_a_detached_pull_moves_points_along_their_normal_only():
    points = torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, 0.2]])  # above a floor z = 0, normal +z
    for detach in (False, True):
        sdf = points[:, 2].clone().requires_grad_()
        gradients = torch.tensor([[0.0, 0.0, 1.0]] * 2, requires_grad=True)
        pulled = hi_neus.pull(points, sdf, gradients, detach_gradient=detach)
        assert torch.allclose(pulled, points * torch.tensor([1.0, 1.0, 0.0]))  # onto the floor
        beside = torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.0, 0.05]])  # one target beside the point, one above it
        ((pulled - beside) ** 2).sum().backward()
        assert sdf.grad[0] == 0 and sdf.grad[1] != 0  # f changes only to close a gap along the normal
        assert (gradients.grad is None) == detach  # attached, a target beside the point tilts the normal
        if not detach:
            assert gradients.grad[0, 0] != 0
