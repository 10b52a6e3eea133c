from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from capture2mesh.engine.lock import WorkdirLock
from capture2mesh.engine.manifest import read_json
from capture2mesh.errors import InputError, StageFailed, WorkdirLocked


def test_second_run_recomputes_nothing(harness):
    ran, _ = harness.run()
    assert ran == ["upper", "count", "slow"]
    ran, outcomes = harness.run()
    assert ran == []
    assert [o.state for o in outcomes] == ["cached"] * 3


def test_manifest_records_state_key_outputs_and_figures(harness):
    _, outcomes = harness.run()
    manifest = read_json(outcomes[1].folder / "manifest.json")
    assert manifest["state"] == "SUCCESS"
    assert manifest["key"] == outcomes[1].key
    assert set(manifest["outputs"]) == {"count.json", "parts/"}
    assert manifest["figures"]["count"] == len("HELLO ENGINE WORLD!")
    assert manifest["inputs"] == {"upper": outcomes[0].key}
    assert manifest["duration_s"] >= 0 and manifest["peak_rss_mb"] > 0
    assert (outcomes[1].folder / "log.txt").read_text()
    slow_log = (outcomes[2].folder / "log.txt").read_text()
    assert "a line on stdout goes into the log" in slow_log  # child's fd 1 is captured


def test_parameter_change_reruns_that_stage_and_downstream(harness):
    harness.run()
    ran, _ = harness.run({"count": {"factor": "2"}})
    assert ran == ["count", "slow"]


def test_downstream_reuses_cache_when_upstream_output_is_unchanged(harness):
    harness.run()
    ran, _ = harness.run({"upper": {"note": "changes the key only"}})
    assert ran == ["upper"]


def test_non_invalidating_parameter_reruns_nothing(harness):
    harness.run()
    ran, _ = harness.run({"upper": {"threads": "7"}, "slow": {"marker": ""}})
    assert ran == []


def test_a_setting_behind_a_switch_counts_only_while_the_switch_is_on(harness):
    harness.run()
    ran, _ = harness.run({"count": {"extra": "5"}})  # `offset` off: count never reads `extra`
    assert ran == []
    ran, _ = harness.run({"count": {"offset": "true", "extra": "5"}})
    assert ran == ["count", "slow"]
    ran, _ = harness.run({"count": {"offset": "true", "extra": "6"}})
    assert ran == ["count", "slow"]


def test_a_run_limits_the_thread_pools_of_loaded_libraries_and_sets_them_back(harness):
    import torch  # the toy stage reports torch's pool where the process has loaded torch

    before, variable = torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")
    torch.set_num_threads(2)
    try:
        _, outcomes = harness.run(threads=1)
        assert outcomes[0].manifest["figures"]["torch_threads"] == 1
        assert torch.get_num_threads() == 2 and os.environ.get("OMP_NUM_THREADS") == variable
        _, outcomes = harness.run({"upper": {"note": "runs it again"}})
        assert outcomes[0].manifest["figures"]["torch_threads"] == 2  # threads 0: no limit
    finally:
        torch.set_num_threads(before)


def test_cache_follows_content_not_path(harness, tmp_path):
    harness.run()
    moved = tmp_path / "elsewhere" / "renamed.txt"
    moved.parent.mkdir()
    shutil.copy(harness.source, moved)
    ran, _ = harness.run(source=moved)
    assert ran == []
    moved.write_text("other words")
    ran, _ = harness.run(source=moved)
    assert ran == ["upper", "count", "slow"]


@pytest.mark.parametrize("damage", ["delete", "alter", "delete_in_folder"])
def test_damaged_artifact_is_detected_and_rebuilt(harness, damage):
    _, outcomes = harness.run()
    folder = outcomes[1].folder
    if damage == "delete":
        (folder / "count.json").unlink()
    elif damage == "alter":
        (folder / "count.json").write_text('{"count": -1}')
    else:
        (folder / "parts" / "0.txt").unlink()
    ran, _ = harness.run()
    assert ran == ["count"]
    assert json.loads((folder / "count.json").read_text())["count"] == len("HELLO ENGINE WORLD!")


