"""Every setting declares its valid range; values outside it are refused before any stage starts,
and each stage run with its settings at their lower limits ends cleanly: done, or a clear message."""

from __future__ import annotations

import dataclasses
import json
import re
import typing

import pytest
from rich.console import Console
from typer.testing import CliRunner

from capture2mesh.cli import app
from capture2mesh.engine import params as params_mod
from capture2mesh.engine.pipeline import load_preset, presets
from capture2mesh.engine.runner import RunOptions, RunRecord, run_pipeline
from capture2mesh.errors import InputError, UserFacingError

runner = CliRunner()
STAGES = [step.stage for step in load_preset("preview").steps]


def numeric_fields(stage):
    hints = typing.get_type_hints(stage.Params)
    return [f for f in dataclasses.fields(stage.Params) if hints[f.name] in (int, float)]


@pytest.mark.parametrize("stage", STAGES, ids=lambda s: s.name)
def test_every_number_declares_a_range_that_holds_its_default_and_the_presets(stage):
    for field in numeric_fields(stage):
        low, high = params_mod.value_range(field)
        assert low is not None and high is not None, f"{stage.name}.{field.name} declares no range"
        assert low <= field.default <= high, f"{stage.name}.{field.name}: default outside its range"
    for pipeline in presets().values():
        pipeline.configure()  # every preset's values lie in their ranges (build checks them)


HISTORY = re.compile(r"\b20\d\d-\d\d-\d\d\b|\b[0-9a-f]{7,40}\b|ablation|benchmarks/|results/|bench of")
"""What a help string must not carry: dates, commit hashes, citations of benches (docs/decisions.md does)."""


@pytest.mark.parametrize("stage", STAGES, ids=lambda s: s.name)
def test_every_help_string_says_what_the_setting_does_in_at_most_200_characters(stage):
    for field in dataclasses.fields(stage.Params):
        text = field.metadata.get("help") or ""
        assert 0 < len(text) <= 200, f"{stage.name}.{field.name}: help of {len(text)} characters"
        assert not HISTORY.search(text), f"{stage.name}.{field.name}: help cites history: {HISTORY.search(text)[0]}"


PARTNERS = {"frames": {"target_frames": {"min_frames": "2"}, "min_frames": {"target_frames": "10000"},
                       "dark": {"bright": "255"}, "bright": {"dark": "0"}}}
"""Settings checked against another (frames: target ≥ min, dark < bright): set so that a limit
of the first is valid on its own."""


@pytest.mark.parametrize("stage", STAGES, ids=lambda s: s.name)
def test_values_at_the_limits_are_taken_and_beyond_them_refused(stage):
    hints = typing.get_type_hints(stage.Params)
    for field in numeric_fields(stage):
        low, high = params_mod.value_range(field)
        step = 1 if hints[field.name] is int else max(abs(high - low) * 1e-3, 1e-9)
        partners = PARTNERS.get(stage.name, {}).get(field.name, {})
        for value in (low, high):
            built = params_mod.build(stage.Params, {field.name: str(value), **partners}, stage.name)
            assert getattr(built, field.name) == pytest.approx(value)
        for value in (low - step, high + step):
            with pytest.raises(InputError, match="valid range is"):
                params_mod.build(stage.Params, {field.name: str(value), **partners}, stage.name)


def test_settings_that_contradict_each_other_are_refused():
    frames = load_preset("preview").steps[0].stage.Params
    with pytest.raises(InputError, match="below frames.min_frames"):
        params_mod.build(frames, {"target_frames": "5"}, "frames")
    with pytest.raises(InputError, match="not below frames.bright"):
        params_mod.build(frames, {"dark": "200", "bright": "100"}, "frames")


@pytest.mark.parametrize("setting", [
    "train.steps=-5", "train.steps=0", "train.learning_rate=-1", "train.rays_per_step=0",
    "extract.resolution=0", "bake.texture_size=-1", "frames.target_frames=0", "frames.target_frames=5",
])
def test_a_bad_value_exits_2_before_any_work(tiny_example, tmp_path, setting):
    work = tmp_path / "w"
    result = runner.invoke(app, ["run", str(tiny_example / "video.mp4"), "--work", str(work), "--set", setting])
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert setting.split("=")[0] in text and "Traceback" not in text
    assert not work.exists()  # refused before the work directory was even made


def lower_limits(stage) -> dict[str, str]:
    return {f.name: str(params_mod.value_range(f)[0]) for f in numeric_fields(stage)
            if f.name not in ("threads", "seed")}


BASE = {"frames": {"target_frames": "24", "min_frames": "12", "max_side": "160"},
        "train": {"steps": "40", "rays_per_step": "128", "image_max_side": "64", "geo_start": "10",
                  "anneal_steps": "20", "buffer_resolution": "32"},
        "extract": {"resolution": "48"}, "bake": {"texture_size": "128", "max_atlas_faces": "5000"}}


@pytest.fixture(scope="module")
def cached_run(tiny_example, tmp_path_factory):
    work = tmp_path_factory.mktemp("limits") / "work"
    pipeline = load_preset("preview")
    record = RunRecord(source=str(tiny_example / "video.mp4"), preset="preview", overrides=BASE)
    run_pipeline(pipeline.configure(BASE), work, record, RunOptions(show_progress=False), Console(quiet=True))
    return work, record


@pytest.mark.slow
@pytest.mark.parametrize("stage", STAGES, ids=lambda s: s.name)
def test_each_stage_at_its_lower_limits_ends_cleanly(cached_run, stage):
    """Done, or a user-facing message; never a raw exception (a crash the range let through)."""
    work, record = cached_run
    overrides = {name: dict(values) for name, values in BASE.items()}
    overrides.setdefault(stage.name, {}).update(lower_limits(stage))
    configured = load_preset("preview").configure(overrides)
    try:
        run_pipeline(configured, work, record, RunOptions(show_progress=False), Console(quiet=True),
                     only=stage.name)
    except UserFacingError as error:
        failed = next((work / stage.name).glob("failed-*"))
        log = (failed / "log.txt").read_text()
        assert "unexpected error" not in log, f"{stage.name} crashed at its lower limits: {error.paragraph()}"
        assert json.loads((failed / "manifest.json").read_text())["state"] == "FAILED"
