from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from capture2mesh import __version__
from capture2mesh.cli import app

runner = CliRunner()
SMALL = ["--set", "frames.target_frames=6", "--set", "frames.min_frames=3", "--until", "frames"]


@pytest.mark.parametrize("command, words", [
    ([], ["run", "stage", "status", "pipelines", "example", "Exit codes"]),
    (["run"], ["--out", "--work", "--preset", "--set", "--until", "--from", "--force"]),
    (["stage"], ["--work", "--set"]),
    (["status"], ["--work", "--json"]),
    (["example"], ["--frames", "--seed", "--mesh", "--mesh-up"]),
    (["batch"], ["--out", "--jobs", "--executor", "--address", "--formats"]),
    (["psnr"], ["--work", "--masks", "--max-side"]),
])
def test_help_texts(command, words):
    result = runner.invoke(app, command + ["--help"])
    assert result.exit_code == 0
    for word in words:
        assert word in result.output


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_console_script_is_installed():
    completed = subprocess.run([sys.executable, "-m", "capture2mesh.cli", "--version"],
                               capture_output=True, text=True)
    assert completed.returncode == 0 and __version__ in completed.stdout


@pytest.mark.parametrize("args, message", [
    (["run", "missing.mp4"], "does not exist"),
    (["run", "{video}", "--preset", "nope"], "Unknown preset 'nope'"),
    (["run", "{video}", "--set", "frames.bogus=1"], "Unknown parameter 'frames.bogus'"),
    (["run", "{video}", "--set", "frames.target_frames=many"], "must be of type int"),
    (["run", "{video}", "--set", "nonsense"], "STAGE.PARAM=VALUE"),
    (["run", "{video}", "--out", "x.fbx"], "cannot write '.fbx'"),
    (["status", "--work", "{tmp}/nowhere"], "not a capture2mesh work directory"),
    (["stage", "frames", "--work", "{tmp}/nowhere"], "not a capture2mesh work directory"),
    (["example", "{tmp}/capture", "--mesh", "{video}", "--mesh-up", "x"], "Use --mesh-up y or --mesh-up z"),
    (["example", "{tmp}/capture", "--marker-size", "0.3", "--marker-pattern", "qr"], "Unknown marker pattern 'qr'"),
    (["run", "{video}", "--height", "-0.2"], "Input should be greater than or equal to 0"),
    (["run", "{video}", "--minutes", "0.1"], "Input should be greater than or equal to 0.5"),
    (["batch", "{tmp}", "--out", "{tmp}/o", "--minutes", "0"], "Input should be greater than or equal to 0.5"),
    (["marker", "{tmp}/sheet.pdf", "--size", "0.3"], "Input should be less than or equal to 0.18"),
    (["marker", "{tmp}/sheet.png"], "is not a .pdf file"),
    (["marker", "{tmp}/sheet.pdf", "--pattern", "aruco4x4", "--id", "50"], "has ids 0 to 49, not 50"),
])
def test_bad_usage_exits_2_with_a_clear_message(tiny_example, tmp_path, args, message):
    args = [a.format(video=tiny_example / "video.mp4", tmp=tmp_path) for a in args]
    result = runner.invoke(app, args + ["--work", str(tmp_path / "w")] if args[0] == "run" else args)
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split())
    assert "Traceback" not in result.output


def test_marker_writes_a_sheet_and_says_the_flag_to_run_with(tmp_path):
    result = runner.invoke(app, ["marker", str(tmp_path / "sheet.pdf"), "--size", "0.12", "--pattern", "aruco6x6"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "sheet.pdf").read_bytes().startswith(b"%PDF") and "--marker-size 0.12" in result.output
    assert not list(tmp_path.glob(".*partial"))


def test_run_status_json_and_stage_rerun(tiny_example, tmp_path):
    work = tmp_path / "w"
    result = runner.invoke(app, ["run", str(tiny_example / "video.mp4"), "--work", str(work), *SMALL])
    assert result.exit_code == 0, result.output
    status = runner.invoke(app, ["status", "--work", str(work), "--json"])
    data = json.loads(status.output)
    assert set(data) == {"workdir", "preset", "source", "stages", "report"}
    assert data["report"] and Path(data["report"]).is_file()  # written even by a run that stops early
    assert [row["stage"] for row in data["stages"]] == [
        "frames", "poses", "normalize", "scale", "train", "extract", "cleanup", "bake", "export"]
    assert {row["state"] for row in data["stages"][1:]} == {"NOT_RUN"}
    row = data["stages"][0]
    assert {"stage", "version", "key", "state", "duration_s", "folder", "figures"} <= set(row)
    assert row["stage"] == "frames" and row["state"] == "SUCCESS" and len(row["key"]) == 64
    assert row["figures"]["kept"] == 6
    first_key = row["key"]

    missing = runner.invoke(app, ["stage", "normalize", "--work", str(work)])
    assert missing.exit_code == 2 and "needs the artifacts of 'poses'" in " ".join(missing.output.split())
    rerun = runner.invoke(app, ["stage", "frames", "--work", str(work), "--set", "frames.target_frames=5"])
    assert rerun.exit_code == 0, rerun.output
    after = json.loads(runner.invoke(app, ["status", "--work", str(work), "--json"]).output)
    assert after["stages"][0]["key"] != first_key and after["stages"][0]["figures"]["kept"] == 5


def test_pipelines_lists_presets_with_parameters():
    result = runner.invoke(app, ["pipelines", "--json"])
    assert result.exit_code == 0
    data = json.loads(result.output)
    assert {"preview", "full"} <= set(data)
    params = {p["name"]: p for p in data["preview"]["stages"][0]["params"]}
    assert params["target_frames"]["value"] == 60 and params["threads"]["invalidates_cache"] is False
    train = next(stage for stage in data["preview"]["stages"] if stage["stage"] == "train")
    train_params = {p["name"]: p for p in train["params"]}
    assert train_params["buffer_resolution"]["only_if"] == "hi_neus" and train_params["seed"]["only_if"] is None
    assert data["quality"]["expected"]["train"] == "about 15 min (the budget)"
    quality = next(stage for stage in data["quality"]["stages"] if stage["stage"] == "train")
    assert {p["name"]: p["value"] for p in quality["params"]}["minutes"] == 15.0
    table = runner.invoke(app, ["pipelines"], env={"COLUMNS": "400"})
    assert table.exit_code == 0 and "if hi_neus" in table.output


def test_stage_failure_exits_1_and_names_the_log(tmp_path, monkeypatch):
    import capture2mesh.cli.running as running
    from capture2mesh.errors import StageFailed

    def failing(*args, **kwargs):
        raise StageFailed("Stage 'frames' failed: boom.", "Details are in /x/log.txt.")

    monkeypatch.setattr(running, "run_pipeline", failing)
    source = tmp_path / "v.mp4"
    source.write_bytes(b"x")
    result = runner.invoke(app, ["run", str(source), "--work", str(tmp_path / "w")])
    assert result.exit_code == 1 and "log.txt" in result.output
