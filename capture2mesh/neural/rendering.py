"""SDF volume rendering (NeuS): sample placement, opacity from the SDF (eq. 3), compositing (eq. 1),
and a NeRF++ background behind the unit sphere."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from capture2mesh.neural import repeatable
from capture2mesh.neural.config import RenderConfig
from capture2mesh.neural.fields import Fields
from capture2mesh.neural.native import library as native_library
from capture2mesh.neural.native import render as native_render


@dataclass
class RenderOutput:
    """Per ray: color, opacity, depth (R rays). Per sample: weights, points, sdf, gradients, for
    the C rays that cross the unit sphere only (`crossing`), in their order: the SDF is evaluated
    on nothing else."""

    color: torch.Tensor  # R, 3
    opacity: torch.Tensor  # R: foreground weight sum (0 where the ray misses the sphere)
    weights: torch.Tensor  # C, S: foreground rendering weights w_i = T_i α_i
    points: torch.Tensor  # C, S, 3: sample positions
    sdf: torch.Tensor  # C, S
    gradients: torch.Tensor  # C, S, 3: ∇f (differentiable)
    depth: torch.Tensor  # R (0 where the ray misses the sphere)
    crossing: torch.Tensor  # R bool: the rays the per-sample tensors belong to
    laplacian: torch.Tensor | None = None  # Δf of the evaluated samples, where the backbone gives it (neuralangelo)
    color_fraction: float = 1.0  # share of the samples the colour network was evaluated on
    evaluated: torch.Tensor | None = None
    """Flat indices (into C·S) of the samples the SDF network ran on, None: all of them. The others
    lie where the coarse pass puts them far from any surface (RenderConfig.skip_empty): their sdf is
    the coarse pass's, interpolated and detached, their gradient zero and their weight negligible."""
    anywhere: torch.Tensor | None = None
    """Flat indices of one sample per ray drawn uniformly along it, always evaluated (None: every
    sample was): a loss that needs samples anywhere along the rays (L_geo's queries) draws from them."""
    sdf_fraction: float = 1.0  # share of the samples the SDF network was evaluated on

    def evaluated_gradients(self) -> torch.Tensor:
        """∇f (… × 3) of the samples the SDF network ran on."""
        flat = self.gradients.reshape(-1, 3)
        return flat if self.evaluated is None else flat[self.evaluated]


def sphere_interval(origins: torch.Tensor, directions: torch.Tensor, min_near: float = 0.05):
    """Where each ray crosses the unit sphere, and whether it does. For a ray that misses, near =
    far = its closest approach to the centre: what lies beyond is all background."""
    b = (origins * directions).sum(-1)
    disc = b * b - ((origins * origins).sum(-1) - 1.0)
    hit = disc > 0
    root = disc.clamp_min(0).sqrt()
    near = (-b - root).clamp_min(min_near)
    far = torch.maximum(-b + root, near + 1e-3)
    closest = (-b).clamp_min(min_near)
    return torch.where(hit, near, closest), torch.where(hit, far, closest), hit


def neus_alpha(sdf: torch.Tensor, cos: torch.Tensor, dists: torch.Tensor, inv_s: torch.Tensor) -> torch.Tensor:
    """Eq. 3: α = max((Φ_s(f(x_i)) − Φ_s(f(x_{i+1}))) / Φ_s(f(x_i)), 0), with the section's end
    SDFs estimated from its midpoint value and the ray–normal cosine."""
    prev_cdf = repeatable.sigmoid((sdf - cos * dists * 0.5) * inv_s)
    next_cdf = repeatable.sigmoid((sdf + cos * dists * 0.5) * inv_s)
    return ((prev_cdf - next_cdf + 1e-5) / (prev_cdf + 1e-5)).clamp(0.0, 1.0)


def composite(alpha: torch.Tensor) -> torch.Tensor:
    """w_i = α_i Π_{j<i} (1 − α_j) (eq. 1)."""
    transmittance = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha + 1e-7], -1), -1)
    return alpha * transmittance[:, :-1]


