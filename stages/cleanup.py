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
    ground: Literal["auto", "none"] = setting(
        "auto", "auto: cut the ground found from the sparse points, else the mesh's largest plane below the "
                "object; none: cut no ground (an object on a wall, hung or held up).")
    ground_band: float = setting(0.02, "Faces within this height of the ground plane are the ground.",
                                 minimum=0, maximum=0.5)
    smooth_steps: int = setting(0, "Taubin smoothing iterations (0 = none).", minimum=0, maximum=100)
    close_bottom: bool = setting(True, "Close the object's foot, left open where the ground was cut away, with a "
                                       "flat cap on the floor (a watertight bottom).")
    floor_unseen_bottom: bool = setting(True, "Set the object's bottom onto the floor where neither it nor the "
                                              "floor under it is in any view (an unseen bottom comes out carved "
                                              "off the floor); false keeps it as trained.")


SUPPORT_DISTANCE = 0.02
"""A sparse point within this distance (unit radii) of a mesh counts as explained by it; points as
close to the ground plane are its own noise and left out, whatever band the cleanup cuts."""
LOW_SUPPORT_PERCENT, MIN_SUPPORT_POINTS = 95.0, 50
"""Below this share of the raw mesh's sparse points kept (of at least this many), the stage warns:
the bench's exports keep 96.9–100 %; the watch photos' clock, cut at a false ground, kept 92.9 %."""


class CleanupStage(Stage):
    name = "cleanup"
    version = "17"  # 17: small holes closed after decimation too
    summary = "Remove ground, floaters and background shell; repair; decimate to the detail budget."
    Params = CleanupParams
    inputs = ("extract", "normalize", "frames")
    outputs = ("mesh.ply",)
    key_figures = ("faces", "components_kept", "faces_removed", "noise_percent", "sparse_support_kept_percent")

    def run(self, ctx: StageContext, params: CleanupParams) -> dict[str, Any]:
        import trimesh

        from capture2mesh.mesh.cleanup import DETAIL_BUDGETS, SMALL_HOLE_EDGES, open_edges, repair_and_decimate

        raw = trimesh.load(ctx.input("extract", "raw.ply"), process=False)
        isolated, stats, ground = self._isolate(ctx, raw, params)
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
        support = self._sparse_support(ctx, raw, mesh)
        if support.get("sparse_points_on_raw_mesh", 0) >= MIN_SUPPORT_POINTS \
                and support["sparse_support_kept_percent"] < LOW_SUPPORT_PERCENT:
            ctx.warn(f"the kept mesh is near only {support['sparse_support_kept_percent']} % of the sparse points "
                     "near the raw one: part of the object may have been cut away (a ground found inside it, or a "
                     "part taken for a floater); try --set cleanup.ground=none or a larger cleanup.centre_radius")
        return {**noise, **ground, **support, "faces": int(len(mesh.faces)), "budget": budget,
                "raw_faces": int(len(raw.faces)),
                "components": stats.components, "components_kept": stats.kept_components,
                "ground_faces_removed": stats.ground_faces_removed, "faces_removed": stats.faces_removed,
                "cut_at_shell": stats.cut_at_shell, "bottom_loops_closed": stats.contact_loops,
                "unseen_bottom_vertices_lowered": stats.hidden_vertices_lowered,
                "open_edges": still_open}

    @staticmethod
    def _isolate(ctx: StageContext, raw, params: CleanupParams):
        """The ground from the sparse points (normalize) or, for captures with given poses and no
        sparse points, the largest plane of the mesh below the centre with the cameras above it;
        none with `ground=none`."""
        import numpy as np

        from capture2mesh.mesh.cleanup import find_ground_plane, isolate_object, isolate_on_plane

        transforms = json.loads(ctx.input("normalize", "transforms.json").read_text())
        cameras = np.array([np.asarray(frame["transform_matrix"])[:3, 3] for frame in transforms["frames"]])
        options = {"centre_radius": params.centre_radius, "ground_band": params.ground_band,
                   "close_bottom": params.close_bottom,
                   "camera_centres": cameras if params.floor_unseen_bottom else None}
        if params.ground == "none":
            return (*isolate_object(raw, None, **options), {"ground": "none (cleanup.ground=none)"})
        normalization = json.loads(ctx.input("normalize", "normalization.json").read_text())
        if normalization.get("ground_height_unit") is not None:
            return (*isolate_object(raw, normalization["ground_height_unit"], **options), {"ground": "sparse points"})
        plane = find_ground_plane(raw, cameras)
        if plane is None:
            ctx.warn("no ground found (no support plane in the sparse points, no large plane below the object "
                     "in the mesh): only floaters and the background shell are removed")
            return (*isolate_object(raw, None, **options), {"ground": "none"})
        tilt = float(np.degrees(np.arccos(np.clip(plane.normal[2], -1, 1))))
        ctx.log.info("ground plane from the mesh: normal %s, height %.3f, %.1f %% of the area",
                     np.round(plane.normal, 3).tolist(), plane.height, 100 * plane.area_fraction)
        return (*isolate_on_plane(raw, plane, **options),
                {"ground": "mesh plane", "ground_area_percent": round(100 * plane.area_fraction, 1),
                 "ground_tilt_deg": round(tilt, 1)})

    @staticmethod
    def _sparse_support(ctx: StageContext, raw, mesh) -> dict[str, Any]:
        """Of the sparse points the raw mesh explains (inside the unit sphere, off the ground plane),
        the share the kept mesh still explains: a mask-free check that no part of the object was
        cut away. Points under the ground count, so a ground found too high shows here."""
        import numpy as np

        from capture2mesh.evaluation.metrics import near_surface

        points = np.load(ctx.input("normalize", "points_unit.npz"))["xyz"]
        points = points[np.linalg.norm(points, axis=1) < 1.0]
        ground = json.loads(ctx.input("normalize", "normalization.json").read_text()).get("ground_height_unit")
        if ground is not None:
            points = points[np.abs(points[:, 2] - ground) > SUPPORT_DISTANCE]
        on_raw = points[near_surface(raw, points, SUPPORT_DISTANCE)]
        if len(on_raw) == 0:
            return {}
        kept = near_surface(mesh, on_raw, SUPPORT_DISTANCE)
        return {"sparse_support_kept_percent": round(100.0 * float(kept.mean()), 1),
                "sparse_points_on_raw_mesh": int(len(on_raw))}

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
