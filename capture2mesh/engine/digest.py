"""Content digests (sha256) of files and folders: the cache is keyed on content, never on paths."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

_CHUNK = 1 << 20


def file_digest(path: Path) -> str:
    sha = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            sha.update(chunk)
    return sha.hexdigest()


def tree_digest(path: Path) -> str:
    """Digest of a file, or of a folder as its sorted relative names and their file digests."""
    if path.is_file():
        return file_digest(path)
    sha = hashlib.sha256(b"tree\0")
    for item in sorted(p for p in path.rglob("*") if p.is_file()):
        sha.update(item.relative_to(path).as_posix().encode() + b"\0")
        sha.update(file_digest(item).encode() + b"\0")
    return sha.hexdigest()


def json_digest(data: Any) -> str:
    """Digest of JSON-ready data, independent of dict ordering."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()
