"""scale: real size from a printed marker seen in the posed frames (metres per capture unit)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from capture2mesh.engine import Stage, StageContext, setting


@dataclass(frozen=True)
class ScaleParams:
    marker_size_m: float = setting(0.0, "The printed marker's black square side in metres (0: no marker; the export "
                                        "falls back to export.height_m or its default size).", minimum=0, maximum=10)


class ScaleStage(Stage):
    name = "scale"
    version = "2"  # 2: corners found in linear light
    summary = "Find a printed ArUco/AprilTag marker in ≥ 3 posed frames, triangulate it: metres per unit."
    Params = ScaleParams
    inputs = ("normalize",)
    outputs = ("scale.json",)
    key_figures = ("source", "metres_per_unit")

    def run(self, ctx: StageContext, params: ScaleParams) -> dict[str, Any]:
        from capture2mesh.cameras import projections
        from capture2mesh.capture.marker import (
            MIN_VIEWS,
            SQUARE_TOLERANCE,
            detect,
            fit,
        )

        transforms = json.loads(ctx.input("normalize", "transforms.json").read_text())
        names = [frame["file_path"] for frame in transforms["frames"]]
        sightings = detect([ctx.input("normalize", name) for name in names])
        cameras = projections(transforms)
        fits = [f for f in (fit(s, cameras) for s in sightings) if f is not None]
        good = [f for f in fits if f.square_error <= SQUARE_TOLERANCE]
        record: dict[str, Any] = {"source": "none", "metres_per_unit": None,
                                  "markers": [f.figures(names) for f in fits],
                                  "seen": {f"{s.pattern} {s.marker_id}": len(s.corners) for s in sightings}}
        if good and params.marker_size_m > 0:
            best = min(good, key=lambda f: f.residual_px)
            record.update(source="marker", metres_per_unit=params.marker_size_m / best.side_unit,
                          marker=best.figures(names), marker_size_m=params.marker_size_m)
        elif good:
            ctx.warn(f"A {good[0].pattern} marker (id {good[0].marker_id}) is in {len(good[0].frames)} frames, but "
                     "its size is not given: pass --marker-size (its printed black square's side in metres).")
        elif params.marker_size_m > 0:
            reason = (f"{len(fits)} seen but not square within {SQUARE_TOLERANCE:.0%}" if fits else
                      f"none seen in {MIN_VIEWS} or more posed frames")
            ctx.warn(f"No usable marker ({reason}): the size falls back to export.height_m or the default. Place the "
                     "marker flat, uncovered, filling at least 1/20 of the frame in several views.")
        ctx.output("scale.json").write_text(json.dumps(record, indent=2))
        return {"source": record["source"], "metres_per_unit": record["metres_per_unit"],
                "markers_seen": len(sightings), "marker": record.get("marker")}
