"""A folder of tiny example captures through `capture2mesh batch`, locally and on a local Ray
instance: two GLBs and one clear failure, a second run recomputes nothing, Ctrl-C keeps what
finished."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh

from capture2mesh.batch.driver import BATCH_RECORD

TINY = ["--set", "train.steps=60", "--set", "train.rays_per_step=128", "--set", "train.image_max_side=120",
        "--set", "extract.resolution=48"]
pytestmark = pytest.mark.slow


def _batch(captures: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "capture2mesh", "batch", str(captures), "--out", str(out), *TINY, *extra]


def _folder(tiny_example: Path, tmp_path: Path, good: tuple[str, ...], corrupt: bool) -> Path:
    captures = tmp_path / "captures"
    captures.mkdir()
    for name in good:
        shutil.copyfile(tiny_example / "video.mp4", captures / f"{name}.mp4")
    if corrupt:
        (captures / "broken.mp4").write_bytes(os.urandom(4096))
    (captures / "notes.txt").write_text("not a capture")
    return captures


def _record(out: Path) -> dict[str, dict]:
    return {c["name"]: c for c in json.loads((out / BATCH_RECORD).read_text())["captures"]}


@pytest.mark.timeout(900)
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_batch_makes_two_glbs_and_one_clear_failure_then_recomputes_nothing(tiny_example, tmp_path, executor):
    captures = _folder(tiny_example, tmp_path, ("mug", "toy"), corrupt=True)
    out = tmp_path / "out"
    first = subprocess.run(_batch(captures, out, "--jobs", "2", "--executor", executor),
                           capture_output=True, text=True)
    assert first.returncode == 1, first.stderr
    assert "broken" in first.stdout + first.stderr and "Traceback" not in first.stderr
    record = _record(out)
    assert set(record) == {"mug", "toy", "broken"}
    assert record["broken"]["status"] == "failed" and record["broken"]["failed_stage"] == "frames"
    assert "Cannot read broken.mp4" in record["broken"]["error"]
    assert not (out / "broken.glb").exists() and not (out / "broken.usdz").exists()
    for name in ("mug", "toy"):
        assert record[name]["status"] == "done"
        assert {row["state"] for row in record[name]["stages"]} == {"ran"}
        mesh = trimesh.load(out / f"{name}.glb", force="mesh")
        assert (out / f"{name}.usdz").stat().st_size > 0  # GLB and USDZ by default
        assert len(mesh.faces) == record[name]["stages"][-1]["figures"]["faces"] > 500
        assert (out / "work" / name / "batch.log").stat().st_size > 0

    second = subprocess.run(_batch(captures, out, "--jobs", "2", "--executor", executor),
                            capture_output=True, text=True)
    assert second.returncode == 1
    record = _record(out)
    for name in ("mug", "toy"):
        assert record[name]["status"] == "done"
        assert {row["state"] for row in record[name]["stages"]} == {"cached"}


@pytest.mark.timeout(900)
def test_ctrl_c_keeps_finished_captures_and_the_rerun_resumes(tiny_example, tmp_path):
    captures = _folder(tiny_example, tmp_path, ("a", "b"), corrupt=False)
    out = tmp_path / "out"
    console = tmp_path / "batch-stdout.txt"  # a file, not a pipe nobody reads while we wait
    with open(console, "w") as stdout:
        # Ctrl-C as at a terminal: a suite started in the background (`make test &`, nohup) ignores
        # SIGINT, and a child started from it would inherit that and finish regardless.
        batch = subprocess.Popen(_batch(captures, out, "--jobs", "1"), stdout=stdout, stderr=subprocess.PIPE,
                                 text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 600
    b_work = out / "work" / "b"

    def b_past_frames() -> bool:
        """b's frames are finished: a SUCCESS frames folder (not the .tmp-… one being written), or
        any later stage of b already begun."""
        frames_done = any(json.loads(m.read_text()).get("state") == "SUCCESS"
                          for m in (b_work / "frames").glob("[!.]*/manifest.json"))
        later_begun = any(path.is_dir() and path.name != "frames" for path in b_work.glob("*"))
        return frames_done or later_begun

    while not b_past_frames() and batch.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)  # wait until a is finished and b is part-way through its pipeline
    if batch.poll() is not None:  # the window was missed: say what the batch did instead
        tree = sorted(str(p.relative_to(out)) for p in (out / "work").glob("*/*/*"))
        pytest.fail(f"the batch ended (code {batch.returncode}) before b got past its frames; "
                    f"stdout: {console.read_text()[-2000:]}; stderr: {batch.stderr.read()[-2000:]}; work: {tree}")
    batch.send_signal(signal.SIGINT)
    _, stderr = batch.communicate(timeout=120)
    assert batch.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    record = _record(out)
    assert record["a"]["status"] == "done" and record["b"]["status"] == "interrupted"
    finished = trimesh.load(out / "a.glb", force="mesh")
    assert len(finished.faces) > 500 and not (out / "b.glb").exists()
    status = subprocess.run([sys.executable, "-m", "capture2mesh", "status", "--work", str(out / "work" / "a"),
                             "--json"], capture_output=True, text=True, check=True)
    assert {row["state"] for row in json.loads(status.stdout)["stages"]} == {"SUCCESS"}

    rerun = subprocess.run(_batch(captures, out, "--jobs", "1"), capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    record = _record(out)
    assert {row["state"] for row in record["a"]["stages"]} == {"cached"}
    assert record["b"]["status"] == "done" and (out / "b.glb").exists()
    assert [row["state"] for row in record["b"]["stages"]][0] == "cached"  # frames finished before Ctrl-C
