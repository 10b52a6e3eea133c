"""The unit of batch work: one segment of one capture's pipeline, run as `capture2mesh run --until`.

A segment is a run of consecutive stages with the same resource needs (CPU stages, or a stage that
takes a whole GPU). Each segment runs in its own process, so a crash, a thread limit or a
CUDA_VISIBLE_DEVICES setting never leaks into another capture. The stage cache makes a repeated
segment cheap: finished stages are reused, so a retried or resumed task only does what is left.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from capture2mesh.engine.lock import PARENT_PID_VARIABLE
from capture2mesh.engine.manifest import read_json
from capture2mesh.engine.pipeline import Configured
from capture2mesh.errors import EXIT_INTERRUPTED

INTERRUPT_GRACE_S = 60.0


@dataclass(frozen=True)
class Segment:
    stages: tuple[str, ...]
    gpu: bool

    @property
    def last(self) -> str:
        return self.stages[-1]


def plan_segments(configured: list[Configured], split_gpu_stages: bool) -> list[Segment]:
    """Group consecutive stages by resource need; without GPUs everything is one CPU segment."""
    segments: list[Segment] = []
    for item in configured:
        gpu = split_gpu_stages and item.stage.gpu
        if segments and segments[-1].gpu == gpu and not gpu:
            segments[-1] = Segment(segments[-1].stages + (item.name,), gpu)
        else:
            segments.append(Segment((item.name,), gpu))
    return segments


@dataclass(frozen=True)
class SegmentTask:
    source: Path
    workdir: Path
    preset: str
    overrides: tuple[str, ...]  # "stage.param=value", as given to --set
    until: str
    threads: int
    log: Path  # the segment's console output is appended here
    env: dict[str, str] = field(default_factory=dict)


@dataclass
class SegmentResult:
    returncode: int
    stages: list[dict[str, Any]]  # per stage: state (cached/ran), key, duration_s, figures
    error: str | None
    seconds: float
    node: str = field(default_factory=socket.gethostname)  # where it ran: the host, or the Ray node id
    retries: list[dict[str, Any]] = field(default_factory=list)  # per earlier attempt lost with its node: node, error

    @property
    def interrupted(self) -> bool:
        return self.returncode in (EXIT_INTERRUPTED, -signal.SIGINT, -signal.SIGTERM)


def _command(task: SegmentTask, summary: Path) -> list[str]:
    command = [sys.executable, "-m", "capture2mesh", "--quiet", "run", str(task.source),
               "--work", str(task.workdir), "--preset", task.preset, "--until", task.until,
               "--threads", str(task.threads), "--summary", str(summary)]
    for override in task.overrides:
        command += ["--set", override]
    return command


def _error_paragraph(stderr: str) -> str | None:
    """The CLI's one-paragraph error (or the last line of whatever else the process printed)."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    for line in lines:
        if line.startswith(("error ", "interrupted ")):
            return line.split(" ", 1)[1]
    return lines[-1] if lines else None


def run_segment(task: SegmentTask, on_start: Callable[[subprocess.Popen], None] | None = None) -> SegmentResult:
    """Run one segment in a child process; an interrupt here is passed on to the child, which
    keeps every stage it finished."""
    started = time.monotonic()
    task.log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, **task.env, **{PARENT_PID_VARIABLE: str(os.getpid())})  # it dies with this process
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[variable] = str(task.threads)
    with tempfile.TemporaryDirectory(prefix="c2m-segment-") as scratch, open(task.log, "a") as log:
        summary = Path(scratch) / "summary.json"
        log.write(f"\n$ {' '.join(_command(task, summary))}\n")
        log.flush()
        child = subprocess.Popen(_command(task, summary), stdout=log, stderr=subprocess.PIPE, text=True,
                                 env=env, start_new_session=True)
        if on_start is not None:
            on_start(child)
        try:
            _, stderr = child.communicate()
        except KeyboardInterrupt:
            interrupt(child)
            raise
        log.write(stderr)
        stages = (read_json(summary) or {}).get("stages", [])
    error = None if child.returncode == 0 else (_error_paragraph(stderr) or f"exit code {child.returncode}")
    return SegmentResult(child.returncode, stages, error, round(time.monotonic() - started, 2))


def interrupt(child: subprocess.Popen) -> None:
    """Ask a segment to stop as Ctrl-C would, and kill it if it does not within the grace time."""
    if child.poll() is not None:
        return
    child.send_signal(signal.SIGINT)
    try:
        child.wait(INTERRUPT_GRACE_S)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
