"""Typed configs of the neural library. Every choice the paper leaves open is a field here.

A field made with `setting()` is a knob of the train stage too, under the same name (or its
`name=`), with this default, help and range: the stage's parameters are derived from these
classes (stages/train.py), and presets only override them. Plain fields are the library's
own choices, set in code.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

from capture2mesh.engine.params import setting


def refinement(default: Any, help: str, **valid: Any) -> Any:
    """A setting of the Hi-NeuS refinement: the plain backbone (hi_neus=false) never reads it, so
    it is out of that training's cache key. `valid`: minimum, maximum (as for `setting`)."""
    return setting(default, help, only_if="hi_neus", **valid)


@dataclass(frozen=True)
class GridConfig:
    levels: int = setting(8, "Grid levels of the ngp encoding.", minimum=1, maximum=32, name="grid_levels")
    features: int = 2
    log2_table: int = setting(16, "log2 entries per grid level.", minimum=8, maximum=24, name="grid_log2_table")
    """Hash-table size per level (2^n entries); coarse levels that fit are indexed densely."""
    base_resolution: int = 16
    max_resolution: int = setting(256, "Finest grid resolution.", minimum=2, maximum=8192, name="grid_max_resolution")
    native: bool = True
    """On the CPU, use the compiled kernels (native/grid.c, and native/mlp.c for the ngp backbone's
    SDF network); False runs the PyTorch paths (same math, slower)."""


@dataclass(frozen=True)
class FieldConfig:
    backbone: Literal["ngp", "neus", "neuralangelo"] = setting(
        "ngp", "ngp: grid encoding + small MLPs; neus: NeuS's 8×256 MLP; neuralangelo: the grid, numerical "
               "gradients, curvature loss, levels coarse to fine.")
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
    color_precision: Literal["float32", "auto", "bfloat16"] = setting(
        "float32", "The colour network's hidden layers: float32, or bfloat16 with float32 accumulation (auto: "
                   "bfloat16 where the hardware runs it natively). bfloat16 is faster, less accurate.")
    """Its output layer and the background network stay float32 (see docs/decisions.md). `auto` is
    resolved per device by `for_device`; left unresolved it runs float32."""
    grid: GridConfig = field(default_factory=GridConfig)
    gradient: Literal["analytic", "numerical"] = setting(
        "analytic", "How ∇f is computed: analytic (the exact chain rule; compiled kernels on the CPU) or "
                    "numerical (finite differences on 4 taps, the MLP run on each).")
    numerical_step: float = 0.0
    """Finite-difference step in unit-sphere units; 0: one finest grid cell (2 / max_resolution)."""
    activation: Literal["relu", "softplus"] = setting("relu",
                                                      "SDF-network activation (softplus for analytic gradients).")
    """softplus(β=100) has smooth second derivatives (for an analytic eikonal's double backward);
    ReLU is cheaper and enough where the compiled kernels or numerical derivatives take ∇f."""
    initial_levels: int = 4
    """neuralangelo: grid levels active at step 0; one more every `level_every` steps."""
    level_every: int = 100
    laplacian: bool = False
    """Numerical gradients: also evaluate the centre point, for Δf (curvature loss). Without it the
    SDF is the mean of the four taps (off by h²Δf/2, ≈ 1e-4 at the default step)."""


@dataclass(frozen=True)
class RenderConfig:
    coarse_samples: int = setting(24, "Stratified samples per ray (placement only, no gradients).",
                                  minimum=2, maximum=1024)
    fine_samples: int = setting(16, "Samples per ray placed by the coarse SDF.", minimum=0, maximum=1024)
    """Drawn from the coarse NeuS weights; rendered with gradients, with the coarse ones."""
    background_samples: int = setting(8, "NeRF++ background samples per ray.", minimum=0, maximum=1024)
    """Inverted-sphere samples per ray for what lies outside the unit sphere."""
    upsample_inv_s: float = 64.0
    """Sharpness used to place the fine samples (NeuS up-sampling's first round)."""
    anneal_steps: int = setting(500, "Cos-anneal length in steps.", minimum=0, maximum=10_000_000)
    """Early on, samples see the surface from both sides (NeuS)."""
    color_min_weight: float = setting(
        1e-4, "The colour network runs only on samples whose rendering weight exceeds this (0: on all); once "
              "the surface is sharp that skips most samples.", minimum=0, maximum=1)
    """A skipped sample would add less than this to its pixel."""
    skip_empty: bool = setting(
        True, "Run the SDF network's gradient pass only on samples the coarse pass finds near a surface, and one "
              "per ray anywhere: the others add next to nothing to the picture once the surface is sharp.")
    """How far counts as far: skip_margin, and rendering._far_from_surface."""
    skip_margin: float = 10.0
    """A skipped section's opacity is below e^−skip_margin (4.5e-5) at the current sharpness inv_s."""
    native: bool = True
    """On the CPU, the rendering weights (cosine, eq. 3, eq. 1) and the eikonal term (eq. 9) from
    the compiled kernels (native/render.c); False runs the PyTorch path (same math, slower)."""


