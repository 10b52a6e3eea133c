"""train: fit the Hi-NeuS fields (SDF, colour, variance, background) to the normalized capture."""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from capture2mesh.engine import Stage, StageContext, runtime
from capture2mesh.engine.params import flat_params, nested_config
from capture2mesh.engine.report import Section, image, image_file, table
from capture2mesh.neural.config import TrainConfig, for_device


@dataclass(frozen=True)
class TrainRuntime:
    """The stage's own parameters: where and how fast it runs, never what it trains."""

    device: Literal["auto", "cpu", "cuda"] = runtime("auto", "auto: CUDA when available, else the CPU.")
    threads: int = runtime(0, "CPU threads for torch (0: the run's --threads, else all cores). Any count gives the "
                              "same model (neural/repeatable.py).", minimum=0, maximum=1024)


TrainParams = flat_params("TrainParams", TrainConfig, __name__, extra=TrainRuntime)
"""Every setting of the library's TrainConfig (declared there, capture2mesh/neural/config.py), flat,
then TrainRuntime's."""


def train_config(params: Any, native_bfloat16: bool = False) -> TrainConfig:
    """The library config of these stage parameters; `auto` precision resolves to bfloat16 only
    where the device runs it natively (`native_bfloat16`)."""
    return for_device(nested_config(TrainConfig, params), native_bfloat16)


def budget_figures(config: TrainConfig, result: Any) -> dict[str, Any]:
    """What a run fitted to --minutes became: the budget, the steps first estimated and run, the
    schedules they were scaled to."""
    return {"budget_minutes": config.minutes, "first_estimate_steps": result.first_estimate,
            "budget_used_percent": round(100 * result.seconds / (60 * config.minutes), 1),
            "schedule": {"warmup_steps": config.warmup_steps, "anneal_steps": config.render.anneal_steps,
                         "geo_start": config.hi_neus.geo_start, "geo_stop": config.hi_neus.geo_stop,
                         "refresh_every": config.hi_neus.refresh_every, "level_every": config.model.level_every}}


def what_it_bought(psnr_by_step: list[dict]) -> str | None:
    """The held-out PSNR the last quarter of the run added, in words: what its last minutes bought."""
    if len(psnr_by_step) < 2:
        return None
    before, end = psnr_by_step[-2], psnr_by_step[-1]
    gain = end["psnr_holdout"] - before["psnr_holdout"]
    trend = ("still rising: a longer budget (--minutes) should buy more" if gain >= 0.5
             else "levelling off" if gain < 0.1 else "rising slowly")
    return (f"{gain:+.2f} dB of held-out PSNR ({before['psnr_holdout']:.2f} → {end['psnr_holdout']:.2f}) in the "
            f"last {end['seconds'] - before['seconds']:.0f} s of training, {trend}")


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
    version = "17"  # 11: held-out PSNR during the run; 12–14: per-photo exposure; 15–17: far samples skipped
    summary = "Train the SDF and colour fields with Hi-NeuS (no masks)."
    Params = TrainParams
    inputs = ("normalize",)
    outputs = ("model.pt", "train_config.json", "train_log.jsonl", "previews/")
    gpu = True
    key_figures = ("steps", "seconds", "samples_per_second", "psnr_holdout", "bought")

    def run(self, ctx: StageContext, params: Any) -> dict[str, Any]:
        import torch

        from capture2mesh.neural.device import flush_denormals, native_bfloat16, resolve_device, retain_freed_memory
        from capture2mesh.neural.speed import remember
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
        from capture2mesh.neural.threads import ThreadGovernor

        governor = ThreadGovernor(torch.get_num_threads(), torch.set_num_threads) if device.type == "cpu" else None
        with ctx.progress("training", params.steps) as bar:
            began, seen = time.perf_counter(), {"first": 0, "last": 0}

            def on_step(step: int, terms: dict) -> None:
                if governor is not None:  # fewer threads while another process takes a core (neural/threads.py)
                    governor.after_step()
                if terms["steps"] != seen.get("total", params.steps):  # fitted to --minutes as it runs
                    seen["total"] = terms["steps"]
                    bar.set_total(terms["steps"])
                seen["first"] = seen["first"] or step  # a resumed run starts past 1
                rate = (step - seen["first"] + 1) * samples_per_step / max(time.perf_counter() - began, 1e-9)
                bar.advance(step - seen["last"], note=f"loss {terms['loss']:.4f} psnr {terms['psnr']:.1f} "
                                                      f"inv_s {terms['inv_s']:.0f} {rate / 1000:.0f}k samples/s")
                seen["last"] = step

            with flush_denormals(device), retain_freed_memory(device):
                fields, result = train(ctx.input("normalize"), ctx.resume_dir, config, device, on_step)
        remember(device.type, result.samples_per_second)  # for `capture2mesh pipelines`' expected times
        torch.save({"fields": fields.state_dict()}, ctx.output("model.pt"))
        config = result.config or config  # with a time budget: the step count and schedules it was fitted to
        ctx.output("train_config.json").write_text(json.dumps(config_dict(config), indent=2))
        log = ctx.resume_dir / "train_log.jsonl"
        ctx.output("train_log.jsonl").write_text(log.read_text() if log.exists() else "")
        previews = ctx.resume_dir / "previews"
        if previews.is_dir():
            shutil.copytree(previews, ctx.output("previews"))
        else:
            ctx.output_dir("previews")
        if result.exposure:
            darkest, brightest = result.exposure["exposure_gain_range"]
            ctx.log.info("the photos' exposure, evened out in the colours: the darkest %.3f×, the brightest %.3f× "
                         "the mean photo's", darkest, brightest)
        bought = what_it_bought(result.psnr_by_step)
        if bought:
            ctx.log.info("training bought %s; held-out PSNR by step: %s", bought, result.psnr_by_step)
        return {"device": device.type, "backend": backend, "color_precision": config.model.color_precision,
                "steps": result.steps, "seconds": result.seconds,
                "samples_per_second": result.samples_per_second, "psnr_holdout": result.psnr_holdout,
                "psnr_holdout_exposure_matched": result.psnr_holdout_exposure_matched,
                "psnr_by_step": result.psnr_by_step, **({"bought": bought} if bought else {}),
                **result.exposure,
                "holdout_views": result.holdout_views, "inv_s": round(result.inv_s, 2),
                "color_fraction": result.color_fraction, "sdf_fraction": result.sdf_fraction,
                "final_losses": result.losses, "resumed_from_step": result.resumed_from,
                "pixels_outside_sphere_percent": result.pixels_outside_sphere_percent,
                **({"thread_switches": governor.switches} if governor is not None else {}),
                **(budget_figures(config, result) if params.minutes else {})}

    @classmethod
    def expected_time(cls, params: Any) -> str | None:
        """The budget, or the preset's steps at the speed of the last training here (CPU or CUDA)."""
        from capture2mesh.neural.speed import expected_minutes

        if params.minutes:
            return f"about {params.minutes:g} min (the budget)"
        device = "cuda" if params.device == "cuda" else "cpu"
        minutes = expected_minutes(params.steps, params.rays_per_step * (params.coarse_samples + params.fine_samples),
                                   device)
        return f"about {minutes:.0f} min here for {params.steps} steps" if minutes else None

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        from capture2mesh.neural.plots import training_curves_png

        rows = [(k, figures[k]) for k in ("steps", "seconds", "samples_per_second", "psnr_holdout",
                                           "psnr_holdout_exposure_matched", "bought", "exposure_gain_range", "inv_s",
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
