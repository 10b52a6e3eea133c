"""export: the baked mesh for Blender and headsets — GLB and USDZ (+Y up, normals, albedo texture
or vertex colours), PLY and OBJ with vertex colours."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capture2mesh.engine import Stage, StageContext, setting
from capture2mesh.engine.report import Section, image, table
from capture2mesh.errors import StageFailed


@dataclass(frozen=True)
class ExportParams:
    known_height_m: float = setting(0.0, "The object's real height in metres (0: use normalize.known_length, else unit = capture radius).",
                                    minimum=0, maximum=1000)


class ExportStage(Stage):
    name = "export"
    version = "2"
    summary = "Write GLB, USDZ, PLY and OBJ: +Y up, standing on y = 0, metres when the size is known."
    Params = ExportParams
    inputs = ("bake", "normalize")
    outputs = ("model.glb", "model.usdz", "model.ply", "model.obj")
    key_figures = ("faces", "unit", "textured")

    def run(self, ctx: StageContext, params: ExportParams) -> dict[str, Any]:
        from capture2mesh.mesh.export import load_baked, to_export_frame, vertex_coloured, write
        from capture2mesh.mesh.usdz import validation_errors, write_usdz

        mesh, colours = load_baked(ctx.input("bake", "mesh.npz"), ctx.input("bake", "texture/albedo.png"))
        normalization = json.loads(ctx.input("normalize", "normalization.json").read_text())
        height_m = params.known_height_m or normalization.get("known_length_m") or 0.0
        height_unit = float(mesh.extents[2])  # z is up in the unit sphere
        metres_per_unit = height_m / height_unit if height_m and height_unit > 0 else None
        exported = to_export_frame(mesh, metres_per_unit)
        write(exported, ctx.output("model.glb"))
        write_usdz(exported, ctx.output("model.usdz"), metres_per_unit)
        errors = validation_errors(ctx.output("model.usdz"))
        if errors:
            raise StageFailed(f"The USDZ does not validate: {'; '.join(errors)}.", "This is a bug; please report it.")
        plain = vertex_coloured(exported, colours)
        for name in ("model.ply", "model.obj"):
            write(plain, ctx.output(name))
        return {"faces": int(len(exported.faces)), "unit": "metres" if metres_per_unit else "capture radius",
                "textured": exported.visual.kind == "texture", "usdz_validation_errors": 0,
                "extents": [round(float(v), 4) for v in exported.extents]}

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        import trimesh

        from capture2mesh.mesh.preview import png, render_views

        mesh = trimesh.load(folder / "model.ply", process=False)
        components = len(trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(mesh.faces))))
        pictures = "".join(image(png(normal), alt="normals", caption="normals") +
                           image(png(colour), alt="colour", caption="colour") for normal, colour in render_views(mesh))
        unit = "m" if figures.get("unit") == "metres" else "capture radii"
        rows = [("faces", len(mesh.faces)), ("vertices", len(mesh.vertices)), ("components", components),
                ("watertight", mesh.is_watertight), ("textured", figures.get("textured")),
                ("size (x, y up, z)", " × ".join(f"{v:.3f}" for v in mesh.extents) + f" {unit}")]
        return [Section("Result", f'<div class="grid">{pictures}</div>' + table(rows, ("mesh", "value")))]
