from capture2mesh.neural.threads import PROBE_STEPS, RETRY_EVERY, ThreadGovernor


class _Machine:
    """A fake clock whose steps take what the thread count and the load make them take."""

    def __init__(self):
        self.now, self.threads, self.loaded = 0.0, 2, False

    def step_time(self) -> float:
        if self.loaded:
            return 0.28 if self.threads == 2 else 0.12  # beside a busy process one thread fewer is faster
        return 0.07 if self.threads == 2 else 0.12

    def run(self, governor: ThreadGovernor, steps: int) -> None:
        for _ in range(steps):
            self.now += self.step_time()
            governor.after_step()


def test_a_shared_core_moves_the_training_to_fewer_threads_and_back_when_it_is_free():
    machine = _Machine()
    governor = ThreadGovernor(2, lambda n: setattr(machine, "threads", n), clock=lambda: machine.now)
    machine.run(governor, 100)
    assert machine.threads == 2 and governor.switches == 0  # free cores: the first probe kept two threads
    machine.loaded = True
    machine.run(governor, 3 * PROBE_STEPS)
    assert machine.threads == 1 and governor.switches == 1
    machine.run(governor, RETRY_EVERY // 2)
    assert machine.threads == 1  # still loaded: the retries of two threads did not hold
    machine.loaded = False
    machine.run(governor, 2 * RETRY_EVERY)
    assert machine.threads == 2 and governor.switches == 2


def test_a_core_taken_from_the_start_is_found_by_the_first_probe():
    machine = _Machine()
    machine.loaded = True
    governor = ThreadGovernor(2, lambda n: setattr(machine, "threads", n), clock=lambda: machine.now)
    machine.run(governor, 60)
    assert machine.threads == 1 and governor.switches == 1


def test_steps_that_slow_down_for_another_reason_do_not_keep_probing():
    machine, counts = _Machine(), []
    governor = ThreadGovernor(2, lambda n: (counts.append(n), setattr(machine, "threads", n)),
                              clock=lambda: machine.now)
    machine.run(governor, 50)
    machine.step_time = lambda: 0.2 if machine.threads == 2 else 0.35  # slower, but two threads still win
    machine.run(governor, 400)
    # the first probe and one at the slowdown, then the slower steps are accepted as this count's
    assert machine.threads == 2 and governor.switches == 0 and counts.count(1) == 2