def test_force_until_and_from(harness):
    ran, _ = harness.run(until="count")
    assert ran == ["upper", "count"]
    ran, _ = harness.run(force=("upper",))
    assert ran == ["upper", "slow"]  # slow had not run yet; count's inputs did not change
    ran, _ = harness.run(from_stage="count")
    assert ran == ["count", "slow"]
    with pytest.raises(InputError, match="Unknown stage 'nope'"):
        harness.run(until="nope")


def test_input_error_fails_stage_and_caches_nothing(harness):
    harness.source.write_text("   ")
    with pytest.raises(InputError, match="source text is empty"):
        harness.run()
    upper_dir = harness.work / "upper"
    assert not any((p / "manifest.json").exists() and read_json(p / "manifest.json")["state"] == "SUCCESS"
                   for p in upper_dir.iterdir())
    failed = [p for p in upper_dir.iterdir() if p.name.startswith("failed-")]
    assert len(failed) == 1 and "source text is empty" in (failed[0] / "log.txt").read_text()


def test_crash_in_isolated_stage_is_a_clear_failure(harness):
    with pytest.raises(StageFailed, match="killed by signal 9"):
        harness.run({"slow": {"crash": "true"}})
    folders = sorted((harness.work / "slow").iterdir())
    assert [p.name.split("-")[0] for p in folders] == ["failed", "resume"]
    assert read_json(folders[0] / "manifest.json")["state"] == "FAILED"
    ran, outcomes = harness.run()  # without the crash it completes; upstream stays cached
    assert ran == ["slow"]
    assert outcomes[2].manifest["figures"]["attempt"] == 2  # it found what the crashed run left
    assert not list((harness.work / "slow").glob("resume-*"))  # removed once the stage succeeded


def test_concurrent_run_is_refused(harness):
    with WorkdirLock(harness.work):
        with pytest.raises(WorkdirLocked, match="Another capture2mesh run"):
            harness.run()
    assert harness.run()[0] == ["upper", "count", "slow"]


def test_stale_lock_of_dead_process_is_taken_over(harness):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    harness.work.mkdir()
    import socket
    (harness.work / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    assert harness.run()[0] == ["upper", "count", "slow"]
    assert not (harness.work / ".lock").exists()


def test_sigkill_midway_leaves_nothing_done_and_rerun_completes(harness, tmp_path):
    marker = tmp_path / "started"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})
        from pathlib import Path
        from tests.engine.conftest import Harness
        h = Harness(Path({str(tmp_path)!r}))
        h.run({{"slow": {{"seconds": "60", "marker": {str(marker)!r}}}}})
    """)
    process = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    deadline = time.monotonic() + 60
    while not marker.exists():
        assert time.monotonic() < deadline and process.poll() is None, "the slow stage never started"
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)  # the parent and its stage child, as a kill -9 would
    process.wait()
    slow_dirs = list((harness.work / "slow").iterdir())
    assert all(p.name.startswith((".tmp-", "resume-")) for p in slow_dirs)  # nothing marked done
    assert (harness.work / ".lock").exists()  # left behind by the dead run
    ran, outcomes = harness.run()
    assert ran == ["slow"]
    assert not list((harness.work / "slow").glob(".tmp-*"))
    assert (outcomes[2].folder / "done.txt").exists()


def test_stopping_early_forgets_later_keys_so_status_is_not_stale(harness):
    from capture2mesh.engine.runner import RunRecord

    harness.run()
    harness.run({"upper": {"suffix": "?"}}, until="upper")
    keys = RunRecord.load(harness.work).keys
    assert set(keys) == {"upper"}  # count and slow were computed from the old text
