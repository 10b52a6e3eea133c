"""The training loop, top to bottom like NeuS's: sample rays, render, losses, step.

    loss = L_rgb + w_eik · L_eik + w_geo · L_geo        (eq. 11; L_geo only with Hi-NeuS)
           + w_curv · mean |Δf|                           (Neuralangelo's curvature term, its backbone only)

L_rgb compares each pixel with its ray's colour at the photo's learned exposure (neural/exposure.py)
unless photo_exposure is off.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch

from capture2mesh.errors import StageFailed
from capture2mesh.neural import hi_neus
from capture2mesh.neural.budget import Budget, Pace
from capture2mesh.neural.config import TrainConfig
from capture2mesh.neural.data import RayBank, View, load_views, split_views
from capture2mesh.neural.exposure import Exposure, exposure_matched_error
from capture2mesh.neural.fields import Fields
from capture2mesh.neural.previews import normal_map, save_normal_map
from capture2mesh.neural.rendering import eikonal_loss, render_rays
from capture2mesh.neural.repeatable import fixed_order_mean

CHECKPOINT = "checkpoint.pt"
PSNR_CHECKS = (0.25, 0.5, 0.75)
"""Fractions of the run at which the held-out PSNR is measured besides the end: what each part of the
training bought (a few seconds of a CPU run)."""


@dataclass
class TrainResult:
    steps: int
    seconds: float
    samples_per_second: float
    losses: dict[str, float]
    inv_s: float
    color_fraction: float  # share of the last step's samples the colour network ran on
    psnr_holdout: float | None
    holdout_views: int
    resumed_from: int = 0
    history: list[dict] = field(default_factory=list)
    pixels_outside_sphere_percent: float = 0.0  # training pixels whose ray misses the unit sphere (background only)
    config: TrainConfig | None = None
    """The config the run ended with: with a time budget, its step count and schedules as fitted."""
    first_estimate: int = 0
    """With a time budget, the step count the calibration first estimated (the schedules' scale)."""
    psnr_by_step: list[dict] = field(default_factory=list)
    """The held-out PSNR at each of PSNR_CHECKS passed in this run and at the end: step, seconds, dB."""
    psnr_holdout_exposure_matched: float | None = None
    """The held-out PSNR with each half of a photo graded at the exposure fitted on its other half."""
    exposure: dict = field(default_factory=dict)
    """The learned per-photo gains (Exposure.figures); empty with photo_exposure off."""
    sdf_fraction: float = 1.0
    """The mean over this run's steps of the share of ray samples the SDF network ran on
    (RenderConfig.skip_empty skips the rest); samples_per_second counts every ray sample."""


def build_fields(config: TrainConfig, device: torch.device) -> Fields:
    """Fields initialised from the config's seed without touching the global RNG."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(config.seed)
        return Fields(config.model).to(device)


def learning_rate_factor(step: int, config: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to 0.05× (NeuS's schedule)."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(config.steps - config.warmup_steps, 1)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _save_checkpoint(path: Path, step: int, fields: Fields, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, refinement: hi_neus.Refinement | None,
                     exposure: Exposure | None, pace: Pace | None, steps: int) -> None:
    """Everything the next steps depend on, so that a resumed run takes the very steps the
    uninterrupted one would: the random generator's state and the refinement's buffer as well as
    the model and the optimizer."""
    state = {"step": step, "fields": fields.state_dict(), "optimizer": optimizer.state_dict(),
             "generator": generator.get_state()}
    if refinement is not None:
        state.update(refinement.state_dict())
    if exposure is not None:
        state["exposure"] = exposure.state_dict()
    if pace is not None:  # a budgeted run resumes with its schedule, its end and the time it has spent
        state["pace"] = {**pace.state(), "steps": steps}
    temporary = path.with_suffix(".tmp")
    torch.save(state, temporary)
    os.replace(temporary, path)  # atomic: a kill never leaves a half-written checkpoint


def _resume(path: Path, device: torch.device, fields: Fields, optimizer: torch.optim.Optimizer,
            generator: torch.Generator, refinement: hi_neus.Refinement | None,
            exposure: Exposure | None) -> tuple[int, dict | None]:
    """The step the checkpoint at `path` was taken after, everything restored to it (0 without one),
    and the pace of a budgeted run."""
    if not path.exists():
        return 0, None
    state = torch.load(path, map_location=device, weights_only=True)
    fields.load_state_dict(state["fields"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"].cpu())
    if refinement is not None:
        refinement.load_state_dict(state)
    if exposure is not None:
        exposure.load_state_dict(state["exposure"])
    return int(state["step"]), state.get("pace")


def train(capture: Path, resume_dir: Path, config: TrainConfig, device: torch.device,
          on_step: Callable[[int, dict], None] | None = None) -> tuple[Fields, TrainResult]:
    views = load_views(capture, config.image_max_side, device)
    training_views, held_out = split_views(views, config.holdout_every)
    bank = RayBank(training_views)
    fields = build_fields(config, device)
    variance = list(fields.variance.parameters())
    others = [p for name, p in fields.named_parameters() if not name.startswith("variance")]
    exposure = Exposure(len(training_views), device) if config.photo_exposure else None
    groups = [{"params": others, "lr": config.learning_rate},
              {"params": variance, "lr": config.variance_learning_rate}]
    if exposure is not None:
        groups.append({"params": list(exposure.parameters()), "lr": config.exposure_learning_rate})
    optimizer = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15, fused=True)  # one kernel per step
    base_rates = [group["lr"] for group in optimizer.param_groups]
    checkpoint = resume_dir / CHECKPOINT
    generator = torch.Generator(device).manual_seed(config.seed)
    # the Hi-NeuS add-on; the plain backbone has no R³ buffer to hold or checkpoint
    refinement = hi_neus.Refinement(config.hi_neus, device) if config.hi_neus.enabled else None
    start, paced = _resume(checkpoint, device, fields, optimizer, generator, refinement, exposure)
    history: list[dict] = []
    log_path = resume_dir / "train_log.jsonl"
    _keep_log_until(log_path, start)  # the steps after the checkpoint log their lines again
    samples_per_ray = config.render.coarse_samples + config.render.fine_samples
    preview = load_held_out(capture, held_out[:1], config.preview_max_side, device) if config.preview_every else []
    pace = None
    if config.minutes > 0:  # the step count fitted to the budget as the run goes (neural/budget.py)
        pace = Pace(config, Budget(config.minutes * 60, paced["spent_s"] if paced else 0.0), start, paced)
        config = pace.resumed(int(paced["steps"])) if paced and paced.get("scheduled_for") else pace.initial(config)
        if refinement is not None:
            refinement.config = config.hi_neus
    evaluation = load_held_out(capture, held_out, config.psnr_max_side, device) if held_out else []

    names = ([v.name for v in views], [v.name for v in training_views], [v.name for v in evaluation])

    def held_out_gains() -> torch.Tensor | None:  # each held-out photo at its neighbours' exposure
        return None if exposure is None else exposure.for_unseen(*names).detach()

    checks = [fraction for fraction in PSNR_CHECKS if fraction * config.steps > start]
    psnr_by_step: list[dict] = []
    began, last = time.perf_counter(), {}
    step, evaluated_share = start, 0.0
    while step < config.steps:
        for group, rate in zip(optimizer.param_groups, base_rates):
            group["lr"] = rate * learning_rate_factor(step, config)
        origins, directions, target, photo = bank.sample(config.rays_per_step, generator)
        anneal = min(1.0, step / max(config.render.anneal_steps, 1))
        if config.model.backbone == "neuralangelo":  # coarse-to-fine: one more grid level every level_every steps
            fields.sdf.encoding.active_levels = min(config.model.grid.levels,
                                                    config.model.initial_levels + step // config.model.level_every)
        out = render_rays(fields, origins, directions, config.render, anneal, generator)
        color = out.color if exposure is None else exposure.expose(out.color, photo)

        loss_rgb = (color - target).abs().mean()  # L1, as NeuS (eq. 2 uses L2; L1 is robuster)
        # eq. 9 over every ray sample, a skipped one counting 0 (docs/decisions.md: skip_empty)
        loss_eik = eikonal_loss(out.evaluated_gradients(), config.render.native) * out.sdf_fraction
        loss = loss_rgb + config.w_eikonal * loss_eik
        terms = {"rgb": loss_rgb.item(), "eikonal": loss_eik.item(), "color_fraction": out.color_fraction,
                 "sdf_fraction": out.sdf_fraction}
        evaluated_share += out.sdf_fraction
        if out.laplacian is not None and config.w_curvature > 0:
            loss_curvature = fixed_order_mean(out.laplacian.abs())
            loss = loss + config.w_curvature * loss_curvature
            terms["curvature"] = loss_curvature.item()

        if refinement is not None and refinement.running(step):  # Hi-NeuS: + w_geo · L_geo (eq. 11)
            refinement.record(out)
            geo = refinement.loss(fields.sdf, out, step, generator)
            if geo is not None:
                loss = loss + geo[0]
                terms.update(geo[1])
            refinement.refresh_if_due(step)

        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        inv_s = fields.variance.inv_s().detach().item()
        if not torch.isfinite(loss) or not math.isfinite(inv_s) or inv_s > 1e5:
            raise StageFailed(
                f"Training diverged at step {step} (loss {float(loss.detach()):.4g}, inv_s {inv_s:.4g}).",
                "Run again with a lower learning rate (--set train.learning_rate=0.005) or another seed "
                "(--set train.seed=1).")
        optimizer.step()
        if config.inv_s_floor > 0:  # projected step: v ≥ log(floor) / 10, as inv_s = exp(10 v)
            floor = inv_s_floor_at(step + 1, config, fields.variance.initial_inv_s)
            with torch.no_grad():
                fields.variance.v.clamp_(min=math.log(floor) / 10.0)
        terms.update(step=step + 1, steps=config.steps, loss=loss.detach().item(), inv_s=inv_s,
                     psnr=(-10 * torch.log10(((color.detach() - target) ** 2).mean())).item())
        last = terms
        if (step + 1) % config.log_every == 0 or step + 1 == config.steps:
            history.append(terms)
            with open(log_path, "a") as handle:
                handle.write(json.dumps(terms) + "\n")
        if (step + 1) % config.checkpoint_every == 0:
            _save_checkpoint(checkpoint, step + 1, fields, optimizer, generator, refinement, exposure, pace,
                             config.steps)
        if preview and (step + 1) % config.preview_every == 0:
            save_normal_map(resume_dir / "previews" / f"step_{step + 1:06d}.png",
                            normal_map(fields, preview[0], config.render))
        if on_step:
            on_step(step + 1, terms)
        step += 1
        if pace is not None:
            config = pace.after(step, config)
            if refinement is not None:
                refinement.config = config.hi_neus
        if evaluation and checks and step >= checks[0] * config.steps and step < config.steps:
            checks.pop(0)
            psnr_by_step.append(_psnr_row(step, time.perf_counter() - began,
                                          held_out_psnr(fields, evaluation, config, held_out_gains())[0]))
    seconds = time.perf_counter() - began
    steps_run = config.steps - start
    if preview:
        final = load_held_out(capture, held_out[:1], config.final_preview_max_side, device)[0]
        save_normal_map(resume_dir / "previews" / "final.png", normal_map(fields, final, config.render))
    psnr, matched = held_out_psnr(fields, evaluation, config, held_out_gains()) if evaluation else (None, None)
    if psnr is not None:
        psnr_by_step.append(_psnr_row(config.steps, seconds, psnr))
    return fields, TrainResult(
        config.steps, round(seconds, 2),
        round(steps_run * config.rays_per_step * samples_per_ray / max(seconds, 1e-9), 1),
        {k: round(v, 6) for k, v in last.items() if isinstance(v, float) and not k.endswith("_fraction")},
        fields.variance.inv_s().detach().item(), round(last.get("color_fraction", 1.0), 3), psnr, len(held_out),
        start, history, round(100 * len(bank.missing) / len(bank.rgb), 1), config,
        pace.first_estimate if pace is not None else 0, psnr_by_step, matched,
        exposure.figures([view.name for view in training_views]) if exposure is not None else {},
        round(evaluated_share / max(steps_run, 1), 3))


def _psnr_row(step: int, seconds: float, psnr: float) -> dict:
    return {"step": step, "seconds": round(seconds, 1), "psnr_holdout": round(psnr, 2)}


def _keep_log_until(log_path: Path, step: int) -> None:
    """Drop the log's lines past `step`: a resumed run then writes the log an uninterrupted one does."""
    if log_path.exists():
        lines = log_path.read_text().splitlines(keepends=True)
        log_path.write_text("".join(line for line in lines if line.strip() and json.loads(line)["step"] <= step))


def inv_s_floor_at(step: int, config: TrainConfig, initial: float) -> float:
    """TrainConfig.inv_s_floor's floor at `step`: geometric from `initial` to the end value."""
    progress = min(step / max(config.steps, 1), 1.0)
    return initial * (config.inv_s_floor / initial) ** progress


def load_held_out(capture: Path, held_out: list[View], max_side: int, device: torch.device) -> list[View]:
    """The held-out views again, at a (smaller) evaluation resolution."""
    names = {view.name for view in held_out}
    return [v for v in load_views(capture, max_side, device) if v.name in names]


def render_view(fields: Fields, view: View, config: TrainConfig, chunk: int = 2048) -> torch.Tensor:
    """The view's image as the fields render it (H·W × 3), in chunks of rays. The sample jitter
    comes from a generator seeded per view: every evaluation of a model gives the same figure, and
    two models compared on a view see the same sample offsets."""
    generator = torch.Generator(view.origins.device).manual_seed(0)
    colors = []
    for o, d in zip(view.origins.split(chunk), view.directions.split(chunk)):
        colors.append(render_rays(fields, o, d, config.render, 1.0, generator, create_graph=False).color.detach())
    return torch.cat(colors)


def held_out_psnr(fields: Fields, views: list[View], config: TrainConfig,
                  gains: torch.Tensor | None = None) -> tuple[float, float]:
    """PSNR over every pixel of the held-out views (no masks: the whole mask-free frame), rendered at
    `gains` (views × 3; None: the photos' mean exposure); and the same PSNR with each half of a
    photo graded at the exposure fitted on its other half (exposure_matched_error)."""
    errors, matched = [], []
    for i, view in enumerate(views):
        render = render_view(fields, view, config).reshape(view.rgb.shape)
        if gains is not None:
            render = render * gains[i]
        errors.append(((render - view.rgb) ** 2).mean())
        matched.append(exposure_matched_error(render, view.rgb))
    return tuple(float(-10 * torch.log10(torch.stack(e).mean())) for e in (errors, matched))


def config_dict(config: TrainConfig) -> dict:
    return asdict(config)
