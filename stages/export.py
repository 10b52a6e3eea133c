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
    height_m: float = setting(0.0, "The object's measured height in metres (0: not measured).", minimum=0,
                              maximum=1000)
    width_m: float = setting(0.0, "The long side of its footprint in metres (0: not measured).", minimum=0,
                             maximum=1000)
    depth_m: float = setting(0.0, "The short side of its footprint in metres (0: not measured).", minimum=0,
                             maximum=1000)
    default_size_m: float = setting(0.3, "Longest side in metres when neither a marker nor a measurement gives the "
                                         "size: a table-top object's.", minimum=0.001, maximum=1000)


class ExportStage(Stage):
    name = "export"
    version = "3"  # 3: always metres (marker, measured or default size); GLB buffer-view targets, OBJ normals
    summary = "Write GLB, USDZ, PLY and OBJ: +Y up, standing on y = 0, in metres (marker, measured or default size)."
    Params = ExportParams
    inputs = ("bake", "scale")
    outputs = ("model.glb", "model.usdz", "model.ply", "model.obj")
    key_figures = ("faces", "size_from", "textured")

    def run(self, ctx: StageContext, params: ExportParams) -> dict[str, Any]:
        from capture2mesh.mesh.export import (
            load_baked,
            to_export_frame,
            vertex_coloured,
            write,
        )
        from capture2mesh.mesh.size import real_size
        from capture2mesh.mesh.usdz import validation_errors, write_usdz

        mesh, colours = load_baked(ctx.input("bake", "mesh.npz"), ctx.input("bake", "texture/albedo.png"))
        marker = json.loads(ctx.input("scale", "scale.json").read_text()).get("metres_per_unit")
        size = real_size(mesh.vertices, marker, {"height": params.height_m, "width": params.width_m,
                                                 "depth": params.depth_m}, params.default_size_m)
        if size.note:
            ctx.warn(size.note[0].upper() + size.note[1:] + ".")
        metres_per_unit = size.metres_per_unit
        exported = to_export_frame(mesh, metres_per_unit)
        write(exported, ctx.output("model.glb"))
        write_usdz(exported, ctx.output("model.usdz"))  # in metres
        errors = validation_errors(ctx.output("model.usdz"))
        if errors:
            raise StageFailed(f"The USDZ does not validate: {'; '.join(errors)}.", "This is a bug; please report it.")
        plain = vertex_coloured(exported, colours)
        for name in ("model.ply", "model.obj"):
            write(plain, ctx.output(name))
        return {"faces": int(len(exported.faces)), "unit": "metres", "size_from": size.source,
                "size_known": size.known, "size_note": size.note, "metres_per_unit": round(metres_per_unit, 6),
                "textured": exported.visual.kind == "texture", "usdz_validation_errors": 0,
                "extents": [round(float(v), 4) for v in exported.extents]}

    def report(self, folder: Path, figures: dict[str, Any]) -> list[Section]:
        import trimesh

        from capture2mesh.mesh.preview import png, render_views

        mesh = trimesh.load(folder / "model.ply", process=False)  # the geometry, merged across atlas seams
        textured = trimesh.load(folder / "model.glb", force="mesh", process=False)
        components = len(trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(mesh.faces))))
        azimuths = (30, 120, 210, 300)
        pictures = "".join(image(png(normal), alt="normals", caption=f"normals, {azimuth}°") +
                           image(png(colour), alt="colour", caption=f"as exported, {azimuth}°")
                           for azimuth, (normal, colour) in zip(azimuths, render_views(textured, 320, azimuths)))
        unit = "m" if figures.get("unit") == "metres" else "capture radii"
        source = {"marker": "from the marker", "default": "a default: size unknown"}.get(
            figures.get("size_from"), f"from the measured {figures.get('size_from')}")
        rows = [("faces", len(mesh.faces)), ("vertices", len(mesh.vertices)), ("components", components),
                ("watertight", mesh.is_watertight), ("textured", figures.get("textured")),
                ("size (x, y up, z)", " × ".join(f"{v:.3f}" for v in mesh.extents) + f" {unit}, {source}")]
        rows += [(f"file ({name.split('.')[1].upper()})", str((folder / name).resolve())) for name in self.outputs]
        return [Section("Result", f'<div class="grid">{pictures}</div>' + table(rows, ("mesh", "value")))]
