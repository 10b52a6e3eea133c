"""Faults a user meets at the command line: unwritable paths, a refused run, contradicting flags."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from capture2mesh.cli import app
from capture2mesh.engine.lock import WorkdirLock

runner = CliRunner()
FRAMES_ONLY = ["--set", "frames.target_frames=6", "--set", "frames.min_frames=3", "--until", "frames"]


@pytest.mark.parametrize("args, message", [
    (["--out", "/proc/toy.glb"], "Cannot write in /proc (--out)"),
    (["--work", "/sys/capture2mesh-test"], "Cannot write in /sys/capture2mesh-test (--work)"),
    (["--work", "{file}"], "is a file, not a folder"),
    (["--out", "{tmp}"], "cannot write"),
    (["--out", "{tmp}/toy.glb", "--until", "poses"], "which --until poses does not reach"),
])
def test_unusable_out_or_work_exits_2_before_any_work(tiny_example, tmp_path, args, message):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    args = [a.format(file=a_file, tmp=tmp_path) for a in args]
    if "--work" not in args:
        args += ["--work", str(tmp_path / "w")]
    result = runner.invoke(app, ["run", str(tiny_example / "video.mp4"), *args])
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split()) and "Traceback" not in result.output
    assert not (tmp_path / "w" / "frames").exists()  # no stage ran


def test_a_refused_second_run_leaves_the_running_runs_report_alone(tiny_example, tmp_path):
    work = tmp_path / "w"
    first = runner.invoke(app, ["run", str(tiny_example / "video.mp4"), "--work", str(work), *FRAMES_ONLY])
    assert first.exit_code == 0, first.output
    report = work / "report.html"
    before = report.read_bytes()
    with WorkdirLock(work):  # a run in progress
        refused = runner.invoke(app, ["run", str(tiny_example / "video.mp4"), "--work", str(work), *FRAMES_ONLY,
                                      "--set", "frames.target_frames=5"])
        again = runner.invoke(app, ["stage", "frames", "--work", str(work)])
    assert refused.exit_code == 2 and "Another capture2mesh run" in refused.output
    assert again.exit_code == 2
    assert report.read_bytes() == before
    assert json.loads((work / "run.json").read_text())["overrides"]["frames"]["target_frames"] == "6"
