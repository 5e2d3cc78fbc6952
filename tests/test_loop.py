"""The real-time loop: rate, early wake-ups, overruns (counts, not timings)."""

import os
import threading
import time

import pytest

import racbot.server.loop as loop_module
from racbot.server.loop import RealTimeLoop, Waker


def test_a_waker_wakes_a_waiting_loop_at_once_and_times_out_otherwise():
    w = Waker()
    try:
        assert w.wait(0.001) is False
        threading.Timer(0.01, w.set).start()
        assert w.wait(5.0) is True
        assert w.wait(0.001) is False  # cleared by the wake-up
    finally:
        w.close()


def test_the_loop_ticks_at_its_rate_and_runs_an_extra_tick_when_woken():
    ticks: list[bool] = []
    stop = threading.Event()
    done = threading.Event()

    def tick(early: bool) -> None:
        ticks.append(early)
        if not early and ticks.count(False) == 50:
            loop.wake.set()  # like a command arriving
        if len(ticks) >= 120:
            stop.set()
            done.set()

    loop = RealTimeLoop(500.0, tick)
    thread = threading.Thread(target=loop.run, args=(stop,))
    started = time.monotonic()
    thread.start()
    assert done.wait(10.0)
    thread.join(5.0)
    loop.wake.close()
    assert ticks.count(True) == 1
    stats = loop.stats(max_age_s=0.0)
    assert stats.ticks == 120 and stats.early_ticks == 1
    # 119 scheduled ticks at 2 ms: the loop kept to its schedule (no burst, no drift beyond overruns).
    assert time.monotonic() - started >= 0.2


class SimulatedTime:
    """A clock and a waker on simulated time: waiting advances the clock, nothing sleeps."""

    def __init__(self) -> None:
        self.now = 0.0

    def clock(self) -> float:
        return self.now

    def wait(self, timeout_s: float) -> bool:
        self.now += timeout_s
        return False

    def set(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_an_overrun_is_counted_and_the_schedule_restarts_without_a_burst():
    sim, stop, times = SimulatedTime(), threading.Event(), []
    period = 1.0 / 500.0

    def tick(early: bool) -> None:
        times.append(sim.now)
        if len(times) == 5:
            sim.now += 10 * period  # this tick takes ten periods
        if len(times) == 20:
            stop.set()

    loop = RealTimeLoop(500.0, tick, wake=sim, clock=sim.clock)  # type: ignore[arg-type]
    loop.run(stop)
    assert loop.stats(max_age_s=0.0).overruns == 1
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert gaps[4] > 10 * period - 1e-9  # the late tick ...
    # ... and after it the schedule starts again from the late tick: one period apart,
    # not the ten missed ticks squeezed in back to back to catch up.
    assert all(abs(g - period) < 1e-9 for g in gaps[5:]), gaps[5:]


def test_run_ahead_without_the_right_keeps_the_niceness_and_says_why(monkeypatch):
    def refuse(which, who, prio):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(loop_module.os, "setpriority", refuse)
    current = os.getpriority(os.PRIO_PROCESS, 0)
    said = loop_module.run_ahead(current - 5)
    assert said.startswith(f"niceness {current} (not permitted")
    assert os.getpriority(os.PRIO_PROCESS, 0) == current


def test_run_ahead_never_raises_the_niceness_it_has(monkeypatch):
    monkeypatch.setattr(loop_module.os, "setpriority", lambda *a: pytest.fail("niceness changed"))
    current = os.getpriority(os.PRIO_PROCESS, 0)
    assert loop_module.run_ahead(current + 5) == f"niceness {current}"
