"""Training throughput of the preview preset, plain backbone vs Hi-NeuS, measured side by side.

A full training's samples/s (the train stage's manifest) is one number per run, and this VM's
speed drifts by up to 2× within minutes. Here short runs of both methods alternate, each in its
own process, and each gives its median step time after a warm-up: the median over the repeats
is the figure. L_geo is on from step 0, so every Hi-NeuS step pays for the whole add-on (in the
preset it is on for the last three quarters of the steps).

    python benchmarks/throughput.py CAPTURE [--steps 200] [--repeats 5]   # CAPTURE: a normalize folder
    python benchmarks/throughput.py CAPTURE --baseline OTHER_CHECKOUT      # this tree against another, paired
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

WARMUP = 20


def _one_run(capture: Path, steps: int, hi_neus: bool) -> dict:
    """Median step time of one training run in this process (the child's side)."""
    import tempfile
    from dataclasses import replace

    import torch

    from capture2mesh.neural.device import flush_denormals, retain_freed_memory
    from capture2mesh.neural.train import train
    from stages.train import TrainParams, train_config

    params = TrainParams(steps=steps, hi_neus=hi_neus, geo_start=0)
    config = replace(train_config(params), preview_every=0, checkpoint_every=10 ** 9, holdout_every=0,
                     log_every=10 ** 9)
    times, last = [], [time.perf_counter()]

    def on_step(step: int, terms: dict) -> None:
        now = time.perf_counter()
        times.append(now - last[0])
        last[0] = now

    cpu = torch.device("cpu")
    with flush_denormals(cpu), retain_freed_memory(cpu), tempfile.TemporaryDirectory() as folder:  # as the train stage
        train(capture, Path(folder), config, cpu, on_step)
    step = statistics.median(times[min(WARMUP, len(times) // 2):])
    samples = params.rays_per_step * (params.coarse_samples + params.fine_samples)
    return {"step_ms": round(step * 1000, 2), "samples_per_s": round(samples / step)}


def throughput_rows(capture: Path, steps: int = 200, repeats: int = 5) -> list[dict]:
    """Interleaved runs (plain, Hi-NeuS, then Hi-NeuS, plain, …), one process each."""
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for repeat in range(repeats):
        for hi_neus in ((False, True) if repeat % 2 == 0 else (True, False)):
            runs[hi_neus].append(_child(Path(__file__), capture, steps, hi_neus))
    rows = []
    for hi_neus, results in runs.items():
        rates = sorted(r["samples_per_s"] for r in results)
        rows.append({"benchmark": f"throughput: {'Hi-NeuS' if hi_neus else 'plain'} (ngp)", "seconds": None,
                     "samples_per_s": int(statistics.median(rates)), "runs": rates,
                     "step_ms": statistics.median(r["step_ms"] for r in results),
                     "how": f"median of {repeats} interleaved runs of {steps} steps, L_geo on from step 0",
                     "target": "≥ 400000"})
    return rows


def _child(script: Path, capture: Path, steps: int, hi_neus: bool) -> dict:
    child = subprocess.run([sys.executable, str(script), str(capture), "--steps", str(steps), "--child",
                            "hi" if hi_neus else "plain"], capture_output=True, text=True, check=True)
    return json.loads(child.stdout.strip().splitlines()[-1])


def paired_rows(capture: Path, baseline: Path, steps: int = 200, repeats: int = 4) -> list[dict]:
    """This checkout against another (`baseline`, e.g. a `git worktree` of an earlier commit), one
    method at a time, runs alternating between the two (A B, B A, …): this VM's speed drifts by up
    to 2× over minutes, far more than most changes gain, so only runs side by side compare. The
    figure is the median of the per-pair ratios."""
    here, there = Path(__file__).resolve(), baseline.resolve() / "benchmarks" / "throughput.py"
    if not there.is_file():
        raise SystemExit(f"{there} not found: --baseline takes a checkout of this repository")
    rows = []
    for hi_neus in (False, True):
        pairs = []
        for repeat in range(repeats):
            first, second = (here, there) if repeat % 2 == 0 else (there, here)
            runs = {script: _child(script, capture, steps, hi_neus)["samples_per_s"] for script in (first, second)}
            pairs.append((runs[here], runs[there]))
        rows.append({"benchmark": f"throughput against {baseline}: {'Hi-NeuS' if hi_neus else 'plain'} (ngp)",
                     "seconds": None, "ratio": round(statistics.median(a / b for a, b in pairs), 3),
                     "samples_per_s": [a for a, _ in pairs], "baseline_samples_per_s": [b for _, b in pairs],
                     "how": f"{repeats} pairs of {steps}-step runs, alternating order; ratio = median of this / baseline"})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("capture", type=Path, help="a normalize stage folder (transforms.json, images/)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                        help="Compare with this checkout of the repository, in alternating pairs of runs.")
    parser.add_argument("--child", choices=("plain", "hi"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(_one_run(args.capture, args.steps, args.child == "hi")))
        return
    rows = paired_rows(args.capture, args.baseline, args.steps, args.repeats) if args.baseline else \
        throughput_rows(args.capture, args.steps, args.repeats)
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
