"""How the colour given to surface no camera saw compares with the seen surface's, and, on a
rendered example, with the colour it was rendered with, per fill: the 16 nearest seen vertices'
mean, and the harmonic fill from the seen vertices within each trusted facing. Runs on finished
runs (their cleanup mesh with the colour network's vertex colours and their normalize cameras).

    python benchmarks/unseen.py WORK_DIR [WORK_DIR ...]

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
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import RESULTS, _commit, machine

from capture2mesh.engine.runner import RunRecord, stage_folder
from capture2mesh.evaluation.synthetic import unit_to_truth
from capture2mesh.mesh.visibility import FACING, NEIGHBOURS, fill_unseen, view_cosines
from capture2mesh.synthetic.render import lit, to_srgb8
from capture2mesh.synthetic.scene import NoiseTexture, build_scene

TRUSTED = (None, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def rendered_truth(example: Path, transforms: Path, points: np.ndarray) -> np.ndarray | None:
    """The sRGB colour the example was rendered with at `points` (normalized coordinates of the run
    whose normalize `transforms` are given), shaded as the renderer shades it; None where the example
    is not the procedural object."""
    scene = json.loads((example / "scene.json").read_text())
    if scene["spec"].get("mesh"):
        return None
    truth = trimesh.load(example / "object.ply", process=False)
    scene_points = trimesh.transform_points(points, unit_to_truth(example, transforms))
    _, nearest = cKDTree(truth.vertices).query(scene_points)
    texture = build_scene(np.random.default_rng(scene["spec"]["seed"]), truth, None)[0].colour
    assert isinstance(texture, NoiseTexture)
    return to_srgb8(lit(texture(truth.vertices[nearest]), truth.vertex_normals[nearest])).astype(np.float64)


def nearest_seen_mean(points: np.ndarray, colours: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The fill this bench compares against: each unseen point the mean of its 16 nearest seen ones."""
    filled = colours.copy()
    _, nearest = cKDTree(points[seen]).query(points[~seen], k=NEIGHBOURS)
    filled[~seen] = colours[seen][nearest].mean(axis=1)
    return filled


def rows_for(work: Path) -> list[str]:
    record = RunRecord.load(work)
    mesh = trimesh.load(stage_folder(work, "cleanup", record.keys["cleanup"]) / "mesh.ply", process=False)
    transforms_path = stage_folder(work, "normalize", record.keys["normalize"]) / "transforms.json"
    transforms = json.loads(transforms_path.read_text())
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
    cosines = view_cosines(mesh, transforms)
    seen = cosines > FACING
    example = Path(record.source).parent if record.source else None
    truth = (rendered_truth(example, transforms_path, np.asarray(mesh.vertices))
             if example and (example / "scene.json").exists() else None)
    reference = colours[seen].mean(axis=0)
    fills = {"as trained": colours, "16 nearest seen": nearest_seen_mean(mesh.vertices, colours, seen)}
    for trusted in TRUSTED:
        name = f"harmonic, from seen above {trusted}" if trusted else "harmonic, from all seen"
        fills[name] = fill_unseen(mesh.vertices, mesh.faces, colours, seen,
                                  None if trusted is None else cosines > trusted)
    rows = []
    for name, filled in fills.items():
        off = float(np.abs(filled[~seen].mean(axis=0) - reference).max() / reference.mean())
        error = "–" if truth is None else f"{np.abs(filled[~seen] - truth[~seen]).mean():.1f}"
        rows.append(f"| {work} | {100 * (1 - seen.mean()):.1f} % | {name} | {100 * off:.1f} % | {error} |")
    return rows


def main() -> None:
    rows = [row for work in sys.argv[1:] for row in rows_for(Path(work))]
    commit, date = _commit(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
    lines = [f"# Colour of unseen surface, per fill, {date}", "",
             f"- machine: {machine()}", f"- commit: {commit}", f"- command: `python {' '.join(sys.argv)}`",
             f"- per vertex of the cleanup mesh; unseen: no camera within acos({FACING}) of its normal",
             "- off: the unseen vertices' mean colour against the seen ones', largest channel, over the seen mean",
             "- error: mean |sRGB difference| of the unseen vertices from the colour the example was rendered "
             "with, shaded (rendered examples of the procedural object only)", "",
             "| run | unseen vertices | fill | off | error against the rendering |", "|---|---|---|---|---|",
             *rows]
    path = RESULTS / f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-unseen-{commit}.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
