"""extract: the trained SDF's zero level set as a mesh with vertex colours (no post-processing)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from capture2mesh.engine import Stage, StageContext, runtime, setting
from capture2mesh.errors import StageFailed


@dataclass(frozen=True)
class ExtractParams:
    resolution: int = setting(256, "Marching-cubes resolution over [−1, 1]³ (512 for full).", minimum=16, maximum=2048)
    block: int = setting(8, "Fine cells per coarse cell of the sparse evaluation.", minimum=1, maximum=64)
    device: Literal["auto", "cpu", "cuda"] = runtime("auto", "auto: CUDA when available, else the CPU.")


class ExtractStage(Stage):
    name = "extract"
    version = "1"
    summary = "Marching cubes on the trained SDF (sparse), vertex colours from the colour field."
    Params = ExtractParams
    inputs = ("train",)
    outputs = ("raw.ply",)
    key_figures = ("faces", "seconds")

    def run(self, ctx: StageContext, params: ExtractParams) -> dict[str, Any]:
        import trimesh

        from capture2mesh.mesh.extract import extract_mesh
        from capture2mesh.neural.device import resolve_device
        from capture2mesh.neural.query import load_fields, sdf_function, vertex_colours

        device = resolve_device(params.device)
        fields = load_fields(ctx.input("train", "model.pt"), ctx.input("train", "train_config.json"), device)
        started = time.perf_counter()
        cells = params.resolution - params.resolution % params.block  # resolution − 1 divisible by block
        mesh, stats = extract_mesh(sdf_function(fields, device), resolution=cells + 1, block=params.block)
        extraction_s = time.perf_counter() - started
        if len(mesh.faces) == 0:
            raise StageFailed("The trained SDF has no zero level set inside the unit sphere: no surface.",
                              "Train longer (--set train.steps=…) or check the capture's normalization plot.")
        colours = vertex_colours(fields, np.asarray(mesh.vertices), device)
        coloured = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=colours, process=False)
        coloured.export(ctx.output("raw.ply"))
        return {"faces": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
                "resolution": stats.resolution, "evaluated_points": stats.evaluated_points,
                "dense_points": stats.dense_points, "seconds": round(time.perf_counter() - started, 2),
                "extraction_s": round(extraction_s, 2), "device": device.type}
