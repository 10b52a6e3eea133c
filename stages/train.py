"""train: fit the Hi-NeuS fields (SDF, colour, variance, background) to the normalized capture."""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from capture2mesh.engine import Stage, StageContext, runtime, setting
from capture2mesh.engine.report import Section, image, image_file, table
from capture2mesh.neural.config import FieldConfig, GridConfig, HiNeusConfig, RenderConfig, TrainConfig


def refinement(default: Any, help: str, **valid: Any) -> Any:
    """A setting of the Hi-NeuS refinement: the plain backbone (hi_neus=false) never reads it, so
    it is out of that training's cache key. `valid`: its minimum and maximum, as for `setting`."""
    return setting(default, help, only_if="hi_neus", **valid)


@dataclass(frozen=True)
class TrainParams:
    backbone: Literal["ngp", "neus", "neuralangelo"] = setting(
        "ngp", "ngp: grid encoding + small MLPs; neus: NeuS's 8×256 MLP; neuralangelo: the grid, numerical "
               "gradients, curvature loss, levels coarse to fine.")
    gradient: Literal["analytic", "numerical"] = setting(
        "analytic", "How ∇f is computed: analytic (the exact chain rule; compiled kernels on the CPU) or "
                    "numerical (finite differences on 4 taps, the MLP run on each).")
    activation: Literal["relu", "softplus"] = setting("relu", "SDF-network activation (softplus for analytic gradients).")
    color_precision: Literal["float32", "auto", "bfloat16"] = setting(
        "float32", "The colour network's hidden layers: float32, or bfloat16 with float32 accumulation (auto: "
                   "bfloat16 where the hardware runs it natively). bfloat16 is faster, less accurate.")
    steps: int = setting(1600, "Optimization steps (2–4 min on 2 CPU cores at the preview sizes).",
                         minimum=1, maximum=10_000_000)
    rays_per_step: int = setting(
        1024, "Rays per step that cross the unit sphere, over all training views; rays that miss it are drawn "
              "too and render only the background, with no SDF sample.", minimum=1, maximum=1_048_576)
    learning_rate: float = setting(0.01, "Adam learning rate (warm-up, then cosine decay).", minimum=1e-06, maximum=1)
    grid_levels: int = setting(8, "Grid levels of the ngp encoding.", minimum=1, maximum=32)
    grid_log2_table: int = setting(16, "log2 entries per grid level.", minimum=8, maximum=24)
    grid_max_resolution: int = setting(256, "Finest grid resolution.", minimum=2, maximum=8192)
    coarse_samples: int = setting(24, "Stratified samples per ray (placement only, no gradients).",
                                  minimum=2, maximum=1024)
    fine_samples: int = setting(16, "Samples per ray placed by the coarse SDF.", minimum=0, maximum=1024)
    background_samples: int = setting(8, "NeRF++ background samples per ray.", minimum=0, maximum=1024)
    color_min_weight: float = setting(
        1e-4, "The colour network runs only on samples whose rendering weight exceeds this (0: on all); once "
              "the surface is sharp that skips most samples.", minimum=0, maximum=1)
    anneal_steps: int = setting(500, "Cos-anneal length in steps.", minimum=0, maximum=10_000_000)
    inv_s_floor: float = setting(100.0, "A floor under the variance's inv_s, rising geometrically from 20 at "
                                        "step 0 to this at the last step (0: none, NeuS's free variance): no "
                                        "run meshes as fog.",
                                        minimum=0, maximum=100_000)
    w_eikonal: float = setting(0.1, "Eikonal loss weight (eq. 11).", minimum=0, maximum=100)
    hi_neus: bool = setting(True, "The Hi-NeuS refinement; false trains the plain backbone (the baseline).")
    buffer_resolution: int = refinement(
        128, "Hi-NeuS grid-buffer resolution in cells per side (32, 64 or 128): the pseudo-surface L_geo pulls "
             "towards is this fine.", minimum=8, maximum=512)
    refresh_every: int = refinement(10, "Steps accumulated before the buffer is refreshed.", minimum=1, maximum=100_000)
    buffer_average: Literal["rays", "samples"] = refinement(
        "samples", "What divides a buffer cell's summed weight (eq. 6's n_i): samples (its samples) or rays "
                   "(the rays with samples in it, Alg. 1's ray hits).")
    geo_start: int = refinement(400, "Step at which L_geo switches on.", minimum=0, maximum=10_000_000)
    geo_stop: int = refinement(0, "Step from which L_geo is off again, the last steps left to the photometric "
                                  "loss (0: never).",
                                  minimum=0, maximum=10_000_000)
    w_geo: float = refinement(1.0, "L_geo weight (eq. 12), 0 to 10; the paper's 0.01–0.1 are for 300k steps, "
                                   "far more than a CPU budget.", minimum=0, maximum=100)
    geo_queries: Literal["samples", "weights"] = refinement(
        "samples", "Ray samples pulled to the surface for L_geo: any (removes surfaces no view sees) or by rendering weight.")
    geo_band: float = refinement(0.0, "Pull only ray samples within this many buffer cells of the surface (|f|; "
                                      "0: any sample): far samples only test whether f is a distance.",
                                      minimum=0, maximum=1000)
    geo_margin: float = refinement(1.0, "L_cd/L_global hinge in buffer cells: pulled points nearer the "
                                        "pseudo-surface than this are left to the photometric loss (0: eqs. 7–8 "
                                        "as written).",
                                        minimum=0, maximum=100)
    geo_solid: float = refinement(
        12.0, "Spare the pulled points on the face of a solid this many buffer cells deep (f < 0 that far "
              "behind them along −∇f; 0: none, as the paper), such as the bottom an object stands on.",
              minimum=0, maximum=1000)
    geo_hinge: Literal["distance", "support"] = refinement(
        "distance", "What the hinge spares: distance (pulled points within geo_margin cells of their target) or "
                    "support (points inside the targets' cells, no margin elsewhere).")
    geo_reverse: float = refinement(0.0, "Weight of L_cd's target → pulled-point half (eq. 7: 1, bidirectional; "
                                         "0: one-sided, each pulled point goes to its nearest target).",
                                         minimum=0, maximum=100)
    geo_project: bool = refinement(
        False, "Move each drawn L_geo target onto the current surface (at most a buffer cell) before it pulls.")
    geo_points: int = refinement(1024, "Pulled points x_q per step, and targets x_t unless geo_targets is set.",
                                 minimum=1, maximum=1_048_576)
    geo_targets: int = refinement(0, "Targets x_t drawn per step (0: geo_points); more targets lie closer "
                                     "together on a seen surface, so fewer of its points are pulled aside.",
                                     minimum=0, maximum=1_048_576)
    geo_contrast: float = refinement(1.0, "δ of the buffer's contrast w' = max(w + δ(w − mean w), 0) before targets are drawn "
                                          "(0: targets follow the averaged weights as they are).",
                                          minimum=0, maximum=100)
    w_surf: float = refinement(0.0, "Weight of L_surf (eq. 9: pulled points should have f = 0) inside L_geo. 0 by default: at our "
                                    "budgets 0.1 cost 0.5 dB of the object's PSNR and raised its masked Chamfer by 12 %.",
                                    minimum=0, maximum=100)
    w_global: float = refinement(0.0, "Weight of L_global inside L_geo (eq. 8: the buffer's |f| should match "
                                      "the distance to the targets); 0: off.",
                                      minimum=0, maximum=100)
    image_max_side: int = setting(320, "Training images are resized to this longest side.", minimum=16, maximum=8192)
    seed: int = setting(0, "Random seed.", minimum=0, maximum=2_147_483_647)
    device: Literal["auto", "cpu", "cuda"] = runtime("auto", "auto: CUDA when available, else the CPU.")
    threads: int = runtime(0, "CPU threads for torch (0: the run's --threads, else all cores). Any count gives the same "
                              "model (neural/repeatable.py).", minimum=0, maximum=1024)


