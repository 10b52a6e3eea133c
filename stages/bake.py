"""bake: a UV atlas (xatlas) and an albedo texture from the colour network at the surface; falls
back to vertex colours, with a warning, when the atlas cannot be made."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from capture2mesh.engine import Stage, StageContext, runtime, setting


@dataclass(frozen=True)
class BakeParams:
    texture_size: int = setting(1024, "Albedo texture side in texels (1024, 2048 or 4096).", minimum=64, maximum=8192)
    colour_source: Literal["network", "vertex"] = setting(
        "network", "network: the colour network at each texel's surface point, seen head-on; "
                   "vertex: the mesh's vertex colours, interpolated.")
    max_atlas_faces: int = setting(50000,
                                   "Larger meshes are decimated to this before the atlas (xatlas crashed at 81k here).",
                                   minimum=1000, maximum=1_000_000)
    atlas_timeout_s: float = runtime(300.0,
                                     "The atlas process is stopped after this long, and vertex colours are used.",
                                     minimum=1, maximum=86400)
    fill_unseen: bool = setting(True, "Colour surface no camera saw (an underside, inside a handle) as a smooth blend "
                                      "of the seen surface round it instead of the colour network's guess.")
    device: Literal["auto", "cpu", "cuda"] = runtime("auto", "auto: CUDA when available, else the CPU.")


class BakeStage(Stage):
    name = "bake"
    version = "4"  # 2: bake.json holds no timings (they are in the manifest); 3: unseen surface filled; 4: harmonically
    summary = "UV atlas and albedo texture from the colour network (vertex colours if the atlas fails)."
    Params = BakeParams
    inputs = ("cleanup", "train", "normalize")
    outputs = ("mesh.npz", "texture/", "bake.json")
    key_figures = ("textured", "faces", "texture_size")

    def run(self, ctx: StageContext, params: BakeParams) -> dict[str, Any]:
        import trimesh
        from PIL import Image

        from capture2mesh.mesh.bake import (
            AtlasFailed,
            bake_texture,
            seen_colours_only,
            uv_atlas,
            vertex_colour_function,
        )
        from capture2mesh.mesh.cleanup import repair_and_decimate
        from capture2mesh.mesh.visibility import FACING, TRUSTED_FACING, fill_unseen, view_cosines

        mesh = trimesh.load(ctx.input("cleanup", "mesh.ply"), process=False)
        figures: dict[str, Any] = {"faces_in": int(len(mesh.faces))}
        if len(mesh.faces) > params.max_atlas_faces:
            ctx.warn(f"decimating {len(mesh.faces)} → {params.max_atlas_faces} faces for the UV atlas")
            mesh = repair_and_decimate(mesh, params.max_atlas_faces)
        transforms = json.loads(ctx.input("normalize", "transforms.json").read_text())
        cosines = view_cosines(mesh, transforms) if params.fill_unseen else np.ones(len(mesh.vertices))
        seen = cosines > FACING
        colours = fill_unseen(mesh.vertices, mesh.faces, np.asarray(mesh.visual.vertex_colors)[:, :3], seen,
                              trusted=cosines > TRUSTED_FACING)
        figures.update(unseen_vertex_percent=round(100 * float(1 - seen.mean()), 2))
        ctx.output_dir("texture")
        started = time.perf_counter()
        try:
            atlas = uv_atlas(mesh.vertices, mesh.faces, timeout_s=params.atlas_timeout_s)
        except AtlasFailed as failure:
            ctx.warn(f"no texture: the UV atlas failed ({failure}); the export uses vertex colours")
            np.savez(ctx.output("mesh.npz"), vertices=mesh.vertices, faces=mesh.faces, colours=colours,
                     uvs=np.zeros((0, 2)))
            result = dict(figures, textured=False, reason=str(failure), faces=int(len(mesh.faces)))
            ctx.output("bake.json").write_text(json.dumps(result, indent=2))
            return result
        atlas_s = time.perf_counter() - started
        colour = (self._network_colours(ctx, params) if params.colour_source == "network"
                  else vertex_colour_function(atlas, colours))
        texel_figures: dict[str, Any] = {}
        with ctx.progress("baking the albedo texture", None):
            image, coverage = bake_texture(atlas, params.texture_size,
                                           seen_colours_only(colour, atlas, seen, colours, texel_figures))
        Image.fromarray(image).save(ctx.output("texture/albedo.png"))
        np.savez(ctx.output("mesh.npz"), vertices=atlas.vertices, faces=atlas.faces,
                 colours=colours[atlas.source_vertex], uvs=atlas.uvs)
        result = dict(figures, textured=True, faces=int(len(atlas.faces)), texture_size=params.texture_size,
                      colour_source=params.colour_source, texel_coverage=round(coverage, 4), **texel_figures,
                      seam_vertices=int(len(atlas.vertices) - len(mesh.vertices)))
        ctx.output("bake.json").write_text(json.dumps(result, indent=2))  # no timings: equal work, equal bytes
        return dict(result, atlas_s=round(atlas_s, 2), bake_s=round(time.perf_counter() - started - atlas_s, 2))

    @staticmethod
    def _network_colours(ctx: StageContext, params: BakeParams):
        from capture2mesh.neural.device import resolve_device
        from capture2mesh.neural.query import load_fields, vertex_colours

        device = resolve_device(params.device)
        fields = load_fields(ctx.input("train", "model.pt"), ctx.input("train", "train_config.json"), device)
        return lambda points, faces, weights: vertex_colours(fields, points, device)
