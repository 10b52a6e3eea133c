"""Batch wall time of the same captures on the local executor and on a two-node Ray cluster on this machine
(tests/batch/ray_cluster.py: a head and a worker node on 127.0.0.1, one CPU each, so both run two segments
at a time, as `--jobs 2 --threads 1` does locally). The difference is what the cluster path costs.

    python benchmarks/cluster.py [--captures 3] [--steps 300]

Writes benchmarks/results/<date>-<host>-cluster-<commit>.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from run import RESULTS, _commit, machine

from tests.batch.ray_cluster import start_cluster


def _batch(captures: Path, out: Path, steps: int, executor: list[str]) -> dict:
    command = [sys.executable, "-m", "capture2mesh", "--quiet", "batch", str(captures), "--out", str(out),
               "--threads", "1", "--set", f"train.steps={steps}", "--set", "train.image_max_side=160", *executor]
    began = time.monotonic()
    subprocess.run(command, check=True, capture_output=True, text=True)
    seconds = time.monotonic() - began
    record = json.loads((out / "batch.json").read_text())
    nodes = sorted({segment["node"] for capture in record["captures"] for segment in capture["segments"]})
    return {"wall_s": round(seconds, 1), "done": record["counts"]["done"], "nodes": len(nodes),
            "retries": sum(len(s["retries"]) for c in record["captures"] for s in c["segments"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--captures", type=int, default=3, help="How many copies of the example capture.")
    parser.add_argument("--steps", type=int, default=300, help="Training steps per capture.")
    args = parser.parse_args()
    commit = _commit()
    scratch = Path(tempfile.mkdtemp(prefix="c2m-cluster-bench-"))
    try:
        example = scratch / "example"
        subprocess.run([sys.executable, "-m", "capture2mesh", "example", str(example), "--frames", "30"], check=True,
                       capture_output=True)
        captures = scratch / "captures"
        captures.mkdir()
        for index in range(args.captures):
            shutil.copyfile(example / "video.mp4", captures / f"capture{index}.mp4")
        rows = {"local": _batch(captures, scratch / "local", args.steps, ["--jobs", "2"])}
        cluster = start_cluster(cpus_per_node=1)
        try:
            rows["ray, 2 nodes"] = _batch(captures, scratch / "ray", args.steps,
                                         ["--jobs", str(args.captures), "--executor", "ray", "--address",
                                          cluster.address])
        finally:
            cluster.stop()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    result = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "host": socket.gethostname(), "machine": machine(),
              "commit": commit, "command": " ".join(["python", *sys.argv]), "rows": rows}
    stem = f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-cluster-{commit}"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Batch on the local executor and on a two-node Ray cluster, {result['date']}", "",
             f"- machine: {result['machine']}", f"- commit: {commit}", f"- command: `{result['command']}`",
             (f"- {args.captures} copies of the example capture (30 frames), preview preset, {args.steps} steps, "
              "1 thread per segment, two segments at a time"), "",
             "| executor | wall time | captures done | nodes used | retries |", "|---|---|---|---|---|",
             *[f"| {name} | {row['wall_s']} s | {row['done']} | {row['nodes']} | {row['retries']} |"
               for name, row in rows.items()]]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
