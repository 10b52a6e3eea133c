"""The real-capture bench: every capture in shared/data/real/ and the watch photos, run with no flags.

    python benchmarks/real.py [--keep DIR] [--only NAME] [--no-plain]   # or: python benchmarks/run.py --real

Per capture: registered frames, camera coverage, the support found, sparse support kept, held-out
PSNR, the raw mesh's faces and the share of them cleanup cut away (support, shell, floaters: the
mask-free stand-in for Noise%), export faces, stage times, and a picture of the export from four sides (vertex colours)
written beside the results file; plain backbone and Hi-NeuS side by side unless --no-plain. The
temple's calibration grades our camera centres (after a similarity transform) and the export's
size against its metric bounding box. A capture the tool refuses gives the message it printed.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image
from rich.console import Console

from capture2mesh.capture.alignment import similarity
from capture2mesh.engine.pipeline import load_preset
from capture2mesh.engine.runner import RunOptions, RunRecord, run_pipeline, stage_status
from capture2mesh.errors import UserFacingError

SHARED = Path(os.environ.get("CAPTURE2MESH_SHARED") or Path(__file__).resolve().parents[2] / "shared")
"""The shared folder (`../shared` beside the checkout, or $CAPTURE2MESH_SHARED), holding data/."""
TEMPLE_BOX_M = np.array([0.078626 + 0.023121, 0.121636 + 0.038009, -0.017395 + 0.091940])
"""Extents of the temple's tight bounding box, from its README.txt (metres)."""


def captures(shared: Path) -> dict[str, Path]:
    real = shared / "data" / "real"
    found = {"skull": real / "skull" / "images", "temple": real / "temple_ring" / "images",
             "apple_video": real / "apple_video" / "apple.mp4", "watch_photos": shared / "data" / "watch_photos"}
    found |= {f"co3d_{p.name}": p / "images" for p in sorted((real / "co3d").glob("*")) if (p / "images").is_dir()}
    return {name: path for name, path in found.items() if path.exists()}


def run_capture(source: Path, work: Path, overrides: dict) -> tuple[float, dict, str | None]:
    """Seconds, each finished stage's manifest, and the message of a refusal (None when it ran through)."""
    configured = load_preset("preview").configure(overrides)
    record = RunRecord(source=str(source), preset="preview", overrides=overrides)
    start, outcomes = time.perf_counter(), {}
    try:
        for outcome in run_pipeline(configured, work, record, RunOptions(show_progress=False), Console(quiet=True)):
            outcomes[outcome.name] = outcome
    except UserFacingError as error:
        return time.perf_counter() - start, _outcomes_so_far(work, configured, record), error.paragraph()
    return time.perf_counter() - start, {name: o.manifest for name, o in outcomes.items()}, None


def _outcomes_so_far(work: Path, configured: list, record: RunRecord) -> dict:
    return {row["stage"]: {"figures": row["figures"], "duration_s": row["duration_s"]}
            for row in stage_status(work, configured, record) if row["state"] == "SUCCESS"}


def capture_row(name: str, method: str, seconds: float, stages: dict, refused: str | None) -> dict:
    figures = {stage: manifest.get("figures", {}) for stage, manifest in stages.items()}
    frames, poses, normalize = figures.get("frames", {}), figures.get("poses", {}), figures.get("normalize", {})
    train, cleanup = figures.get("train", {}), figures.get("cleanup", {})
    row = {"benchmark": f"{name} ({method}, no flags)", "seconds": round(seconds, 1),
           "frames_kept": f"{frames.get('kept')}/{frames.get('source_frames')}" if frames else None,
           "registered": f"{poses.get('registered')}/{poses.get('total')}" if poses else None,
           "coverage": normalize.get("coverage"), "up_from": normalize.get("up_from"),
           "ground_found": normalize.get("ground_found"), "cleanup_ground": cleanup.get("ground"),
           "sparse_support_kept_percent": cleanup.get("sparse_support_kept_percent"),
           "psnr_holdout_db": _rounded(train.get("psnr_holdout")),
           "psnr_holdout_exposure_matched_db": _rounded(train.get("psnr_holdout_exposure_matched")),
           "exposure_gain_range": train.get("exposure_gain_range"),
           "raw_faces": cleanup.get("raw_faces"), "raw_cut_percent": _cut_percent(cleanup),
           "export_faces": figures.get("export", {}).get("faces"),
           "stage_s": {stage: manifest.get("duration_s") for stage, manifest in stages.items()}}
    if refused:
        row["refused"] = refused
    return row


def _rounded(value: float | None) -> float | None:
    return round(value, 2) if value is not None else None


