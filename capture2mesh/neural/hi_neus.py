"""Hi-NeuS global geometric refinement (Sec. 3.3): a grid buffer of multi-view rendering weights,
targets resampled from it, pulled surface points, and L_geo = L_cd + w_surf L_surf + w_global L_global.
`Refinement` (at the end) is what the training loop sees of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from capture2mesh.neural.config import HiNeusConfig
from capture2mesh.neural.fields import SDFField
from capture2mesh.neural.native import library as native
from capture2mesh.neural.rendering import RenderOutput
from capture2mesh.neural.repeatable import fixed_order_mean


@dataclass
class BufferState:
    """A refreshed buffer: per-cell weight w_t and mean SDF f(x_t) (eq. 5)."""

    weights: torch.Tensor  # R³
    sdf: torch.Tensor  # R³
    valid: torch.Tensor  # R³ bool: cells some ray sample fell in
    cells: torch.Tensor | None = None
    """The valid cells' flat indices, ascending, as the refresh found them (None: from `valid`)."""

    def valid_cells(self) -> torch.Tensor:
        return self.cells if self.cells is not None else self.valid.nonzero().squeeze(1)


def cell_index(points: torch.Tensor, resolution: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat index of each point's cell in the R³ grid over [−1, 1]³, and whether it is inside."""
    inside = (points.abs() < 1.0).all(-1)
    cell = ((points.clamp(-1 + 1e-6, 1 - 1e-6) + 1) / 2 * resolution).long()
    return cell[..., 0] + resolution * (cell[..., 1] + resolution * cell[..., 2]), inside


class GridBuffer:
    """Accumulates Σ w, Σ f, sample hits and ray hits per cell of [−1, 1]³ (the compiled kernel on
    the CPU, which always counts ray hits; else index_add_, which counts them only for "rays").

    `average` (HiNeusConfig.buffer_average) picks the n_i of eq. 5 that divides Σ w: "rays", the
    rays with samples in the cell (Alg. 1: "ray-grid intersection ... to get n hits"), so w_t is the
    mean share of a crossing ray's opacity the cell takes, whatever the sample density there; or
    "samples", the samples in the cell. A surface seen at a grazing angle spreads each ray's weight
    over many samples, which the per-sample mean discounts. f(x_t) is always the per-sample mean."""

    def __init__(self, resolution: int, device: torch.device, average: str = "samples"):
        self.resolution, self.average = resolution, average
        self.sums = torch.zeros(resolution ** 3, 4, device=device)  # a cell's four sums side by side
        self.weight_sum, self.sdf_sum, self.hits, self.ray_hits = self.sums.unbind(1)  # views

    @torch.no_grad()
    def record(self, points: torch.Tensor, weights: torch.Tensor, sdf: torch.Tensor) -> None:
        """One batch of rays: points rays × samples × 3, sorted along each ray; weights, sdf rays × samples."""
        samples_per_ray = points.shape[-2]
        points, weights, sdf = points.reshape(-1, 3), weights.reshape(-1), sdf.reshape(-1)
        kernel = native.load() if points.device.type == "cpu" else None
        if kernel is not None:  # one pass in C: 0.6 ms alone, 1.8 ms in a training step (AMD EPYC, 1024 rays)
            kernel.buffer_record(*(t.float().contiguous() for t in (points, weights, sdf)), samples_per_ray,
                                 self.resolution, self.sums)
            return
        index, inside = cell_index(points, self.resolution)
        counted = inside.to(self.hits.dtype)  # a point outside adds 0 to its clamped cell (no boolean gather)
        self.weight_sum.index_add_(0, index, weights.float() * counted)
        self.sdf_sum.index_add_(0, index, sdf.float() * counted)
        self.hits.index_add_(0, index, counted)
        if self.average != "rays":  # ray hits only divide under "rays": skip their ~6 ops (CUDA's path)
            return
        # a ray's samples in one cell are consecutive (a line meets a convex cell once): count the first
        along = torch.where(inside, index, torch.full_like(index, -1)).reshape(-1, samples_per_ray)
        first = torch.ones_like(along, dtype=torch.bool)
        first[:, 1:] = along[:, 1:] != along[:, :-1]
        self.ray_hits.index_add_(0, index, (first.reshape(-1) & inside).to(self.hits.dtype))

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The sums so far, for a checkpoint: a resumed run goes on with the same window."""
        return {"weight_sum": self.weight_sum, "sdf_sum": self.sdf_sum, "hits": self.hits, "ray_hits": self.ray_hits}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for name, tensor in state.items():
            getattr(self, name).copy_(tensor)

    def refresh(self) -> BufferState:
        """The averages so far (w_t = Σ w_i / n_i, f(x_t) = Σ f(x_i) / samples), then start anew.
        After the one pass that finds the cells some sample hit, only those are read and cleared:
        at 128³ a refresh and its TargetSampler took 11 ms instead of 23–29 (30k hit cells, AMD EPYC)."""
        cells = (self.hits > 0).nonzero().squeeze(1)
        weight_sum, sdf_sum, hits, ray_hits = self.sums[cells].unbind(1)
        count = ray_hits.clamp_min(1) if self.average == "rays" else hits
        size = self.resolution ** 3
        state = BufferState(self.sums.new_zeros(size).index_put_((cells,), weight_sum / count),
                            self.sums.new_zeros(size).index_put_((cells,), sdf_sum / hits),
                            torch.zeros(size, dtype=torch.bool, device=cells.device).index_fill_(0, cells, True), cells)
        self.sums.index_fill_(0, cells, 0.0)
        return state


def contrast(weights: torch.Tensor, delta: float) -> torch.Tensor:
    """w' = max(w + δ (w − mean w), 0) for the valid cells' weights (suppl.): sharpens the pseudo-surface."""
    return (weights + delta * (weights - fixed_order_mean(weights))).clamp_min(0.0)


class TargetSampler:
    """x_t ~ P(x | w_{t−1}): cells drawn by contrasted weight, a uniform point inside each. The
    buffer changes once per refresh, so its cumulative distribution is built once, not per step,
    over the support's cells only (a few thousand of R³): the same sums as over all cells, as the
    others add 0, so the same cells are drawn, and each draw searches a table that stays in cache."""

    def __init__(self, state: BufferState, resolution: int, delta: float):
        self.resolution = resolution
        valid = state.valid_cells()
        contrasted = contrast(state.weights[valid], delta)
        drawn = contrasted > 0
        self.cells = valid[drawn]  # ascending, as a nonzero() over R³ would list them
        self.cdf = contrasted[drawn].double().cumsum(0)
        self.support = torch.zeros_like(state.valid).index_fill_(0, self.cells, True)  # R³ bool: the cells drawn from
        self.empty = len(self.cells) == 0  # known once per refresh (a device sync on CUDA), not per draw

    def draw(self, count: int, generator: torch.Generator | None) -> torch.Tensor | None:
        """`count` targets in [−1, 1]³, or None while no cell carries weight."""
        if self.empty:
            return None
        device = self.cdf.device
        u = torch.rand(count, device=device, generator=generator, dtype=torch.float64) * self.cdf[-1]
        cells = self.cells[torch.searchsorted(self.cdf, u, right=True).clamp_max(len(self.cdf) - 1)]
        r = self.resolution
        ijk = torch.stack([cells % r, (cells // r) % r, cells // (r * r)], -1).float()
        jitter = torch.rand(count, 3, device=device, generator=generator)
        return (ijk + jitter) / r * 2 - 1


def onto_surface(field: SDFField, targets: torch.Tensor, max_shift: float) -> torch.Tensor:
    """Targets moved onto the current zero level set by one pulling step (eq. 4 applied to x_t),
    by at most `max_shift` (a buffer cell): a jittered target then lies on the surface its cell
    holds, not anywhere in the cell's volume (HiNeusConfig.geo_project)."""
    sdf, _, gradient = field.with_gradient(targets, create_graph=False)
    direction = gradient / gradient.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return (targets - sdf.reshape(-1, 1).clamp(-max_shift, max_shift) * direction).detach()


def pick_queries(weights: torch.Tensor, sdf: torch.Tensor, config: HiNeusConfig, generator: torch.Generator | None,
                 evaluated: torch.Tensor | None = None, anywhere: torch.Tensor | None = None) -> torch.Tensor:
    """Indices of the ray samples that are pulled to surface points x_q (HiNeusConfig.geo_queries),
    among those within `geo_band` cells of the zero level set when a band is set. Where the
    renderer skipped samples far from any surface (RenderOutput.evaluated), only evaluated ones are
    picked; "any sample" then draws from the one per ray it evaluated wherever it lay (`anywhere`),
    which is a uniform draw over all samples (each one once while there are enough)."""
    if config.geo_band <= 0 and config.geo_queries == "samples":
        if anywhere is not None and config.geo_points <= len(anywhere):
            order = torch.randperm(len(anywhere), device=weights.device, generator=generator)
            return anywhere[order[:config.geo_points]]
        if anywhere is not None:
            return anywhere[torch.randint(len(anywhere), (config.geo_points,), device=weights.device,
                                          generator=generator)]
        return torch.randint(len(weights), (config.geo_points,), device=weights.device, generator=generator)
    odds = weights + 1e-6 if config.geo_queries == "weights" else torch.ones_like(weights)
    if config.geo_band > 0:
        odds = odds * (sdf.abs() < config.geo_band * 2.0 / config.buffer_resolution).to(weights.dtype)
    if evaluated is not None:
        odds = torch.zeros_like(odds).index_copy(0, evaluated, odds[evaluated])
    # + 1e-12: with no sample in the band the draw is uniform, not an error (and no host sync to check)
    return torch.multinomial(odds + 1e-12, config.geo_points, replacement=True, generator=generator)


def pull(points: torch.Tensor, sdf: torch.Tensor, gradients: torch.Tensor, detach_gradient: bool) -> torch.Tensor:
    """Eq. 4: x_q = x − f(x) ∇f/|∇f| (differentiable in f, and in ∇f unless detached)."""
    if detach_gradient:
        gradients = gradients.detach()
    direction = gradients / gradients.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return points - sdf[:, None] * direction


def nearest(a: torch.Tensor, b: torch.Tensor, compiled: bool = True, chunk: int = 1024) -> torch.Tensor:
    """For each point of a, the squared distance to its nearest point of b. The match is found
    without gradients (on the CPU by the compiled kernel unless `compiled` is false; else as the
    least |b|² − 2 a·b over chunks of a: |a − b|² less |a|², the same in a row, one product and no
    square root); the distance to it is then computed exactly and differentiable in both."""
    with torch.no_grad():
        kernel = native.load() if compiled and a.device.type == "cpu" else None
        if kernel is not None:
            match = kernel.nearest_index(a.detach().float().contiguous(), b.detach().float().contiguous())
        else:
            squared_b = (b * b).sum(-1)[None]
            match = torch.cat([torch.addmm(squared_b, part, b.t(), alpha=-2).argmin(dim=1) for part in a.split(chunk)])
    return ((a - b[match]) ** 2).sum(-1)


def beyond_margin(squared: torch.Tensor, margin: float) -> torch.Tensor:
    """Distances (from squared ones) with the first `margin` taken off, a hinge (0 keeps them):
    within a buffer cell of the pseudo-surface, where x_t is only a jittered guess, nothing pulls."""
    return (torch.sqrt(squared + 1e-12) - margin).clamp_min(0.0)


def hinged(squared: torch.Tensor, points: torch.Tensor, support: torch.Tensor, resolution: int,
           config: HiNeusConfig) -> torch.Tensor:
    """The distances of `points` to their nearest match (from squared ones) that L_cd and L_global
    count, by HiNeusConfig.geo_margin_mode: past `geo_margin` cells, or wherever a point lies outside the
    targets' support."""
    if config.geo_hinge == "support":
        index, inside = cell_index(points, resolution)
        spared = inside & support[index]
        return torch.where(spared, torch.zeros_like(squared), torch.sqrt(squared + 1e-12))
    return beyond_margin(squared, config.geo_margin * 2.0 / resolution)  # cells → unit-cube lengths


@torch.no_grad()
def within_solid(field: SDFField, points: torch.Tensor, gradients: torch.Tensor, depth: float,
                 probes: int = 4) -> torch.Tensor:
    """Whether the SDF stays negative for `depth` behind each surface point, along −∇f (probed at
    `probes` even steps): the point lies on the face of a solid, not on a thin shell. A ground
    slab's unseen underside has the slab's seen top a few cells above it; an object's unseen bottom
    has the object's body above it."""
    direction = gradients / gradients.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    steps = torch.arange(1, probes + 1, device=points.device, dtype=points.dtype) * (depth / probes)
    behind = points[:, None, :] - steps[None, :, None] * direction[:, None, :]
    return (field.sdf(behind.reshape(-1, 3)).reshape(len(points), probes) < 0).all(dim=1)


def geometric_loss(field: SDFField, queries: torch.Tensor, sdf: torch.Tensor, gradients: torch.Tensor,
                   targets: torch.Tensor, state: BufferState, support: torch.Tensor, resolution: int,
                   config: HiNeusConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """L_geo (eq. 10) for pulled points of `queries` against the resampled targets; `support`
    marks the cells the targets were drawn from (TargetSampler.support)."""
    pulled = pull(queries, sdf, gradients, config.detach_pull_gradient)
    to_targets = hinged(nearest(pulled, targets), pulled, support, resolution, config)
    spared = None
    if config.geo_solid > 0:  # a solid's unseen faces are left to the photometric and eikonal losses
        spared = within_solid(field, pulled.detach(), gradients.detach(), config.geo_solid * 2.0 / resolution)
        to_targets = torch.where(spared, torch.zeros_like(to_targets), to_targets)
    loss_cd = 0.5 * (to_targets ** 2).mean()  # eq. 6, squared distances
    if config.geo_reverse:
        loss_cd = loss_cd + 0.5 * config.geo_reverse * (
            hinged(nearest(targets, pulled), targets, support, resolution, config) ** 2).mean()
    index, inside = cell_index(pulled, resolution)
    keep = inside & state.valid[index]  # x_q': inside the cube, in cells some ray sample reached
    loss, terms = loss_cd, {"cd": loss_cd.item(), "valid_fraction": keep.float().mean().item()}
    if spared is not None:
        terms["solid_fraction"] = spared.float().mean().item()
    if not (config.w_surf or config.w_global):  # both presets: neither term computed nor logged
        return loss, terms
    loss_surf = loss_global = pulled.new_tensor(0.0)
    if keep.any():
        kept = pulled[keep]
        if config.w_surf:  # eq. 8: surface points should have f = 0 (one more SDF evaluation)
            loss_surf = field.sdf_first_order(kept).abs().mean()
        buffered = state.sdf[index[keep]].abs()  # eq. 7: |f(x_q')| read from the buffer
        loss_global = (buffered - to_targets[keep]).abs().mean()
    terms.update({"surf": loss_surf.item(), "global": loss_global.item()})
    return loss + config.w_surf * loss_surf + config.w_global * loss_global, terms



class Refinement:
    """Hi-NeuS as an add-on to a NeuS training step, in the order the step calls it: `record` the
    step's ray samples into the buffer, `loss` (L_geo, once a refreshed buffer gives targets and
    from `geo_start` on), then `refresh_if_due` at the end of each buffer window. `state_dict`
    holds what a resumed run needs to take the same steps: the open window and the last refresh."""

    def __init__(self, config: HiNeusConfig, device: torch.device):
        self.config = config
        self.buffer = GridBuffer(config.buffer_resolution, device, config.buffer_average)
        self.previous: BufferState | None = None
        self.sampler: TargetSampler | None = None

    def running(self, step: int) -> bool:
        """False from `geo_stop` on: no buffer, no L_geo, the last steps left to the photometric loss."""
        return not 0 < self.config.geo_stop <= step

    def record(self, out: RenderOutput) -> None:
        self.buffer.record(out.points.detach(), out.weights.detach(), out.sdf.detach())

    def loss(self, field: SDFField, out: RenderOutput, step: int,
             generator: torch.Generator | None) -> tuple[torch.Tensor, dict[str, float]] | None:
        """w_geo · L_geo for this step's samples and the terms to log, or None while it is off."""
        config = self.config
        if self.sampler is None or step < config.geo_start:
            return None
        targets = self.sampler.draw(config.target_count, generator)
        if targets is None:
            return None
        if config.geo_project:
            targets = onto_surface(field, targets, 2.0 / config.buffer_resolution)
        pick = pick_queries(out.weights.detach().reshape(-1), out.sdf.detach().reshape(-1), config, generator,
                            out.evaluated, out.anywhere)
        loss, terms = geometric_loss(field, out.points.reshape(-1, 3)[pick], out.sdf.reshape(-1)[pick],
                                     out.gradients.reshape(-1, 3)[pick], targets, self.previous,
                                     self.sampler.support, config.buffer_resolution, config)
        return config.w_geo * loss, {f"geo_{name}": value for name, value in terms.items()}

    def refresh_if_due(self, step: int) -> None:
        """At the end of a window of `refresh_every` steps: the buffer's averages become the
        targets' distribution (eq. 5), and a new window starts."""
        if (step + 1) % self.config.refresh_every == 0:
            self.previous = self.buffer.refresh()
            self.sampler = TargetSampler(self.previous, self.config.buffer_resolution, self.config.geo_contrast)

    def state_dict(self) -> dict:
        state: dict = {"buffer": self.buffer.state_dict()}
        if self.previous is not None:
            state["previous"] = {"weights": self.previous.weights, "sdf": self.previous.sdf,
                                 "valid": self.previous.valid}
        return state

    def load_state_dict(self, state: dict) -> None:
        self.buffer.load_state_dict(state["buffer"])
        if "previous" in state:
            self.previous = BufferState(**state["previous"])
            self.sampler = TargetSampler(self.previous, self.config.buffer_resolution, self.config.geo_contrast)
