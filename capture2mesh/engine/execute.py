"""Run one stage: in a temporary folder renamed into place on success, in- or out-of-process."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import platform
import resource
import shutil
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from rich.console import Console

from capture2mesh import __version__
from capture2mesh.engine import params as params_mod
from capture2mesh.engine.context import StageContext
from capture2mesh.engine.lock import die_with_parent, share_with_child
from capture2mesh.engine.manifest import (
    FAILED,
    LOG,
    MANIFEST,
    RUNNING,
    SUCCESS,
    output_digests,
    read_json,
    write_json_atomic,
)
from capture2mesh.engine.stage import Stage
from capture2mesh.errors import InputError, StageFailed, UserFacingError

TMP_PREFIX = ".tmp-"
FAILED_PREFIX = "failed-"
RESUME_PREFIX = "resume-"
KEY_CHARS = 12


@dataclass
class StageJob:
    """A stage ready to run: what it reads, where it writes, and how it may show itself."""

    stage: Stage
    params: Any
    key: str
    final_dir: Path
    source: Path | None
    upstream: dict[str, Path]
    record: dict[str, Any]
    """Key ingredients stored in the manifest (inputs' keys, source digest…)."""
    threads: int = 0
    show_progress: bool = True


def resume_dir(job: StageJob) -> Path:
    return job.final_dir.with_name(f"{RESUME_PREFIX}{job.key[:KEY_CHARS]}")


def _timestamp() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _stage_logger(name: str, log_path: Path) -> logging.Logger:
    logger = logging.getLogger(f"capture2mesh.stage.{name}.{os.getpid()}.{time.monotonic_ns()}")
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    handler = logging.FileHandler(log_path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    logger.addHandler(handler)
    return logger


def _close_logger(logger: logging.Logger) -> None:
    for handler in list(logger.handlers):
        handler.close()
        logger.removeHandler(handler)


class _PeakRss:
    """Samples this process's resident memory while a stage runs in-process."""

    def __init__(self) -> None:
        self.peak_kb = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    @staticmethod
    def _rss_kb() -> int:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
        except OSError:
            pass
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    def _sample(self) -> None:
        while not self._stop.wait(0.05):
            self.peak_kb = max(self.peak_kb, self._rss_kb())

    def __enter__(self) -> "_PeakRss":
        self.peak_kb = self._rss_kb()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_kb = max(self.peak_kb, self._rss_kb())


_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _threads_limited(threads: int) -> Iterator[None]:
    """At most `threads` (0: no limit) while a stage runs: the variables above for the libraries it
    loads (they read them when they start), and the thread pools of torch and OpenCV where this
    process has loaded them already. All are set back afterwards, so that neither a stage that
    sets its own count (train.threads) nor a limited run leaves it to what follows in the process;
    a library first loaded by the stage keeps the count it started with."""
    pools = []
    if (torch := sys.modules.get("torch")) is not None:
        pools.append((torch.get_num_threads, torch.set_num_threads))
    if (cv2 := sys.modules.get("cv2")) is not None:
        pools.append((cv2.getNumThreads, cv2.setNumThreads))
    counts, variables = [get() for get, _ in pools], {name: os.environ.get(name) for name in _THREAD_VARIABLES}
    if threads > 0:
        os.environ.update(dict.fromkeys(_THREAD_VARIABLES, str(threads)))
        for _, set_count in pools:
            set_count(threads)
    try:
        yield
    finally:
        for (_, set_count), count in zip(pools, counts):
            set_count(count)
        for name, value in variables.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _run_body(job: StageJob, out: Path, console: Console) -> dict[str, Any]:
    """Call Stage.run with a fresh context; return figures, warnings, or the error, as data."""
    logger = _stage_logger(job.stage.name, out / LOG)
    ctx = StageContext(
        stage=job.stage.name, out=out, log=logger, console=console, source=job.source,
        resume_dir=resume_dir(job),
        upstream=job.upstream, threads=job.threads, show_progress=job.show_progress,
    )
    logger.info("stage %s v%s, key %s", job.stage.name, job.stage.version, job.key)
    logger.info("parameters: %s", params_mod.as_dict(job.params))
    try:
        with _threads_limited(job.threads):
            figures = job.stage.run(ctx, job.params) or {}
        return {"ok": True, "figures": figures, "warnings": ctx.warnings}
    except UserFacingError as error:
        logger.error("%s", error.paragraph())
        kind = "input" if isinstance(error, InputError) else "stage"
        return {"ok": False, "kind": kind, "cause": error.cause, "fix": error.fix,
                "warnings": ctx.warnings}
    except Exception as error:  # a bug or a library failure: keep the traceback in the log
        logger.error("unexpected error:\n%s", traceback.format_exc())
        return {"ok": False, "kind": "stage", "cause": f"{type(error).__name__}: {error}",
                "fix": "", "traceback": traceback.format_exc(), "warnings": ctx.warnings}
    finally:
        _close_logger(logger)


def _child_main(job: StageJob, out: Path, terminal_is_tty: bool, result_path: Path, parent_pid: int) -> None:
    """Entry point of an isolated stage's child process (spawned: a fresh interpreter). It dies with
    the run that started it and holds the run's work-directory lock while it lives."""
    die_with_parent(parent_pid)
    if share_with_child(job.final_dir.parent.parent) is None:
        os._exit(1)  # the run that started this process no longer holds its work directory
    terminal = os.fdopen(os.dup(1), "w", buffering=1)
    log_fd = os.open(out / LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(log_fd, 1)  # C libraries (glog, COLMAP) write here: into the stage log
    os.dup2(log_fd, 2)
    console = Console(file=terminal, force_terminal=terminal_is_tty)
    result = _run_body(job, out, console)
    result["peak_rss_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    write_json_atomic(result_path, result)


def _run_isolated(job: StageJob, out: Path, console: Console) -> dict[str, Any]:
    result_path = out / ".result.json"
    context = multiprocessing.get_context("spawn")
    child = context.Process(target=_child_main, args=(job, out, console.is_terminal, result_path, os.getpid()))
    sys.stdout.flush()
    child.start()
    try:
        child.join()
    except BaseException:
        child.terminate()
        child.join(10)
        if child.is_alive():
            child.kill()
            child.join()
        raise
    result = read_json(result_path)
    result_path.unlink(missing_ok=True)
    if result is None:
        code = child.exitcode
        how = f"was killed by signal {-code}" if code and code < 0 else f"exited with code {code}"
        return {"ok": False, "kind": "stage", "fix": f"See the log: {job.final_dir.parent}",
                "cause": f"The '{job.stage.name}' stage's process {how} before finishing."}
    return result


def run_stage(job: StageJob, console: Console) -> dict[str, Any]:
    """Run `job` and return its manifest; raise a UserFacingError if it failed.

    The stage writes into `<stage>/.tmp-<key>-<pid>/`; the manifest's SUCCESS is written last,
    then the folder is renamed to `<stage>/<key>/`. An interrupted run leaves only a .tmp folder,
    which the next run removes.
    """
    stage_dir = job.final_dir.parent
    stage_dir.mkdir(parents=True, exist_ok=True)
    out = stage_dir / f"{TMP_PREFIX}{job.key[:KEY_CHARS]}-{os.getpid()}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    manifest: dict[str, Any] = {
        "state": RUNNING,
        "stage": job.stage.name,
        "version": job.stage.version,
        "key": job.key,
        "params": params_mod.as_dict(job.params),
        "cache_params": params_mod.cache_relevant(job.params),
        **job.record,
        "started": _timestamp(),
        "host": socket.gethostname(),
        "capture2mesh": __version__,
        "python": platform.python_version(),
        "isolated": job.stage.isolated,
    }
    write_json_atomic(out / MANIFEST, manifest)
    started = time.monotonic()
    try:
        if job.stage.isolated:
            result = _run_isolated(job, out, console)
        else:
            with _PeakRss() as memory:
                result = _run_body(job, out, console)
            result["peak_rss_kb"] = memory.peak_kb
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    manifest.update(
        finished=_timestamp(),
        duration_s=round(time.monotonic() - started, 3),
        peak_rss_mb=round(result.get("peak_rss_kb", 0) / 1024, 1),
        figures=result.get("figures", {}),
        warnings=result.get("warnings", []),
    )
    if result["ok"]:
        digests = output_digests(out, job.stage.outputs)
        missing = [name for name, digest in digests.items() if digest is None]
        if missing:
            result = {"ok": False, "kind": "stage", "fix": "This is a bug in the stage.",
                      "cause": f"The '{job.stage.name}' stage did not write {', '.join(missing)}."}
        else:
            manifest["outputs"] = digests
    if not result["ok"]:
        return _fail(job, out, manifest, result)
    manifest["state"] = SUCCESS
    write_json_atomic(out / MANIFEST, manifest)
    _replace_dir(out, job.final_dir)
    shutil.rmtree(resume_dir(job), ignore_errors=True)
    return manifest


def _fail(job: StageJob, out: Path, manifest: dict[str, Any], result: dict[str, Any]) -> dict:
    manifest.update(state=FAILED, error={k: result.get(k) for k in ("kind", "cause", "fix")})
    write_json_atomic(out / MANIFEST, manifest)
    failed_dir = job.final_dir.with_name(f"{FAILED_PREFIX}{job.key[:KEY_CHARS]}")
    _replace_dir(out, failed_dir)
    log = failed_dir / LOG
    error_type = InputError if result.get("kind") == "input" else StageFailed
    fix = result.get("fix") or f"Details are in {log}."
    raise error_type(f"Stage '{job.stage.name}' failed: {result.get('cause')}", fix)


def _replace_dir(source: Path, target: Path) -> None:
    if target.exists():
        trash = target.with_name(f"{TMP_PREFIX}old-{target.name}-{os.getpid()}")
        os.replace(target, trash)
        os.replace(source, target)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(source, target)
