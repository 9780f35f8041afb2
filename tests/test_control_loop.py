"""Fixed-rate loop timing with a fake clock: deadlines on the grid, overruns counted, no drift."""

from __future__ import annotations

import pytest

from hubotd.service.control_loop import FixedRateTimer


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt


def test_on_time_cycles_sleep_to_the_grid() -> None:
    clock = FakeClock()
    timer = FixedRateTimer(100, clock=clock.now, sleep=clock.sleep)
    for _ in range(10):
        timer.begin()
        clock.t += 0.003  # 3 ms of work
        timer.wait()
    assert clock.t == pytest.approx(100.0 + 10 * 0.01)
    assert timer.stats.overruns == 0 and timer.stats.cycles == 10
    assert timer.stats.last_cycle_s == pytest.approx(0.003)


def test_an_overrun_is_counted_and_does_not_drift() -> None:
    clock = FakeClock()
    timer = FixedRateTimer(100, clock=clock.now, sleep=clock.sleep)
    timer.begin()
    clock.t += 0.025  # a 25 ms cycle misses two deadlines
    timer.wait()
    assert timer.stats.overruns == 1
    assert clock.t == pytest.approx(100.03)  # back on the grid (t0 + 3 periods)
    for _ in range(5):
        timer.begin()
        clock.t += 0.002
        timer.wait()
    assert clock.t == pytest.approx(100.08)  # still on the grid: lateness did not accumulate
    assert timer.stats.overruns == 1
    assert timer.stats.overrun_fraction() == pytest.approx(1 / 6)
    assert timer.stats.max_cycle_s == pytest.approx(0.025)


def test_bad_rates_are_refused() -> None:
    with pytest.raises(ValueError, match="rate"):
        FixedRateTimer(0)
