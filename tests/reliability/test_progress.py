"""While a stage runs, `status` says RUNNING with the run's pid and the step's progress; without a
terminal, a long step prints a line at least every LINE_EVERY_S seconds."""

from __future__ import annotations

import io
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

from rich.console import Console

from capture2mesh.engine import context as context_mod
from capture2mesh.engine.context import StageContext
from capture2mesh.engine.runner import RunRecord, stage_status
from tests.engine.conftest import Harness
from tests.reliability.test_processes import ROOT, wait_until


def test_status_shows_a_running_stage_with_its_pid_and_time_left(tmp_path):
    marker = tmp_path / "started"
    (tmp_path / "run.py").write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from pathlib import Path
        from tests.engine.conftest import Harness
        if __name__ == "__main__":
            Harness(Path({str(tmp_path)!r})).run({{"slow": {{"seconds": "60", "marker": {str(marker)!r}}}}})
    """))
    run = subprocess.Popen([sys.executable, str(tmp_path / "run.py")], start_new_session=True)
    harness = Harness(tmp_path)
    try:
        wait_until(marker.exists, 60, "the slow stage never started")

        def slow_row():
            record = RunRecord.load(harness.work)
            return stage_status(harness.work, harness.pipeline.configure(record.overrides), record)[2]

        wait_until(lambda: (slow_row().get("progress") or {}).get("left_s") is not None, 20, "no progress shown")
        row = slow_row()
        assert row["state"] == "RUNNING" and row["pid"] == run.pid
        progress = row["progress"]
        assert progress["step"] == "waiting" and progress["total"] == 600 and 0 < progress["done"] < 600
        assert 20 < progress["left_s"] < 70
    finally:
        os.killpg(run.pid, signal.SIGKILL)
        run.wait()
    record = RunRecord.load(harness.work)
    assert stage_status(harness.work, harness.pipeline.configure(record.overrides), record)[2]["state"] == "NOT_RUN"


def test_without_a_terminal_a_long_step_prints_lines_and_a_terminal_gets_none(tmp_path, monkeypatch):
    monkeypatch.setattr(context_mod, "LINE_EVERY_S", 0.2)
    monkeypatch.setattr(context_mod, "WRITE_EVERY_S", 0.05)
    outputs = {}
    for terminal in (False, True):
        text = io.StringIO()
        console = Console(file=text, force_terminal=terminal, width=200)
        ctx = StageContext(stage="train", out=tmp_path, log=logging.getLogger("test"), console=console)
        with ctx.progress("training", 20) as bar:
            for _ in range(20):
                time.sleep(0.05)
                bar.advance()
        outputs[terminal] = text.getvalue()
        assert not (tmp_path / context_mod.PROGRESS).exists()  # removed once the step ended
    lines = [line for line in outputs[False].splitlines() if line.startswith("train: training ")]
    assert len(lines) >= 3 and "elapsed" in lines[-1] and "left" in lines[-1]
    assert "train: training " not in outputs[True]  # the bar shows it there
