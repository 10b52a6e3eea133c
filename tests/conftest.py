from __future__ import annotations

import os
from pathlib import Path

import pytest

import capture2mesh  # noqa: F401  (sets MKL_CBWR before a test module loads torch)

SHARED = Path(os.environ.get("CAPTURE2MESH_SHARED") or Path(__file__).resolve().parents[1].parent / "shared")
"""The shared data folder: `../shared` beside the checkout, or $CAPTURE2MESH_SHARED."""


@pytest.fixture(scope="session")
def tiny_example(tmp_path_factory) -> Path:
    """A small rendering of the bundled example capture (24 frames, 160×120)."""
    from capture2mesh.synthetic.render import ExampleSpec, render_example

    out = tmp_path_factory.mktemp("example")
    render_example(out, ExampleSpec(frames=24, width=160, height=120, supersample=1))
    return out


def requires_shared(relative: str) -> Path:
    path = SHARED / relative
    if not path.exists():
        pytest.skip(f"needs {path} (the shared data folder is absent; set CAPTURE2MESH_SHARED to where it lies)")
    return path
