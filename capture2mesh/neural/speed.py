"""The training speed last measured on this machine, to say how long a preset's training takes here."""

from __future__ import annotations

import json
from pathlib import Path

from capture2mesh.cache import cache_root


def _record() -> Path:
    return cache_root() / "speed.json"


def remember(device_type: str, samples_per_second: float) -> None:
    """Keep a finished training's samples/s for its device type (a failed write is ignored: it is a hint)."""
    try:
        path = _record()
        known = json.loads(path.read_text()) if path.exists() else {}
        known[device_type] = samples_per_second
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix(".tmp")
        temporary.write_text(json.dumps(known))
        temporary.replace(path)
    except (OSError, ValueError):
        pass


def expected_minutes(steps: int, samples_per_step: int, device_type: str) -> float | None:
    """How long `steps` steps take here at the last measured speed; None before any training ran."""
    try:
        speed = json.loads(_record().read_text()).get(device_type)
    except (OSError, ValueError):
        return None
    return steps * samples_per_step / speed / 60 if speed else None
