"""Find the captures in a folder: videos, image folders, transforms.json folders, NeuS/DTU folders."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from capture2mesh.capture.frames import IMAGE_SUFFIXES, VIDEO_SUFFIXES
from capture2mesh.capture.importers import source_kind
from capture2mesh.errors import InputError


@dataclass(frozen=True)
class Capture:
    name: str  # unique within the batch; names the workdir and the output files
    path: Path
    kind: str  # "video", "images", "transforms" or "neus"


def _kind(path: Path) -> str | None:
    if path.name.startswith("."):
        return None
    if path.is_file():
        return "video" if path.suffix.lower() in VIDEO_SUFFIXES else None
    if not path.is_dir():
        return None
    kind = source_kind(path)
    if kind in ("transforms", "neus"):
        return kind
    has_images = any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir() if p.is_file())
    return "images" if has_images else None


def _safe_name(stem: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._") or "capture"


def discover(folder: Path, skip: tuple[Path, ...] = ()) -> list[Capture]:
    """The captures directly inside `folder`, sorted by name; `skip` lists paths to leave out
    (the batch's own output folder when it lies inside the input folder)."""
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder.",
                         "Pass a folder that holds videos or capture folders (one per object).")
    skipped = {p.resolve() for p in skip}
    captures: list[Capture] = []
    taken: set[str] = set()
    for path in sorted(folder.iterdir()):
        if path.resolve() in skipped:
            continue
        kind = _kind(path)
        if kind is None:
            continue
        base = _safe_name(path.stem if path.is_file() else path.name)
        name, counter = base, 2
        while name in taken:
            name, counter = f"{base}-{counter}", counter + 1
        taken.add(name)
        captures.append(Capture(name=name, path=path, kind=kind))
    if not captures:
        raise InputError(
            f"No captures found in {folder}.",
            f"Put videos ({', '.join(sorted(VIDEO_SUFFIXES))}) or folders of images (or "
            "transforms.json / NeuS folders) directly inside it.")
    return captures
