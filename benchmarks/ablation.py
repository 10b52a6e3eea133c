"""Hi-NeuS ablation: training variants on one synthetic capture, all on the same poses.

    python benchmarks/ablation.py [--mesh duck.obj] [--work DIR] hi_neus=false w_geo=1.0,geo_margin=1 ...
    python benchmarks/ablation.py --dtu ../shared/data/dtu_scan24 --work DIR VARIANT ...

Each argument is one variant: `train.*` overrides joined by commas (`-` for the defaults). Every
variant runs the preview pipeline up to `extract` in one work directory, so frames, poses and
normalize are computed once and shared. Rows: training time and speed, held-out PSNR (whole frame
and over the object's pixels), and the raw mesh's unmasked / masked Chamfer and Noise% (the paper's
protocol). On a NeuS/DTU folder (--dtu) the rows have no Chamfer (no GT mesh): Noise% is graded
against its masks, as the bench grades the DTU scans. Writes
benchmarks/results/<date>-<host>-ablation-<capture>[-<name>].{json,md}.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from pathlib import Path

import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from quality import _run, _training, dtu_hull
from run import RESULTS, _commit, machine

from capture2mesh.evaluation.metrics import cull_by_visual_hull
from capture2mesh.evaluation.synthetic import grade
from capture2mesh.synthetic.render import ExampleSpec, render_example
from capture2mesh.synthetic.scene import MESH_UP_AXES

COLUMNS = (("train s", "train_s"), ("samples/s", "samples_per_s"), ("PSNR dB", "psnr_holdout_db"),
           ("masked PSNR dB", "psnr_masked_db"), ("unmasked CD % diag", "unmasked_cd_pct_diag"),
           ("masked CD % diag", "masked_cd_pct_diag"), ("Noise %", "noise_pct_raw"), ("faces", "raw_faces"))


def overrides(variant: str) -> dict[str, str]:
    """A variant's `train.*` overrides: "a=1,b=2" → {"a": "1", "b": "2"}; "-" → none."""
    return dict(item.split("=", 1) for item in variant.split(",")) if variant != "-" else {}


def variant_row(capture: Path, work: Path, variant: str) -> dict:
    train = overrides(variant)
    seconds, outcomes = _run(capture / "video.mp4", work, train, until="extract")
    transforms = outcomes["normalize"].folder / "transforms.json"
    raw = grade(trimesh.load(outcomes["extract"].folder / "raw.ply", process=False), capture, transforms)
    return {"variant": variant, "seconds": round(seconds, 1), **_training(outcomes, work, capture / "masks"),
            "unmasked_cd_pct_diag": raw["unmasked_chamfer_pct_diagonal"],
            "masked_cd_pct_diag": raw["masked_chamfer_pct_diagonal"], "noise_pct_raw": raw["noise_percent"],
            "raw_faces": raw["faces"]}


def dtu_variant_row(folder: Path, work: Path, variant: str) -> dict:
    train = overrides(variant)
    seconds, outcomes = _run(folder, work, train, until="extract")
    projections, masks = dtu_hull(folder)
    raw = trimesh.load(outcomes["extract"].folder / "raw.ply", process=False)
    culled = cull_by_visual_hull(raw, projections, masks, dilation_px=12)
    return {"variant": variant, "seconds": round(seconds, 1), **_training(outcomes, work),
            "noise_pct_raw": round(culled.noise_percent, 2), "raw_faces": culled.faces}


def table(rows: list[dict]) -> list[str]:
    lines = ["| variant | " + " | ".join(name for name, _ in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for row in rows:
        lines.append(f"| {row['variant']} | " + " | ".join(str(row.get(key, "")) for _, key in COLUMNS) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variants", nargs="+", help="train.* overrides per variant, e.g. w_geo=1.0,geo_margin=1")
    parser.add_argument("--mesh", type=Path, help="Render this textured mesh instead of the bundled example object.")
    parser.add_argument("--mesh-up", choices=MESH_UP_AXES, default="y", help="The mesh file's up axis.")
    parser.add_argument("--work", type=Path,
                        help="Work directory, kept between runs (default: results/.work/<capture>).")
    parser.add_argument("--capture", type=Path,
                        help="An already rendered capture (default: rendered beside the work directory).")
    parser.add_argument("--dtu", type=Path, metavar="FOLDER",
                        help="A NeuS/DTU folder (cameras_sphere.npz, image/, mask/) "
                                                                  "instead of a rendered capture.")
    parser.add_argument("--name", help="Appended to the results' file name (`…-ablation-<capture>-<name>`), so that a "
                                       "second ablation on the same day and capture does not overwrite the first.")
    args = parser.parse_args()
    commit = _commit()
    name = args.mesh.stem.lower() if args.mesh else (args.dtu or args.capture or Path("example")).name
    work = args.work or RESULTS / ".work" / name
    capture = args.capture or work.parent / f"{work.name}-capture"
    if not args.dtu and not (capture / "video.mp4").exists():
        render_example(capture, ExampleSpec(mesh=str(args.mesh), mesh_up=args.mesh_up) if args.mesh else ExampleSpec())
    rows = []
    for variant in args.variants:
        rows.append(dtu_variant_row(args.dtu, work, variant) if args.dtu else variant_row(capture, work, variant))
        print(json.dumps(rows[-1]), flush=True)
    result = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "host": socket.gethostname(),
              "machine": machine(),
              "commit": commit, "command": " ".join(["python", *sys.argv]), "capture": name, "rows": rows}
    stem = (f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-ablation-{name}"
            + (f"-{args.name}" if args.name else ""))
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Hi-NeuS ablation on {name}, {result['date']}", "", f"- machine: {result['machine']}",
             f"- commit: {commit}", f"- command: `{result['command']}`", "", *table(rows)]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
