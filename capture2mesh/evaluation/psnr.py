"""PSNR of a trained model on its held-out frames: over the whole frame (what a mask-free capture
can measure) and, where masks exist, over the object's pixels only (as Neuralangelo reports it)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import torch

from capture2mesh.engine.runner import RunRecord, stage_folder
from capture2mesh.errors import InputError
from capture2mesh.neural.config import config_from_dict
from capture2mesh.neural.data import load_views, split_views
from capture2mesh.neural.device import flush_denormals
from capture2mesh.neural.exposure import Exposure
from capture2mesh.neural.query import load_fields
from capture2mesh.neural.train import render_view


def _psnr(squared_errors: list[torch.Tensor]) -> float:
    return float(-10 * torch.log10(torch.cat(squared_errors).mean()))


def _mask_for(name: str, folders: list[Path], height: int, width: int) -> torch.Tensor | None:
    for folder in folders:
        for suffix in (".png", ".jpg"):
            path = folder / f"{name}{suffix}"
            if path.is_file():
                mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                return torch.from_numpy(cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST) > 127)
    return None


def _held_out_gains(train_dir: Path, order: list[str], held_out: list[str], device: torch.device) -> torch.Tensor:
    """Each held-out view's gain as the training rendered it (its neighbours' in capture order;
    1 for a model trained without photo_exposure)."""
    learned = json.loads((train_dir / "manifest.json").read_text()).get("figures", {}).get("exposure_gains")
    if not learned:
        return torch.ones(len(held_out), 3, device=device)
    exposure, trained = Exposure.learned(learned, device)
    return exposure.for_unseen(order, trained, held_out).detach()


def held_out_psnr(work: Path, masks: Path | None, max_side: int, device: torch.device) -> dict:
    """`work` is a run's work directory with a finished train stage; masks are looked up by frame
    name in `masks` and in the frames stage's masks/ (captures that ship masks). Each view is
    rendered at the exposure the training gave it (the train stage's psnr_holdout)."""
    record = RunRecord.load(work)
    for stage in ("frames", "normalize", "train"):
        if stage not in record.keys or not (stage_folder(work, stage, record.keys[stage]) / "manifest.json").exists():
            raise InputError(f"{work} has no finished '{stage}' stage.", "Run the pipeline through training first.")
    train_dir, capture = (stage_folder(work, s, record.keys[s]) for s in ("train", "normalize"))
    config = config_from_dict(json.loads((train_dir / "train_config.json").read_text()))
    fields = load_fields(train_dir / "model.pt", train_dir / "train_config.json", device)
    views = load_views(capture, max_side, device)
    _, held_out = split_views(views, config.holdout_every)
    gains = _held_out_gains(train_dir, [v.name for v in views], [v.name for v in held_out], device)
    mask_folders = [p for p in (masks, stage_folder(work, "frames", record.keys["frames"]) / "masks") if p]
    whole, masked, per_view = [], [], []
    with torch.no_grad(), flush_denormals(device):
        for view, gain in zip(held_out, gains):
            h, w = view.rgb.shape[:2]
            error = ((render_view(fields, view, config) * gain - view.rgb.reshape(-1, 3)) ** 2).mean(-1).cpu()
            whole.append(error)
            mask = _mask_for(view.name, mask_folders, h, w)
            inside = error[mask.reshape(-1)] if mask is not None and mask.any() else None
            if inside is not None:
                masked.append(inside)
            per_view.append({"view": view.name, "psnr": round(_psnr([error]), 2),
                             "psnr_masked": round(_psnr([inside]), 2) if inside is not None else None})
    return {"held_out_views": len(held_out), "image_max_side": max_side, "psnr": round(_psnr(whole), 3),
            "psnr_masked": round(_psnr(masked), 3) if masked else None, "masked_views": len(masked),
            "views": per_view}
