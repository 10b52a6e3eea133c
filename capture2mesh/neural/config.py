"""Typed configs of the neural library. Every choice the paper leaves open is a field here."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class GridConfig:
    levels: int = 12
    features: int = 2
    log2_table: int = 17
    """Hash-table size per level (2^n entries); coarse levels that fit are indexed densely."""
    base_resolution: int = 16
    max_resolution: int = 512
    native: bool = True
    """On the CPU, use the compiled kernels (native/grid.c, and native/mlp.c for the ngp backbone's
    SDF network); False runs the PyTorch paths (same math, slower)."""


@dataclass(frozen=True)
class FieldConfig:
    backbone: Literal["ngp", "neus", "neuralangelo"] = "ngp"
    """ngp: grid encoding + small MLPs (fast; default). neus: 8×256 MLP on a positional encoding.
    neuralangelo: the grid with numerical gradients (+ Δf for the curvature loss) and its levels
    switched on coarse to fine, the step shrinking with the finest active level."""
    hidden: int = 64
    sdf_layers: int = 1
    color_layers: int = 2
    geo_features: int = 15
    init_radius: float = 0.5
    """The SDF starts as a sphere of this radius (geometric initialisation)."""
    frequencies: int = 6
    """Positional-encoding frequencies of the neus backbone (NeuS: 6)."""
    view_frequencies: int = 4
    background_hidden: int = 64
    color_precision: Literal["float32", "bfloat16"] = "float32"
    """The colour network's hidden layers in bfloat16 (autocast, float32 accumulation); its output
    layer stays float32 (bfloat16 logits cost the example 1.2 dB of held-out PSNR). Its forward and
    backward ran 2× faster on this AMX CPU, slow where bfloat16 is emulated (the train stage's
    `auto` picks it only where it is native). Not the default: on one of two example renders it
    cost the object 3.7 dB of masked PSNR (why is not known). The background network stays
    float32: with it in bfloat16 too, another render's object reached only 19.6 dB."""
    grid: GridConfig = field(default_factory=GridConfig)
    gradient: Literal["analytic", "numerical"] = "analytic"
    """∇f by autograd (double backward for the eikonal term) or by finite differences on four
    tetrahedron taps (Neuralangelo): no position gradient, so the grid runs on the fast kernel."""
    numerical_step: float = 0.0
    """Finite-difference step in unit-sphere units; 0: one finest grid cell (2 / max_resolution)."""
    activation: Literal["softplus", "relu"] = "softplus"
    """Hidden activation of the SDF network: softplus(β=100) (smooth second derivatives, for the
    analytic eikonal) or ReLU (cheaper; enough when derivatives are taken numerically)."""
    initial_levels: int = 4
    """neuralangelo: grid levels active at step 0; one more every `level_every` steps."""
    level_every: int = 100
    laplacian: bool = False
    """Numerical gradients: also evaluate the centre point, for Δf (curvature loss). Without it the
    SDF is the mean of the four taps (off by h²Δf/2, ≈ 1e-4 at the default step)."""


@dataclass(frozen=True)
class RenderConfig:
    coarse_samples: int = 32
    """Stratified samples per ray, evaluated without gradients to place the fine ones."""
    fine_samples: int = 24
    """Samples per ray drawn from the coarse NeuS weights; rendered with gradients, with the coarse ones."""
    background_samples: int = 12
    """NeRF++ inverted-sphere samples per ray for what lies outside the unit sphere."""
    upsample_inv_s: float = 64.0
    """Sharpness used to place the fine samples (NeuS up-sampling's first round)."""
    anneal_steps: int = 1000
    """Cos-anneal length: early on, samples see the surface from both sides (NeuS)."""
    color_min_weight: float = 1e-4
    """The colour network runs only on samples whose rendering weight exceeds this (0: on all).
    A skipped sample would add less than this to its pixel; empty space and what lies behind a
    surface make up most samples once the surface is sharp."""
    native: bool = True
    """On the CPU, the rendering weights (cosine, eq. 3, eq. 1) and the eikonal term (eq. 11) from
    the compiled kernels (native/render.c); False runs the PyTorch path (same math, slower)."""


