"""cleanup: keep the captured object (no masks), repair it, decimate it to a detail budget."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from capture2mesh.engine import Stage, StageContext, setting
from capture2mesh.errors import StageFailed


@dataclass(frozen=True)
class CleanupParams:
    detail: Literal["xr", "preview", "reduced", "medium", "full"] = setting(
        "preview", "Face budget: xr 10k, preview 25k, reduced 50k, medium 100k, full 250k.")
    centre_radius: float = setting(0.5, "A kept part must come this close to the centre of interest (unit radii).",
                                   minimum=0, maximum=2)
    ground: Literal["auto", "points", "mesh", "none"] = setting(
        "auto", "auto: cut the support (sparse points' ground, mesh plane or none) that keeps the most sparse "
                "points, most compactly; points, mesh: force that support; none: cut none.")
    ground_band: float = setting(0.02, "Faces within this height of the ground plane are the ground.",
                                 minimum=0, maximum=0.5)
    smooth_steps: int = setting(0, "Taubin smoothing iterations (0 = none).", minimum=0, maximum=100)
    close_bottom: bool = setting(True, "Close the object's foot, left open where the ground was cut away, with a "
                                       "flat cap on the floor (a watertight bottom).")
    floor_unseen_bottom: bool = setting(False, "Set the object's bottom onto the floor where neither it nor the "
                                               "floor under it is in any view; a round bottom gets a curtain down "
                                               "to the floor, so false keeps it as trained.")


FORCED = {"points": "sparse points", "mesh": "mesh plane"}
"""`cleanup.ground` values that force one support candidate."""
LOW_SUPPORT_PERCENT, MIN_SUPPORT_POINTS = 95.0, 50
"""Below this share of the raw mesh's sparse points kept (of at least this many), the stage warns:
a cut that keeps less has taken part of the object with its support (docs/decisions.md)."""


class CleanupStage(Stage):
    name = "cleanup"
    # 17: small holes closed after decimation too; 18: candidate supports, scored; 19, 20: their order;
    # 23: a cut keeping 95 % of the support beats an uncut sheet of it
    version = "23"
    summary = "Remove ground, floaters and background shell; repair; decimate to the detail budget."
    Params = CleanupParams
    inputs = ("extract", "normalize", "frames")
    outputs = ("mesh.ply",)
    key_figures = ("faces", "components_kept", "faces_removed", "noise_percent", "sparse_support_kept_percent")

    def run(self, ctx: StageContext, params: CleanupParams) -> dict[str, Any]:
        import trimesh

        from capture2mesh.mesh.cleanup import DETAIL_BUDGETS, SMALL_HOLE_EDGES, open_edges, repair_and_decimate

        raw = trimesh.load(ctx.input("extract", "raw.ply"), process=False)
        isolated, stats, ground, support_points = self._isolate(ctx, raw, params)
        if len(isolated.faces) == 0:
            raise StageFailed("Nothing of the mesh is near the centre of the capture: no object to keep.",
                              "Check the normalization plot (cameras.png), or raise cleanup.centre_radius.")
        if stats.cut_at_shell:
            ctx.warn("the object is joined to the background shell; it was cut at the shell, so it may keep "
                     "some background (a ground found from sparse points avoids this)")
        budget = DETAIL_BUDGETS[params.detail]
        mesh = repair_and_decimate(isolated, budget, params.smooth_steps, fill_vertices=stats.contact_vertices)
        if len(mesh.faces) > 1.05 * budget:
            ctx.warn(f"decimation stopped at {len(mesh.faces)} faces, above the {params.detail} budget of {budget}")
        mesh.export(ctx.output("mesh.ply"))
        still_open = open_edges(mesh)
        if still_open:
            ctx.warn(f"the mesh keeps {still_open} open edges (holes over {SMALL_HOLE_EDGES} edges are not closed): "
                     "it is not watertight, which 3D printing and some viewers need")
        noise = self._noise(ctx, raw, mesh)
        support = self._sparse_support(mesh, support_points)
        if support.get("sparse_points_on_raw_mesh", 0) >= MIN_SUPPORT_POINTS \
                and support["sparse_support_kept_percent"] < LOW_SUPPORT_PERCENT:
            ctx.warn(f"the kept mesh is near only {support['sparse_support_kept_percent']} % of the sparse points "
                     "near the raw one: part of the object may have been cut away (with a support, or taken for a "
                     "floater; the manifest's isolation_candidates score each cut); try a larger "
                     "cleanup.centre_radius or --set cleanup.ground=none")
        return {**noise, **ground, **support, "faces": int(len(mesh.faces)), "budget": budget,
                "raw_faces": int(len(raw.faces)),
                "components": stats.components, "components_kept": stats.kept_components,
                "ground_faces_removed": stats.ground_faces_removed, "faces_removed": stats.faces_removed,
                "cut_at_shell": stats.cut_at_shell, "bottom_loops_closed": stats.contact_loops,
                "unseen_bottom_vertices_lowered": stats.hidden_vertices_lowered,
                "open_edges": still_open}

    @staticmethod
    def _isolate(ctx: StageContext, raw, params: CleanupParams):
        """Cut each candidate support (`mesh/supports.py`), score the cuts by the sparse points they
        keep and their compactness, keep the best; `ground` other than auto forces one."""
        import numpy as np

        from capture2mesh.mesh.supports import Support, candidate_supports, choose, isolate, support_points

        transforms = json.loads(ctx.input("normalize", "transforms.json").read_text())
        cameras = np.array([np.asarray(frame["transform_matrix"])[:3, 3] for frame in transforms["frames"]])
        options = {"centre_radius": params.centre_radius, "ground_band": params.ground_band,
                   "close_bottom": params.close_bottom,
                   "camera_centres": cameras if params.floor_unseen_bottom else None}
        sparse_ground = json.loads(ctx.input("normalize", "normalization.json").read_text()).get("ground_height_unit")
        supports = candidate_supports(raw, cameras, sparse_ground) if params.ground != "none" \
            else [Support("none", None)]
        if params.ground in FORCED:
            supports = [support for support in supports if support.name == FORCED[params.ground]]
            if not supports:
                raise StageFailed(f"cleanup.ground={params.ground}: this capture has no {FORCED[params.ground]} "
                                  "support.", "Use cleanup.ground=auto (the tool chooses) or another support.")
        points = support_points(raw, np.load(ctx.input("normalize", "points_unit.npz"))["xyz"], supports)
        isolations = [isolate(raw, support, points, **options) for support in supports]
        chosen, reason = choose(isolations)
        for isolation in isolations:
            ctx.log.info("support candidate %s", isolation.figures())
        ctx.log.info("kept the cut at %s: %s", chosen.support.name, reason)
        if params.ground == "auto" and len(supports) == 1:
            ctx.warn("no support found (no ground in the sparse points, no large plane of the mesh with the "
                     "cameras on one side): only floaters and the background shell are removed")
        figures = {"ground": chosen.support.name if params.ground == "auto"
                   else f"{chosen.support.name} (cleanup.ground={params.ground})",
                   "isolation_candidates": [isolation.figures() for isolation in isolations],
                   "isolation_choice": reason}
        if chosen.support.plane is not None:
            plane = chosen.support.figures()
            figures["ground_tilt_deg"], figures["ground_cut"] = plane["tilt_from_up_deg"], plane["cut"]
            if "area_percent" in plane:
                figures["ground_area_percent"] = plane["area_percent"]
        return chosen.mesh, chosen.stats, figures, points

    @staticmethod
    def _sparse_support(mesh, points) -> dict[str, Any]:
        """Of the sparse points the raw mesh explains (inside the unit sphere, off every candidate
        support plane), the share the kept mesh still explains: a mask-free check that no part of
        the object was cut away."""
        from capture2mesh.mesh.supports import kept_percent

        if len(points) == 0:
            return {}
        return {"sparse_support_kept_percent": kept_percent(mesh, points), "sparse_points_on_raw_mesh": len(points)}

    @staticmethod
    def _noise(ctx: StageContext, raw, mesh) -> dict[str, Any]:
        """Noise% of the raw and the cleaned mesh, for captures that ship masks (never used to clean)."""
        import cv2

        from capture2mesh.evaluation.metrics import cull_by_visual_hull, projections_of

        transforms = json.loads(ctx.input("normalize", "transforms.json").read_text())
        projections, masks = [], []
        for frame, projection in zip(transforms["frames"], projections_of(transforms)):
            path = ctx.input("frames", "masks") / f"{Path(frame['file_path']).stem}.png"
            if path.is_file():
                projections.append(projection)
                masks.append(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 127)
        if not masks:
            return {}
        return {"noise_percent_raw": round(cull_by_visual_hull(raw, projections, masks).noise_percent, 2),
                "noise_percent": round(cull_by_visual_hull(mesh, projections, masks).noise_percent, 2),
                "masked_views": len(masks)}
