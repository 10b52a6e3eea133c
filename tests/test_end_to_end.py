"""What `make run` does, at full example size: render the example, run the pipeline on it."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from capture2mesh.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_default_example_through_the_pipeline(tmp_path):
    example = tmp_path / "example"
    assert runner.invoke(app, ["example", str(example)]).exit_code == 0
    assert len(json.loads((example / "transforms.json").read_text())["frames"]) == 60
    work = tmp_path / "work"
    first = runner.invoke(app, ["run", str(example / "video.mp4"), "--work", str(work)])
    assert first.exit_code == 0, first.output
    status = json.loads(runner.invoke(app, ["status", "--work", str(work), "--json"]).output)
    frames = status["stages"][0]
    assert frames["state"] == "SUCCESS" and frames["figures"]["kept"] >= 55
    second = runner.invoke(app, ["run", str(example / "video.mp4"), "--work", str(work)])
    assert second.exit_code == 0 and "cached" in second.output
