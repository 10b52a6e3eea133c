"""Where segments run: child processes on this machine, or Ray tasks on a cluster.

Both offer `run(task, gpu) -> SegmentResult` (blocking; called from one thread per capture in
flight), `cancel()` (Ctrl-C: stop what runs, start nothing new) and `close()`.
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import threading
from typing import Any

from capture2mesh.batch.tasks import SegmentResult, SegmentTask, interrupt, run_segment
from capture2mesh.errors import EXIT_INTERRUPTED, InputError


def _interrupted() -> SegmentResult:
    return SegmentResult(EXIT_INTERRUPTED, [], "interrupted before it started", 0.0)


def local_gpu_count() -> int:
    import torch

    return torch.cuda.device_count() if torch.cuda.is_available() else 0


class LocalExecutor:
    """Segments as child processes; a GPU segment waits for a free GPU and sees only that one."""

    name = "local"

    def __init__(self, gpus: int):
        self.gpus = gpus
        self._free_gpus: queue.Queue[int] = queue.Queue()
        for index in range(gpus):
            self._free_gpus.put(index)
        self._running: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._cancelled = threading.Event()

    def run(self, task: SegmentTask, gpu: bool) -> SegmentResult:
        if self._cancelled.is_set():
            return _interrupted()
        slot = self._free_gpus.get() if gpu and self.gpus else None
        try:
            if slot is not None:
                task = SegmentTask(**{**task.__dict__, "env": {**task.env, "CUDA_VISIBLE_DEVICES": str(slot)}})
            if self._cancelled.is_set():
                return _interrupted()
            return run_segment(task, on_start=self._started)
        finally:
            if slot is not None:
                self._free_gpus.put(slot)

    def _started(self, child: subprocess.Popen) -> None:
        with self._lock:
            self._running = {c for c in self._running if c.poll() is None} | {child}
        if self._cancelled.is_set():
            interrupt(child)

    def cancel(self) -> None:
        self._cancelled.set()
        with self._lock:
            children = list(self._running)
        threads = [threading.Thread(target=interrupt, args=(child,)) for child in children]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()

    def close(self) -> None:
        pass


NODE_RETRIES = 3
"""How many times a segment whose node (or Ray worker) was lost is started again on the nodes left. A segment
that fails for its own reasons (bad input, a stage error) returns its exit code and is never retried."""


def run_segment_on_node(task: SegmentTask) -> SegmentResult:
    """`run_segment` as a Ray task: the result names the node it ran on."""
    import ray

    result = run_segment(task)
    result.node = ray.get_runtime_context().get_node_id()
    return result


def _lost_node(error: Exception, died: set[str]) -> dict[str, str | None]:
    """The lost node, as Ray's error names it or, where it does not, the one node that died meanwhile
    (`died`), and the error's first sentence."""
    message = str(error)
    node = re.search(r"node ID: ([0-9a-f]+)", message)
    first = message.splitlines()[0].split(". ")[0] if message else ""  # Ray's advice on where to look follows
    named = node.group(1) if node else (next(iter(died)) if len(died) == 1 else None)
    return {"node": named, "error": f"{type(error).__name__}: {first}"}


class RayExecutor:
    """Each segment is a Ray task asking for `threads` CPUs (and one GPU for a GPU segment when the
    cluster has GPUs), spread over the nodes. A segment whose node dies is started again elsewhere
    (up to NODE_RETRIES times) and resumes from the stage cache and the training checkpoints, so work
    directories must be on a filesystem every node sees at the same path."""

    name = "ray"

    def __init__(self, address: str | None):
        try:
            import ray
        except ImportError:
            raise InputError("The Ray executor needs Ray, which is not installed.",
                             "Install it with `pip install 'capture2mesh[ray]'`, or use --executor local.")
        self._ray = ray
        self._started_here = not ray.is_initialized()
        if self._started_here:
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                options["num_cpus"] = os.cpu_count() or 1
            try:
                ray.init(address=address, **options)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise InputError(f"Cannot start or reach Ray at {address or 'a local instance'}: {error}",
                                 "Check --address (e.g. 'auto' on a cluster node, or ray://HOST:10001), "
                                 "or use --executor local.") from error
        self.gpus = int(ray.cluster_resources().get("GPU", 0))
        self.cpus = int(max((node["Resources"].get("CPU", 0) for node in ray.nodes() if node["Alive"]), default=1))
        """The largest node's CPUs: a segment asking for more could never be placed."""
        self._remote = ray.remote(max_retries=0)(run_segment_on_node)  # retried here, where it is recorded
        exceptions = ray.exceptions
        self._node_lost = (exceptions.NodeDiedError, exceptions.WorkerCrashedError, exceptions.LocalRayletDiedError,
                           exceptions.ObjectLostError, exceptions.OwnerDiedError)
        self._running: set[Any] = set()
        self._lock = threading.Lock()
        self._cancelled = threading.Event()

    def run(self, task: SegmentTask, gpu: bool) -> SegmentResult:
        request = {"num_cpus": min(task.threads, self.cpus), "num_gpus": 1 if gpu and self.gpus else 0,
                   "scheduling_strategy": "SPREAD"}
        retries: list[dict] = []
        while not self._cancelled.is_set():
            dead_before = self._dead_nodes()
            reference = self._remote.options(**request).remote(task)
            with self._lock:
                self._running.add(reference)
            try:
                result = self._ray.get(reference)
                result.retries = retries
                return result
            except self._node_lost as error:
                if self._cancelled.is_set():
                    break
                retries.append(_lost_node(error, self._dead_nodes() - dead_before))
                if len(retries) > NODE_RETRIES:
                    return SegmentResult(1, [], f"its node was lost {len(retries)} times; the last: "
                                         f"{retries[-1]['error']}", 0.0, node="", retries=retries)
            except (self._ray.exceptions.TaskCancelledError, self._ray.exceptions.RayTaskError) as error:
                if self._cancelled.is_set():
                    break
                return SegmentResult(1, [], f"the Ray task failed: {error}", 0.0, node="", retries=retries)
            finally:
                with self._lock:
                    self._running.discard(reference)
        return _interrupted()

    def _dead_nodes(self) -> set[str]:
        return {node["NodeID"] for node in self._ray.nodes() if not node["Alive"]}

    def cancel(self) -> None:
        self._cancelled.set()
        with self._lock:
            references = list(self._running)
        for reference in references:
            self._ray.cancel(reference)  # raises KeyboardInterrupt in the task, which stops its child

    def close(self) -> None:
        if self._started_here:
            self._ray.shutdown()
