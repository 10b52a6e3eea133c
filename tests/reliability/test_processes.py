"""No process outlives its run: a kill -9 of the run ends its stage processes, and a new run never
starts beside one that still holds the work directory."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from capture2mesh.engine.lock import WorkdirLock
from capture2mesh.errors import WorkdirLocked
from tests.conftest import requires_shared
from tests.engine.conftest import Harness

ROOT = Path(__file__).resolve().parents[2]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_until(condition, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def stage_children(pid: int) -> set[int]:
    """The stage processes `pid` spawned (not multiprocessing's resource tracker)."""
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return {c for c in found if b"spawn_main" in _cmdline(c)}


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def test_kill_9_of_the_run_ends_its_stage_process(tmp_path):
    marker = tmp_path / "started"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from pathlib import Path
        from tests.engine.conftest import Harness
        if __name__ == "__main__":
            Harness(Path({str(tmp_path)!r})).run({{"slow": {{"seconds": "120", "marker": {str(marker)!r}}}}})
    """)
    (tmp_path / "run.py").write_text(script)
    run = subprocess.Popen([sys.executable, str(tmp_path / "run.py")], start_new_session=True)
    try:
        wait_until(marker.exists, 60, "the slow stage never started")
        child = int(marker.read_text())
        os.kill(run.pid, signal.SIGKILL)  # the run only, as `kill -9 PID` does
        run.wait()
        wait_until(lambda: not alive(child), 10, "the stage process outlived its run")
    finally:
        os.killpg(run.pid, signal.SIGKILL) if run.poll() is None else None
    harness = Harness(tmp_path)
    assert harness.run()[0] == ["slow"]  # the rerun takes the work directory over and finishes


def test_a_run_is_refused_while_a_process_of_an_earlier_run_still_holds_the_work_directory(tmp_path):
    harness = Harness(tmp_path)
    harness.run()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from pathlib import Path
        from capture2mesh.engine.lock import share_with_child
        assert share_with_child(Path({str(harness.work)!r})) is not None
        print("holding", flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(WorkdirLocked, match="Another capture2mesh run"):
            harness.run({"slow": {"seconds": "0.1"}})
    finally:
        holder.kill()
        holder.wait()
    assert harness.run({"slow": {"seconds": "0.1"}})[0] == ["slow"]


def test_two_runs_never_hold_the_lock_at_once(tmp_path):
    (tmp_path / ".lock").write_text('{"pid": 999999, "host": "elsewhere"}')  # a stale file: taken over
    with WorkdirLock(tmp_path):
        with pytest.raises(WorkdirLocked):
            WorkdirLock(tmp_path).__enter__()
    with WorkdirLock(tmp_path):
        pass
    assert not (tmp_path / ".lock").exists()


@pytest.mark.slow
def test_kill_9_during_poses_leaves_no_colmap_process(tmp_path):
    photos = requires_shared("data/watch_photos")  # real photos: COLMAP works on them for a while
    work = tmp_path / "work"
    run = subprocess.Popen([sys.executable, "-m", "capture2mesh.cli", "-q", "run", str(photos),
                            "--work", str(work), "--until", "poses"],
                           start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: any((work / "poses").glob(".tmp-*/log.txt")), 120, "poses never started")
        wait_until(lambda: stage_children(run.pid), 30, "poses runs in no child process")
        stage_processes = stage_children(run.pid)
        time.sleep(1.0)  # COLMAP at work
        assert all(alive(pid) for pid in stage_processes)
        os.kill(run.pid, signal.SIGKILL)
        run.wait()
        wait_until(lambda: not any(alive(pid) for pid in stage_processes), 10, "a COLMAP process outlived its run")
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
