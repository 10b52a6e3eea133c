from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from capture2mesh.neural.config import FieldConfig, GridConfig, HiNeusConfig, RenderConfig, TrainConfig
from capture2mesh.neural.train import CHECKPOINT, held_out_psnr, load_held_out, train

TINY = TrainConfig(
    steps=6, rays_per_step=64, warmup_steps=2, image_max_side=40, holdout_every=4, psnr_max_side=16,
    checkpoint_every=3, log_every=2,
    model=FieldConfig(hidden=16, grid=GridConfig(levels=2, log2_table=10, base_resolution=4, max_resolution=8)),
    render=RenderConfig(coarse_samples=8, fine_samples=4, background_samples=4, anneal_steps=4),
    hi_neus=HiNeusConfig(buffer_resolution=16, refresh_every=2, geo_start=2, geo_points=64),
)


def test_training_is_reproducible_and_learns(unit_capture, tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
    first = train(unit_capture, tmp_path / "a", TINY, torch.device("cpu"))[1]
    second = train(unit_capture, tmp_path / "b", TINY, torch.device("cpu"))[1]
    assert first.losses == second.losses  # same seed, same CPU: the same numbers
    assert first.history[-1]["rgb"] < first.history[0]["rgb"]
    assert first.holdout_views == 6 and first.psnr_holdout is not None and first.psnr_holdout > 5
    assert any("geo_cd" in row for row in first.history)  # Hi-NeuS switched on
    assert first.pixels_outside_sphere_percent == 0.0  # this capture's sphere fills every frame


@pytest.mark.parametrize("color_precision", ["float32", "bfloat16"])
def test_training_gives_the_same_model_on_one_and_on_two_threads(unit_capture, tmp_path, color_precision):
    # Steps large enough that PyTorch splits their sums and elementwise ops between threads (over
    # 32k elements: ~37k SDF samples, their colours, 16k background samples), with Hi-NeuS on.
    # The SDF network is the preview preset's ReLU one, which runs on the compiled kernels; the
    # colour network's bfloat16 path is the one `auto` picks where the CPU runs bfloat16 natively.
    config = replace(TINY, steps=12, rays_per_step=1024, checkpoint_every=100,
                     model=replace(TINY.model, activation="relu", color_precision=color_precision),
                     render=replace(TINY.render, coarse_samples=24, fine_samples=12, background_samples=16))
    models, threads = [], torch.get_num_threads()
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            (tmp_path / str(count)).mkdir()
            fields, result = train(unit_capture, tmp_path / str(count), config, torch.device("cpu"))
            models.append(fields.state_dict())
    finally:
        torch.set_num_threads(threads)
    assert any("geo_cd" in row for row in result.history)
    assert all(torch.equal(models[0][name], models[1][name]) for name in models[0])


def test_rays_that_miss_the_sphere_train_the_background_and_their_share_is_reported(unit_capture, tmp_path):
    from capture2mesh.neural.data import load_views, split_views
    from capture2mesh.neural.rendering import sphere_interval

    far = tmp_path / "far"  # the same frames, the cameras twice as far out: the sphere fills part of them
    far.mkdir()
    transforms = json.loads((unit_capture / "transforms.json").read_text())
    for frame in transforms["frames"]:
        matrix = np.asarray(frame["transform_matrix"])
        matrix[:3, 3] *= 2.0
        frame["transform_matrix"] = matrix.tolist()
    (far / "transforms.json").write_text(json.dumps(transforms))
    (far / "images").symlink_to(unit_capture / "images")
    (tmp_path / "run").mkdir()
    result = train(far, tmp_path / "run", TINY, torch.device("cpu"))[1]
    views = split_views(load_views(far, TINY.image_max_side, torch.device("cpu")), TINY.holdout_every)[0]
    crossing = torch.cat([sphere_interval(v.origins, v.directions)[2] for v in views])
    assert 0 < result.pixels_outside_sphere_percent == round(100 * (~crossing).float().mean().item(), 1) < 100
    assert result.history[-1]["rgb"] < result.history[0]["rgb"] and result.psnr_holdout is not None


def test_the_held_out_psnr_of_a_model_is_the_same_at_every_evaluation(unit_capture, tmp_path):
    from capture2mesh.neural.data import load_views, split_views

    fields, result = train(unit_capture, tmp_path, replace(TINY, holdout_every=0), torch.device("cpu"))
    _, held_out = split_views(load_views(unit_capture, TINY.image_max_side, torch.device("cpu")), 4)
    views = load_held_out(unit_capture, held_out, TINY.psnr_max_side, torch.device("cpu"))
    figures = []
    for global_seed in (1, 2):  # whatever else drew from torch's global generator before
        torch.manual_seed(global_seed)
        figures.append(held_out_psnr(fields, views, TINY)[0])
    assert figures[0] == figures[1]


def test_the_held_out_psnr_is_measured_along_the_run_without_changing_the_model(unit_capture, tmp_path, monkeypatch):
    from capture2mesh.neural import train as training

    (tmp_path / "checked").mkdir(), (tmp_path / "unchecked").mkdir()
    checked_fields, checked = train(unit_capture, tmp_path / "checked", TINY, torch.device("cpu"))
    assert [row["step"] for row in checked.psnr_by_step] == [2, 3, 5, 6]  # at 25, 50, 75 % of 6 steps, and the end
    assert checked.psnr_by_step[-1]["psnr_holdout"] == round(checked.psnr_holdout, 2)
    assert all(a["seconds"] <= b["seconds"] for a, b in zip(checked.psnr_by_step, checked.psnr_by_step[1:]))
    monkeypatch.setattr(training, "PSNR_CHECKS", ())
    unchecked_fields, unchecked = train(unit_capture, tmp_path / "unchecked", TINY, torch.device("cpu"))
    assert len(unchecked.psnr_by_step) == 1
    for (name, mine), theirs in zip(checked_fields.state_dict().items(), unchecked_fields.state_dict().values()):
        assert torch.equal(mine, theirs), name  # measuring draws nothing the training draws from


class _Killed(Exception):
    pass


def test_a_killed_run_resumes_from_its_last_checkpoint_as_if_never_stopped(unit_capture, tmp_path):
    def kill_after_step_4(step: int, terms: dict) -> None:
        if step == 4:  # the checkpoint of step 3 is the last; the Hi-NeuS buffer's window is open there
            raise _Killed

    resume, whole = tmp_path / "resume", tmp_path / "whole"
    resume.mkdir(), whole.mkdir()
    with pytest.raises(_Killed):
        train(unit_capture, resume, TINY, torch.device("cpu"), on_step=kill_after_step_4)
    state = torch.load(resume / CHECKPOINT, weights_only=True)
    assert state["step"] == 3 and state["buffer"]["hits"].sum() > 0
    resumed_fields, result = train(unit_capture, resume, TINY, torch.device("cpu"))
    assert result.resumed_from == 3 and result.steps == 6
    assert torch.load(resume / CHECKPOINT, weights_only=True)["step"] == 6
    whole_fields = train(unit_capture, whole, TINY, torch.device("cpu"))[0]
    for (name, mine), theirs in zip(resumed_fields.state_dict().items(), whole_fields.state_dict().values()):
        assert torch.equal(mine, theirs), name  # the same steps: the same model, to the bit
    # The log too: the line of step 4, written before the kill, is not written twice.
    assert (resume / "train_log.jsonl").read_bytes() == (whole / "train_log.jsonl").read_bytes()


@pytest.mark.parametrize("model", [
    FieldConfig(hidden=16, gradient="numerical", activation="relu", grid=TINY.model.grid),
    FieldConfig(hidden=16, backbone="neuralangelo", initial_levels=1, level_every=3, grid=TINY.model.grid),
    FieldConfig(backbone="neus", frequencies=2),
], ids=["ngp-numerical", "neuralangelo", "neus"])
def test_every_backbone_trains_reproducibly_with_hi_neus(unit_capture, tmp_path, model):
    config = replace(TINY, model=model)
    results = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        fields, result = train(unit_capture, tmp_path / name, config, torch.device("cpu"))
        results.append(result)
    assert results[0].losses == results[1].losses
    assert results[0].history[-1]["rgb"] < results[0].history[0]["rgb"]
    assert any("geo_cd" in row for row in results[0].history)
    if model.backbone == "neuralangelo":
        assert all("curvature" in row for row in results[0].history)
        assert fields.sdf.encoding.active_levels == model.grid.levels  # 1 level at step 0, all by step 3


def test_normal_map_previews_show_the_surface_taking_shape(unit_capture, tmp_path):
    from PIL import Image

    train(unit_capture, tmp_path, replace(TINY, preview_every=2, preview_max_side=24, final_preview_max_side=64),
          torch.device("cpu"))
    previews = sorted((tmp_path / "previews").glob("step_*.png"))
    assert [p.name for p in previews] == ["step_000002.png", "step_000004.png", "step_000006.png"]
    image = np.asarray(Image.open(previews[-1]))
    assert image.shape == (18, 24, 3) and image.std() > 1  # the sphere's normals, not a blank frame
    final = np.asarray(Image.open(tmp_path / "previews" / "final.png"))
    assert final.shape == (48, 64, 3) and final.std() > 1  # the trained model's, larger


def test_l_geo_is_off_from_its_stop_step(unit_capture, tmp_path):
    config = replace(TINY, steps=8, log_every=1, hi_neus=replace(TINY.hi_neus, geo_stop=6))
    history = train(unit_capture, tmp_path, config, torch.device("cpu"))[1].history
    with_geo = [row["step"] for row in history if "geo_cd" in row]
    assert with_geo and max(with_geo) == 6  # logged step = step index + 1: indices 2–5 have it
    assert all("geo_cd" not in row for row in history if row["step"] > 6)


def test_targets_are_drawn_in_their_own_number_or_as_many_as_the_pulled_points(unit_capture, tmp_path, monkeypatch):
    from capture2mesh.neural import hi_neus

    drawn: list[int] = []
    original = hi_neus.TargetSampler.draw
    monkeypatch.setattr(hi_neus.TargetSampler, "draw",
                        lambda sampler, count, generator: drawn.append(count) or original(sampler, count, generator))
    for folder in ("own", "same"):
        (tmp_path / folder).mkdir()
    train(unit_capture, tmp_path / "own", replace(TINY, hi_neus=replace(TINY.hi_neus, geo_targets=256)),
          torch.device("cpu"))
    own, drawn[:] = list(drawn), []
    train(unit_capture, tmp_path / "same", TINY, torch.device("cpu"))
    assert own and set(own) == {256}
    assert drawn and set(drawn) == {TINY.hi_neus.geo_points}


def test_the_inv_s_floor_holds_the_variance_to_its_rising_schedule(unit_capture, tmp_path):
    from capture2mesh.neural.train import inv_s_floor_at

    config = replace(TINY, inv_s_floor=400.0, checkpoint_every=100, log_every=1)
    _, result = train(unit_capture, tmp_path, config, torch.device("cpu"))
    for row in result.history:
        assert row["inv_s"] >= 0.999 * inv_s_floor_at(row["step"] - 1, config, 20.0)  # read before its own step
    assert result.inv_s == pytest.approx(400.0, rel=1e-3)  # free, a few steps leave it near its initial 20
    assert inv_s_floor_at(0, config, 20.0) == pytest.approx(20.0) and inv_s_floor_at(3, config,
                                                                                     20.0) == pytest.approx(89.44,
                                                                                                            rel=1e-3)


def test_a_diverged_training_says_which_rerun_helps(unit_capture, tmp_path, monkeypatch):
    from capture2mesh.errors import StageFailed
    from capture2mesh.neural import train as train_module

    monkeypatch.setattr(train_module, "eikonal_loss", lambda *args: torch.tensor(float("nan")))
    with pytest.raises(StageFailed, match="diverged at step 0") as failure:
        train(unit_capture, tmp_path, TINY, torch.device("cpu"))
    assert "--set train.learning_rate=" in failure.value.fix and "train.steps" not in failure.value.fix
