"""The paper's comparison at the preview preset: plain backbone vs Hi-NeuS, same budget, same seed.

Scenes: the bundled example and the shared duck and bunny rendered with the same camera path
(exact ground truth: unmasked and masked Chamfer, Noise%, completeness); DTU scans 24 and 37 from
../shared/data, trained mask-free (Noise% from the masks, PSNR; no GT geometry exists here).
Every number is measured on the raw extraction (the paper's protocol) and, for the synthetic
scenes, also on the cleaned, exported mesh (mask-free object isolation).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import trimesh

from capture2mesh.engine.runner import stage_folder
from capture2mesh.errors import UserFacingError
from capture2mesh.evaluation.evaluate import load_cameras
from capture2mesh.evaluation.metrics import cull_by_visual_hull
from capture2mesh.evaluation.synthetic import grade
from capture2mesh.synthetic.render import ExampleSpec, render_example

SHARED = Path(os.environ.get("CAPTURE2MESH_SHARED") or Path(__file__).resolve().parents[1].parent / "shared") / "data"
"""The shared data: `../shared/data` beside the checkout, or under $CAPTURE2MESH_SHARED (e.g. for a
worktree elsewhere)."""
MESHES = {"duck": (SHARED / "meshes" / "duck" / "duck.obj", "y"),
          "bunny": (SHARED / "meshes" / "bunny" / "StanfordBunny.ply", "z"),
          "bunny-side": (SHARED / "meshes" / "bunny" / "StanfordBunny.ply", "y")}
"""Each mesh with the axis that is up in the render. The bunny scan is z-up (its flat, open base
lies at z ≈ 0): "bunny" stands on its base. "bunny-side" reads it as y-up, as the bench's "bunny"
did by mistake until 2026-12-16, so it lies on a rounded flank with its ears sideways and its open
base facing the cameras: an object resting on a curved side. Where its surface curves under the
body towards the contact, seen only at grazing angles, the reconstruction drops a wall to the floor."""
VARIANTS = {"plain (ngp)": {"hi_neus": "false"}, "Hi-NeuS (ngp)": {"hi_neus": "true"}}
EXTRA_SEEDS = (1, 2)
"""The example is also trained with these seeds (same frames and poses): in the bench of 955862a the
plain backbone's held-out PSNR ranged over 1.5 dB across seeds 0–2, more than the methods differ."""
# The paper's Table 1 (DTU, NeuS backbone): Noise%, PSNR, unmasked and masked CD (mm).
PAPER = {
    "dtu_scan24": {"NeuS": (40.75, 25.82, 1.59, 0.93), "Hi-NeuS(NeuS)": (34.02, 26.24, 0.96, 0.77)},
    "dtu_scan37": {"NeuS": (60.50, 23.64, 1.98, 1.07), "Hi-NeuS(NeuS)": (3.74, 23.79, 0.93, 0.90)},
}


@dataclass
class Outcome:
    """A finished stage of a benchmark run: its folder and manifest."""

    folder: Path
    manifest: dict


def _run(source: Path, work: Path, train: dict[str, str], until: str | None = None) -> tuple[float, dict]:
    """The preview pipeline in its own process (`capture2mesh run --summary`), so that each stage's
    peak memory is its own and not what earlier scenes left in this process."""
    summary = work.parent / f"{work.name}-summary.json"
    command = [sys.executable, "-m", "capture2mesh", "--quiet", "run", str(source), "--work", str(work),
               "--preset", "preview", *(f"--set=train.{k}={v}" for k, v in train.items()),
               *(["--until", until] if until else []), "--summary", str(summary)]
    started = time.perf_counter()
    finished = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if finished.returncode != 0:
        tail = (finished.stdout + finished.stderr).strip().splitlines()[-3:]
        raise UserFacingError(f"`capture2mesh run` exited with {finished.returncode}: {' '.join(tail)}")
    outcomes = {}
    for stage in json.loads(summary.read_text())["stages"]:
        folder = stage_folder(work, stage["stage"], stage["key"])
        outcomes[stage["stage"]] = Outcome(folder, json.loads((folder / "manifest.json").read_text()))
    return seconds, outcomes


