from __future__ import annotations

from dataclasses import replace

import pytest

from capture2mesh.errors import StageFailed
from capture2mesh.neural import budget
from capture2mesh.neural.budget import CALIBRATION_STEPS, MIN_STEPS, WARM_STEPS, Budget, Pace, scaled
from capture2mesh.neural.config import TrainConfig
from tests.neural.test_train import TINY


def test_scaling_a_run_keeps_each_schedule_at_its_fraction_of_the_run():
    nominal = TrainConfig()  # 1600 steps: warm-up 100, anneal 500, L_geo from 400, refresh every 10
    longer = scaled(nominal, 4000)
    assert longer.steps == 4000 and longer.warmup_steps == 250 and longer.render.anneal_steps == 1250
    assert longer.hi_neus.geo_start == 1000 and longer.hi_neus.refresh_every == 25 and longer.hi_neus.geo_stop == 0
    shorter = scaled(replace(nominal, hi_neus=replace(nominal.hi_neus, geo_stop=1200)), 400)
    assert (shorter.hi_neus.geo_start, shorter.hi_neus.geo_stop, shorter.hi_neus.refresh_every) == (100, 300, 2)


def test_a_budget_too_small_to_shape_a_surface_says_what_would_do():
    with pytest.raises(StageFailed) as error:
        Budget(6.0).check_enough(60, 0.1)
    assert f"at least {MIN_STEPS}" in error.value.args[0] and "--minutes 0.4" in error.value.paragraph()
    Budget(60.0).check_enough(MIN_STEPS, 0.1)  # enough: no error


class _Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_pace_fits_the_steps_to_the_budget_and_follows_the_speed(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(budget.time, "perf_counter", clock)
    nominal = TrainConfig()
    pace, config, step = Pace(nominal, Budget(60.0), 0), nominal, 0
    while step < config.steps:
        clock.now += 0.1 if step < config.steps // 2 else 0.05  # steps get faster half way
        step += 1
        config = pace.after(step, config)
    # calibrated at 0.1 s a step: 600 steps, the schedules scaled to them; then the end moved out
    assert pace.first_estimate == 600 and pace.scheduled_for == 600
    assert config.hi_neus.geo_start == round(400 * 600 / 1600)
    assert 700 < config.steps <= 900 and clock.now == pytest.approx(60.0, abs=2.0)
    resumed = Pace(nominal, Budget(60.0, spent_before=30.0), 450, pace.state()).resumed(config.steps)
    assert resumed.steps == config.steps and resumed.hi_neus.geo_start == config.hi_neus.geo_start
    assert WARM_STEPS + CALIBRATION_STEPS < 50


@pytest.mark.slow
def test_a_budgeted_training_runs_the_steps_it_fitted(unit_capture, tmp_path):
    import torch

    from capture2mesh.neural.train import train

    config = replace(TINY, steps=20, minutes=0.2, preview_every=0, checkpoint_every=10_000, log_every=10)
    _, result = train(unit_capture, tmp_path, config, torch.device("cpu"))
    assert result.config.steps == result.steps > 20 and result.first_estimate > 0
    assert result.config.hi_neus.geo_start == max(1, round(TINY.hi_neus.geo_start * result.first_estimate / 20))


@pytest.mark.slow
def test_a_budgeted_run_killed_part_way_resumes_with_its_schedule_and_the_time_it_has_left(unit_capture, tmp_path):
    import torch

    from capture2mesh.neural.train import CHECKPOINT, train

    config = replace(TINY, steps=20, minutes=0.3, preview_every=0, checkpoint_every=150, log_every=10)

    def killed_at_300(step: int, terms: dict) -> None:
        if step == 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(unit_capture, tmp_path, config, torch.device("cpu"), killed_at_300)
    saved = torch.load(tmp_path / CHECKPOINT, weights_only=True)
    assert saved["step"] == 300 and saved["pace"]["scheduled_for"] > 300 and saved["pace"]["spent_s"] > 0
    _, result = train(unit_capture, tmp_path, config, torch.device("cpu"))
    assert result.resumed_from == 300 and result.first_estimate == saved["pace"]["scheduled_for"]
    assert result.config.hi_neus.geo_start == scaled(config, saved["pace"]["scheduled_for"]).hi_neus.geo_start
    left = 60 * config.minutes - saved["pace"]["spent_s"]  # what the killed part left of the budget
    assert result.seconds < left + 2.0  # give or take the last steps' estimate
