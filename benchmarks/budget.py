"""How closely a training fitted to `--minutes N` keeps to N, on the example capture (rendered once),
and what the minutes bought: steps, held-out PSNR (whole frame and over the object's masks), and
with --export the meshes' Chamfer, Noise% and completeness against the ground truth.

    python benchmarks/budget.py [--minutes 2 5 15] [--work DIR]

Writes benchmarks/results/<date>-<host>-budget-<commit>.md.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import trimesh
from run import RESULTS, _commit, machine

from capture2mesh.engine.runner import RunRecord, stage_folder
from capture2mesh.evaluation.synthetic import grade


def train_row(capture: Path, work: Path, minutes: float, export: bool) -> dict:
    """Run the example to the trained model (or the export) with a budget; the train manifest's
    figures, the held-out PSNR and, with `export`, the raw and cleaned meshes graded."""
    command = [sys.executable, "-m", "capture2mesh", "-q", "run", str(capture / "video.mp4"), "--work", str(work),
               *([] if export else ["--until", "train"]), "--minutes", str(minutes)]
    subprocess.run(command, check=True)
    record = RunRecord.load(work)
    folder = stage_folder(work, "train", record.keys["train"])
    figures = json.loads((folder / "manifest.json").read_text())["figures"]
    if export:
        transforms = stage_folder(work, "normalize", record.keys["normalize"]) / "transforms.json"
        for name, stage, file in (("raw", "extract", "raw.ply"), ("export", "cleanup", "mesh.ply")):
            mesh = trimesh.load(stage_folder(work, stage, record.keys[stage]) / file, process=False)
            figures[name] = grade(mesh, capture, transforms)
    masked = subprocess.run([sys.executable, "-m", "capture2mesh", "psnr", "--work", str(work), "--masks",
                             str(capture / "masks"), "--json"], check=True, capture_output=True, text=True)
    return {"minutes": minutes, **figures, "psnr": json.loads(masked.stdout)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[2.0, 5.0, 15.0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/budget-bench"))
    parser.add_argument("--export", action="store_true", help="Run to the export and grade the meshes too.")
    args = parser.parse_args()
    capture = args.work / "example"
    if not (capture / "video.mp4").exists():
        subprocess.run([sys.executable, "-m", "capture2mesh", "-q", "example", str(capture)], check=True)
    rows = [train_row(capture, args.work / f"work-{minutes:g}", minutes, args.export) for minutes in args.minutes]
    commit, date = _commit(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
    lines = [f"# Training fitted to a time budget (`--minutes`), example capture, preview preset, {date}", "",
             f"- machine: {machine()}", f"- commit: {commit}", f"- command: `python {' '.join(sys.argv)}`",
             "- training s: the training loop (the budget); the stage's other work (loading views, previews, "
             "the held-out PSNR) comes on top", "",
             "| budget min | training s | off the budget | steps (first estimate) | samples/s | L_geo from | "
             "held-out PSNR dB | masked PSNR dB |", "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        off = 100 * (row["seconds"] / (60 * row["minutes"]) - 1)
        lines.append(f"| {row['minutes']:g} | {row['seconds']:.1f} | {off:+.1f} % | {row['steps']} "
                     f"({row['first_estimate_steps']}) | {row['samples_per_second']:.0f} | "
                     f"{row['schedule']['geo_start']} | {row['psnr']['psnr']:.2f} | "
                     f"{row['psnr']['psnr_masked'] or float('nan'):.2f} |")
    if args.export:
        lines += ["", "| budget min | raw unmasked CD % diag | raw masked CD % diag | raw Noise% "
                      "| export masked CD % diag | export completeness @1 % | export Noise% |",
                  "|---|---|---|---|---|---|---|"]
        for row in rows:
            raw, export = row["raw"], row["export"]
            lines.append(f"| {row['minutes']:g} | {raw['unmasked_chamfer_pct_diagonal']} | "
                         f"{raw['masked_chamfer_pct_diagonal']} | {raw['noise_percent']} | "
                         f"{export['masked_chamfer_pct_diagonal']} | {export['completeness_1pct']} | "
                         f"{export['noise_percent']} |")
    path = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-budget-{commit}.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