def train_config(params: TrainParams, native_bfloat16: bool = False) -> TrainConfig:
    """The library config of these stage parameters; `auto` precision resolves to bfloat16 only
    where the device runs it natively (`native_bfloat16`)."""
    base = TrainConfig()
    precision = params.color_precision if params.color_precision != "auto" else (
        "bfloat16" if native_bfloat16 else "float32")
    return replace(
        base, steps=params.steps, rays_per_step=params.rays_per_step, learning_rate=params.learning_rate,
        w_eikonal=params.w_eikonal, seed=params.seed, image_max_side=params.image_max_side,
        inv_s_floor_end=params.inv_s_floor,
        model=FieldConfig(backbone=params.backbone, gradient=params.gradient, activation=params.activation,
                          color_precision=precision, grid=GridConfig(
            levels=params.grid_levels, log2_table=params.grid_log2_table,
            max_resolution=params.grid_max_resolution)),
        render=RenderConfig(coarse_samples=params.coarse_samples, fine_samples=params.fine_samples,
                            background_samples=params.background_samples, anneal_steps=params.anneal_steps,
                            color_min_weight=params.color_min_weight),
        hi_neus=hi_neus_config(params),
    )


def hi_neus_config(params: TrainParams) -> HiNeusConfig:
    """The refinement's config; the plain backbone reads none of its settings (they are
    only_if="hi_neus", out of its cache key), so it gets the library's defaults, switched off."""
    if not params.hi_neus:
        return HiNeusConfig(enabled=False)
    return HiNeusConfig(
        enabled=True, resolution=params.buffer_resolution, refresh_every=params.refresh_every,
        buffer_average=params.buffer_average, start_step=params.geo_start, stop_step=params.geo_stop,
        w_geo=params.w_geo, queries=params.geo_queries, query_band=params.geo_band, margin=params.geo_margin,
        solid_depth=params.geo_solid, margin_mode=params.geo_hinge, contrast=params.geo_contrast,
        points=params.geo_points, targets=params.geo_targets, w_surf=params.w_surf, w_global=params.w_global,
        reverse_weight=params.geo_reverse, project_targets=params.geo_project)


