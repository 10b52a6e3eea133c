"""How the colour of unseen surface compares with the seen surface's, per facing threshold of the
visibility test, on a finished run (its cleanup mesh with the colour network's vertex colours and
its normalize cameras).

    python benchmarks/unseen.py WORK_DIR

Writes benchmarks/results/<date>-<host>-unseen-<commit>.md.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import RESULTS, _commit, machine

from capture2mesh.engine.runner import RunRecord, stage_folder
from capture2mesh.mesh.visibility import fill_from_nearest_seen, seen_vertices

THRESHOLDS = (0.0, 0.2, 0.3, 0.4, 0.6)


def main() -> None:
    work = Path(sys.argv[1])
    record = RunRecord.load(work)
    mesh = trimesh.load(stage_folder(work, "cleanup", record.keys["cleanup"]) / "mesh.ply", process=False)
    transforms = json.loads((stage_folder(work, "normalize", record.keys["normalize"]) / "transforms.json").read_text())
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
    rows = []
    for facing in THRESHOLDS:
        seen = seen_vertices(mesh, transforms, facing)
        filled = fill_from_nearest_seen(mesh.vertices, colours, seen)
        reference = colours[seen].mean(axis=0)
        before, after = (float(np.abs(c[~seen].mean(axis=0) - reference).max() / reference.mean())
                         for c in (colours, filled))
        rows.append(f"| {facing} | {100 * (1 - seen.mean()):.1f} % | {100 * before:.1f} % | {100 * after:.1f} % |")
    commit, date = _commit(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
    lines = [f"# Unseen surface colour against the seen surface's, per facing threshold, {date}", "",
             f"- machine: {machine()}", f"- commit: {commit}", f"- command: `python {' '.join(sys.argv)}`",
             "- per vertex of the cleanup mesh; the difference is the largest channel's, over the seen mean", "",
             "| facing (cos) | unseen vertices | unseen colour off, as trained | off, filled |", "|---|---|---|---|",
             *rows]
    path = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-unseen-{commit}.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
