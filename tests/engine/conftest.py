from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console

from capture2mesh.engine import Pipeline, Step
from capture2mesh.engine.runner import RunOptions, RunRecord, run_pipeline
from tests.engine.toy_stages import Count, Slow, Upper


class Harness:
    """Runs the toy pipeline on a workdir and tells which stages ran."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.work = tmp / "work"
        self.source = tmp / "source.txt"
        self.source.write_text("hello engine world")
        self.ledger = tmp / "ledger.txt"
        self.pipeline = Pipeline("toy", "test", (Step(Upper), Step(Count), Step(Slow)))

    def run(self, overrides=None, source=None, **options):
        overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        for stage in ("upper", "count", "slow"):
            overrides.setdefault(stage, {})["ledger"] = str(self.ledger)
        record = RunRecord(source=str(source or self.source), preset="toy", overrides=overrides)
        start = len(self.ran_all())
        outcomes = run_pipeline(self.pipeline.configure(overrides), self.work, record,
                                RunOptions(show_progress=False, **options), Console(quiet=True))
        self.record = record
        return self.ran_all()[start:], outcomes

    def ran_all(self):
        return self.ledger.read_text().split() if self.ledger.exists() else []


@pytest.fixture
def harness(tmp_path: Path) -> Harness:
    return Harness(tmp_path)