@dataclass(frozen=True)
class HiNeusConfig:
    enabled: bool = setting(True, "The Hi-NeuS refinement; false trains the plain backbone (the baseline).",
                            name="hi_neus")
    buffer_resolution: int = refinement(
        128, "Hi-NeuS grid-buffer resolution in cells per side (32, 64 or 128): the pseudo-surface L_geo pulls "
             "towards is this fine.", minimum=8, maximum=512)
    refresh_every: int = refinement(10, "Steps accumulated before the buffer is refreshed.", minimum=1,
                                    maximum=100_000)
    """Eq. 5's window: each refresh averages the weights of about this many steps' rays."""
    buffer_average: Literal["rays", "samples"] = refinement(
        "samples", "What divides a buffer cell's summed weight (eq. 5's n_i): samples (its samples) or rays "
                   "(the rays with samples in it, Alg. 1's ray hits).")
    """Per sample, a surface seen at a grazing angle weighs less, as each ray spreads its weight
    over many samples there (hi_neus.GridBuffer)."""
    geo_contrast: float = refinement(
        1.0, "δ of the buffer's contrast w' = max(w + δ(w − mean w), 0) before targets are drawn (0: targets "
             "follow the averaged weights as they are).", minimum=0, maximum=100)
    geo_points: int = refinement(1024, "Pulled points x_q per step, and targets x_t unless geo_targets is set.",
                                 minimum=1, maximum=1_048_576)
    geo_targets: int = refinement(
        0, "Targets x_t drawn per step (0: geo_points); more targets lie closer together on a seen surface, so "
           "fewer of its points are pulled aside.", minimum=0, maximum=1_048_576)
    geo_queries: Literal["samples", "weights"] = refinement(
        "samples", "Ray samples pulled to the surface for L_geo: any (removes surfaces no view sees) or by "
                   "rendering weight.")
    """Any sample, uniformly, is Alg. 1's choice: a surface no view sees (the underside of a
    reconstructed floor) has samples near it but no targets, so L_cd removes it. By weight, only
    surfaces some ray sees now are refined."""
    geo_band: float = refinement(
        0.0, "Pull only ray samples within this many buffer cells of the surface (|f|; 0: any sample): far "
             "samples only test whether f is a distance.", minimum=0, maximum=1000)
    geo_start: int = refinement(400, "Step at which L_geo switches on.", minimum=0, maximum=10_000_000)
    """After the cos-anneal warm-up has shaped a first surface."""
    geo_stop: int = refinement(
        0, "Step from which L_geo is off again, the last steps left to the photometric loss (0: never).",
        minimum=0, maximum=10_000_000)
    """The buffer stops too."""
    w_geo: float = refinement(
        1.0, "L_geo weight (eq. 11), 0 to 10; the paper's 0.01–0.1 are for 300k steps, far more than a CPU "
             "budget.", minimum=0, maximum=100)
    w_surf: float = refinement(
        0.0, "Weight of L_surf (eq. 8: pulled points should have f = 0) inside L_geo; 0: off.", minimum=0, maximum=100)
    w_global: float = refinement(
        0.0, "Weight of L_global inside L_geo (eq. 7: the buffer's |f| should match the distance to the "
             "targets); 0: off.", minimum=0, maximum=100)
    geo_margin: float = refinement(
        1.0, "L_cd/L_global hinge in buffer cells: pulled points nearer the pseudo-surface than this are left "
             "to the photometric loss (0: eqs. 6–7 as written).", minimum=0, maximum=100)
    """The pseudo-surface is known only to a cell, so near it the photometric loss alone places the
    surface; only what lies farther (surfaces no view supports) is pulled. The hinge applies both
    ways: a target closer than this to its nearest pulled point costs nothing either."""
    geo_solid: float = refinement(
        12.0, "Spare the pulled points on the face of a solid this many buffer cells deep (f < 0 that far "
              "behind them along −∇f; 0: none, as the paper), such as the bottom an object stands on.",
        minimum=0, maximum=1000)
    """A thin shell's unseen side (a ground slab's underside, a few cells under its seen top) is
    still pulled away; a solid object's unseen bottom is left to close the shape (hi_neus.within_solid)."""
    geo_hinge: Literal["distance", "support"] = refinement(
        "distance", "What the hinge spares: distance (pulled points within geo_margin cells of their target) or "
                    "support (points inside the targets' cells, no margin elsewhere).")
    """A slab's unseen underside lies about a cell under its seen top, so the distance hinge spares
    it; its cells carry no weight, so the support hinge pulls it up. With support, L_cd's reverse
    half counts nothing: targets lie in the support by construction."""
    geo_reverse: float = refinement(
        0.0, "Weight of L_cd's target → pulled-point half (eq. 6: 1, bidirectional; 0: one-sided, each pulled "
             "point goes to its nearest target).", minimum=0, maximum=100)
    """One-sided, no target drags its nearest pulled point to itself, which, where few queries
    land on the object, would pull ground toward it."""
    geo_project: bool = refinement(
        False, "Move each drawn L_geo target onto the current surface (at most a buffer cell) before it pulls.")
    """Targets then lie on the seen surface rather than anywhere in their cell, so a smaller margin
    does not pull the surface toward the jitter."""
    detach_pull_gradient: bool = False
    """Detach ∇f in the pulling step x_q = x − f ∇f/|∇f| (eq. 4); False lets both terms learn
    (detached, the surface meshes as fog: docs/decisions.md)."""

    @property
    def target_count(self) -> int:
        """Targets x_t drawn per step: `geo_targets`, else as many as `geo_points`."""
        return self.geo_targets or self.geo_points


