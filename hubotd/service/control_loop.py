"""Fixed-rate loop timing: deadlines on a monotonic clock, overruns counted, never drift.

The control loop runs ``k``-th cycle at ``t0 + k·period``. A cycle that ends after its next
deadline is an overrun: it is counted and the loop resumes at the first deadline still ahead,
so a slow cycle costs that cycle only — lateness never accumulates into drift.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(slots=True)
class LoopStats:
    """What the loop did, for the health report."""

    period: float
    cycles: int = 0
    overruns: int = 0  # cycles that ended after the next deadline
    skipped: int = 0  # deadlines dropped to catch up after overruns
    last_cycle_s: float = 0.0  # work time of the last cycle
    max_cycle_s: float = 0.0
    started: float = 0.0

    def rate_hz(self, now: float) -> float:
        """Achieved cycles per second since the start."""
        elapsed = now - self.started
        return self.cycles / elapsed if elapsed > 0 else 0.0

    def overrun_fraction(self) -> float:
        return self.overruns / self.cycles if self.cycles else 0.0


class FixedRateTimer:
    """Deadlines for a loop of period ``1/rate_hz``; :meth:`wait` sleeps until the next one."""

    def __init__(
        self,
        rate_hz: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not 0 < rate_hz <= 10_000:
            raise ValueError(f"loop rate {rate_hz!r} Hz: expected 0 < rate <= 10000")
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._sleep = sleep
        self._t0 = clock()
        self._k = 0
        self.stats = LoopStats(period=self.period, started=self._t0)
        self._cycle_start = self._t0

    @property
    def deadline(self) -> float:
        """When the current cycle should start."""
        return self._t0 + self._k * self.period

    def begin(self) -> float:
        """Mark the start of a cycle's work; returns the time."""
        self._cycle_start = self._clock()
        return self._cycle_start

    def wait(self) -> None:
        """End the cycle: account for it and sleep until the next deadline."""
        now = self._clock()
        work = now - self._cycle_start
        s = self.stats
        s.cycles += 1
        s.last_cycle_s = work
        s.max_cycle_s = max(s.max_cycle_s, work)
        self._k += 1
        next_deadline = self._t0 + self._k * self.period
        if now > next_deadline:
            s.overruns += 1
            # Resume on the grid at the first deadline still ahead: no catch-up burst, no drift.
            behind = int((now - next_deadline) / self.period) + 1
            s.skipped += behind
            self._k += behind
            next_deadline = self._t0 + self._k * self.period
        delay = next_deadline - self._clock()
        if delay > 0:
            self._sleep(delay)
