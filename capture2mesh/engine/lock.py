"""A lock on a work directory: one run at a time; a lock left by a dead process is taken over."""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

from capture2mesh.errors import WorkdirLocked

LOCK_NAME = ".lock"


def _process_start_time(pid: int) -> str | None:
    """The kernel's start time of `pid` (tells a reused pid from the original), if readable."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _alive(pid: int, start_time: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    current = _process_start_time(pid)
    return start_time is None or current is None or current == start_time


class WorkdirLock:
    """Context manager holding `<work>/.lock` for the duration of a run."""

    def __init__(self, workdir: Path) -> None:
        self.path = workdir / LOCK_NAME
        self.held = False

    def __enter__(self) -> "WorkdirLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "start_time": _process_start_time(os.getpid()),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        # Written whole to a private file first, then linked into place: os.link fails when the
        # lock exists, so a reader never sees a half-written lock.
        private = self.path.with_name(f"{LOCK_NAME}.{os.getpid()}")
        private.write_text(json.dumps(me))
        try:
            for _ in range(3):
                try:
                    os.link(private, self.path)
                except FileExistsError:
                    self._take_over_if_stale()
                    continue
                self.held = True
                return self
        finally:
            private.unlink(missing_ok=True)
        raise WorkdirLocked(f"Could not lock the work directory {self.path.parent}.", "Try again.")

    def _take_over_if_stale(self) -> None:
        try:
            owner = json.loads(self.path.read_text())
        except (OSError, ValueError):
            owner = {}
        if owner.get("host") == socket.gethostname() and owner.get("pid"):
            if _alive(int(owner["pid"]), owner.get("start_time")):
                raise WorkdirLocked(
                    f"Another capture2mesh run (pid {owner['pid']}, since {owner.get('since')}) "
                    f"is using the work directory {self.path.parent}.",
                    "Wait for it to finish, or use another --work directory.",
                )
        elif owner.get("host"):
            raise WorkdirLocked(
                f"The work directory {self.path.parent} is locked by a run on host "
                f"'{owner['host']}' (pid {owner.get('pid')}).",
                f"If no run is active there, delete {self.path} and try again.",
            )
        # A dead owner on this host (or an unreadable lock file): take it over.
        self.path.unlink(missing_ok=True)

    def __exit__(self, *exc: object) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False