def rendering_weights(sdf: torch.Tensor, gradients: torch.Tensor, directions: torch.Tensor, dists: torch.Tensor,
                      inv_s: torch.Tensor, cos_anneal: float, native: bool = True) -> torch.Tensor:
    """w (rays × samples) of the samples' SDF f and ∇f (rays·samples), on rays `directions` (rays × 3)
    cut into sections `dists` (rays × samples). On the CPU one compiled pass per ray (native/render.c)
    where it can, else the PyTorch ops below."""
    kernel = native_library.load() if native and sdf.device.type == "cpu" else None
    if native_render.serves(kernel, sdf, gradients, directions, dists):
        return native_render.NeusWeights.apply(sdf, gradients, directions, dists, inv_s, float(cos_anneal), kernel)
    rays = len(dists)
    true_cos = (directions[:, None, :] * gradients.reshape(rays, -1, 3)).sum(-1).reshape(-1)
    # Cos-anneal (NeuS): early, the opacity sees the surface from both sides; later only front-facing.
    cos = -(torch.relu(-true_cos * 0.5 + 0.5) * (1 - cos_anneal) + torch.relu(-true_cos) * cos_anneal)
    return composite(neus_alpha(sdf.reshape(-1), cos, dists.reshape(-1), inv_s).reshape(rays, -1))


def eikonal_loss(gradients: torch.Tensor, native: bool = True) -> torch.Tensor:
    """Eq. 9: the mean of (|∇f| − 1)² over gradients … × 3; on the CPU one compiled pass each way
    (native/render.c) where it can."""
    flat = gradients.reshape(-1, 3)
    kernel = native_library.load() if native and flat.device.type == "cpu" and flat.dtype == torch.float32 else None
    if kernel is not None:
        return native_render.EikonalLoss.apply(flat, kernel)
    return repeatable.fixed_order_mean((flat.norm(dim=-1) - 1) ** 2)


def _sample_pdf(bins: torch.Tensor, weights: torch.Tensor, count: int, generator: torch.Generator | None):
    pdf = (weights + 1e-5) / (weights + 1e-5).sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), pdf.cumsum(-1)], -1)
    u = torch.rand(len(bins), count, device=bins.device, generator=generator)
    index = torch.searchsorted(cdf, u, right=True).clamp(1, bins.shape[1] - 1)
    lo, hi = torch.gather(bins, 1, index - 1), torch.gather(bins, 1, index)
    c_lo, c_hi = torch.gather(cdf, 1, index - 1), torch.gather(cdf, 1, index)
    return lo + (u - c_lo) / (c_hi - c_lo).clamp_min(1e-5) * (hi - lo)


def render_rays(fields: Fields, origins: torch.Tensor, directions: torch.Tensor, config: RenderConfig,
                cos_anneal: float, generator: torch.Generator | None = None,
                create_graph: bool = True) -> RenderOutput:
    """Colours of the rays: the SDF foreground inside the unit sphere over the NeRF++ background
    beyond it. A ray that misses the sphere is background alone and costs no SDF sample."""
    near, far, crossing = sphere_interval(origins, directions)
    background = _background(fields, origins, directions, far, config, generator)
    if bool(crossing.all()):  # a view filled by the sphere (DTU), the middle of most views
        out = _foreground(fields, origins, directions, near, far, config, cos_anneal, generator, create_graph)
        return RenderOutput(out.color + (1 - out.opacity)[:, None] * background, out.opacity, out.weights,
                            out.points, out.sdf, out.gradients, out.depth, crossing, out.laplacian,
                            out.color_fraction, out.evaluated, out.anywhere, out.sdf_fraction)
    index = crossing.nonzero().squeeze(1)
    rays, samples = len(origins), config.coarse_samples + config.fine_samples
    zeros = origins.new_zeros(rays)
    if len(index) == 0:
        empty = origins.new_zeros(0, samples)
        return RenderOutput(background, zeros, empty, empty[..., None].expand(0, samples, 3), empty,
                            empty[..., None].expand(0, samples, 3), zeros, crossing)
    out = _foreground(fields, origins[index], directions[index], near[index], far[index], config, cos_anneal,
                      generator, create_graph)
    color = background.index_copy(0, index, out.color + (1 - out.opacity)[:, None] * background[index])
    return RenderOutput(color, zeros.index_copy(0, index, out.opacity), out.weights, out.points, out.sdf,
                        out.gradients, zeros.index_copy(0, index, out.depth), crossing, out.laplacian,
                        out.color_fraction, out.evaluated, out.anywhere, out.sdf_fraction)


