"""Headless Chromium (Debian's), with the flags this closed network needs."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

CHROMIUM = shutil.which("chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "out" / "test-artifacts"
_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--virtual-time-budget=10000"]


def images_loaded(page: Path, screenshot_name: str) -> tuple[int, int]:
    """(images loaded, images on the page) as the report's own load check counts them; keeps a
    full-page screenshot in out/test-artifacts/."""
    assert CHROMIUM is not None
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="c2m-chromium-") as profile:
        flags = [CHROMIUM, *_FLAGS, f"--user-data-dir={profile}"]
        dom = subprocess.run([*flags, "--dump-dom", page.resolve().as_uri()], capture_output=True,
                             text=True, timeout=120, check=True).stdout
        subprocess.run([*flags, "--window-size=1200,3000", f"--screenshot={ARTIFACTS / screenshot_name}",
                        page.resolve().as_uri()], capture_output=True, timeout=120, check=True)
    match = re.search(r'<body[^>]*data-images="(\d+)/(\d+)"', dom)
    assert match, "the report's load check did not run"
    return int(match.group(1)), int(match.group(2))
