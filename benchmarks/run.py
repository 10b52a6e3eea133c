"""Benchmarks: `make bench` (or `python benchmarks/run.py [--quick]`).

Writes benchmarks/results/<date>-<host>.json and .md with the machine, the command, the commit and
the date. Measures what exists today:
- rendering the bundled example capture (target: under a minute, 60 frames at 320×240);
- the pipeline up to `normalize` on it: time, frames posed, pose error against the ground truth;
- the same on the shared watch photos (real iPhone photos; target: ≥ 90 % posed, < 1 px, < 3 min),
  then on to the export (no ground truth: PSNR, the ground found, the share of the sparse points
  near the raw mesh still near the export);
- Debian's COLMAP 3.8 CLI on the same frames, side by side with our poses stage;
- quality.py: plain backbone vs Hi-NeuS on the example, duck, bunny and DTU 24/37 (the paper's
  Table 1 columns), with training speed, held-out PSNR, peak memory, exported-mesh Noise%;
- throughput.py: training samples/s of both methods from short runs in lockstep (medians).

`--real` runs only the real captures (real.py: no flags, plain and Hi-NeuS, a picture of each export).
`--scene bunny [--scene duck] [--seed 1]` runs only those scenes' plain-vs-Hi-NeuS rows (about
5 min per synthetic scene on an Intel AMX machine, 8–12 on an AMD EPYC one) and writes
<date>-<host>-bunny[-seed1].{json,md}. `--scene bunny-side` (the bunny lying on its flank) is run
only when named.
"""

from __future__ import annotations

import argparse
import contextlib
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import colmap_cli  # noqa: E402
import quality  # noqa: E402
import real  # noqa: E402
import throughput  # noqa: E402

from capture2mesh.capture.alignment import pose_errors  # noqa: E402
from capture2mesh.engine.pipeline import load_preset  # noqa: E402
from capture2mesh.engine.runner import RunOptions, RunRecord, run_pipeline  # noqa: E402
from capture2mesh.synthetic.render import ExampleSpec, render_example  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SHARED = quality.SHARED


