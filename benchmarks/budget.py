"""How closely a training fitted to `--minutes N` keeps to N, on the example capture (rendered once),
and what the minutes bought: steps, held-out PSNR (whole frame and over the object's masks).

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
from run import RESULTS, _commit, machine

from capture2mesh.engine.runner import RunRecord, stage_folder


def train_row(capture: Path, work: Path, minutes: float) -> dict:
    """Run the example to the trained model with a budget; the train manifest's figures."""
    command = [sys.executable, "-m", "capture2mesh", "-q", "run", str(capture / "video.mp4"), "--work", str(work),
               "--until", "train", "--minutes", str(minutes)]
    subprocess.run(command, check=True)
    record = RunRecord.load(work)
    folder = stage_folder(work, "train", record.keys["train"])
    figures = json.loads((folder / "manifest.json").read_text())["figures"]
    masked = subprocess.run([sys.executable, "-m", "capture2mesh", "psnr", "--work", str(work), "--masks",
                             str(capture / "masks"), "--json"], check=True, capture_output=True, text=True)
    return {"minutes": minutes, **figures, "psnr": json.loads(masked.stdout)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[2.0, 5.0, 15.0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/budget-bench"))
    args = parser.parse_args()
    capture = args.work / "example"
    if not (capture / "video.mp4").exists():
        subprocess.run([sys.executable, "-m", "capture2mesh", "-q", "example", str(capture)], check=True)
    rows = [train_row(capture, args.work / f"work-{minutes:g}", minutes) for minutes in args.minutes]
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
    path = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-budget-{commit}.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
