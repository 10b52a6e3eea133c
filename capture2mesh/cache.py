"""capture2mesh's per-user cache folder (compiled kernels, the last measured training speed)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """$CAPTURE2MESH_CACHE, else ~/.cache/capture2mesh."""
    return Path(os.environ.get("CAPTURE2MESH_CACHE") or Path.home() / ".cache" / "capture2mesh")
