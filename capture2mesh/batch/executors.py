"""Where segments run: child processes on this machine, or Ray tasks on a cluster.

Both offer `run(task, gpu) -> SegmentResult` (blocking; called from one thread per capture in
flight), `cancel()` (Ctrl-C: stop what runs, start nothing new) and `close()`.
"""

from __future__ import annotations

import os
import queue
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


class RayExecutor:
    """Each segment is a Ray task asking for `threads` CPUs (and one GPU for a GPU segment when the
    cluster has GPUs). Work directories must be on a filesystem every node sees at the same path."""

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
        resources = ray.cluster_resources()
        self.gpus = int(resources.get("GPU", 0))
        self.cpus = int(resources.get("CPU", 1))
        self._remote = ray.remote(run_segment)
        self._running: set[Any] = set()
        self._lock = threading.Lock()
        self._cancelled = threading.Event()

    def run(self, task: SegmentTask, gpu: bool) -> SegmentResult:
        if self._cancelled.is_set():
            return _interrupted()
        request = {"num_cpus": min(task.threads, self.cpus), "num_gpus": 1 if gpu and self.gpus else 0}
        reference = self._remote.options(**request).remote(task)
        with self._lock:
            self._running.add(reference)
        try:
            return self._ray.get(reference)
        except (self._ray.exceptions.TaskCancelledError, self._ray.exceptions.RayTaskError) as error:
            if self._cancelled.is_set():
                return _interrupted()
            return SegmentResult(1, [], f"the Ray task failed: {error}", 0.0)
        finally:
            with self._lock:
                self._running.discard(reference)

    def cancel(self) -> None:
        self._cancelled.set()
        with self._lock:
            references = list(self._running)
        for reference in references:
            self._ray.cancel(reference)  # raises KeyboardInterrupt in the task, which stops its child

    def close(self) -> None:
        if self._started_here:
            self._ray.shutdown()
