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


def test_a_broken_video_gets_our_message_without_ffmpeg_noise(tmp_path):
    import subprocess
    import sys

    video = tmp_path / "cut.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(4000))  # a header and no moov atom
    done = subprocess.run([sys.executable, "-m", "capture2mesh.cli", "run", str(video), "--work", str(tmp_path / "w")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "Cannot read cut.mp4 as a video" in " ".join(done.stderr.split())
    assert "moov atom" not in done.stdout + done.stderr


def test_a_full_disk_is_named_and_leaves_no_partial_files(tmp_path, monkeypatch):
    import errno
    import os

    from capture2mesh.engine import lock, report
    from capture2mesh.errors import InputError

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(lock.os, "ftruncate", full)
    with pytest.raises(InputError, match="the disk is full"):
        WorkdirLock(tmp_path).__enter__()
    monkeypatch.undo()
    with WorkdirLock(tmp_path):  # nothing was left holding it
        pass

    def full_after_a_part(self, text, *args, **kwargs):
        with open(self, "w") as handle:
            handle.write(text[:10])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report.Path, "write_text", full_after_a_part)
    with pytest.raises(OSError):
        report.write_report(tmp_path, [], [], None, "preview")
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == []
