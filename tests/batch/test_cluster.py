"""`capture2mesh batch --executor ray --address …` on a real two-node Ray cluster (a head and a worker node on
127.0.0.1): segments run on both nodes, a bad capture fails once, and a node killed during training costs
a retry on the node left, which resumes from the stage cache and the training checkpoint (slow)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh

from capture2mesh.batch.driver import BATCH_RECORD
from tests.batch.ray_cluster import Cluster, start_cluster

pytest.importorskip("ray")  # an optional dependency: `pip install 'capture2mesh[ray]'` (make setup does)
pytestmark = pytest.mark.slow
TINY = ["--set", "train.rays_per_step=128", "--set", "train.image_max_side=120", "--set", "extract.resolution=48"]


@pytest.fixture
def cluster():
    started = start_cluster(cpus_per_node=1)  # one segment per node at a time: three captures need both
    yield started
    started.stop()
    assert not started.head.processes() and not started.worker.processes()


def _captures(tiny_example: Path, folder: Path, names: tuple[str, ...], corrupt: bool = False) -> Path:
    folder.mkdir()
    for name in names:
        shutil.copyfile(tiny_example / "video.mp4", folder / f"{name}.mp4")
    if corrupt:
        (folder / "broken.mp4").write_bytes(bytes(range(256)) * 16)
    return folder


def _batch(captures: Path, out: Path, cluster: Cluster, steps: int) -> list[str]:
    return [sys.executable, "-m", "capture2mesh", "batch", str(captures), "--out", str(out), "--executor", "ray",
            "--address", cluster.address, "--jobs", "3", "--threads", "1", "--set", f"train.steps={steps}", *TINY]


def _record(out: Path) -> dict[str, dict]:
    return {c["name"]: c for c in json.loads((out / BATCH_RECORD).read_text())["captures"]}


@pytest.mark.timeout(900)
def test_a_batch_runs_on_both_nodes_and_a_bad_capture_is_not_retried(tiny_example, tmp_path, cluster):
    captures = _captures(tiny_example, tmp_path / "captures", ("a", "b", "c"), corrupt=True)
    out = tmp_path / "out"
    batch = subprocess.run(_batch(captures, out, cluster, steps=60), capture_output=True, text=True, timeout=800,
                           check=False)
    assert batch.returncode == 1, batch.stderr[-3000:]  # the broken capture
    record = _record(out)
    for name in ("a", "b", "c"):
        assert record[name]["status"] == "done", record[name]["error"]
        assert len(trimesh.load(out / f"{name}.glb", force="mesh").faces) > 500
    assert {segment["node"] for name in "abc" for segment in record[name]["segments"]} == set(cluster.nodes)
    broken = record["broken"]
    assert broken["status"] == "failed" and "Cannot read broken.mp4" in broken["error"]
    assert [segment["retries"] for segment in broken["segments"]] == [[]]  # bad input: one attempt


def _segment_on(cluster: Cluster) -> Path | None:
    """The work directory of the segment that runs on the worker node now, if any."""
    for pid in cluster.worker.processes():
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"capture2mesh" in command and b"--work" in command:
            return Path(command[command.index(b"--work") + 1].decode())
    return None


@pytest.mark.timeout(900)
def test_a_node_lost_during_training_costs_a_retry_that_resumes_on_the_other_node(tiny_example, tmp_path, cluster):
    captures = _captures(tiny_example, tmp_path / "captures", ("a", "b", "c"))
    out = tmp_path / "out"
    with open(tmp_path / "batch-stdout.txt", "w") as console:
        batch = subprocess.Popen(_batch(captures, out, cluster, steps=800), stdout=console, stderr=subprocess.PIPE,
                                 text=True)
    try:
        deadline, lost = time.monotonic() + 600, None
        while lost is None and batch.poll() is None and time.monotonic() < deadline:
            work = _segment_on(cluster)
            if work is not None and list(work.glob("train/resume-*/checkpoint.pt")):
                lost = work  # its training has a checkpoint and goes on: the node dies now
            time.sleep(0.2)
        assert lost is not None, f"no training checkpoint seen on the worker node (batch code {batch.poll()})"
        cluster.worker.kill()
        _, stderr = batch.communicate(timeout=700)
    finally:
        if batch.poll() is None:
            batch.kill()
    assert batch.returncode == 0, stderr[-3000:]
    record = _record(out)
    for name in ("a", "b", "c"):
        assert record[name]["status"] == "done" and (out / f"{name}.glb").stat().st_size > 10_000
    (segment,) = record[lost.name]["segments"]
    (retry,) = segment["retries"]
    worker_id, head_id = cluster.nodes[1], cluster.nodes[0]
    assert retry["node"] == worker_id and "NodeDiedError" in retry["error"]
    assert segment["node"] == head_id
    states = {row["stage"]: row for row in record[lost.name]["stages"]}
    assert all(states[stage]["state"] == "cached" for stage in ("frames", "poses", "normalize"))
    assert states["train"]["state"] == "ran" and states["train"]["figures"]["resumed_from_step"] >= 250
    assert re.search(rf"retried.*{lost.name}", (tmp_path / "batch-stdout.txt").read_text())
