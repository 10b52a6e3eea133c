from __future__ import annotations

import json

from typer.testing import CliRunner

from capture2mesh.cli import app

runner = CliRunner()
QUICK = ["--set", "train.steps=60", "--set", "train.rays_per_step=128", "--set", "train.image_max_side=120",
         "--set", "extract.resolution=48"]


def cleanup_figures(source, work, *sets: str) -> dict:
    extra = [arg for value in sets for arg in ("--set", value)]
    result = runner.invoke(app, ["run", str(source), "--work", str(work), "--until", "cleanup", *QUICK, *extra])
    assert result.exit_code == 0, result.output
    status = json.loads(runner.invoke(app, ["status", "--work", str(work), "--json"]).output)
    return next(row for row in status["stages"] if row["stage"] == "cleanup")["figures"]


def test_ground_none_cuts_no_ground(tiny_example, tmp_path):
    """For an object on a wall, hung or held up, where a ground found would cut it."""
    video = tiny_example / "video.mp4"  # posed by COLMAP: the ground comes from its sparse points
    automatic = cleanup_figures(video, tmp_path / "work")
    assert automatic["ground"] == "sparse points"
    kept_whole = cleanup_figures(video, tmp_path / "work", "cleanup.ground=none")
    assert kept_whole["ground"] == "none (cleanup.ground=none)"
    assert kept_whole["ground_faces_removed"] == 0 and kept_whole["bottom_loops_closed"] == 0
    # every candidate is scored in the manifest, and a support can be forced
    assert {c["support"] for c in automatic["isolation_candidates"]} >= {"sparse points", "none"}
    assert "sparse support" in automatic["isolation_choice"]
    forced = cleanup_figures(video, tmp_path / "work", "cleanup.ground=points")
    assert forced["ground"] == "sparse points (cleanup.ground=points)"
    assert {c["support"] for c in forced["isolation_candidates"]} == {"sparse points"}
