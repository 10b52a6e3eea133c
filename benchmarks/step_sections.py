"""Where a training step's time goes: wall time per part of the step, Hi-NeuS on, as the throughput bench runs it.

    python benchmarks/step_sections.py CAPTURE [--steps 200] [--skip 20]   # CAPTURE: a normalize folder

The preview preset trains for `--steps` steps with L_geo on from step 0 (as `throughput.py`); from step
`--skip` on, each part below is timed where the training loop calls it (a part called inside another
counts in the outer one only), and the rest of the step is what lies between them. Prints the mean step
and each part's milliseconds per step.
"""

from __future__ import annotations

import argparse
import collections
import functools
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def step_sections(capture: Path, steps: int, skip: int) -> tuple[float, dict[str, float]]:
    """(mean step ms, {part: ms per step}) of one training run in this process."""
    import torch

    from capture2mesh.neural import fields, hi_neus, rendering
    from capture2mesh.neural import train as training
    from capture2mesh.neural.device import flush_denormals, retain_freed_memory
    from stages.train import TrainParams, train_config

    totals: collections.Counter = collections.Counter()
    state = {"step": 0, "depth": 0}
    originals = []  # (owner, name, function): put back when the run ends

    def timed(owner, name: str, label: str | None = None) -> None:
        inner = getattr(owner, name)
        originals.append((owner, name, inner))

        @functools.wraps(inner)
        def wrapper(*args, **kwargs):
            if state["depth"] or state["step"] < skip:
                return inner(*args, **kwargs)
            state["depth"] += 1
            began = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                totals[label or name] += time.perf_counter() - began
                state["depth"] -= 1

        setattr(owner, name, wrapper)

    for name in ("sphere_interval", "_background", "_sample_pdf", "_far_from_surface", "_evaluate_some",
                 "rendering_weights", "_sample_colors"):  # the renderer's parts, in the order a step calls them
        timed(rendering, name)
    timed(training, "eikonal_loss")
    timed(fields.SDFField, "sdf", "coarse SDF (no gradient)")
    timed(hi_neus.Refinement, "record", "Hi-NeuS buffer record")
    timed(hi_neus.Refinement, "loss", "Hi-NeuS L_geo")
    timed(hi_neus.Refinement, "refresh_if_due", "Hi-NeuS buffer refresh")
    timed(torch.Tensor, "backward", "backward")
    timed(torch.optim.Adam, "step", "Adam")

    params = TrainParams(steps=steps, geo_start=0)
    config = replace(train_config(params), preview_every=0, checkpoint_every=10 ** 9, holdout_every=0,
                     log_every=10 ** 9)
    times, last = [], [time.perf_counter()]

    def on_step(step: int, terms: dict) -> None:
        now = time.perf_counter()
        times.append(now - last[0])
        last[0], state["step"] = now, step

    cpu = torch.device("cpu")
    try:
        with flush_denormals(cpu), retain_freed_memory(cpu), tempfile.TemporaryDirectory() as folder:
            training.train(capture, Path(folder), config, cpu, on_step)
    finally:
        for owner, name, inner in originals:
            setattr(owner, name, inner)
    measured = times[skip:]
    per_step = {label: 1000 * seconds / len(measured) for label, seconds in totals.most_common()}
    per_step["(the rest)"] = 1000 * sum(measured) / len(measured) - sum(per_step.values())
    return 1000 * statistics.mean(measured), per_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("capture", type=Path, help="a normalize stage's folder")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--skip", type=int, default=20, help="steps before timing starts (warm-up)")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    mean, parts = step_sections(args.capture, args.steps, args.skip)
    print(f"mean step {mean:.2f} ms over steps {args.skip}–{args.steps}")
    for label, ms in parts.items():
        print(f"  {label:28s} {ms:6.2f} ms")


if __name__ == "__main__":
    main()
