"""What a running stage receives: its input paths, an output folder, a logger and progress."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

PROGRESS = "progress.json"
"""Written in the running stage's folder while a long step runs: what `status` shows of it."""
LINE_EVERY_S = 30.0
"""Without a terminal (a log file, CI, a batch child) a long step prints a line at least this often."""
WRITE_EVERY_S = 2.0
"""How often progress.json is rewritten while a long step runs."""


def duration_text(seconds: float) -> str:
    """A duration in words: 45s, 3m05s, 1h02m."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


def progress_text(state: dict) -> str:
    """`training 400/1600, 1m20s elapsed, about 4m00s left`, from a progress.json record."""
    count = f" {state['done']:g}/{state['total']:g}" if state.get("total") else ""
    left = f", about {duration_text(state['left_s'])} left" if state.get("left_s") is not None else ""
    return f"{state['step']}{count}, {duration_text(state['elapsed_s'])} elapsed{left}"


class _Reporter:
    """A long step's progress besides the bar: `progress.json` every few seconds, and a plain line at
    least every 30 s when the console is not a terminal. A thread keeps both going between advances."""

    def __init__(self, ctx: "StageContext", description: str, total: float | None, lines: bool):
        self.ctx, self.description, self.total, self.lines = ctx, description, total, lines
        self.done, self.note, self.started = 0.0, "", time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def state(self) -> dict:
        elapsed = time.monotonic() - self.started
        left = (elapsed / self.done * (self.total - self.done)) if self.total and self.done > 0 else None
        return {"step": self.description, "done": self.done, "total": self.total, "elapsed_s": round(elapsed, 1),
                "left_s": round(left, 1) if left is not None else None, "note": self.note, "pid": os.getpid()}

    def line(self) -> str:
        return f"{self.ctx.stage}: {progress_text(self.state())}"

    def _loop(self) -> None:
        last_line = time.monotonic()
        while not self._stop.wait(WRITE_EVERY_S):
            self._write()
            if self.lines and time.monotonic() - last_line >= LINE_EVERY_S:
                last_line = time.monotonic()
                self.ctx.console.print(self.line(), highlight=False, soft_wrap=True)
                self.ctx.log.info("%s", self.line())

    def _write(self) -> None:
        try:
            temporary = self.ctx.out / f".{PROGRESS}.tmp"
            temporary.write_text(json.dumps(self.state()))
            temporary.replace(self.ctx.out / PROGRESS)
        except OSError:
            pass  # progress is for the eye; a failed write must not fail the stage

    def __enter__(self) -> "_Reporter":
        self._write()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        (self.ctx.out / PROGRESS).unlink(missing_ok=True)


class ProgressTask:
    """Handle to advance one progress bar (the bar is a no-op when progress display is off)."""

    def __init__(self, progress: Progress | None, task_id: int | None, reporter: _Reporter):
        self._progress = progress
        self._task_id = task_id
        self._reporter = reporter

    def set_total(self, total: float) -> None:
        """A new total, for a step whose length is found as it runs (a training fitted to a time budget)."""
        self._reporter.total = total
        if self._progress is not None and self._task_id is not None:
            self._progress.update(self._task_id, total=total)

    def advance(self, amount: float = 1.0, note: str | None = None) -> None:
        self._reporter.done += amount
        if note is not None:
            self._reporter.note = note
        if self._progress is not None and self._task_id is not None:
            fields = {"note": note} if note is not None else {}
            self._progress.update(self._task_id, advance=amount, **fields)


@dataclass
class StageContext:
    """Everything `Stage.run` may touch. Paths outside `out` are read-only for the stage."""

    stage: str
    out: Path
    log: logging.Logger
    console: Console
    source: Path | None = None
    resume_dir: Path | None = None
    """Survives an interrupted or failed run of this stage with the same key (checkpoints go here);
    the stage creates it when it needs it; the engine removes it once the stage succeeds."""
    upstream: dict[str, Path] = field(default_factory=dict)
    threads: int = 0
    show_progress: bool = True
    warnings: list[str] = field(default_factory=list)

    def input(self, stage: str, relative: str = "") -> Path:
        """Path of an upstream stage's artifact (its run folder when `relative` is empty)."""
        return self.upstream[stage] / relative if relative else self.upstream[stage]

    def output(self, relative: str) -> Path:
        """Path under the stage's output folder; parent folders are created."""
        path = self.out / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def output_dir(self, relative: str) -> Path:
        """A folder under the stage's output folder, created with its parents."""
        path = self.out / relative
        path.mkdir(parents=True, exist_ok=True)
        return path

    def warn(self, message: str) -> None:
        """A warning for the user: logged, shown, and kept in the manifest."""
        self.warnings.append(message)
        self.log.warning(message)
        self.console.print(f"[yellow]warning[/yellow] {self.stage}: {message}")

    @contextlib.contextmanager
    def progress(self, description: str, total: float | None) -> Iterator[ProgressTask]:
        """A long step's progress: a rich bar with the time left on a terminal, a line at least every
        30 s elsewhere, `progress.json` for `status` always; also logs its start and end."""
        self.log.info("%s (total %s)", description, total)
        terminal = self.show_progress and self.console.is_terminal
        with _Reporter(self, description, total, lines=self.show_progress and not terminal) as reporter:
            if not terminal:
                yield ProgressTask(None, None, reporter)
            else:
                bar = Progress(
                    TextColumn(f"[bold]{self.stage}[/bold] {description}"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    TimeElapsedColumn(),
                    TextColumn("left"),
                    TimeRemainingColumn(),
                    TextColumn("{task.fields[note]}"),
                    console=self.console,
                    transient=True,
                )
                with bar:
                    task_id = bar.add_task(description, total=total, note="")
                    yield ProgressTask(bar, task_id, reporter)
        self.log.info("%s: done", description)