def _guarded(label: str, measure) -> list[dict]:
    """One scene's rows; a scene that fails is a row with its error, never the end of the suite."""
    try:
        return measure()
    except UserFacingError as error:
        return [{"benchmark": label, "seconds": None, "error": error.paragraph()}]


def _training(outcomes: dict, work: Path, masks: Path | None = None) -> dict:
    """Training figures, and the held-out PSNR over the object's pixels (the paper's and
    Neuralangelo's protocol; the masks are the capture's own, never used to train)."""
    import torch

    from capture2mesh.evaluation.psnr import held_out_psnr

    train = outcomes["train"].manifest
    psnr = held_out_psnr(work, masks, 160, torch.device("cpu"))  # the run just finished: run.json is its
    return {"train_s": train["figures"]["seconds"], "samples_per_s": train["figures"]["samples_per_second"],
            "psnr_holdout_db": round(train["figures"]["psnr_holdout"], 2), "train_peak_mb": train["peak_rss_mb"],
            "psnr_masked_db": psnr["psnr_masked"]}


def synthetic_rows(scene: str, capture: Path, work: Path, train: dict[str, str], export: bool = True,
                   variants: dict[str, dict[str, str]] = VARIANTS) -> list[dict]:
    """Each method on a rendered capture: raw-mesh figures and, with `export`, the exported mesh's."""
    rows = []
    for label, variant in variants.items():
        try:  # one method failing leaves the other's row
            seconds, outcomes = _run(capture / "video.mp4", work, {**train, **variant},
                                     until=None if export else "extract")
        except UserFacingError as error:
            rows.append({"benchmark": f"{scene}: {label}", "seconds": None, "error": error.paragraph()})
            continue
        transforms = outcomes["normalize"].folder / "transforms.json"
        raw = grade(trimesh.load(outcomes["extract"].folder / "raw.ply", process=False), capture, transforms)
        row = {"benchmark": f"{scene}: {label}", "seconds": round(seconds, 1),
               **_training(outcomes, work, capture / "masks"),
               "unmasked_cd_pct_diag": raw["unmasked_chamfer_pct_diagonal"],
               "masked_cd_pct_diag": raw["masked_chamfer_pct_diagonal"],
               "noise_pct_raw": raw["noise_percent"], "raw_faces": raw["faces"]}
        if export:
            cleaned = grade(trimesh.load(outcomes["cleanup"].folder / "mesh.ply", process=False), capture, transforms)
            row.update(export_noise_pct=cleaned["noise_percent"],
                       export_completeness_1pct=cleaned["completeness_1pct"],
                       export_completeness_seen_1pct=cleaned["completeness_seen_1pct"],
                       export_masked_cd_pct_diag=cleaned["masked_chamfer_pct_diagonal"], export_faces=cleaned["faces"],
                       export_sparse_support_pct=outcomes["cleanup"].manifest["figures"].get(
                           "sparse_support_kept_percent"))
        rows.append(row)
    if scene == "example" and "error" not in rows[-1]:
        rows.append(extraction_row(outcomes))
    return rows


def extraction_row(outcomes: dict) -> dict:
    """Issue #4's figure: a 512³-equivalent sparse extraction through the preview-sized network."""
    import torch

    from capture2mesh.mesh.extract import extract_mesh
    from capture2mesh.neural.query import load_fields, sdf_function

    device = torch.device("cpu")
    train = outcomes["train"].folder
    fields = load_fields(train / "model.pt", train / "train_config.json", device)
    started = time.perf_counter()
    mesh, stats = extract_mesh(sdf_function(fields, device), resolution=513, block=8)
    return {"benchmark": "example: 512³ extraction (preview network)",
            "seconds": round(time.perf_counter() - started, 1),
            "target": "≤ 30 s", "faces": len(mesh.faces), "evaluated_points": stats.evaluated_points,
            "dense_points": stats.dense_points}


