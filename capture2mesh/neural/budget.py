"""A training fitted to a time budget (TrainConfig.minutes): the step count from this machine's
measured speed, and every schedule set in steps scaled with it.

The preset's step counts describe one run: `steps` steps with warm-up, cos-anneal, L_geo's start
and stop, the buffer's window and the coarse-to-fine levels at their steps. A budget keeps those
as fractions of the run and changes its length: a short calibration gives the first estimate,
which sets the schedules; the end of the run is re-estimated from the speed of the steps taken
so far at a quarter, half and three quarters of the way, as steps get faster once the colour
network skips the empty space.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

from capture2mesh.errors import StageFailed
from capture2mesh.neural.config import TrainConfig

MIN_STEPS = 200
"""Fewer steps than this do not shape a surface (the cos-anneal and a first sharpening)."""
CHECKS = (0.25, 0.5, 0.75)
"""Fractions of the run at which its end is re-estimated."""


def scaled(config: TrainConfig, steps: int) -> TrainConfig:
    """`config` run for `steps` steps, each schedule given in steps scaled by steps / config.steps."""
    factor = steps / config.steps

    def scale(count: int) -> int:
        return max(1, round(count * factor)) if count else 0

    geo = config.hi_neus
    return replace(
        config, steps=steps, warmup_steps=scale(config.warmup_steps), preview_every=scale(config.preview_every),
        render=replace(config.render, anneal_steps=scale(config.render.anneal_steps)),
        model=replace(config.model, level_every=scale(config.model.level_every)),
        hi_neus=replace(geo, geo_start=scale(geo.geo_start), geo_stop=scale(geo.geo_stop),
                        refresh_every=scale(geo.refresh_every)))


@dataclass
class Budget:
    """The training loop's time budget, and what a resumed run had spent of it before."""

    seconds: float
    """The loop's whole budget (minutes × 60)."""
    spent_before: float = 0.0
    """Seconds the loop ran before a checkpoint this run resumed from."""

    def steps_for(self, step: int, elapsed: float, seconds_per_step: float) -> int:
        """The run's last step: `step` done, `elapsed` seconds of this run spent, the rest at
        `seconds_per_step`."""
        left = self.seconds - self.spent_before - elapsed
        return step + max(0, math.floor(left / max(seconds_per_step, 1e-9) + 1e-6))  # 1e-6: 57.5 / 0.1 is 575

    def check_enough(self, steps: int, seconds_per_step: float) -> None:
        if steps >= MIN_STEPS:
            return
        needed = MIN_STEPS * seconds_per_step / 60
        raise StageFailed(
            f"A training budget of {self.seconds / 60:g} min gives about {steps} steps on this machine "
            f"({seconds_per_step * 1000:.0f} ms a step); at least {MIN_STEPS} are needed to shape a surface.",
            f"Give --minutes {math.ceil(needed * 10) / 10:g} or more, or leave --minutes out for the preset's "
            "step count.")


WARM_STEPS = 5
"""Steps left out of the calibration: the first ones allocate memory and may compile the kernels."""
CALIBRATION_STEPS = 20
"""Steps timed for the first estimate."""


class Pace:
    """Fits a run to its Budget as it goes: after the calibration it rescales the schedules to the
    estimated step count, then moves only the run's end at each of CHECKS. A resumed run keeps the
    schedule its checkpoint was trained with (`state`)."""

    def __init__(self, nominal: TrainConfig, budget: Budget, start: int, state: dict | None = None):
        self.nominal, self.budget = nominal, budget
        self.began = time.perf_counter()
        self.mark = (start, 0.0)  # (step, seconds into this run) the next speed is measured from
        self.scheduled_for = int(state["scheduled_for"]) if state else 0  # the schedules' scale (0: not calibrated)
        self.checks = list(CHECKS)

    @property
    def first_estimate(self) -> int:
        """The step count the calibration first estimated (the schedules' scale)."""
        return self.scheduled_for

    def initial(self, config: TrainConfig) -> TrainConfig:
        """The config of the calibration's steps: the preset's, long enough to calibrate."""
        return replace(config, steps=max(config.steps, WARM_STEPS + CALIBRATION_STEPS + 1))

    def resumed(self, steps: int) -> TrainConfig:
        """The config a checkpoint was trained with, ending at its `steps`."""
        self.checks = [f for f in self.checks if f * steps > self.mark[0]]
        return replace(scaled(self.nominal, self.scheduled_for), steps=steps)

    def elapsed(self) -> float:
        return time.perf_counter() - self.began

    def state(self) -> dict:
        """What a checkpoint keeps of the pace: the schedule's step count and the seconds spent."""
        return {"scheduled_for": self.scheduled_for, "spent_s": self.budget.spent_before + self.elapsed()}

    def after(self, step: int, config: TrainConfig) -> TrainConfig:
        """The config for the steps after `step` (steps done so far)."""
        now = self.elapsed()
        if not self.scheduled_for:
            if step - self.mark[0] == WARM_STEPS and self.mark[1] == 0.0:
                self.mark = (step, now)
            elif step - self.mark[0] == CALIBRATION_STEPS and self.mark[1] > 0.0:
                per_step = (now - self.mark[1]) / CALIBRATION_STEPS
                total = self.budget.steps_for(step, now, per_step)
                self.budget.check_enough(total, per_step)
                self.scheduled_for = total
                self.mark = (step, now)
                return scaled(self.nominal, total)
            return config
        if self.checks and step >= self.checks[0] * config.steps:
            self.checks.pop(0)
            per_step = (now - self.mark[1]) / max(step - self.mark[0], 1)
            self.mark = (step, now)
            return replace(config, steps=max(step + 1, self.budget.steps_for(step, now, per_step)))
        return config
