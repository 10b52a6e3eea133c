"""The thread count a CPU training runs on, chosen as it runs.

With the cores free, all of the run's threads are fastest. Beside another busy process they are
not: each parallel region of a step waits for its slowest thread, and a thread that shares its
core with the other process is descheduled for whole time slices, so every region takes as long
as the unluckiest thread's. One thread fewer then leaves the other process a core and keeps one
for each thread left. `ThreadGovernor` times a few steps at one thread fewer once the run has warmed
up (the other process may be there from the start), and again whenever steps slow down well past
the best seen; it keeps whichever count is faster, and while it runs on fewer threads it tries the
full count again now and then, so a run goes back to all its threads when the other process ends.
The model does not depend on the count (neural/repeatable.py): only the speed changes.
"""

from __future__ import annotations

import statistics
import time
from typing import Callable

SLOWER = 1.3
"""PROBE_STEPS steps in a row this much slower than the best seen at the full count mean the cores
are shared now (L_geo's start makes steps about 10 % slower)."""
PROBE_STEPS = 8
"""Steps timed at the other count before choosing."""
RETRY_EVERY = 200
"""Steps between tries of the full count while running on fewer."""
FIRST_PROBE = 30
"""The step after which one thread fewer is tried once, whatever the step times."""


class ThreadGovernor:
    """Call `after_step()` once a step; it sets the thread count through `set_threads`."""

    def __init__(self, threads: int, set_threads: Callable[[int], None],
                 clock: Callable[[], float] = time.perf_counter):
        self.full, self.set_threads, self.clock = threads, set_threads, clock
        self.current = threads
        self.best: dict[int, float] = {}  # the fastest median step time seen per thread count
        self.recent: list[float] = []
        self.probe: tuple[int, list[float]] | None = None  # (count under trial, its step times)
        self.since_retry = 0
        self.last = clock()
        self.switches = 0
        self.steps = 0  # steps timed outside probes

    def after_step(self) -> None:
        now = self.clock()
        seconds, self.last = now - self.last, now
        if self.full < 2:
            return
        if self.probe is not None:
            self._probing(seconds)
            return
        self.recent = (self.recent + [seconds])[-PROBE_STEPS:]
        if len(self.recent) < PROBE_STEPS:
            return
        median = statistics.median(self.recent)
        best = self.best.setdefault(self.current, median)
        self.best[self.current] = min(best, median)
        self.since_retry += 1
        self.steps += 1
        if self.steps == FIRST_PROBE:
            self._start_probe(self.full - 1)
        elif self.current == self.full and min(self.recent) > SLOWER * self.best[self.full]:  # every one slower
            self._start_probe(self.full - 1)
        elif self.current < self.full and self.since_retry >= RETRY_EVERY:
            self._start_probe(self.full)

    def _start_probe(self, threads: int) -> None:
        self.probe = (threads, [])
        self.set_threads(threads)

    def _probing(self, seconds: float) -> None:
        threads, times = self.probe
        times.append(seconds)
        if len(times) < PROBE_STEPS + 1:  # the first step after a switch is left out (threads wake up)
            return
        trial = statistics.median(times[1:])
        before = statistics.median(self.recent)
        keep = trial < before
        self.probe, self.since_retry = None, 0
        if keep:
            self.current, self.recent = threads, times[1:]
            self.best[threads] = min(self.best.get(threads, trial), trial)
            self.switches += 1
        else:  # slower steps that the count does not help: they are the new normal of this count
            self.set_threads(self.current)
            self.best[self.current] = max(self.best.get(self.current, before), before)
            self.recent = []
        if threads == self.full and keep:  # the cores are free again: measure the full count afresh
            self.best[self.full] = trial
