"""The quality curve: what each minute of training buys, per scene, at the preview preset's sizes.

    python benchmarks/curve.py [--minutes 2 5 10 20] [--scene example ...] [--plain] [--sizes quality] [--work DIR]

Each scene is trained with `--minutes N` for each budget (Hi-NeuS; with --plain the plain backbone
too) and graded as the quality bench grades it: masked and unmasked PSNR on held-out views, masked and
unmasked Chamfer of the raw mesh and export completeness (synthetic scenes, exact ground truth),
Noise% of the raw mesh (scenes with masks), PSNR alone for the real capture. `--sizes quality` trains
on the quality preset's finer grid instead (so `--minutes 15 --sizes quality` is the quality preset). Writes
benchmarks/results/<date>-<host>-curve-<commit>.{md,json} and a PNG of quality against minutes.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import quality
import real
from run import RESULTS, _commit, machine

from capture2mesh.errors import UserFacingError
from capture2mesh.synthetic.render import ExampleSpec, render_example

SCENES = ("example", "duck", "bunny", "dtu_scan24", "dtu_scan37", "temple")
REAL = {"temple": real.SHARED / "data" / "real" / "temple_ring" / "images"}
"""The real capture of the curve: posed by SfM, graded by its held-out PSNR (it has no masks)."""
COLUMNS = ("psnr_holdout_db", "psnr_masked_db", "unmasked_cd_pct_diag", "masked_cd_pct_diag", "noise_pct_raw",
           "export_completeness_1pct", "train_s")


def sizes(preset: str) -> dict[str, str]:
    """The training settings of `preset` that differ from preview's, without its budget."""
    from capture2mesh.pipelines.quality import PIPELINE

    if preset == "preview":
        return {}
    train = next(step.params for step in PIPELINE.steps if step.stage.name == "train")
    return {key: str(value) for key, value in train.items() if key != "minutes"}


def scene_rows(scene: str, minutes: float, work_root: Path, variants: dict, preset: str = "preview") -> list[dict]:
    """One scene at one budget: the quality bench's rows, labelled with the budget."""
    train = {**sizes(preset), "minutes": f"{minutes:g}"}
    label = f"{scene}, {minutes:g} min" + ("" if preset == "preview" else f", {preset} sizes")
    work = work_root / (f"work-{scene}-{minutes:g}" + ("" if preset == "preview" else f"-{preset}"))
    if scene in ("example", *quality.MESHES):
        capture = work_root / f"capture-{scene}"
        if not (capture / "video.mp4").exists():
            mesh = quality.MESHES.get(scene)
            render_example(capture, ExampleSpec(mesh=str(mesh[0]), mesh_up=mesh[1]) if mesh else ExampleSpec())
        rows = quality.synthetic_rows(label, capture, work, train, variants=variants)
    elif scene.startswith("dtu_"):
        rows = quality.dtu_rows(label, quality.SHARED / scene, work, train, variants=variants)
    else:
        rows = []
        for method, variant in variants.items():
            seconds, outcomes = quality._run(REAL[scene], work, {**train, **variant}, until="extract")
            rows.append({"benchmark": f"{label}: {method}", "seconds": round(seconds, 1),
                         **quality._training(outcomes, work)})
    return [{**row, "scene": scene, "minutes": minutes} for row in rows if "minutes" not in row]


def plot(rows: list[dict], path: Path) -> None:
    """Masked PSNR (whole-frame where there are no masks) and masked Chamfer against minutes, a line per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for key in sorted({(row["scene"], row["benchmark"].split(": ")[-1]) for row in rows if "error" not in row}):
        chosen = sorted((r for r in rows if (r["scene"], r["benchmark"].split(": ")[-1]) == key and "error" not in r),
                        key=lambda r: r["minutes"])
        minutes = [r["minutes"] for r in chosen]
        psnr = [r.get("psnr_masked_db") or r.get("psnr_holdout_db") for r in chosen]
        left.plot(minutes, psnr, marker="o", label=" ".join(key))
        if any(r.get("masked_cd_pct_diag") is not None for r in chosen):
            right.plot(minutes, [r.get("masked_cd_pct_diag") for r in chosen], marker="o", label=" ".join(key))
    left.set(xlabel="training minutes", ylabel="held-out PSNR, masked if masks (dB)")
    right.set(xlabel="training minutes", ylabel="raw mesh masked Chamfer (% diag.)")
    for axis in (left, right):
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[2.0, 5.0, 10.0, 20.0])
    parser.add_argument("--scene", action="append", choices=SCENES, help="Only this scene (repeatable).")
    parser.add_argument("--plain", action="store_true", help="Train the plain backbone at each budget too.")
    parser.add_argument("--sizes", choices=("preview", "quality"), default="preview",
                        help="Train on this preset's sizes (grid, rays) at each budget.")
    parser.add_argument("--work", type=Path, default=Path("/tmp/curve-bench"))
    args = parser.parse_args()
    variants = quality.VARIANTS if args.plain else {"Hi-NeuS (ngp)": quality.VARIANTS["Hi-NeuS (ngp)"]}
    rows = []
    for scene in args.scene or SCENES:
        for minutes in args.minutes:
            try:
                rows += scene_rows(scene, minutes, args.work, variants, args.sizes)
            except UserFacingError as error:
                rows.append({"benchmark": f"{scene}, {minutes:g} min", "scene": scene, "minutes": minutes,
                             "error": error.paragraph()})
    commit, date = _commit(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
    stem = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-curve-{commit}"
    plot(rows, stem.with_suffix(".png"))
    lines = [f"# Quality against training minutes, {args.sizes} preset's sizes, {date}", "", f"- machine: {machine()}",
             f"- commit: {commit}", f"- command: `python {' '.join(sys.argv)}`", f"- plot: `{stem.name}.png`", "",
             "| scene, budget: method | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for row in rows:
        cells = [row.get("error", "")[:80]] if "error" in row else [str(row.get(c, "")) for c in COLUMNS]
        lines.append(f"| {row['benchmark']} | " + " | ".join(cells) + " |")
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    stem.with_suffix(".json").write_text(json.dumps(rows, indent=2, default=str))
    print(stem.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
