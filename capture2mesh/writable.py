"""Checks, made before any work starts, that the folders and files a command will write can be written."""

from __future__ import annotations

import errno
import tempfile
from pathlib import Path

from capture2mesh.errors import InputError


def check_folder(folder: Path, flag: str) -> None:
    """`folder` exists or can be made, and a file can be written in it; else an InputError naming
    the path, the cause and the fix."""
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{flag} {folder} is a file, not a folder.", f"Pass a folder for {flag}.")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".capture2mesh-write-check-"):
            pass
    except OSError as error:
        raise InputError(f"Cannot write in {folder} ({flag}): {_reason(error)}.",
                         f"Pass a {flag} in a folder you can write to.") from None


def check_file(path: Path, flag: str) -> None:
    """`path` can be written as a file (its folder made if needed), without writing it yet."""
    if path.is_dir():
        raise InputError(f"{flag} {path} is a folder.", f"Pass a file name for {flag}, e.g. {path / 'model.glb'}.")
    check_folder(path.parent if str(path.parent) else Path("."), flag)


def _reason(error: OSError) -> str:
    if error.errno == errno.ENOSPC:
        return "the disk is full"
    return (error.strerror or str(error)).lower()