@dataclass(frozen=True)
class TrainConfig:
    steps: int = setting(1600, "Optimization steps (2–4 min on 2 CPU cores at the preview sizes).",
                         minimum=1, maximum=10_000_000)
    minutes: float = setting(
        0.0, "Training time in minutes on this machine (0: run `steps` steps): the step count is fitted to it "
             "and every schedule set in steps is scaled with it.", minimum=0, maximum=10_000)
    """The budget covers the training loop; loading the views and the final evaluation come on top
    (neural/budget.py). The cache key holds the budget, not the speed it was met at."""
    rays_per_step: int = setting(
        1024, "Rays per step that cross the unit sphere, over all training views; rays that miss it are drawn "
              "too and render only the background, with no SDF sample.", minimum=1, maximum=1_048_576)
    learning_rate: float = setting(0.01, "Adam learning rate (warm-up, then cosine decay).", minimum=1e-06, maximum=1)
    variance_learning_rate: float = 0.001
    inv_s_floor: float = setting(
        100.0, "A floor under the variance's inv_s, rising geometrically from 20 at step 0 to this at the last "
               "step (0: none, NeuS's free variance): no run meshes as fog.", minimum=0, maximum=100_000)
    """A run whose inv_s sinks instead of rising keeps a fog-like density that meshes badly; the
    floor holds it to a sharpening surface."""
    photo_exposure: bool = setting(
        True, "Learn a brightness gain per photo and colour channel (auto-exposure, flash, white balance), so that "
              "it is not learnt as colour or floaters. false: all photos exposed alike.")
    """The texture takes the photos' mean exposure, a held-out view the gain of its neighbours in
    capture order (neural/exposure.py)."""
    exposure_learning_rate: float = 0.001
    """Adam rate of the log gains (neural/exposure.py): a photo's gain can move by ±15 % in a few
    hundred steps, yet does not follow the noise of its few rays per step."""
    warmup_steps: int = 100
    w_eikonal: float = setting(0.1, "Eikonal loss weight (eq. 9).", minimum=0, maximum=100)
    w_curvature: float = 5e-4
    """Mean |Δf| at the samples (Neuralangelo); used where the backbone gives Δf (neuralangelo)."""
    seed: int = setting(0, "Random seed.", minimum=0, maximum=2_147_483_647)
    image_max_side: int = setting(320, "Training images are resized to this longest side.", minimum=16, maximum=8192)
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


PAPER_HI_NEUS = {"w_geo": 0.01, "w_surf": 0.1, "w_global": 0.1, "geo_margin": 0.0, "geo_solid": 0.0,
                 "geo_reverse": 1.0, "buffer_resolution": 64}
"""The refinement as eqs. 6–10 write it (flat setting names): L_cd both ways and unhinged, L_surf
and L_global on, nothing spared, the paper's weight and buffer size (the `paper` preset)."""


def for_device(config: TrainConfig, native_bfloat16: bool) -> TrainConfig:
    """`config` with color_precision `auto` resolved: bfloat16 only where the device runs it natively."""
    if config.model.color_precision != "auto":
        return config
    return replace(config, model=replace(config.model, color_precision="bfloat16" if native_bfloat16 else "float32"))


_OLD_NAMES = {"hi_neus": {"resolution": "buffer_resolution", "start_step": "geo_start", "stop_step": "geo_stop",
                          "queries": "geo_queries", "query_band": "geo_band", "margin": "geo_margin",
                          "solid_depth": "geo_solid", "margin_mode": "geo_hinge", "contrast": "geo_contrast",
                          "points": "geo_points", "targets": "geo_targets", "reverse_weight": "geo_reverse",
                          "project_targets": "geo_project"},
              "": {"inv_s_floor_end": "inv_s_floor"}}
"""Field names that train_config.json files of the train stage's version 10 may still carry
(a cached training is reused, not retrained): old name → name."""


def config_from_dict(data: dict) -> TrainConfig:
    """Rebuild a TrainConfig from its asdict() form (as the train stage writes it)."""
    def renamed(values: dict, section: str) -> dict:
        names = _OLD_NAMES.get(section, {})
        return {names.get(key, key): value for key, value in values.items()}

    top = renamed(data, "")
    model = dict(top["model"])
    model["grid"] = GridConfig(**model["grid"])
    return TrainConfig(**{**top, "model": FieldConfig(**model),
                          "render": RenderConfig(**top["render"]),
                          "hi_neus": HiNeusConfig(**renamed(top["hi_neus"], "hi_neus"))})
