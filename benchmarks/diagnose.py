"""Diagnostics for tuning Hi-NeuS on a rendered capture kept by `ablation.py` (its --work folder).

    python benchmarks/diagnose.py noise-kinds WORK CAPTURE
        Raw-mesh Noise faces of every extracted model in WORK, by kind: the top of a ground slab
        (faces up, near the ground plane), its underside (faces down, at or below it), the rest.
    python benchmarks/diagnose.py geo-push WORK TRAIN_KEY [--batches 12]
        On one trained model (a train stage folder name in WORK), which of L_geo's queries move its
        ground slab: the first-order change of f at the slab's top, middle and underside when the
        SDF network takes a small step down the gradient of L_geo restricted to the queries within
        1 / 1–3 / over 3 buffer cells of the surface (|f| at the query). Positive: the slab shrinks.

Both read the ground plane from the normalize stage (`ground_height_unit`, z up in the unit frame).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import trimesh

from capture2mesh.evaluation.metrics import inside_visual_hull
from capture2mesh.evaluation.synthetic import _cameras_and_masks, unit_to_truth
from capture2mesh.neural import hi_neus
from capture2mesh.neural.config import config_from_dict
from capture2mesh.neural.data import RayBank, load_views, split_views
from capture2mesh.neural.query import load_fields
from capture2mesh.neural.rendering import render_rays


def _normalize_folder(work: Path) -> Path:
    folders = [p.parent for p in (work / "normalize").glob("*/normalization.json")]
    if len(folders) != 1:
        raise SystemExit(f"{work} should hold one finished normalize stage, not {len(folders)}.")
    return folders[0]


def _ground_height(normalize: Path) -> float:
    return float(json.loads((normalize / "normalization.json").read_text())["ground_height_unit"])


def noise_kinds(work: Path, capture: Path) -> None:
    normalize = _normalize_folder(work)
    ground, to_truth = _ground_height(normalize), unit_to_truth(capture, normalize / "transforms.json")
    projections, masks = _cameras_and_masks(capture)
    for extract in sorted((work / "extract").glob("*/raw.ply")):
        raw = trimesh.load(extract, process=False)
        train_key = json.loads((extract.parent / "manifest.json").read_text())["inputs"]["train"][:12]
        inside = inside_visual_hull(trimesh.transform_points(raw.vertices, to_truth), projections, masks, dilation_px=4)
        noise = ~inside[raw.faces].all(axis=1)  # as `grade` counts it
        height, up = raw.triangles_center[:, 2] - ground, raw.face_normals[:, 2]
        top = noise & (np.abs(height) < 0.05) & (up > 0.5)
        underside = noise & (height < 0.05) & (height > -0.25) & (up < -0.5)
        print(f"train {train_key}: {len(raw.faces)} faces, Noise {100 * noise.mean():.1f} %: ground top "
              f"{top.sum()}, underside {underside.sum()}, other {(noise & ~top & ~underside).sum()}")


def _slab_probes(fields, ground: float) -> dict[str, torch.Tensor]:
    """Top, deepest point and underside of the slab on vertical lines at 0.3–0.5 from the axis."""
    z = torch.linspace(ground - 0.2, ground + 0.1, 601)
    probes: dict[str, list[torch.Tensor]] = {"top": [], "middle": [], "underside": []}
    for radius in (0.3, 0.4, 0.5):
        for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
            line = torch.stack([torch.full_like(z, radius * np.cos(angle)), torch.full_like(z, radius * np.sin(angle)), z], -1)
            with torch.no_grad():
                sdf = fields.sdf.sdf(line).reshape(-1)
            inside = (sdf < 0).nonzero().reshape(-1)
            if len(inside):
                probes["top"].append(line[inside.max()])
                probes["middle"].append(line[sdf.argmin()])
                probes["underside"].append(line[inside.min()])
    if not probes["top"]:
        raise SystemExit("This model has no ground slab at 0.3–0.5 from the axis: nothing to probe.")
    return {name: torch.stack(points) for name, points in probes.items()}


def geo_push(work: Path, train_key: str, batches: int) -> None:
    normalize, device = _normalize_folder(work), torch.device("cpu")
    models = sorted((work / "train").glob(f"{train_key}*/model.pt"))
    if not models:
        raise SystemExit(f"No finished train stage in {work / 'train'} starts with {train_key!r}.")
    folder = models[0].parent
    config = config_from_dict(json.loads((folder / "train_config.json").read_text()))
    geo = config.hi_neus
    fields = load_fields(folder / "model.pt", folder / "train_config.json", device)
    views, _ = split_views(load_views(normalize, config.image_max_side, device), config.holdout_every)
    bank, generator = RayBank(views), torch.Generator().manual_seed(3)
    buffer = hi_neus.GridBuffer(geo.resolution, device, geo.buffer_average)
    for _ in range(geo.refresh_every):  # one buffer window, as training fills it
        origins, directions, _ = bank.sample(config.rays_per_step, generator)
        out = render_rays(fields, origins, directions, config.render, 1.0, generator, create_graph=False)
        buffer.record(out.points, out.weights, out.sdf)
    state = buffer.refresh()
    sampler = hi_neus.TargetSampler(state, geo.resolution, geo.contrast)
    probes = _slab_probes(fields, _ground_height(normalize))
    params = list(fields.sdf.parameters())
    bands = ("|f| < 1 cell", "1–3 cells", "> 3 cells")
    gradients = {band: [torch.zeros_like(p) for p in params] for band in bands}
    counts = dict.fromkeys(bands, 0)
    for _ in range(batches):
        origins, directions, _ = bank.sample(config.rays_per_step, generator)
        out = render_rays(fields, origins, directions, config.render, 1.0, generator)
        pick = hi_neus.pick_queries(out.weights.detach().reshape(-1), out.sdf.detach().reshape(-1), geo, generator)
        queries, sdf, normals = (out.points.reshape(-1, 3)[pick], out.sdf.reshape(-1)[pick],
                                 out.gradients.reshape(-1, 3)[pick])
        targets = sampler.draw(geo.target_count, generator)
        cells = sdf.detach().abs() * geo.resolution / 2
        for band, chosen in zip(bands, (cells < 1, (cells >= 1) & (cells < 3), cells >= 3)):
            counts[band] += int(chosen.sum())
            if chosen.any():  # each band's share of the batch's mean L_geo, as training sums them
                loss, _ = hi_neus.geometric_loss(fields.sdf, queries[chosen], sdf[chosen], normals[chosen], targets,
                                                 state, sampler.support, geo.resolution, geo)
                parts = torch.autograd.grad(loss * chosen.float().mean(), params, retain_graph=True, allow_unused=True)
                for total, part in zip(gradients[band], parts):
                    if part is not None:
                        total += part
    size = 1e-3  # a small step along the summed gradient's direction; changes are reported per unit of it
    step = size / torch.sqrt(sum(sum((g[i] ** 2).sum() for g in gradients.values()) for i in range(len(params))))
    print(f"{len(probes['top'])} slab lines; queries per band: {counts}")
    with torch.no_grad():
        before = {name: fields.sdf.sdf(points).reshape(-1) for name, points in probes.items()}
        for band in bands:
            for p, g in zip(params, gradients[band]):
                p -= step * g
            change = {name: float((fields.sdf.sdf(points).reshape(-1) - before[name]).mean() / size)
                      for name, points in probes.items()}
            for p, g in zip(params, gradients[band]):
                p += step * g
            print(f"{band:>12}: df per unit step at the slab's top {change['top']:+.4f}, middle "
                  f"{change['middle']:+.4f}, underside {change['underside']:+.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    kinds = commands.add_parser("noise-kinds", help="Raw-mesh Noise faces by kind.")
    kinds.add_argument("work", type=Path)
    kinds.add_argument("capture", type=Path, help="The rendered capture (object.ply, masks/, transforms.json).")
    push = commands.add_parser("geo-push", help="Which L_geo queries move the ground slab.")
    push.add_argument("work", type=Path)
    push.add_argument("train_key", help="A train stage folder in WORK (a prefix is enough).")
    push.add_argument("--batches", type=int, default=12)
    args = parser.parse_args()
    if args.command == "noise-kinds":
        noise_kinds(args.work, args.capture)
    else:
        geo_push(args.work, args.train_key, args.batches)


if __name__ == "__main__":
    main()
