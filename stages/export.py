"""export: the cleaned mesh for Blender and headsets — GLB (+Y up, normals, colours), PLY, OBJ."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from capture2mesh.engine import Stage, StageContext, setting


@dataclass(frozen=True)
class ExportParams:
    known_height_m: float = setting(0.0, "The object's real height in metres (0: use normalize.known_length, else unit = capture radius).")


class ExportStage(Stage):
    name = "export"
    version = "1"
    summary = "Write GLB, PLY and OBJ: +Y up, standing on y = 0, metres when the size is known."
    Params = ExportParams
    inputs = ("cleanup", "normalize")
    outputs = ("model.glb", "model.ply", "model.obj")
    key_figures = ("faces", "unit")

    def run(self, ctx: StageContext, params: ExportParams) -> dict[str, Any]:
        import trimesh

        from capture2mesh.mesh.export import to_export_frame, write

        mesh = trimesh.load(ctx.input("cleanup", "mesh.ply"), process=False)
        normalization = json.loads(ctx.input("normalize", "normalization.json").read_text())
        height_m = params.known_height_m or normalization.get("known_length_m") or 0.0
        height_unit = float(mesh.extents[2])  # z is up in the unit sphere
        metres_per_unit = height_m / height_unit if height_m and height_unit > 0 else None
        exported = to_export_frame(mesh, metres_per_unit)
        for name in self.outputs:
            write(exported, ctx.output(name))
        return {"faces": int(len(exported.faces)), "unit": "metres" if metres_per_unit else "capture radius",
                "extents": [round(float(v), 4) for v in exported.extents]}
