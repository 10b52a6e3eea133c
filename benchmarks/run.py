"""Benchmarks: `make bench` (or `python benchmarks/run.py [--quick]`).

Writes benchmarks/results/<date>-<host>.json and .md with the machine, the command, the commit and
the date. Today it measures what exists: rendering the bundled example capture (target: under a
minute on 2 cores at 60 frames, 320×240), the frames stage on its video, and a fully cached re-run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

from capture2mesh.engine.pipeline import load_preset
from capture2mesh.engine.runner import RunOptions, RunRecord, run_pipeline
from capture2mesh.synthetic.render import ExampleSpec, render_example

RESULTS = Path(__file__).resolve().parent / "results"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _timed(function, *args, **kwargs) -> tuple[float, object]:
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="A smaller example, in seconds.")
    args = parser.parse_args()
    spec = ExampleSpec(frames=20, width=160, height=120) if args.quick else ExampleSpec()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        seconds, _ = _timed(render_example, tmp / "example", spec)
        rows.append({"benchmark": "example render", "frames": spec.frames,
                     "size": f"{spec.width}x{spec.height}", "seconds": round(seconds, 2),
                     "target": "< 60 s (60 frames, 320x240)"})
        configured = load_preset("preview").configure({"frames": {"min_frames": "10"}})
        for label in ("frames stage (cold)", "cached re-run"):
            record = RunRecord(source=str(tmp / "example" / "video.mp4"), preset="preview", overrides={})
            seconds, outcomes = _timed(run_pipeline, configured, tmp / "work", record,
                                       RunOptions(show_progress=False), Console(quiet=True))
            rows.append({"benchmark": label, "seconds": round(seconds, 2),
                         "states": [o.state for o in outcomes],
                         "kept": outcomes[0].manifest["figures"]["kept"]})
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
        "python": platform.python_version(),
        "commit": _commit(),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "rows": rows,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}{'-quick' if args.quick else ''}"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Benchmarks {result['date']}", "", f"- machine: {result['machine']}",
             f"- commit: {result['commit']}", f"- command: `{result['command']}`", "",
             "| benchmark | seconds | details |", "|---|---|---|"]
    for row in rows:
        details = ", ".join(f"{k}={v}" for k, v in row.items() if k not in ("benchmark", "seconds"))
        lines.append(f"| {row['benchmark']} | {row['seconds']} | {details} |")
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
