"""Render the shared benchmark objects (duck, bunny) with the example's camera path.

    .venv/bin/python examples/render_shared_objects.py OUT_DIR

Each object gets OUT_DIR/<name>/ with the same layout as `capture2mesh example` (video, images,
masks, transforms.json, object.ply): exact ground truth for benchmarks.
"""

from __future__ import annotations

import sys
from pathlib import Path

from capture2mesh.synthetic.render import ExampleSpec, render_example

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "meshes"
OBJECTS = {"duck": SHARED / "duck" / "duck.obj", "bunny": SHARED / "bunny" / "StanfordBunny.ply"}


def main(out: Path) -> None:
    for name, mesh in OBJECTS.items():
        if not mesh.exists():
            print(f"skipping {name}: {mesh} is absent")
            continue
        render_example(out / name, ExampleSpec(mesh=str(mesh)))
        print(f"wrote {out / name}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(Path(sys.argv[1]))