def _cut_percent(cleanup: dict) -> float | None:
    """Share of the raw mesh's faces that cleanup cut away (support, background shell, floaters): where
    there are no masks, what stands in for the paper's Noise% of the raw mesh."""
    if not cleanup.get("raw_faces"):
        return None
    return round(100 * cleanup["faces_removed"] / cleanup["raw_faces"], 1)


def turntable(export_ply: Path, picture: Path) -> None:
    """Four views of the export around its up axis, side by side, in its vertex colours."""
    import trimesh

    from capture2mesh.mesh.preview import render_views

    mesh = trimesh.load(export_ply, process=False)
    views = render_views(mesh, size=320)
    Image.fromarray(np.hstack([colour for _, colour in views])).save(picture)


def temple_truth(folder: Path) -> dict[str, np.ndarray]:
    """Camera centres of the temple's calibration (metres), by image stem."""
    centres = {}
    for line in (folder / "templeR_par.txt").read_text().splitlines()[1:]:
        parts = line.split()
        rotation, translation = np.array(parts[10:19], float).reshape(3, 3), np.array(parts[19:22], float)
        centres[Path(parts[0]).stem] = -rotation.T @ translation
    return centres


def temple_grades(stages_folder: Path, truth: dict[str, np.ndarray]) -> dict:
    """Our camera centres against the calibration, and the cleaned mesh's extents moved into metres."""
    import trimesh

    normalize = _current(stages_folder, "normalize", "transforms.json")
    frames = json.loads(normalize.read_text())["frames"]
    names = [Path(f["file_path"]).stem for f in frames if Path(f["file_path"]).stem in truth]
    ours = np.array([np.asarray(f["transform_matrix"])[:3, 3] for f in frames if Path(f["file_path"]).stem in truth])
    theirs = np.array([truth[n] for n in names])
    scale, rotation, translation = similarity(ours, theirs)
    radius = float(np.median(np.linalg.norm(theirs - theirs.mean(axis=0), axis=1)))
    error = np.linalg.norm(scale * ours @ rotation.T + translation - theirs, axis=1) / radius
    mesh = trimesh.load(_current(stages_folder, "cleanup", "mesh.ply"), process=False)
    metres = scale * np.asarray(mesh.vertices) @ rotation.T + translation
    extents = metres.max(axis=0) - metres.min(axis=0)
    return {"frames_graded": len(names), "centre_error_max_pct_of_orbit": round(100 * float(error.max()), 3),
            "centre_error_median_pct_of_orbit": round(100 * float(np.median(error)), 3),
            "export_extents_m": [round(float(e), 4) for e in extents],
            "box_extents_m": [round(float(e), 4) for e in TEMPLE_BOX_M],
            "size_error_percent": [round(100 * float(e / b - 1), 1) for e, b in zip(extents, TEMPLE_BOX_M)]}


def real_rows(work_root: Path, pictures: Path, prefix: str, plain: bool = True,
              only: tuple[str, ...] = ()) -> list[dict]:
    rows = []
    for name, source in captures(SHARED).items():
        if only and name not in only:
            continue
        for method, overrides in (("Hi-NeuS", {}), ("plain", {"train": {"hi_neus": "false"}}))[: 2 if plain else 1]:
            work = work_root / name
            seconds, stages, refused = run_capture(source, work, overrides)
            row = capture_row(name, method, seconds, stages, refused)
            export = _current(work, "export", "model.ply") if "export" in stages else None
            if export is not None:
                picture = pictures / f"{prefix}-{name}-{method.lower()}.png"
                turntable(export, picture)
                row["turntable"] = picture.name
            if name == "temple" and "cleanup" in stages:
                row["temple"] = temple_grades(work, temple_truth(source.parent))
            rows.append(row)
            print(json.dumps(row), flush=True)
            if refused:
                break  # the plain backbone would be refused alike
    return rows


def _current(work: Path, stage: str, artifact: str) -> Path | None:
    """The artifact of the stage's key in run.json (the run just made), not an older cached one."""
    key = json.loads((work / "run.json").read_text())["keys"].get(stage)
    path = work / stage / key[:12] / artifact if key else None
    return path if path is not None and path.exists() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="Keep the work folders here.")
    parser.add_argument("--only", action="append", default=[], help="Only this capture (repeatable).")
    parser.add_argument("--no-plain", action="store_true", help="Hi-NeuS only, no plain-backbone row.")
    parser.add_argument("--pictures", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--prefix", default=time.strftime("%Y-%m-%d") + "-real")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        root = args.keep or Path(scratch)
        real_rows(root, args.pictures, args.prefix, not args.no_plain, tuple(args.only))


if __name__ == "__main__":
    main()