@dataclass
class _Foreground:
    """The foreground of crossing rays, before the background is composited under it."""

    color: torch.Tensor  # C, 3: Σ w_i c_i, before the background
    opacity: torch.Tensor
    weights: torch.Tensor
    points: torch.Tensor
    sdf: torch.Tensor
    gradients: torch.Tensor
    depth: torch.Tensor
    laplacian: torch.Tensor | None
    color_fraction: float
    evaluated: torch.Tensor | None
    anywhere: torch.Tensor | None
    sdf_fraction: float


def _foreground(fields: Fields, origins, directions, near, far, config: RenderConfig, cos_anneal: float,
                generator: torch.Generator | None, create_graph: bool) -> _Foreground:
    """NeuS inside the unit sphere, for rays that cross it: coarse samples place the fine ones, and
    (skip_empty) tell which samples lie too far from any surface to need the SDF network."""
    rays, device = len(origins), origins.device
    steps = torch.linspace(0, 1, config.coarse_samples + 1, device=device)[:-1]
    jitter = torch.rand(rays, config.coarse_samples, device=device, generator=generator) / config.coarse_samples
    coarse_t = near[:, None] + (far - near)[:, None] * (steps[None] + jitter)
    with torch.no_grad():  # NeuS up-sampling: place fine samples where a sharp SDF density would be
        points = origins[:, None] + directions[:, None] * coarse_t[..., None]
        coarse_sdf = fields.sdf.sdf(points.reshape(-1, 3)).reshape(rays, -1)
        mid_sdf, dt = (coarse_sdf[:, 1:] + coarse_sdf[:, :-1]) / 2, (coarse_t[:, 1:] - coarse_t[:, :-1]).clamp_min(1e-5)
        cos = ((coarse_sdf[:, 1:] - coarse_sdf[:, :-1]) / dt).clamp(-1e3, 0.0)
        alpha = neus_alpha(mid_sdf, cos, dt, torch.tensor(config.upsample_inv_s, device=device))
        fine = _sample_pdf(coarse_t, composite(alpha), config.fine_samples, generator)
    t = torch.sort(torch.cat([coarse_t, fine], -1), -1).values
    dists = torch.cat([t[:, 1:] - t[:, :-1], (far - t[:, -1:].squeeze(-1)).clamp_min(1e-3)[:, None]], -1)
    mid = t + dists / 2
    points = origins[:, None] + directions[:, None] * mid[..., None]
    inv_s = fields.variance.inv_s()
    evaluated = anywhere = None
    if config.skip_empty:
        guess, far_from_surface = _far_from_surface(coarse_t, coarse_sdf, t, dists, float(inv_s.detach()),
                                                    config.skip_margin)
        if create_graph:  # one sample per ray anywhere along it, for the losses that need empty space too
            anywhere = (torch.arange(rays, device=device) * mid.shape[1]
                        + torch.randint(mid.shape[1], (rays,), device=device, generator=generator))
            far_from_surface.view(-1)[anywhere] = False
        evaluated = (~far_from_surface).view(-1).nonzero().squeeze(1)
        sdf, features, gradients, laplacian = _evaluate_some(fields, points.reshape(-1, 3), evaluated,
                                                             guess.reshape(-1), create_graph)
    else:
        sdf, features, gradients, laplacian = fields.sdf.with_derivatives(points.reshape(-1, 3),
                                                                          create_graph=create_graph)
    weights = rendering_weights(sdf, gradients, directions, dists, inv_s, cos_anneal, config.native)
    colors, seen = _sample_colors(fields, points.reshape(-1, 3), directions, gradients, features,
                                  weights.detach().reshape(-1), config.color_min_weight)
    foreground = (weights[..., None] * colors.reshape(rays, -1, 3)).sum(1)
    share = 1.0 if evaluated is None else len(evaluated) / max(sdf.numel(), 1)
    return _Foreground(foreground, weights.sum(-1), weights, points, sdf.reshape(rays, -1),
                       gradients.reshape(rays, -1, 3), (weights * mid).sum(-1), laplacian, seen, evaluated,
                       anywhere, share)


