"""Small real stages for engine tests: they transform text, count their runs in a ledger file."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from capture2mesh.engine import SOURCE, Stage, StageContext, runtime, setting
from capture2mesh.errors import InputError


def _count_run(ledger: str, name: str) -> None:
    if ledger:
        with open(ledger, "a") as handle:
            handle.write(name + "\n")


@dataclass(frozen=True)
class UpperParams:
    suffix: str = setting("!", "Appended to the text.")
    note: str = setting("", "Recorded in the manifest only: changes the key, not the output.")
    ledger: str = runtime("", "File that counts runs.")
    threads: int = runtime(0, "Unused.")


class Upper(Stage):
    name = "upper"
    version = "1"
    summary = "Upper-case the source text."
    Params = UpperParams
    inputs = (SOURCE,)
    outputs = ("text.txt",)

    def run(self, ctx: StageContext, params: UpperParams) -> dict:
        _count_run(params.ledger, self.name)
        text = ctx.source.read_text()
        if not text.strip():
            raise InputError("The source text is empty.", "Write something into it.")
        ctx.output("text.txt").write_text(text.upper() + params.suffix)
        torch = sys.modules.get("torch")  # loaded by the test that asks: the thread pool the engine set
        return {"chars": len(text), "note": params.note, "torch_threads": torch.get_num_threads() if torch else None}


@dataclass(frozen=True)
class CountParams:
    factor: int = setting(1, "Multiplies the count.")
    offset: bool = setting(False, "Add `extra` to the count.")
    extra: int = setting(0, "Added to the count while `offset` is on (read only then).", only_if="offset")
    ledger: str = runtime("", "File that counts runs.")


class Count(Stage):
    name = "count"
    version = "1"
    summary = "Count characters."
    Params = CountParams
    inputs = ("upper",)
    outputs = ("count.json", "parts/")

    def run(self, ctx: StageContext, params: CountParams) -> dict:
        _count_run(params.ledger, self.name)
        text = ctx.input("upper", "text.txt").read_text()
        count = len(text) * params.factor + (params.extra if params.offset else 0)
        ctx.output("count.json").write_text(json.dumps({"count": count}))
        for i, word in enumerate(text.split()):
            ctx.output(f"parts/{i}.txt").write_text(word)
        return {"count": count}


@dataclass(frozen=True)
class SlowParams:
    seconds: float = setting(0.0, "How long to work.")
    crash: bool = runtime(False, "Kill its own process midway (SIGKILL); not in the key, so a rerun resumes.")
    marker: str = runtime("", "File created once the stage has started.")
    ledger: str = runtime("", "File that counts runs.")


class Slow(Stage):
    name = "slow"
    version = "1"
    summary = "Wait, then write; runs in a child process."
    Params = SlowParams
    inputs = ("count",)
    outputs = ("done.txt",)
    isolated = True

    def run(self, ctx: StageContext, params: SlowParams) -> dict:
        _count_run(params.ledger, self.name)
        ctx.resume_dir.mkdir(parents=True, exist_ok=True)
        attempts = ctx.resume_dir / "attempts.txt"
        attempt = int(attempts.read_text()) + 1 if attempts.exists() else 1
        attempts.write_text(str(attempt))
        ctx.output("partial.txt").write_text("started")
        print("a line on stdout goes into the log")
        if params.marker:
            Path(params.marker).write_text(str(os.getpid()))
        if params.crash:
            os.kill(os.getpid(), signal.SIGKILL)
        with ctx.progress("waiting", round(params.seconds * 10)) as bar:  # what status shows meanwhile
            for _ in range(round(params.seconds * 10)):
                time.sleep(0.1)
                bar.advance()
        ctx.output("done.txt").write_text(ctx.input("count", "count.json").read_text())
        return {"pid": os.getpid(), "attempt": attempt}
