"""Run every capture of a batch through its pipeline: one thread per capture in flight, each
running its capture's segments in order on an executor, then copying the products to OUTDIR.

OUTDIR/
  <name>.glb …           the products of each capture that finished
  batch.json             per capture: status, time per stage, figures, error
  work/<name>/           the capture's work directory (stage cache, run.json, batch.log)
"""

from __future__ import annotations

import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Protocol

from capture2mesh.batch.discover import Capture
from capture2mesh.batch.tasks import Segment, SegmentResult, SegmentTask
from capture2mesh.engine.manifest import write_json_atomic
from capture2mesh.engine.runner import RunRecord, stage_folder

BATCH_RECORD = "batch.json"
DONE, FAILED, INTERRUPTED = "done", "failed", "interrupted"


class Executor(Protocol):
    name: str

    def run(self, task: SegmentTask, gpu: bool) -> SegmentResult: ...
    def cancel(self) -> None: ...


@dataclass(frozen=True)
class BatchPlan:
    preset: str
    overrides: tuple[str, ...]
    segments: list[Segment]
    products: dict[str, tuple[str, str]]  # suffix → (stage, artifact), for the formats asked for
    threads: int


@dataclass
class CaptureResult:
    name: str
    source: str
    kind: str
    workdir: str
    status: str = INTERRUPTED
    stages: list[dict[str, Any]] = field(default_factory=list)
    segments: list[dict[str, Any]] = field(default_factory=list)  # per segment run: stages, node, seconds, retries
    outputs: list[str] = field(default_factory=list)
    error: str | None = None
    failed_stage: str | None = None
    seconds: float = 0.0

    @property
    def recomputed(self) -> list[str]:
        return [row["stage"] for row in self.stages if row.get("state") == "ran"]

    def figure(self, stage: str, name: str) -> Any:
        for row in self.stages:
            if row["stage"] == stage:
                return row.get("figures", {}).get(name)
        return None


def _copy_atomic(source: Path, target: Path) -> None:
    temporary = target.with_name(f".{target.name}.{os.getpid()}.partial")
    shutil.copyfile(source, temporary)
    os.replace(temporary, target)


def _scalars(figures: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in figures.items() if isinstance(v, (int, float, str, bool))}


def process_capture(capture: Capture, plan: BatchPlan, executor: Executor, outdir: Path) -> CaptureResult:
    workdir = outdir / "work" / capture.name
    result = CaptureResult(capture.name, str(capture.path), capture.kind, str(workdir))
    started = time.monotonic()
    for segment in plan.segments:
        task = SegmentTask(source=capture.path.resolve(), workdir=workdir.resolve(), preset=plan.preset,
                           overrides=plan.overrides, until=segment.last, threads=plan.threads,
                           log=(workdir / "batch.log").resolve())
        outcome = executor.run(task, segment.gpu)
        result.segments.append({"stages": list(segment.stages), "node": outcome.node, "seconds": outcome.seconds,
                                "returncode": outcome.returncode, "retries": outcome.retries})
        ours = [row for row in outcome.stages if row["stage"] in segment.stages]  # `--until` lists earlier ones too
        result.stages += [dict(row, figures=_scalars(row.get("figures", {}))) for row in ours]
        if outcome.returncode != 0:
            done = {row["stage"] for row in ours}
            result.failed_stage = next((s for s in segment.stages if s not in done), segment.last)
            result.status = INTERRUPTED if outcome.interrupted else FAILED
            result.error = outcome.error
            break
    else:
        record = RunRecord.load(workdir)
        for suffix, (stage, artifact) in plan.products.items():
            target = outdir / f"{capture.name}{suffix}"
            _copy_atomic(stage_folder(workdir, stage, record.keys[stage]) / artifact, target)
            result.outputs.append(target.name)
        result.status = DONE
    if result.status == FAILED:  # an older product would pass for this capture's result
        for suffix in plan.products:
            (outdir / f"{capture.name}{suffix}").unlink(missing_ok=True)
    result.seconds = round(time.monotonic() - started, 2)
    return result


def write_record(outdir: Path, plan: BatchPlan, executor: Executor, started: str,
                 results: list[CaptureResult]) -> None:
    write_json_atomic(outdir / BATCH_RECORD, {
        "started": started, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "preset": plan.preset, "overrides": list(plan.overrides), "executor": executor.name,
        "threads_per_job": plan.threads,
        "counts": {s: sum(r.status == s for r in results) for s in (DONE, FAILED, INTERRUPTED)},
        "captures": [r.__dict__ for r in results],
    })


def run_batch(captures: list[Capture], plan: BatchPlan, executor: Executor, outdir: Path, jobs: int,
              on_result: Callable[[CaptureResult], None] | None = None) -> list[CaptureResult]:
    """Process all captures, `jobs` at a time; one failure never stops the others. On Ctrl-C the
    executor stops what runs, batch.json is written, and KeyboardInterrupt goes on."""
    outdir.mkdir(parents=True, exist_ok=True)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    results: dict[str, CaptureResult] = {}
    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="capture")
    futures: dict[Future, Capture] = {pool.submit(process_capture, c, plan, executor, outdir): c
                                      for c in captures}
    pending = set(futures)
    try:
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in finished:
                result = _result_of(future, futures[future], outdir)
                results[result.name] = result
                if on_result:
                    on_result(result)
            write_record(outdir, plan, executor, started, _ordered(captures, results, outdir))
    except KeyboardInterrupt:
        executor.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
        for future, capture in futures.items():
            if future.done() and not future.cancelled() and capture.name not in results:
                results[capture.name] = _result_of(future, capture, outdir)
        write_record(outdir, plan, executor, started, _ordered(captures, results, outdir))
        raise
    pool.shutdown(wait=True)
    return _ordered(captures, results, outdir)


def _result_of(future: Future, capture: Capture, outdir: Path) -> CaptureResult:
    error = future.exception()
    if error is None:
        return future.result()
    return CaptureResult(capture.name, str(capture.path), capture.kind, str(outdir / "work" / capture.name),
                         status=FAILED, error=f"{type(error).__name__}: {error}")


def _ordered(captures: list[Capture], results: dict[str, CaptureResult], outdir: Path) -> list[CaptureResult]:
    return [results.get(c.name) or CaptureResult(c.name, str(c.path), c.kind, str(outdir / "work" / c.name))
            for c in captures]
