"""The CUDA check (issue #6, figure 6): one prepared script for a session that is lent a GPU.

Here, on the CPU, once (the data beside the checkout does not travel to the GPU machine):
    python benchmarks/cuda.py prepare ../shared/data/dtu_scan24 out/gpu-dtu24
runs the pipeline up to `normalize` and copies its output with JPEG images (7.2 MiB for DTU scan 24), so that
it can be carried. On the GPU machine (its image has torch, numpy, cv2 and rich):
    python3 benchmarks/cuda.py check out/gpu-dtu24 --out $OUT     (carry: out/gpu-dtu24)
1. parity: the same fields (initialised on the CPU) evaluated on the CPU and on CUDA at the same
   points: SDF, ∇f, colour and background agree;
2. a short training of a small config on each device: both learn (their rays differ: each device
   has its own random stream, so the losses are compared, not the trajectories);
3. the `full` preset's training on the capture, its step count cut to fit --minutes: steps/s,
   samples/s, peak GPU memory, final losses, held-out PSNR.
Writes cuda.json and cuda.md to --out.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import torch

ROOT = Path(__file__).resolve().parents[1]


def _alias_uninstalled_packages() -> None:
    """Run from a bare checkout (the GPU machine's image has no capture2mesh installed): map
    capture2mesh.stages / capture2mesh.pipelines onto stages/ and pipelines/, as pyproject does."""
    import importlib

    sys.path.insert(0, str(ROOT))
    for name in ("stages", "pipelines"):
        try:
            importlib.import_module(f"capture2mesh.{name}")
        except ImportError:
            sys.modules[f"capture2mesh.{name}"] = importlib.import_module(name)


def prepare(source: Path, destination: Path) -> None:
    # imported here only: run.py needs trimesh, which the GPU machine lacks
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from run import _pipeline

    with tempfile.TemporaryDirectory() as work:
        _, outcomes = _pipeline(source, Path(work), until="normalize", preset="full")
        normalized = outcomes["normalize"].folder
        transforms = json.loads((normalized / "transforms.json").read_text())
        (destination / "images").mkdir(parents=True, exist_ok=True)
        for frame in transforms["frames"]:
            jpeg = Path(frame["file_path"]).with_suffix(".jpg")
            cv2.imwrite(str(destination / jpeg), cv2.imread(str(normalized / frame["file_path"])),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])
            frame["file_path"] = str(jpeg)
        (destination / "transforms.json").write_text(json.dumps(transforms, indent=2))
        shutil.copy(normalized / "manifest.json", destination / "normalize-manifest.json")
    size = sum(p.stat().st_size for p in destination.rglob("*") if p.is_file())
    print(f"wrote {destination} ({size / 2**20:.1f} MiB, {len(transforms['frames'])} views)")


def field_parity(device: torch.device) -> dict:
    """Largest CPU–`device` differences of every field output at the same 4096 points."""
    from capture2mesh.neural.config import FieldConfig, GridConfig
    from capture2mesh.neural.fields import Fields

    torch.manual_seed(0)
    cpu = Fields(FieldConfig(gradient="analytic", grid=GridConfig(levels=8, log2_table=16, max_resolution=256,
                                                                   native=False)))
    gpu = Fields(cpu.sdf.config).to(device)
    gpu.load_state_dict(cpu.state_dict())
    points = torch.rand(4096, 3) * 1.6 - 0.8
    directions = torch.nn.functional.normalize(torch.randn(4096, 3), dim=-1)
    result = {}
    outputs = {}
    for name, fields, where in (("cpu", cpu, torch.device("cpu")), ("other", gpu, device)):
        x, d = points.to(where), directions.to(where)
        sdf, feature, gradient = fields.sdf.with_gradient(x, create_graph=False)
        normals = torch.nn.functional.normalize(gradient, dim=-1)
        color = fields.color(x, d, normals, feature)
        density, background = fields.background(x * 2.0, d)
        outputs[name] = {"sdf": sdf, "gradient": gradient, "color": color, "background_density": density,
                         "background_color": background}
    for key in outputs["cpu"]:
        result[key] = float((outputs["cpu"][key].detach() - outputs["other"][key].detach().cpu()).abs().max())
    return result


def short_training(capture: Path, device: torch.device, steps: int = 60) -> dict:
    from capture2mesh.neural.config import FieldConfig, GridConfig, TrainConfig
    from capture2mesh.neural.train import train

    config = TrainConfig(steps=steps, rays_per_step=512, image_max_side=200, preview_every=0, log_every=5,
                         checkpoint_every=10**6, psnr_max_side=60,
                         model=FieldConfig(gradient="analytic", grid=GridConfig(levels=8, log2_table=16,
                                                                                max_resolution=256, native=False)))
    with tempfile.TemporaryDirectory() as folder:
        _, result = train(capture, Path(folder), config, device)
    return {"device": device.type, "steps": steps, "seconds": result.seconds, "first_loss": result.history[0]["loss"],
            "last_loss": result.history[-1]["loss"], "psnr_holdout": result.psnr_holdout}


def full_preset_training(capture: Path, minutes: float, device: torch.device, probe_steps: int = 40,
                         max_steps: int | None = None) -> dict:
    from capture2mesh.neural.device import native_bfloat16
    from capture2mesh.neural.train import train
    from capture2mesh.pipelines.full import PIPELINE
    from capture2mesh.stages.train import TrainParams, train_config

    preset = next(step.params for step in PIPELINE.steps if step.stage.name == "train")
    config = replace(train_config(replace(TrainParams(), **preset), native_bfloat16(device)), preview_every=0,
                     checkpoint_every=10**6)
    with tempfile.TemporaryDirectory() as folder:  # the rate at this preset, from 40 steps
        _, probe = train(capture, Path(folder), replace(config, steps=probe_steps, holdout_every=0), device)
    budget_steps = int(probe_steps / max(probe.seconds, 1e-6) * minutes * 60)
    steps = min(max(100, min(config.steps, budget_steps)), max_steps or config.steps)
    scaled = replace(config, steps=steps,
                     hi_neus=replace(config.hi_neus, geo_start=min(config.hi_neus.geo_start, steps // 4)),
                     render=replace(config.render, anneal_steps=min(config.render.anneal_steps, steps // 4)))
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    with tempfile.TemporaryDirectory() as folder:
        _, result = train(capture, Path(folder), scaled, device)
    return {"preset_steps": config.steps, "steps": steps, "seconds": result.seconds,
            "steps_per_second": round(steps / result.seconds, 2), "samples_per_second": result.samples_per_second,
            "peak_gpu_memory_gb": round(torch.cuda.max_memory_allocated() / 2**30,
                                        2) if device.type == "cuda" else None,
            "psnr_holdout": result.psnr_holdout, "final_losses": result.losses, "config": asdict(scaled)["hi_neus"]}


def check(capture: Path, out: Path, minutes: float, device: torch.device) -> None:
    if device.type == "cuda" and not torch.cuda.is_available():
        sys.exit("No CUDA device is visible to torch: run this on the GPU machine.")
    _alias_uninstalled_packages()
    report = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
              "gpu": torch.cuda.get_device_name() if device.type == "cuda" else "none (a CPU smoke run)",
              "torch": torch.__version__, "python": platform.python_version(), "capture": str(capture)}
    report["parity_max_abs_difference"] = parity = field_parity(device)
    print(json.dumps(parity), flush=True)
    smoke = device.type == "cpu"  # the script checking itself here: the smallest sizes that run every line
    report["short_training"] = [short_training(capture, d, 12 if smoke else 60) for d in (torch.device("cpu"), device)]
    print(json.dumps(report["short_training"]), flush=True)
    report["full_preset"] = full_preset_training(capture, minutes, device, *((2, 3) if smoke else ()))
    report["parity_ok"] = all(value < 1e-3 for value in parity.values())
    # 12 steps are too few to learn (the loss is still at its start; 60 steps took DTU 24's from 0.30
    # to 0.11 on the CPU): a smoke run does not judge it
    report["both_learn"] = None if smoke else all(run["last_loss"] < run["first_loss"]
                                                  for run in report["short_training"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "cuda.json").write_text(json.dumps(report, indent=2) + "\n")
    full = report["full_preset"]
    lines = [f"# CUDA check {report['date']}", "", f"- GPU: {report['gpu']}, torch {report['torch']}",
             f"- capture: {capture}",
             f"- parity (max |CPU − CUDA|): {parity} → {'ok' if report['parity_ok'] else 'FAILED'}",
             f"- short training, both devices learn: {'not judged (smoke run)' if smoke else report['both_learn']} "
             f"({report['short_training']})",
             (f"- full preset: {full['steps']} of {full['preset_steps']} steps in {full['seconds']} s, "
              f"{full['steps_per_second']} steps/s, {full['samples_per_second']:.0f} samples/s, "
              f"peak {full['peak_gpu_memory_gb']} GB, held-out PSNR {full['psnr_holdout']}")]
    (out / "cuda.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    prep = commands.add_parser("prepare", help="Normalize a capture here and copy it small enough to carry.")
    prep.add_argument("source", type=Path)
    prep.add_argument("destination", type=Path)
    run = commands.add_parser("check", help="On the GPU machine: parity, short trainings, the full preset timed.")
    run.add_argument("capture", type=Path)
    run.add_argument("--out", type=Path, default=Path("."))
    run.add_argument("--minutes", type=float, default=5.0, help="Time for the full-preset training.")
    run.add_argument("--device", default="cuda", help="cpu: a smoke run of the script itself, without a GPU.")
    args = parser.parse_args()
    if args.command == "prepare":
        prepare(args.source, args.destination)
    else:
        check(args.capture, args.out, args.minutes, torch.device(args.device))


if __name__ == "__main__":
    main()
