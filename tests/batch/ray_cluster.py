"""A real two-node Ray cluster on 127.0.0.1 for the tests and the cluster bench: a head and a worker node,
each started by `ray start --block` in its own process group, with their own CPU counts and small object
stores. A node is lost the way a machine is: every process of it killed at once."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")
OBJECT_STORE_BYTES = 80_000_000
START_TIMEOUT_S = 90.0


def _free_port() -> int:
    """A free TCP port above Ray's worker-port range (10002–19999)."""
    for port in range(26000, 27000):
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) != 0:
                return port
    raise RuntimeError("no free port in 26000–26999")


def _stat(pid: str) -> tuple[int, int] | None:
    """(parent pid, process group) of a live process, from /proc/PID/stat."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else (int(fields[1]), int(fields[2]))


@dataclass
class Node:
    process: subprocess.Popen
    log: Path

    def processes(self) -> set[int]:
        """Every live process of this node: its process group (the daemons Ray detaches) and their descendants."""
        table = {int(pid): stat for pid in os.listdir("/proc") if pid.isdigit() and (stat := _stat(pid))}
        found = {pid for pid, (_, group) in table.items() if group == self.process.pid}
        while grown := {pid for pid, (parent, _) in table.items() if parent in found} - found:
            found |= grown
        return found

    def kill(self) -> None:
        """The node is gone: SIGKILL to all its processes at once (a segment's own session included)."""
        for _ in range(3):  # a process forked while we kill is caught by the next sweep
            for pid in self.processes():
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(0.2)
        self.process.wait(10)


@dataclass
class Cluster:
    address: str
    head: Node
    worker: Node
    folder: Path
    nodes: list[str] = field(default_factory=list)  # node ids, the head's first

    def stop(self) -> None:
        for node in (self.worker, self.head):
            node.kill()
        shutil.rmtree(self.folder, ignore_errors=True)


def _start(arguments: list[str], log: Path) -> Node:
    with open(log, "w") as output:
        process = subprocess.Popen([str(RAY), "start", "--block", "--disable-usage-stats", *arguments],
                                   stdout=output, stderr=subprocess.STDOUT, start_new_session=True)
    return Node(process, log)


def _alive_nodes(address: str) -> list[dict]:
    probe = (f"import json, ray; ray.init(address={address!r}, log_to_driver=False); "
             "print(json.dumps([n for n in ray.nodes() if n['Alive']]))")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=False)
    return json.loads(result.stdout.strip().splitlines()[-1]) if result.returncode == 0 else []


def start_cluster(cpus_per_node: int = 2) -> Cluster:
    """Head and worker node on 127.0.0.1, each with `cpus_per_node` CPUs; returns once both are alive."""
    folder = Path(tempfile.mkdtemp(prefix="c2m-ray-"))  # short: Ray's socket paths must fit 107 characters
    port = _free_port()
    address = f"127.0.0.1:{port}"
    common = ["--node-ip-address", "127.0.0.1", "--num-cpus", str(cpus_per_node),
              "--object-store-memory", str(OBJECT_STORE_BYTES)]
    head = _start(["--head", "--port", str(port), "--include-dashboard", "false", "--temp-dir", str(folder),
                   *common], folder / "head.log")
    worker = None
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not _alive_nodes(address):
            if time.monotonic() > deadline or head.process.poll() is not None:
                raise RuntimeError(f"the Ray head did not start: {head.log.read_text()[-2000:]}")
            time.sleep(1)
        worker = _start(["--address", address, *common], folder / "worker.log")
        while len(nodes := _alive_nodes(address)) < 2:
            if time.monotonic() > deadline or worker.process.poll() is not None:
                raise RuntimeError(f"the Ray worker node did not start: {worker.log.read_text()[-2000:]}")
            time.sleep(1)
    except BaseException:
        for node in (worker, head):
            if node is not None:
                node.kill()
        shutil.rmtree(folder, ignore_errors=True)
        raise
    head_id = next(n["NodeID"] for n in nodes if n.get("Resources", {}).get("node:__internal_head__"))
    ids = [head_id] + [n["NodeID"] for n in nodes if n["NodeID"] != head_id]
    return Cluster(address, head, worker, folder, ids)
