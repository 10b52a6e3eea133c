"""Stage manifests: written atomically, trusted only when every promised output still matches."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from capture2mesh.engine.digest import tree_digest

MANIFEST = "manifest.json"
LOG = "log.txt"

RUNNING = "RUNNING"
SUCCESS = "SUCCESS"
FAILED = "FAILED"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to a sibling temporary file, fsync it, then rename it over `path`."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "w") as handle:
            json.dump(data, handle, indent=2, sort_keys=True, default=str)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)  # gone after the rename; removed after a failed write


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def output_digests(folder: Path, outputs: tuple[str, ...]) -> dict[str, str | None]:
    """Digest of each promised output under `folder`; None where it is missing."""
    digests: dict[str, str | None] = {}
    for relative in outputs:
        path = folder / relative.rstrip("/")
        is_folder = relative.endswith("/")
        present = path.is_dir() if is_folder else path.is_file()
        digests[relative] = tree_digest(path) if present else None
    return digests


def verified_manifest(folder: Path, key: str, outputs: tuple[str, ...]) -> dict[str, Any] | None:
    """The manifest of a finished run at `folder`, or None if it cannot be trusted.

    Trusted means: state SUCCESS, the expected key, and every promised output present with the
    digest recorded when it was written (a deleted or altered artifact makes the stage re-run).
    """
    manifest = read_json(folder / MANIFEST)
    if not manifest or manifest.get("state") != SUCCESS or manifest.get("key") != key:
        return None
    recorded = manifest.get("outputs", {})
    if set(recorded) != set(outputs):
        return None
    if output_digests(folder, outputs) != recorded:
        return None
    return manifest
