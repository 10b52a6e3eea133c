"""Diagnostics for tuning Hi-NeuS on a rendered capture kept by `ablation.py` (its --work folder).

    python benchmarks/diagnose.py noise-kinds WORK CAPTURE
        Raw-mesh Noise faces of every extracted model in WORK, by kind: the top of a ground slab
        (faces up, near the ground plane), its underside (faces down, at or below it), the rest.
    python benchmarks/diagnose.py geo-push WORK TRAIN_KEY [--batches 12]
        On one trained model (a train stage folder name in WORK), which of L_geo's queries move its
        ground slab: the first-order change of f at the slab's top, middle and underside when the
        SDF network takes a small step down the gradient of L_geo restricted to the queries within
        1 / 1–3 / over 3 buffer cells of the surface (|f| at the query). Positive: the slab shrinks.
    python benchmarks/diagnose.py missed-truth MESH WORK CAPTURE
        Where a mesh in the unit frame (an extract stage's raw.ply, a cleanup stage's mesh.ply) misses
        the GT at 1 % of the diagonal, as `grade` counts completeness: the missed GT points some camera
        sees and those none sees, with their height above the floor (fraction of the object's height),
        the up component of the GT normal there and their distance to the mesh; and the completeness
        of all GT the mesh would reach if it matched every seen point.
    python benchmarks/diagnose.py psnr-regions WORK CAPTURE TRAIN_KEY [TRAIN_KEY ...]
        Where each model's held-out error lies (160 px, as the bench's PSNR): the object's pixels
        (the capture's masks), the other pixels whose ray crosses the unit sphere (ground and
        surroundings the SDF renders) and those beyond it (the NeRF++ background): each region's
        PSNR and share of the frame's squared error.

noise-kinds and geo-push read the ground plane from the normalize stage (`ground_height_unit`, z up in the unit frame).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from capture2mesh.evaluation.metrics import cull_by_visual_hull, inside_visual_hull, sample_surface
from capture2mesh.evaluation.psnr import _mask_for
from capture2mesh.evaluation.synthetic import _cameras_and_masks, _seen_truth, unit_to_truth
from capture2mesh.neural import hi_neus
from capture2mesh.neural.config import config_from_dict
from capture2mesh.neural.data import RayBank, load_views, split_views
from capture2mesh.neural.query import load_fields
from capture2mesh.neural.rendering import render_rays, sphere_interval
from capture2mesh.neural.train import render_view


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
        inside = inside_visual_hull(trimesh.transform_points(raw.vertices, to_truth), projections, masks,
                                    dilation_px=4)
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
            line = torch.stack([torch.full_like(z, radius * np.cos(angle)),
                                torch.full_like(z, radius * np.sin(angle)), z], -1)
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
    folder = _train_folder(work, train_key)
    config = config_from_dict(json.loads((folder / "train_config.json").read_text()))
    geo = config.hi_neus
    fields = load_fields(folder / "model.pt", folder / "train_config.json", device)
    views, _ = split_views(load_views(normalize, config.image_max_side, device), config.holdout_every)
    bank, generator = RayBank(views), torch.Generator().manual_seed(3)
    buffer = hi_neus.GridBuffer(geo.buffer_resolution, device, geo.buffer_average)
    for _ in range(geo.refresh_every):  # one buffer window, as training fills it
        origins, directions, _, _ = bank.sample(config.rays_per_step, generator)
        out = render_rays(fields, origins, directions, config.render, 1.0, generator, create_graph=False)
        buffer.record(out.points, out.weights, out.sdf)
    state = buffer.refresh()
    sampler = hi_neus.TargetSampler(state, geo.buffer_resolution, geo.geo_contrast)
    probes = _slab_probes(fields, _ground_height(normalize))
    params = list(fields.sdf.parameters())
    bands = ("|f| < 1 cell", "1–3 cells", "> 3 cells")
    gradients = {band: [torch.zeros_like(p) for p in params] for band in bands}
    counts = dict.fromkeys(bands, 0)
    for _ in range(batches):
        origins, directions, _, _ = bank.sample(config.rays_per_step, generator)
        out = render_rays(fields, origins, directions, config.render, 1.0, generator)
        pick = hi_neus.pick_queries(out.weights.detach().reshape(-1), out.sdf.detach().reshape(-1), geo, generator,
                                    out.evaluated, out.anywhere)
        queries, sdf, normals = (out.points.reshape(-1, 3)[pick], out.sdf.reshape(-1)[pick],
                                 out.gradients.reshape(-1, 3)[pick])
        targets = sampler.draw(geo.target_count, generator)
        cells = sdf.detach().abs() * geo.buffer_resolution / 2
        for band, chosen in zip(bands, (cells < 1, (cells >= 1) & (cells < 3), cells >= 3)):
            counts[band] += int(chosen.sum())
            if chosen.any():  # each band's share of the batch's mean L_geo, as training sums them
                loss, _ = hi_neus.geometric_loss(fields.sdf, queries[chosen], sdf[chosen], normals[chosen], targets,
                                                 state, sampler.support, geo.buffer_resolution, geo)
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


def missed_truth(mesh_path: Path, work: Path, capture: Path, samples_per_diagonal: int = 500) -> None:
    truth = trimesh.load(capture / "object.ply", process=False)
    diagonal = float(np.linalg.norm(truth.extents))
    spacing = diagonal / samples_per_diagonal  # as `grade` samples
    mesh = trimesh.load(mesh_path, process=False)
    mesh.apply_transform(unit_to_truth(capture, _normalize_folder(work) / "transforms.json"))
    projections, masks = _cameras_and_masks(capture)
    kept = cull_by_visual_hull(mesh, projections, masks, 4).kept
    points = sample_surface(truth, spacing)
    seen = _seen_truth(capture, truth, points, projections, offset=2 * spacing)
    distance = cKDTree(sample_surface(kept, spacing)).query(points)[0]
    matched = distance < 0.01 * diagonal
    up = np.asarray(json.loads((capture / "scene.json").read_text())["world_up"], dtype=float)
    height = points @ up - (points @ up).min()
    normal_up = truth.face_normals[cKDTree(truth.triangles_center).query(points)[1]] @ up
    print(f"{mesh_path}: GT seen by some camera {100 * seen.mean():.1f} %; completeness @1 %: all GT "
          f"{100 * matched.mean():.2f} %, seen GT {100 * matched[seen].mean():.2f} %; all GT if every seen "
          f"point were matched {100 * (1 - (~matched & ~seen).mean()):.2f} %")
    quantiles = (5, 25, 50, 75, 95)
    for label, missed in (("missed, seen", ~matched & seen), ("missed, unseen", ~matched & ~seen)):
        if not missed.any():
            print(f"{label}: none")
            continue
        print(f"{label}: {100 * missed.mean():.2f} % of all GT; percentiles {quantiles} of height / object height "
              f"{np.percentile(height[missed] / height.max(), quantiles).round(3).tolist()}, of the normal's up "
              f"component {np.percentile(normal_up[missed], quantiles).round(2).tolist()}, of the distance "
              f"(% diagonal) {np.percentile(100 * distance[missed] / diagonal, quantiles).round(2).tolist()}")


def _train_folder(work: Path, train_key: str) -> Path:
    models = sorted((work / "train").glob(f"{train_key}*/model.pt"))
    if not models:
        raise SystemExit(f"No finished train stage in {work / 'train'} starts with {train_key!r}.")
    return models[0].parent


def psnr_regions(work: Path, capture: Path, train_keys: list[str], max_side: int = 160) -> None:
    normalize, device = _normalize_folder(work), torch.device("cpu")
    for key in train_keys:
        folder = _train_folder(work, key)
        config = config_from_dict(json.loads((folder / "train_config.json").read_text()))
        fields = load_fields(folder / "model.pt", folder / "train_config.json", device)
        _, held_out = split_views(load_views(normalize, max_side, device), config.holdout_every)
        regions = {"object": [0.0, 0], "sphere, not object": [0.0, 0], "beyond the sphere": [0.0, 0]}
        with torch.no_grad():
            for view in held_out:
                h, w = view.rgb.shape[:2]
                error = ((render_view(fields, view, config) - view.rgb.reshape(-1, 3)) ** 2).mean(-1)
                mask = _mask_for(view.name, [capture / "masks"], h, w)
                if mask is None:
                    raise SystemExit(f"{capture / 'masks'} has no mask for the held-out view {view.name}.")
                crossing = sphere_interval(view.origins, view.directions)[2]
                mask = mask.reshape(-1)
                for region, chosen in zip(regions, (mask, crossing & ~mask, ~crossing)):
                    regions[region][0] += float(error[chosen].sum())
                    regions[region][1] += int(chosen.sum())
        total, pixels = sum(s for s, _ in regions.values()), sum(n for _, n in regions.values())
        parts = [f"{region} {-10 * np.log10(s / max(n, 1)):.2f} dB ({100 * n / pixels:.0f} % of the pixels, "
                 f"{100 * s / total:.0f} % of the error)" for region, (s, n) in regions.items()]
        method = "Hi-NeuS" if config.hi_neus.enabled else "plain"
        print(f"{folder.name} ({method}, seed {config.seed}): frame {-10 * np.log10(total / pixels):.2f} dB; "
              + "; ".join(parts))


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
    missed = commands.add_parser("missed-truth", help="Where a mesh misses the GT, seen and unseen.")
    missed.add_argument("mesh", type=Path, help="A mesh in the unit frame: raw.ply (extract) or mesh.ply (cleanup).")
    missed.add_argument("work", type=Path)
    missed.add_argument("capture", type=Path, help="The rendered capture (object.ply, masks/, scene.json).")
    regions = commands.add_parser("psnr-regions",
                                  help="Held-out error on the object, the rest of the sphere, beyond it.")
    regions.add_argument("work", type=Path)
    regions.add_argument("capture", type=Path, help="The rendered capture (masks/).")
    regions.add_argument("train_keys", nargs="+", help="Train stage folders in WORK (prefixes are enough).")
    args = parser.parse_args()
    if args.command == "noise-kinds":
        noise_kinds(args.work, args.capture)
    elif args.command == "missed-truth":
        missed_truth(args.mesh, args.work, args.capture)
    elif args.command == "psnr-regions":
        psnr_regions(args.work, args.capture, args.train_keys)
    else:
        geo_push(args.work, args.train_key, args.batches)


if __name__ == "__main__":
    main()