def _commit(checkout: Path | None = None) -> str:
    """HEAD's short hash (of this checkout, or of `checkout`); in a copy of the tree without .git
    (an ablation run beside ongoing edits), the CAPTURE2MESH_COMMIT the copy was made from."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=checkout or Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return os.environ.get("CAPTURE2MESH_COMMIT", "unknown")


def _pipeline(source: Path, work: Path, until: str | None = "normalize",
              preset: str = "preview") -> tuple[float, dict]:
    configured = load_preset(preset).configure({})
    record = RunRecord(source=str(source), preset=preset, overrides={})
    start = time.perf_counter()
    outcomes = run_pipeline(configured, work, record, RunOptions(until=until, show_progress=False),
                            Console(quiet=True))
    return time.perf_counter() - start, {o.name: o for o in outcomes}


def _pose_error(example: Path, normalized: Path) -> dict:
    errors = pose_errors(example / "transforms.json", normalized / "transforms.json")
    return {k: round(errors[k], 3) for k in ("centre_error_max_pct_of_orbit", "rotation_error_max_deg")}


def _poses_row(label: str, seconds: float, outcomes: dict, colmap: dict | None) -> dict:
    poses = outcomes["poses"].manifest
    figures = poses["figures"]
    row = {"benchmark": label, "seconds": round(seconds, 2),
           "registered": f"{figures['registered']}/{figures['total']}",
           "reprojection_px": figures.get("mean_reprojection_error_px"),
           "poses_stage_s": poses["duration_s"], "matching": figures.get("matching")}
    if colmap is not None:
        row["colmap_3.8_cli"] = f"{colmap['registered']}/{figures['total']} in {colmap['seconds']} s"
    return row


def _real_capture_row(label: str, seconds: float, outcomes: dict) -> dict:
    """A real capture with no ground truth: what the user gets, and the share of the sparse points
    near the raw mesh that are still near the export (a part cut away by the cleanup lowers it)."""
    train, cleanup = outcomes["train"].manifest["figures"], outcomes["cleanup"].manifest["figures"]
    return {"benchmark": label, "seconds": round(seconds, 1), "psnr_holdout_db": round(train["psnr_holdout"], 2),
            "ground": cleanup["ground"], "export_faces": cleanup["faces"],
            "sparse_support_kept_percent": cleanup.get("sparse_support_kept_percent"),
            "sparse_points_on_raw_mesh": cleanup.get("sparse_points_on_raw_mesh")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="A smaller example, no real photos, no COLMAP CLI.")
    parser.add_argument("--keep", type=Path, metavar="DIR",
                        help="Work in DIR and keep it (renders, stage caches, meshes); a new folder, as stages "
                             "cached there are not re-run. Default: a temporary folder.")
    parser.add_argument("--throughput", type=Path, metavar="CAPTURE",
                        help="Only the training-throughput rows, on this normalize stage folder.")
    parser.add_argument("--baseline", type=Path, metavar="CHECKOUT",
                        help="With --throughput: this tree against another checkout, the two trainings in lockstep.")
    parser.add_argument("--scene", action="append", choices=quality.CHOICES, metavar="SCENE",
                        help="Only the plain-vs-Hi-NeuS rows of this scene (repeatable): "
                             + ", ".join(quality.CHOICES) + f" ({', '.join(quality.OPT_IN)}: only when named).")
    parser.add_argument("--seed", type=int, default=0, help="With --scene: the training seed of both methods.")
    parser.add_argument("--real", action="store_true",
                        help="Only the real captures of shared/data/real and the watch photos, with no "
                             "flags (real.py).")
    args = parser.parse_args()
    if args.seed and not args.scene:
        parser.error("--seed applies to --scene runs only (the full bench trains the example at seeds 0-2)")
    commit = _commit()  # at the start: the code that runs, even if the tree moves on meanwhile
    if args.baseline and not args.throughput:
        parser.error("--baseline applies to --throughput runs only")
    needs_shared = not (args.throughput or args.quick or (args.scene and set(args.scene) <= {"example"}))
    if needs_shared and not SHARED.exists():  # e.g. a worktree elsewhere: the rows go missing, not red
        Console(stderr=True).print(f"[yellow]warning:[/] {SHARED} is missing, so the watch photos, the duck, the "
                                   "bunny and DTU are skipped: the shared data must lie beside the checkout, "
                                   "or set CAPTURE2MESH_SHARED to the folder that holds data/.")
    if args.throughput:
        rows = throughput.paired_rows(args.throughput, args.baseline) if args.baseline else \
            throughput.throughput_rows(args.throughput)
        baseline = f"-vs-{_commit(args.baseline)}" if args.baseline else ""
        _write_results(commit, "-throughput", rows, [], after=baseline)
        return
    if args.real:
        with (contextlib.nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as folder:
            Path(folder).mkdir(parents=True, exist_ok=True)
            prefix = f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}-real-{commit}"
            _write_results(commit, "-real", real.real_rows(Path(folder), RESULTS, prefix), [])
        return
    if args.scene:
        scenes = tuple(dict.fromkeys(args.scene))
        with (contextlib.nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as folder:
            Path(folder).mkdir(parents=True, exist_ok=True)
            _write_results(commit, "-" + "-".join(scenes) + (f"-seed{args.seed}" if args.seed else ""), [],
                           quality.run_suite(Path(folder), False, scenes, args.seed))
        return
    spec = ExampleSpec(frames=30, width=240, height=180) if args.quick else ExampleSpec()
    rows = []
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    with (contextlib.nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as folder:
        tmp = Path(folder)
        start = time.perf_counter()
        render_example(tmp / "example", spec)
        rows.append({"benchmark": "example render", "seconds": round(time.perf_counter() - start, 2),
                     "frames": spec.frames, "size": f"{spec.width}x{spec.height}", "target": "< 60 s"})
        seconds, outcomes = _pipeline(tmp / "example" / "video.mp4", tmp / "work-example")
        example_capture = outcomes["normalize"].folder
        frames_dir = outcomes["frames"].folder / "images"
        colmap = None if args.quick or not colmap_cli.available() else \
            colmap_cli.run_colmap(frames_dir, tmp / "colmap-example", exhaustive=False)
        row = _poses_row("example → normalize", seconds, outcomes, colmap)
        row.update(_pose_error(tmp / "example", outcomes["normalize"].folder))
        rows.append(row)
        seconds, cached = _pipeline(tmp / "example" / "video.mp4", tmp / "work-example")
        rows.append({"benchmark": "example, cached re-run", "seconds": round(seconds, 3),
                     "states": sorted({o.state for o in cached.values()})})
        watch = SHARED / "watch_photos"
        if not args.quick and watch.exists():
            seconds, outcomes = _pipeline(watch, tmp / "work-watch")
            colmap = colmap_cli.run_colmap(outcomes["frames"].folder / "images", tmp / "colmap-watch",
                                           exhaustive=True) if colmap_cli.available() else None
            rows.append(_poses_row("watch photos → normalize", seconds, outcomes, colmap)
                        | {"target": "≥ 90 % posed, < 1 px, < 180 s"})
            seconds, outcomes = _pipeline(watch, tmp / "work-watch", until=None)
            rows.append(_real_capture_row("watch photos, normalize → export", seconds, outcomes))
        quality_rows = quality.run_suite(tmp, args.quick)
        rows += throughput.throughput_rows(example_capture, steps=60 if args.quick else 200,
                                           repeats=1 if args.quick else 5)
    _write_results(commit, "-quick" if args.quick else "", rows, quality_rows)


def machine() -> str:
    """Architecture, CPU model, cores and OS. The CPU model matters: the same VM kind has come as an
    Intel CPU with AMX and as an AMD EPYC with AVX2 only, whose training steps took 1.4–2.3× as long."""
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), platform.processor())
    except OSError:
        model = platform.processor()
    return f"{platform.machine()}, {model or 'unknown CPU'}, {os.cpu_count()} cores, {platform.platform()}"


def _write_results(commit: str, kind: str, rows: list[dict], quality_rows: list[dict], after: str = "") -> None:
    """Results as <date>-<host><kind>-<commit><after>.{json,md}: named by the commit measured, so a
    later run of the day, of other code, keeps the earlier file."""
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "machine": machine(),
        "python": platform.python_version(),
        "commit": commit,
        "command": " ".join(["python", *sys.argv]),
        "rows": rows,
        "quality": quality_rows,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = f"{time.strftime('%Y-%m-%d')}-{socket.gethostname()}{kind}-{commit}{after}"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    lines = [f"# Benchmarks {result['date']}", "", f"- machine: {result['machine']}",
             f"- commit: {result['commit']}", f"- command: `{result['command']}`", "",
             "| benchmark | seconds | details |", "|---|---|---|"]
    for row in rows + [r for r in quality_rows if "extraction" in r["benchmark"]]:
        details = ", ".join(f"{k}={v}" for k, v in row.items() if k not in ("benchmark", "seconds"))
        lines.append(f"| {row['benchmark']} | {row['seconds']} | {details} |")
    if quality_rows:
        lines += _quality_table(quality_rows) + _figure3_table(quality_rows)
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


QUALITY_COLUMNS = (("unmasked CD % diag", "unmasked_cd_pct_diag"), ("masked CD % diag", "masked_cd_pct_diag"),
                   ("PSNR dB", "psnr_holdout_db"), ("masked PSNR dB", "psnr_masked_db"),
                   ("Noise% (raw)", "noise_pct_raw"),
                   ("export Noise%", "export_noise_pct"), ("export faces", "export_faces"),
                   ("export completeness @1 %", "export_completeness_1pct"),
                   ("… of the seen GT", "export_completeness_seen_1pct"),
                   ("export: sparse support kept %", "export_sparse_support_pct"),
                   ("train s", "train_s"), ("samples/s", "samples_per_s"), ("peak MB", "train_peak_mb"))


def _quality_table(rows: list[dict]) -> list[str]:
    """Laid out like the paper's Table 1: one row per scene and method; the paper's own numbers
    (DTU, NeuS backbone) under ours where the scene is the same."""
    lines = ["", "## Plain backbone vs Hi-NeuS (preview preset, same budget and seed)", "",
             "| scene: method | " + " | ".join(name for name, _ in QUALITY_COLUMNS) + " |",
             "|---|" + "---|" * len(QUALITY_COLUMNS)]
    for row in (r for r in rows if "extraction" not in r["benchmark"]):
        if "error" in row:
            lines.append(f"| {row['benchmark']}: failed | {row['error']} |" + " |" * (len(QUALITY_COLUMNS) - 1))
            continue
        lines.append(f"| {row['benchmark']} | " + " | ".join(str(row.get(key, "")) for _,
                                                             key in QUALITY_COLUMNS) + " |")
        if "dtu" in row["benchmark"] and "Hi-NeuS" in row["benchmark"]:
            for method, values in row["paper"].items():
                cells = {"psnr_masked_db": values["psnr"], "noise_pct_raw": values["noise_pct"]}
                lines.append(f"| {row['benchmark'].split(':')[0]}: paper, {method} | "
                             + " | ".join(str(cells.get(key, "")) for _, key in QUALITY_COLUMNS) + " |")
    return lines


def _figure3_table(rows: list[dict]) -> list[str]:
    """#6's figure 3 (Hi-NeuS vs plain, same budget and seed: Noise% ≥ 30 % lower, unmasked CD
    lower, PSNR not lower) per scene and seed, on the raw mesh, with the example's means over its
    seeds. PSNR is judged twice: over the whole held-out frame, and over the object's pixels (the
    paper's protocol, its sec. 4: "PSNR on all masked parts of images")."""
    pairs: dict[str, dict[str, dict]] = {}
    for row in rows:
        scene, _, method = row["benchmark"].partition(": ")
        if "error" not in row and row.get("unmasked_cd_pct_diag") not in (None, ""):
            pairs.setdefault(scene, {})["hi" if "Hi-NeuS" in method else "plain"] = row
    complete = {scene: pair for scene, pair in pairs.items() if len(pair) == 2}
    if not complete:
        return []
    keys = ("psnr_holdout_db", "psnr_masked_db", "noise_pct_raw", "unmasked_cd_pct_diag", "masked_cd_pct_diag")
    lines = ["", "## #6 figure 3 per scene and seed (raw mesh; each cell: plain → Hi-NeuS)", "",
             "| scene | PSNR dB | masked PSNR dB | Noise% | unmasked CD % diag | masked CD % diag | "
             "figure 3 (frame PSNR) | figure 3 (masked PSNR) |", "|---|---|---|---|---|---|---|---|"]

    def verdict(plain: dict, hi: dict, psnr_key: str) -> str:
        holds = (hi["noise_pct_raw"] <= 0.7 * plain["noise_pct_raw"]
                 and hi["unmasked_cd_pct_diag"] < plain["unmasked_cd_pct_diag"] and hi[psnr_key] >= plain[psnr_key])
        return "holds" if holds else "fails"

    for scene, pair in complete.items():
        plain, hi = pair["plain"], pair["hi"]
        lines.append(f"| {scene} | " + " | ".join(f"{plain.get(k, '')} → {hi.get(k, '')}" for k in keys)
                     + f" | {verdict(plain, hi, 'psnr_holdout_db')} | {verdict(plain, hi, 'psnr_masked_db')} |")
    seeds = [pair for scene, pair in complete.items() if scene.startswith("example")]
    if len(seeds) > 1:
        mean = {m: {k: round(sum(pair[m][k] for pair in seeds) / len(seeds), 3) for k in keys}
                for m in ("plain", "hi")}
        lines.append(f"| example, mean of {len(seeds)} seeds | "
                     + " | ".join(f"{mean['plain'][k]} → {mean['hi'][k]}" for k in keys)
                     + f" | {verdict(mean['plain'], mean['hi'], 'psnr_holdout_db')} | "
                       f"{verdict(mean['plain'], mean['hi'], 'psnr_masked_db')} |")
    return lines


if __name__ == "__main__":
    main()
