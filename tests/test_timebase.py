"""RemoteClock: another machine's stamps on our clock, by the fastest sample of a window."""

from __future__ import annotations

import random

from racbot.server.timebase import RemoteClock

# The remote clock reads 1000 s more than ours; samples every 2 ms with 0.1-0.6 ms of delay.
SKEW_S = 1000.0
PERIOD_S = 0.002


def _stream(clock: RemoteClock, t0: float, t1: float, rng: random.Random) -> float:
    t = t0
    while t < t1:
        delay = 1e-4 + 5e-4 * rng.random()
        clock.observe(t + SKEW_S, t + delay)  # sent at remote t + SKEW, received at local t + delay
        t += PERIOD_S
    return t


def test_the_offset_is_the_fastest_sample_of_the_window():
    clock, rng = RemoteClock(2.0), random.Random(1)
    _stream(clock, 0.0, 3.0, rng)
    # local - remote = delay - SKEW; the smallest delay drawn is near 0.1 ms.
    assert -SKEW_S + 1e-4 <= clock.offset_s < -SKEW_S + 1.2e-4
    assert abs(clock.to_local(5.0 + SKEW_S) - 5.0) < 2e-4


def test_a_burst_of_stale_samples_after_a_freeze_does_not_move_the_offset():
    """Frozen 2 s, then everything the remote sent meanwhile arrives at once, then fresh samples."""
    clock, rng = RemoteClock(2.0), random.Random(2)
    t = _stream(clock, 0.0, 3.0, rng)
    before = clock.offset_s
    resume = t + 2.0
    for k in range(1000):  # sent during the freeze, all received on resume (up to 2 s late)
        clock.observe(t + k * PERIOD_S + SKEW_S, resume + k * 1e-6)
    assert clock.offset_s == before  # (a window of local time would have forgotten `before` here)
    _stream(clock, resume + 0.002, resume + 0.5, rng)
    assert clock.offset_s == before


def test_a_remote_clock_step_is_followed():
    clock, rng = RemoteClock(2.0), random.Random(3)
    _stream(clock, 0.0, 3.0, rng)
    # The remote clock jumps 10 s ahead: offsets fall, followed at once.
    clock.observe(3.0 + SKEW_S + 10.0, 3.0002)
    assert abs(clock.offset_s - (-SKEW_S - 10.0 + 2e-4)) < 1e-9
    # ... and back again: offsets rise, followed once the window has moved past the step.
    t, base = 3.002, random.Random(4)
    while t < 6.0:
        clock.observe(t + SKEW_S, t + 1e-4 + 5e-4 * base.random())
        t += PERIOD_S
    assert -SKEW_S <= clock.offset_s < -SKEW_S + 1.2e-4