def kernel_backend(device_type: str) -> tuple[str, str | None]:
    """What runs the training's inner loops — 'cuda', 'compiled C kernels' or 'pytorch' (no C
    compiler: the same steps on PyTorch's own ops, about 5× slower) — and the warning for the last."""
    from capture2mesh.neural.native import library as native

    if device_type != "cpu":
        return device_type, None
    if native.load() is not None:
        return "compiled C kernels", None
    return "pytorch", (f"the compiled kernels could not be built ({native.load_error()}), so training runs on "
                       "PyTorch's own ops, about 5× slower. Install a C compiler (e.g. `apt-get install gcc`) "
                       "and run again.")


class TrainStage(Stage):
    name = "train"
    version = "10"  # 10: the same model on any thread count (rounding moved from 9)
    summary = "Train the SDF and colour fields with Hi-NeuS (no masks)."
    Params = TrainParams
    inputs = ("normalize",)
    outputs = ("model.pt", "train_config.json", "train_log.jsonl", "previews/")
    gpu = True
    key_figures = ("steps", "seconds", "samples_per_second", "psnr_holdout")

    def run(self, ctx: StageContext, params: TrainParams) -> dict[str, Any]:
        import torch

        from capture2mesh.neural.device import flush_denormals, native_bfloat16, resolve_device, retain_freed_memory
        from capture2mesh.neural.train import config_dict, train

        if params.threads:
            torch.set_num_threads(params.threads)
        device = resolve_device(params.device)
        backend, slow = kernel_backend(device.type)
        if slow:
            ctx.warn(slow)
        config = train_config(params, native_bfloat16(device))
        assert ctx.resume_dir is not None
        ctx.resume_dir.mkdir(parents=True, exist_ok=True)  # checkpoints: a killed run resumes here
        samples_per_step = params.rays_per_step * (params.coarse_samples + params.fine_samples)
        with ctx.progress("training", params.steps) as bar:
            began, seen = time.perf_counter(), {"first": 0, "last": 0}

            def on_step(step: int, terms: dict) -> None:
                seen["first"] = seen["first"] or step  # a resumed run starts past 1
                rate = (step - seen["first"] + 1) * samples_per_step / max(time.perf_counter() - began, 1e-9)
                bar.advance(step - seen["last"], note=f"loss {terms['loss']:.4f} psnr {terms['psnr']:.1f} "
                                                      f"inv_s {terms['inv_s']:.0f} {rate / 1000:.0f}k samples/s")
                seen["last"] = step

            with flush_denormals(device), retain_freed_memory(device):
                fields, result = train(ctx.input("normalize"), ctx.resume_dir, config, device, on_step)
        torch.save({"fields": fields.state_dict()}, ctx.output("model.pt"))
        ctx.output("train_config.json").write_text(json.dumps(config_dict(config), indent=2))
        log = ctx.resume_dir / "train_log.jsonl"
        ctx.output("train_log.jsonl").write_text(log.read_text() if log.exists() else "")
        previews = ctx.resume_dir / "previews"
        if previews.is_dir():
            shutil.copytree(previews, ctx.output("previews"))
        else:
            ctx.output_dir("previews")
        return {"device": device.type, "backend": backend, "color_precision": config.model.color_precision, "steps": result.steps, "seconds": result.seconds,
                "samples_per_second": result.samples_per_second, "psnr_holdout": result.psnr_holdout,
                "holdout_views": result.holdout_views, "inv_s": round(result.inv_s, 2),
                "color_fraction": result.color_fraction,
                "final_losses": result.losses, "resumed_from_step": result.resumed_from,
                "pixels_outside_sphere_percent": result.pixels_outside_sphere_percent}

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        from capture2mesh.neural.plots import training_curves_png

        rows = [(k, figures[k]) for k in ("steps", "seconds", "samples_per_second", "psnr_holdout", "inv_s",
                                           "pixels_outside_sphere_percent", "device")
                if k in figures]
        previews = "".join(image_file(path, "normals", caption=f"step {int(path.stem.split('_')[1])}")
                           for path in sorted((folder / "previews").glob("step_*.png")))
        final = folder / "previews" / "final.png"
        large = (image_file(final, "normals", caption="normals of a held-out view, trained") if final.is_file()
                 else "")
        return [Section("Training", image(training_curves_png(folder / "train_log.jsonl"), alt="training curves")
                        + table(rows, ("figure", "value")) + large
                        + (f"<p>Normals of a held-out view while training</p><div class=\"grid\">{previews}</div>"
                           if previews else ""))]