@torch.no_grad()
def _far_from_surface(coarse_t: torch.Tensor, coarse_sdf: torch.Tensor, t: torch.Tensor, dists: torch.Tensor,
                      inv_s: float, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
    """For each section [t, t + dist] (rays × S): the SDF at its middle interpolated from the two
    coarse samples around it, and whether it is far from any surface: both have |f| above
    margin / inv_s + 2 × the farthest the section reaches from the nearer of them, on the same side.
    An SDF with |∇f| ≤ 2 then has no zero in the section, so its opacity is below e^−margin in front
    of a surface (f > 0) and, inside the object (f < 0), behind one that has taken the ray's weight."""
    mid = t + dists / 2
    last = coarse_t.shape[1] - 1
    right = torch.searchsorted(coarse_t.contiguous(), mid.contiguous()).clamp(1, last)
    left = right - 1
    t0, t1 = coarse_t.gather(1, left), coarse_t.gather(1, right)
    f0, f1 = coarse_sdf.gather(1, left), coarse_sdf.gather(1, right)
    reach = torch.maximum(torch.maximum((t1 - t0) / 2, t0 - t), t + dists - t1)
    band = margin / max(inv_s, 1e-6) + 2 * reach
    far = (torch.minimum(f0, f1) > band) | (torch.maximum(f0, f1) < -band)
    share = ((mid - t0) / (t1 - t0).clamp_min(1e-6)).clamp(0.0, 1.0)
    return f0 + (f1 - f0) * share, far


def _evaluate_some(fields: Fields, points: torch.Tensor, index: torch.Tensor, guess: torch.Tensor,
                   create_graph: bool):
    """SDF, feature, ∇f of all `points`, with the network run only on those at `index`: elsewhere
    the SDF is `guess` (no gradient), the feature and ∇f zero. Δf (neuralangelo) of the evaluated ones."""
    sdf, features, gradients, laplacian = fields.sdf.with_derivatives(points[index], create_graph=create_graph)
    count = len(points)
    return (guess.to(sdf.dtype).index_copy(0, index, sdf),
            features.new_zeros(count, features.shape[1]).index_copy(0, index, features),
            gradients.new_zeros(count, 3).index_copy(0, index, gradients), laplacian)


def _sample_colors(fields: Fields, points, directions, gradients, features, weights: torch.Tensor,
                   min_weight: float) -> tuple[torch.Tensor, float]:
    """Colours of the samples (points, ray by ray, of the rays `directions`) whose rendering weight
    exceeds `min_weight` (zero elsewhere), and the fraction that was evaluated: empty space in front
    of a surface and what lies behind it are skipped. A skipped sample would have added less than
    min_weight to its pixel; the gradient of its weight then treats it as black, a bias of the same
    order. Each ray's direction is encoded once, for all its samples."""
    samples_per_ray = len(points) // max(len(directions), 1)
    view = fields.color.view_encoding(directions)
    index = (weights > min_weight).nonzero().squeeze(1) if min_weight > 0 else None
    ray = torch.arange(len(points),
                       device=points.device) // samples_per_ray if index is None else index // samples_per_ray
    if index is not None:
        points, gradients, features = points[index], gradients[index], features[index]
    normals = gradients / gradients.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    picked = fields.color(points, None, normals, features, view=view[ray])
    if index is None:
        return picked, 1.0
    colors = torch.zeros(len(weights), 3, device=picked.device, dtype=picked.dtype).index_copy(0, index, picked)
    return colors, len(index) / max(len(weights), 1)


def _background(fields: Fields, origins, directions, far, config: RenderConfig, generator) -> torch.Tensor:
    """NeRF++: samples beyond the sphere spaced uniformly in inverse distance, from `far` to ~30×."""
    rays, count = len(origins), config.background_samples
    u = (torch.arange(count, device=origins.device) + torch.rand(rays, count, device=origins.device,
                                                                  generator=generator)) / count
    inverse = 1.0 - u * (1 - 1 / 30)  # 1 → 1/30, descending: distances grow
    t = far[:, None] / inverse
    points = origins[:, None] + directions[:, None] * t[..., None]
    density, colors = fields.background(points.reshape(-1, 3), directions)  # the points ray by ray
    dists = torch.cat([t[:, 1:] - t[:, :-1], torch.full_like(t[:, :1], 1e3)], -1)
    alpha = 1 - torch.exp(-density.reshape(rays, count) * dists)
    weights = composite(alpha)
    return (weights[..., None] * colors.reshape(rays, count, 3)).sum(1)
