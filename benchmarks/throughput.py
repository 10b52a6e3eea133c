"""Training throughput of the preview preset, plain backbone vs Hi-NeuS, measured side by side.

A full training's samples/s (the train stage's manifest) is one number per run, and this VM's
speed drifts by up to 2× within minutes. Here short runs of both methods run in lockstep, each in
its own process, taking turns of a few steps, and each gives its median step time after a
warm-up: the median over the repeats is the figure. L_geo is on from step 0, so every Hi-NeuS
step pays for the whole add-on (in the preset it is on for the last three quarters of the steps).

    python benchmarks/throughput.py CAPTURE [--steps 200] [--repeats 5]   # CAPTURE: a normalize folder
    python benchmarks/throughput.py CAPTURE --baseline OTHER_CHECKOUT      # this tree against another, in lockstep
    python benchmarks/throughput.py CAPTURE --beside-load                  # idle, and beside a CPU-bound process

Against another checkout, separate runs drift more than most changes gain (pairs of runs of one
version gave ratios of 0.93-1.12), so the two trainings run in lockstep instead: two processes,
each importing its own checkout, take turns of a few steps, so both see the same phase of the VM.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WARMUP = 20


def _one_run(capture: Path, steps: int, hi_neus: bool, turn: int = 0, governed: bool = True) -> dict:
    """Median step time of one training run in this process (the child's side). With `turn`, the
    run pauses after every `turn` steps: it writes `@@ready` and waits for a line on stdin (the
    time spent waiting is not counted)."""
    from dataclasses import replace

    import torch

    from capture2mesh.neural.device import flush_denormals, retain_freed_memory
    from capture2mesh.neural.threads import ThreadGovernor
    from capture2mesh.neural.train import train
    from stages.train import TrainParams, train_config

    params = TrainParams(steps=steps, hi_neus=hi_neus, geo_start=0)
    config = replace(train_config(params), preview_every=0, checkpoint_every=10 ** 9, holdout_every=0,
                     log_every=10 ** 9)
    times, last = [], [time.perf_counter()]
    governor = ThreadGovernor(torch.get_num_threads(), torch.set_num_threads) if governed else None  # as the stage

    def wait_for_turn() -> None:
        print("@@ready", flush=True)
        sys.stdin.readline()

    def on_step(step: int, terms: dict) -> None:
        if governor is not None:
            governor.after_step()
        now = time.perf_counter()
        times.append(now - last[0])
        last[0] = now
        if turn and (step + 1) % turn == 0 and step + 1 < steps:
            wait_for_turn()
            last[0] = time.perf_counter()

    if turn:
        wait_for_turn()
        last[0] = time.perf_counter()
    cpu = torch.device("cpu")
    with flush_denormals(cpu), retain_freed_memory(cpu), tempfile.TemporaryDirectory() as folder:  # as the train stage
        train(capture, Path(folder), config, cpu, on_step)
    step = statistics.median(times[min(WARMUP, len(times) // 2):])
    samples = params.rays_per_step * (params.coarse_samples + params.fine_samples)
    return {"step_ms": round(step * 1000, 2), "samples_per_s": round(samples / step),
            "thread_switches": governor.switches if governor else 0}


def throughput_rows(capture: Path, steps: int = 200, repeats: int = 5, turn: int = 2) -> list[dict]:
    """`repeats` lockstep runs of both methods (plain first, then Hi-NeuS first, …), `turn` steps a turn."""
    script = Path(__file__).resolve()
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for repeat in range(repeats):
        order = (False, True) if repeat % 2 == 0 else (True, False)
        for hi_neus, result in zip(order,
                                   _lockstep([_command(script, capture, steps, hi_neus, turn) for hi_neus in order])):
            runs[hi_neus].append(result)
    rows = []
    for hi_neus, results in runs.items():
        rates = sorted(r["samples_per_s"] for r in results)
        rows.append({"benchmark": f"throughput: {'Hi-NeuS' if hi_neus else 'plain'} (ngp)", "seconds": None,
                     "samples_per_s": int(statistics.median(rates)), "runs": rates,
                     "step_ms": statistics.median(r["step_ms"] for r in results),
                     "how": f"median of {repeats} lockstep runs of both methods, {steps} steps each, {turn} steps "
                            "a turn, L_geo on from step 0",
                     "target": "≥ 400000"})
    return rows


def paired_rows(capture: Path, baseline: Path, steps: int = 200, repeats: int = 4, turn: int = 2) -> list[dict]:
    """This checkout against another (`baseline`, e.g. a `git worktree` of an earlier commit), one
    method at a time: the two trainings run in lockstep, `turn` steps each in turn, and each gives
    its median step time. Both run this file's training loop; the baseline's imports its own
    capture2mesh and stages, so a baseline must have this loop's entry points (`train`,
    `train_config`, `TrainParams`). The figure is the median over `repeats` such runs (which one
    moves first alternates) of baseline step / this step."""
    script, here, there = Path(__file__).resolve(), None, baseline.resolve()  # here: no --code, this checkout
    if not (there / "capture2mesh" / "neural" / "train.py").is_file():
        raise SystemExit(f"{there} is not a checkout of this repository (--baseline takes one, e.g. a git worktree)")
    rows = []
    for hi_neus in (False, True):
        pairs = []
        for repeat in range(repeats):
            order = (here, there) if repeat % 2 == 0 else (there, here)
            results = dict(zip(order,
                               _lockstep([_command(script, capture, steps, hi_neus, turn, code) for code in order])))
            pairs.append((results[here], results[there]))
        rows.append({"benchmark": f"throughput against {baseline}: {'Hi-NeuS' if hi_neus else 'plain'} (ngp)",
                     "seconds": None,
                     "ratio": round(statistics.median(b["step_ms"] / a["step_ms"] for a, b in pairs), 3),
                     "step_ms": [a["step_ms"] for a, _ in pairs], "baseline_step_ms": [b["step_ms"] for _, b in pairs],
                     "samples_per_s": [a["samples_per_s"] for a, _ in pairs],
                     "how": f"{repeats} lockstep runs of {steps} steps ({turn} steps a turn, first mover alternating); "
                            "ratio = median of baseline step / this step"})
    return rows


def load_rows(capture: Path, steps: int = 150, repeats: int = 3, governed: bool = True) -> list[dict]:
    """Hi-NeuS's samples/s alone and beside one CPU-bound process at normal priority (a Python busy
    loop, what another job on the machine looks like), in alternating runs; the figure is the ratio
    of the medians (#36: at least 0.4, a fair share of 2 cores being 0.5)."""
    script = Path(__file__).resolve()
    idle, loaded = [], []
    for _ in range(repeats):
        command = _command(script, capture, steps, True) + ([] if governed else ["--fixed-threads"])
        idle.append(_single(command))
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            loaded.append(_single(command))
        finally:
            busy.kill()
            busy.wait()
    alone = statistics.median(r["samples_per_s"] for r in idle)
    beside = statistics.median(r["samples_per_s"] for r in loaded)
    policy = "threads governed (neural/threads.py)" if governed else "threads fixed"
    return [{"benchmark": f"throughput beside a CPU-bound process: Hi-NeuS (ngp), {policy}", "seconds": None,
             "samples_per_s_idle": int(alone), "samples_per_s_beside_load": int(beside),
             "ratio": round(beside / alone, 3), "idle_runs": [r["samples_per_s"] for r in idle],
             "loaded_runs": [r["samples_per_s"] for r in loaded],
             "how": f"{repeats} pairs of {steps}-step runs, idle then beside `python -c 'while True: pass'`",
             "target": "ratio ≥ 0.4"}]


def _single(command: list[str]) -> dict:
    """One child run to its end (no turns): its result line."""
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(next(line for line in done.stdout.splitlines() if line.startswith("@@result "))[9:])


def _command(script: Path, capture: Path, steps: int, hi_neus: bool, turn: int = 0,
             code: Path | None = None) -> list[str]:
    return [sys.executable, str(script), str(capture), "--steps", str(steps), "--child", "hi" if hi_neus else "plain",
            "--turn", str(turn), *(["--code", str(code)] if code else [])]


def _lockstep(commands: list[list[str]]) -> list[dict]:
    """Run the child commands one at a time, in turns: each child writes `@@ready` and waits before
    its first step and after every turn; it is sent `go` when its turn comes. Returns each child's
    result (`@@result` line)."""
    with tempfile.TemporaryFile("w+") as errors:
        children = [subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=errors, text=True)
                    for command in commands]
        results: list[dict | None] = [None] * len(children)

        def next_message(index: int) -> str:
            line = children[index].stdout.readline()
            while line and not line.startswith("@@"):
                line = children[index].stdout.readline()
            if not line:
                children[index].wait()
                errors.seek(0)
                raise RuntimeError(f"{commands[index]} ended without a result (rc {children[index].returncode}):\n"
                                   + errors.read()[-4000:])
            return line.strip()

        try:
            for index in range(len(children)):
                if next_message(index) != "@@ready":
                    raise RuntimeError(f"{commands[index]} did not wait for its first turn")
            while any(result is None for result in results):
                for index, child in enumerate(children):
                    if results[index] is None:
                        child.stdin.write("go\n")
                        child.stdin.flush()
                        message = next_message(index)
                        if message.startswith("@@result "):
                            results[index] = json.loads(message[len("@@result "):])
        finally:
            for child in children:
                if child.poll() is None:
                    child.kill()
                child.wait()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("capture", type=Path, help="a normalize stage folder (transforms.json, images/)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                        help="Compare with this checkout of the repository, the two trainings in lockstep.")
    parser.add_argument("--beside-load", action="store_true",
                        help="Hi-NeuS alone and beside one CPU-bound process, in alternating runs.")
    parser.add_argument("--fixed-threads", action="store_true",
                        help="Keep the thread count fixed (no ThreadGovernor), as before it existed.")
    parser.add_argument("--child", choices=("plain", "hi"), help=argparse.SUPPRESS)
    parser.add_argument("--turn", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--code", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.code:  # a child timing another checkout's code
        sys.path.insert(0, str(args.code))
    if args.child:
        result = _one_run(args.capture, args.steps, args.child == "hi", args.turn, not args.fixed_threads)
        print("@@result " + json.dumps(result), flush=True)
        return
    if args.beside_load:
        rows = load_rows(args.capture, args.steps, args.repeats, not args.fixed_threads)
    elif args.baseline:
        rows = paired_rows(args.capture, args.baseline, args.steps, args.repeats)
    else:
        rows = throughput_rows(args.capture, args.steps, args.repeats)
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