def dtu_hull(folder: Path) -> tuple[list, list]:
    """A NeuS/DTU folder's unit-sphere → pixel projections and its masks, for Noise% (cull_by_visual_hull)."""
    world_mats, scale_mat, masks = load_cameras(folder, None)
    return [world_mat @ scale_mat for world_mat in world_mats], masks


def dtu_rows(scan: str, folder: Path, work: Path, train: dict[str, str],
             variants: dict[str, dict[str, str]] = VARIANTS) -> list[dict]:
    rows = []
    projections, masks = dtu_hull(folder)
    for label, variant in variants.items():
        seconds, outcomes = _run(folder, work, {**train, **variant}, until="extract")  # the paper grades the raw mesh
        raw = trimesh.load(outcomes["extract"].folder / "raw.ply", process=False)
        culled = cull_by_visual_hull(raw, projections, masks, dilation_px=12)
        row = {"benchmark": f"{scan}: {label}", "seconds": round(seconds, 1), **_training(outcomes, work),
               "noise_pct_raw": round(culled.noise_percent, 2), "raw_faces": culled.faces,
               "paper": {method: {"noise_pct": v[0], "psnr": v[1]} for method, v in PAPER[folder.name].items()}}
        try:  # the exported mesh: mask-free isolation on a capture without sparse points
            _, cleaned = _run(folder, work, {**train, **variant}, until="cleanup")
            mesh = trimesh.load(cleaned["cleanup"].folder / "mesh.ply", process=False)
            exported = cull_by_visual_hull(mesh, projections, masks, dilation_px=12)
            row.update(export_noise_pct=round(exported.noise_percent, 2), export_faces=exported.faces,
                       ground=cleaned["cleanup"].manifest["figures"].get("ground"))
        except UserFacingError as error:
            row.update(export_noise_pct="cleanup failed", export_error=error.paragraph())
        rows.append(row)
    return rows


OPT_IN = ("bunny-side",)
"""Scenes run only when named (`run.py --scene`), not by the full bench."""
SCENES = ("example", *(name for name in MESHES if name not in OPT_IN), "dtu_scan24", "dtu_scan37")
CHOICES = (*SCENES, *OPT_IN)


def run_suite(tmp: Path, quick: bool, scenes: tuple[str, ...] = SCENES, seed: int = 0) -> list[dict]:
    """All scenes, or those named, trained with `seed` (quick: the example only, shorter training)."""
    train = {"steps": "150", "anneal_steps": "50", "geo_start": "60"} if quick else {}
    if seed:
        train["seed"] = str(seed)
    rows = []
    if "example" in scenes or quick:
        example = tmp / "quality-example"
        render_example(example, ExampleSpec(frames=30, width=240, height=180) if quick else ExampleSpec())
        rows += _guarded("example", lambda: synthetic_rows("example", example, tmp / "work-quality-example", train))
        if quick:
            return rows
        for extra in EXTRA_SEEDS:  # one seed decides as much as the method (raw mesh only: the figures of #6)
            rows += _guarded(f"example, seed {extra}", lambda: synthetic_rows(
                f"example, seed {extra}", example, tmp / "work-quality-example",
                {**train, "seed": str(extra)}, export=False))
    for name, (mesh, up) in MESHES.items():
        if name in scenes and mesh.exists():
            capture = tmp / f"quality-{name}"
            render_example(capture, ExampleSpec(mesh=str(mesh), mesh_up=up))
            rows += _guarded(name, lambda: synthetic_rows(name, capture, tmp / f"work-quality-{name}", train))
    for scan in ("dtu_scan24", "dtu_scan37"):
        if scan in scenes and (SHARED / scan).exists():
            rows += _guarded(scan, lambda: dtu_rows(scan, SHARED / scan, tmp / f"work-quality-{scan}", train))
    return rows
