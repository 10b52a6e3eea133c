"""What a running stage receives: its input paths, an output folder, a logger and progress."""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class ProgressTask:
    """Handle to advance one progress bar (a no-op when progress display is off)."""

    def __init__(self, progress: Progress | None, task_id: int | None, log: logging.Logger):
        self._progress = progress
        self._task_id = task_id
        self._log = log

    def advance(self, amount: float = 1.0, note: str | None = None) -> None:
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

    def warn(self, message: str) -> None:
        """A warning for the user: logged, shown, and kept in the manifest."""
        self.warnings.append(message)
        self.log.warning(message)
        self.console.print(f"[yellow]warning[/yellow] {self.stage}: {message}")

    @contextlib.contextmanager
    def progress(self, description: str, total: float | None) -> Iterator[ProgressTask]:
        """A rich progress bar for a long step; also logs its start and end."""
        self.log.info("%s (total %s)", description, total)
        if not self.show_progress:
            yield ProgressTask(None, None, self.log)
            return
        bar = Progress(
            TextColumn(f"[bold]{self.stage}[/bold] {description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[note]}"),
            console=self.console,
            transient=True,
        )
        with bar:
            task_id = bar.add_task(description, total=total, note="")
            yield ProgressTask(bar, task_id, self.log)
        self.log.info("%s: done", description)