@dataclass(frozen=True)
class HiNeusConfig:
    enabled: bool = True
    resolution: int = 64
    """Grid-buffer resolution over [−1, 1]³ (paper: 32 / 64 / 128)."""
    refresh_every: int = 20
    """Steps (≈ views) accumulated before the buffer is refreshed (eq. 6)."""
    buffer_average: Literal["rays", "samples"] = "samples"
    """The n_i of eq. 6 that divides a cell's Σ w: its samples, or the rays with samples in it
    (Alg. 1's "ray hits"; per sample, a surface seen at a grazing angle weighs less, as each ray
    spreads its weight over many samples there; hi_neus.GridBuffer)."""
    contrast: float = 1.0
    """δ of the contrast w' = max(w + δ(w − mean w), 0) (suppl.)."""
    points: int = 1024
    """Pulled points x_q per step."""
    targets: int = 0
    """Targets x_t drawn per step (0: as many as `points`). With 1024 over the ~5k cells a surface
    crosses, neighbouring targets lie about two cells apart, so a one-cell margin still pulls most
    points of a seen surface toward a target beside them; more targets close that gap at no more
    pulled points."""
    queries: Literal["samples", "weights"] = "samples"
    """Which ray samples are pulled to x_q: any sample, uniformly (Alg. 1: the queries are the ray
    samples; a surface no view sees, e.g. the underside of a reconstructed floor, has samples near
    it but no targets, so L_cd removes it), or samples drawn by rendering weight (only surfaces some
    ray sees now are refined)."""
    query_band: float = 0.0
    """Pull only ray samples with |f| under this many buffer cells (0: any sample). A sample far
    from every surface lands short of it or past it where f is not yet a distance, and L_cd then
    corrects f there; through the shared grid that shifts f on nearby thin surfaces too (on the
    plain example model, 82 % of the uniform queries lay beyond 3 cells and made 99 % of L_geo's
    first-order push on the seen ground slab; `benchmarks/diagnose.py geo-push`)."""
    start_step: int = 300
    """L_geo switches on after the cos-anneal warm-up has shaped a first surface."""
    stop_step: int = 0
    """L_geo switches off from this step on (0: never), leaving the last steps to the photometric
    loss alone; the buffer stops too."""
    w_geo: float = 0.01
    """The paper uses 0.01 and 0.1 (more compact) over 300k steps; our budgets are 1.6k–20k steps."""
    w_surf: float = 0.1
    w_global: float = 0.1
    margin: float = 0.0
    """A hinge on the distances of L_cd (eq. 7) and L_global (eq. 8), in buffer cells: a pulled point
    closer than this to its nearest target (and a target closer to its nearest pulled point) costs
    nothing. The pseudo-surface is known only to a cell, so near it the photometric loss alone
    places the surface; only what lies farther (surfaces no view supports) is pulled. 0: the
    equations as written."""
    solid_depth: float = 0.0
    """Spare the pulled points on the face of a solid this many buffer cells deep (0: none): where
    f stays negative that far behind the point along −∇f, L_cd and L_global count nothing. A thin
    shell's unseen side (a ground slab's underside, a few cells under its seen top) is still pulled
    away; a solid object's unseen bottom is left to close the shape (hi_neus.within_solid)."""
    margin_mode: Literal["distance", "support"] = "distance"
    """What the hinge of L_cd / L_global spares. distance: pulled points within `margin` cells of
    their nearest target. support: pulled points inside a cell of the targets' support (contrasted
    weight w' > 0), whatever their distance; outside it the whole distance counts. A slab's unseen
    underside lies about a cell under its seen top, so the distance hinge spares it; its cells
    carry no weight, so the support hinge pulls it up. With support, L_cd's reverse half counts
    nothing: targets lie in the support by construction."""
    reverse_weight: float = 1.0
    """Weight of L_cd's target → pulled-point half (eq. 7: 1). 0 makes L_cd one-sided: each pulled
    point still goes to its nearest target (unseen surfaces vanish), but no target drags its
    nearest pulled point to itself, which, where few queries land on the object, pulls ground
    toward it."""
    project_targets: bool = False
    """Move each drawn target onto the current surface (one pulling step, at most a cell): targets
    lie on the seen surface rather than anywhere in their cell, so a smaller margin does not pull
    the surface toward the jitter."""
    detach_pull_gradient: bool = False
    """Detach ∇f in the pulling step x_q = x − f ∇f/|∇f| (eq. 4); False lets both terms learn.
    Detached, the example (seed 0) meshed as fog: held-out PSNR 24.34 dB against 25.34 attached,
    raw Noise 66.6 % against 19.8 % (ablation of 2026-12-16)."""

    @property
    def target_count(self) -> int:
        """Targets x_t drawn per step: `targets`, else as many as `points`."""
        return self.targets or self.points


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 1500
    rays_per_step: int = 512
    learning_rate: float = 0.01
    variance_learning_rate: float = 0.001
    inv_s_floor_end: float = 0.0
    """A floor under inv_s that rises geometrically from its initial value (20) at step 0 to this
    at the last step (0: none, NeuS's free variance). A run whose inv_s sinks instead of rising
    keeps a fog-like density that meshes badly; the floor holds it to a sharpening surface."""
    warmup_steps: int = 100
    w_eikonal: float = 0.1
    w_curvature: float = 5e-4
    """Mean |Δf| at the samples (Neuralangelo); used where the backbone gives Δf (neuralangelo)."""
    seed: int = 0
    image_max_side: int = 320
    holdout_every: int = 8
    """Every n-th frame is held out for PSNR, never trained on."""
    psnr_max_side: int = 80
    """Held-out views are rendered at this size for PSNR (full renders cost minutes on a CPU)."""
    checkpoint_every: int = 250
    log_every: int = 25
    preview_every: int = 200
    """A normal-map preview of the first held-out view every this many steps (0: none)."""
    preview_max_side: int = 96
    final_preview_max_side: int = 256
    """The trained model's normal map of that view, once, at this size: the report's large preview."""
    model: FieldConfig = field(default_factory=FieldConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    hi_neus: HiNeusConfig = field(default_factory=HiNeusConfig)


def config_from_dict(data: dict) -> TrainConfig:
    """Rebuild a TrainConfig from its asdict() form (as the train stage writes it)."""
    model = dict(data["model"])
    model["grid"] = GridConfig(**model["grid"])
    return TrainConfig(**{**data, "model": FieldConfig(**model), "render": RenderConfig(**data["render"]),
                          "hi_neus": HiNeusConfig(**data["hi_neus"])})
