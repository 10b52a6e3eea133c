"""`capture2mesh batch`: every capture in a folder, locally or on a Ray cluster."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional

import typer

from capture2mesh import writable
from capture2mesh.cli.app import (
    MARKER_SIZE,
    MINUTES,
    Session,
    choose_preset,
    format_suffixes,
    guarded,
    option_overrides,
)
from capture2mesh.errors import InputError, StageFailed


@guarded
def batch(
    ctx: typer.Context,
    folder: Path = typer.Argument(..., help="A folder of captures: videos, image folders, transforms.json or NeuS "
                                            "folders."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder: <name>.glb per capture, batch.json, work/."),
    preset: Optional[str] = typer.Option(None, "--preset", "-p",
                                         help="Pipeline preset [default: full with a GPU, else preview]."),
    set_: List[str] = typer.Option([], "--set",
                                   help="Override a parameter for every capture: STAGE.PARAM=VALUE (repeatable)."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Captures processed at the same time."),
    threads: int = typer.Option(0, "--threads", help="Threads per job [default: this machine's cores / jobs]."),
    executor: str = typer.Option("local", "--executor", help="'local' (child processes here) or 'ray' (Ray tasks)."),
    address: Optional[str] = typer.Option(None, "--address",
                                          help="Ray cluster address (e.g. 'auto'); default: a local Ray instance."),
    formats: str = typer.Option("glb,usdz", "--formats", help="Comma-separated product formats to write per capture."),
    marker_size: Optional[float] = MARKER_SIZE,
    minutes: Optional[float] = MINUTES,
) -> None:
    """Process every capture in a folder; one failure never stops the others; a re-run resumes."""
    from capture2mesh.batch.discover import discover
    from capture2mesh.batch.display import print_capture, summary_table
    from capture2mesh.batch.driver import BATCH_RECORD, BatchPlan, run_batch
    from capture2mesh.batch.executors import LocalExecutor, RayExecutor, local_gpu_count
    from capture2mesh.batch.tasks import plan_segments

    session: Session = ctx.obj
    if jobs < 1 or threads < 0:
        raise InputError("Bad --jobs or --threads.", "Use --jobs ≥ 1 and --threads ≥ 0.")
    if executor not in ("local", "ray"):
        raise InputError(f"Unknown executor '{executor}'.", "Use --executor local or --executor ray.")
    captures = discover(folder, skip=(out,))
    writable.check_folder(out, "--out")
    settings = [*set_, *option_overrides(marker_size=marker_size, minutes=minutes)]
    chosen = choose_preset(preset, settings)
    products = {suffix: chosen.product(suffix) for suffix in format_suffixes(formats)}
    runner = RayExecutor(address) if executor == "ray" else LocalExecutor(local_gpu_count())
    plan = BatchPlan(preset=chosen.name, overrides=tuple(settings), products=products,
                     segments=plan_segments(chosen.configured, split_gpu_stages=runner.gpus > 0),
                     threads=threads or max(1, (os.cpu_count() or 1) // jobs))
    session.console.print(f"{len(captures)} captures, preset {chosen.name}, {jobs} at a time, "
                          f"{plan.threads} threads each, executor {runner.name}", highlight=False)
    try:
        results = run_batch(captures, plan, runner, out, jobs, on_result=lambda r: print_capture(session.console, r))
    finally:
        runner.close()
    session.console.print(summary_table(results))
    session.console.print(f"batch record: {out / BATCH_RECORD}")
    failed = [r.name for r in results if r.status != "done"]
    if failed:
        raise StageFailed(f"{len(failed)} of {len(results)} captures failed: {', '.join(failed)}.",
                          f"See the errors above and each capture's log in {out / 'work'}/<name>/.")
