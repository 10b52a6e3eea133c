"""A lock on a work directory: one run at a time, held by the run and by every stage process it starts.

The lock is the kernel's flock on `<work>/.lock`: it is released the moment its holders die, so a
killed run leaves no lock to take over by hand, and two runs that find a stale file cannot both
enter. The run takes it exclusively, writes who it is into the file, then shares it with its stage
child processes (`share_with_child`); a new run is refused while any of them still holds it, so it
never starts beside a child that outlived its parent and still writes. A child also asks the kernel
to kill it when its parent dies (`die_with_parent`).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

from capture2mesh.errors import InputError, WorkdirLocked

LOCK_NAME = ".lock"
DYING_WAIT_S = 5.0
"""How long a new run waits for the stage processes of a dead run to be gone before refusing."""
_PR_SET_PDEATHSIG = 1
PARENT_PID_VARIABLE = "CAPTURE2MESH_PARENT_PID"
"""Set by whoever starts a `capture2mesh` process that must not outlive it (batch segments): the process
calls `die_with_parent` on that pid as it starts."""


class WorkdirLock:
    """Context manager holding `<work>/.lock` for the duration of a run."""

    def __init__(self, workdir: Path) -> None:
        self.path = workdir / LOCK_NAME
        self.held = False
        self._fd: int | None = None

    def __enter__(self) -> "WorkdirLock":
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = _open_locked(self.path, fcntl.LOCK_EX)
            deadline = time.monotonic() + DYING_WAIT_S
            while fd is None and not _owner_alive(self.path) and time.monotonic() < deadline:
                time.sleep(0.05)  # the run died: its stage processes are being killed with it
                fd = _open_locked(self.path, fcntl.LOCK_EX)
        except OSError as error:
            raise _unwritable(self.path.parent, error) from None
        if fd is None:
            raise _busy(self.path)
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                     "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}).encode())
            # Shared from now on, so that this run's stage processes can hold it too; a run that
            # slipped in between (the change is not atomic) makes this fail, and that run wins.
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as error:
            os.close(fd)
            if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise _busy(self.path) from None
            raise _unwritable(self.path.parent, error) from None
        self._fd, self.held = fd, True
        return self

    def __exit__(self, *exc: object) -> None:
        if self.held and self._fd is not None:
            self.path.unlink(missing_ok=True)  # before the release: a waiter then finds the file gone
            os.close(self._fd)
            self._fd, self.held = None, False


def _open_locked(path: Path, how: int) -> int | None:
    """An fd of `path` holding flock `how`, or None when another process holds it. Retries when the
    file it locked was removed meanwhile (a finishing run unlinks it), so the lock is always on the
    file that is at `path`."""
    for _ in range(10):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, how | fcntl.LOCK_NB)
        except OSError as error:
            os.close(fd)
            if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                return None
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise OSError(errno.EAGAIN, f"{path} kept being replaced")


def share_with_child(workdir: Path) -> int | None:
    """In a stage's child process: hold the run's lock too (shared), until this process ends.
    None when the run no longer holds it (its parent died): the child should stop."""
    try:
        return _open_locked(workdir / LOCK_NAME, fcntl.LOCK_SH)
    except OSError:
        return None


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux), and end it now if the
    parent is already gone: no stage process outlives the run that started it."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def die_with_the_starter() -> None:
    """`die_with_parent` for a process whose starter named itself in PARENT_PID_VARIABLE (taken out of the
    environment, so that the process's own children are not bound to the starter)."""
    parent = os.environ.pop(PARENT_PID_VARIABLE, "")
    if parent.isdigit():
        die_with_parent(int(parent))


def _owner(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _owner_alive(path: Path) -> bool:
    """Whether the run named in the lock file lives (true when it is on another host or unknown)."""
    owner = _owner(path)
    if owner.get("host") != socket.gethostname() or not str(owner.get("pid", "")).isdigit():
        return True
    return pid_alive(int(owner["pid"]))


def pid_alive(pid: int) -> bool:
    """Whether a process `pid` exists on this host (one of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _busy(path: Path) -> WorkdirLocked:
    owner = _owner(path)
    if not _owner_alive(path):
        return WorkdirLocked(f"A stage process of an earlier run (pid {owner['pid']}, which is gone) still "
                             f"holds the work directory {path.parent}.",
                             f"Wait for it to end, or end it (`fuser -k {path}`), then run again.")
    who = f"pid {owner['pid']}, since {owner.get('since')}" if owner.get("pid") else "a stage process"
    if owner.get("host") and owner["host"] != socket.gethostname():
        who += f", on host '{owner['host']}'"
    return WorkdirLocked(f"Another capture2mesh run ({who}) is using the work directory {path.parent}.",
                         "Wait for it to finish, or use another --work directory.")


def _unwritable(workdir: Path, error: OSError) -> InputError:
    reason = "the disk is full" if error.errno == errno.ENOSPC else (error.strerror or str(error)).lower()
    return InputError(f"Cannot use {workdir} as the work directory: {reason}.",
                      "Pass a --work folder you can write to (and that has free space).")
