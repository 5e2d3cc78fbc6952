"""The real-time loop: owns the clock, calls a tick at a fixed rate, measures itself.

Scheduling uses absolute deadlines on the monotonic clock (``next += period``),
so lateness never accumulates; a tick that starts more than one period late
is an overrun: it is counted and the schedule restarts from now instead of
bursting to catch up.  Between deadlines the loop sleeps on a
:class:`Waker` (a self-pipe): a Zenoh callback that hands the loop a command sets it,
and the loop runs an extra tick at once (``early=True``) instead of waiting up
to a period, then goes back to its schedule.

Statistics (``LoopStats``): lateness of each scheduled tick after its
deadline (p50, p99, max over a sliding window, in seconds), the tick's own
duration, overruns and early ticks.

:func:`run_ahead` lowers the process's niceness so a loaded machine's other
work waits for the loop (``racbot robot`` and ``racbot field``, ``--nice``).
"""

from __future__ import annotations

import argparse
import os
import select
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

_WINDOW = 2000  # ticks kept for the percentiles (4 s at 500 Hz)


@dataclass(frozen=True, slots=True)
class LoopStats:
    rate_hz: float
    ticks: int
    early_ticks: int
    overruns: int
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    tick_p50_s: float
    tick_p99_s: float

    def as_dict(self) -> dict[str, float]:
        return {"rate_hz": self.rate_hz, "ticks": self.ticks, "early_ticks": self.early_ticks,
                "overruns": self.overruns, "lateness_p50": self.lateness_p50_s,
                "lateness_p99": self.lateness_p99_s, "lateness_max": self.lateness_max_s,
                "tick_p50": self.tick_p50_s, "tick_p99": self.tick_p99_s}


class Waker:
    """A self-pipe: ``set()`` from any thread wakes a ``wait(timeout)`` in the loop.

    ``select`` with a timeout wakes as precisely as ``time.sleep`` (a
    ``threading.Event`` adds a Python-level condition variable and is later
    at the tail), and ``set()`` is one non-blocking ``os.write``.
    """

    def __init__(self) -> None:
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)

    def set(self) -> None:
        try:
            os.write(self._w, b"!")
        except BlockingIOError:  # already plenty of wake-ups pending
            pass

    def wait(self, timeout_s: float) -> bool:
        """True when woken by ``set()`` (and then cleared), False when the timeout passed."""
        ready, _, _ = select.select((self._r,), (), (), timeout_s)
        if not ready:
            return False
        try:
            while os.read(self._r, 4096):
                pass
        except BlockingIOError:
            pass
        return True

    def close(self) -> None:
        os.close(self._r)
        os.close(self._w)


class RealTimeLoop:
    """Calls ``tick(early)`` at ``rate_hz`` until ``stop`` is set."""

    def __init__(self, rate_hz: float, tick: Callable[[bool], None], wake: Waker | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self._tick = tick
        self.wake = wake or Waker()
        self._clock = clock
        self._lateness: deque[float] = deque(maxlen=_WINDOW)
        self._durations: deque[float] = deque(maxlen=_WINDOW)
        self._ticks = self._early = self._overruns = 0
        self._stats: LoopStats | None = None
        self._stats_at = 0.0

    def run(self, stop: threading.Event) -> None:
        clock, period, wake = self._clock, self.period_s, self.wake
        deadline = clock()
        while not stop.is_set():
            deadline += period
            while True:
                remaining = deadline - clock()
                if remaining <= 0:
                    break
                if wake.wait(remaining):
                    if stop.is_set():
                        return
                    self._early += 1
                    self._timed(True)
            start = clock()
            late = start - deadline
            self._lateness.append(late)
            if late > period:
                self._overruns += 1
                deadline = start
            self._timed(False)

    def _timed(self, early: bool) -> None:
        t0 = self._clock()
        self._tick(early)
        self._durations.append(self._clock() - t0)
        self._ticks += 1

    def stats(self, max_age_s: float = 0.25) -> LoopStats:
        """The statistics, recomputed at most every ``max_age_s`` (percentiles are not free)."""
        now = self._clock()
        if self._stats is not None and now - self._stats_at < max_age_s:
            return self._stats
        self._stats, self._stats_at = self._compute(), now
        return self._stats

    def _compute(self) -> LoopStats:
        late = np.fromiter(self._lateness, float) if self._lateness else np.zeros(1)
        dur = np.fromiter(self._durations, float) if self._durations else np.zeros(1)
        return LoopStats(self.rate_hz, self._ticks, self._early, self._overruns,
                         float(np.percentile(late, 50)), float(np.percentile(late, 99)), float(late.max()),
                         float(np.percentile(dur, 50)), float(np.percentile(dur, 99)))


def bare_sleep_lateness(rate_hz: float, seconds: float) -> list[float]:
    """The floor: a bare ``time.sleep`` loop at ``rate_hz``, its lateness after each deadline (s)."""
    period = 1.0 / rate_hz
    out = []
    deadline = time.monotonic()
    end = deadline + seconds
    while deadline < end:
        deadline += period
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        out.append(time.monotonic() - deadline)
    return out


# A control process asks for this niceness (-20 most favoured, 0 ordinary, 19 least): on a
# loaded machine a browser, a build or the test suite then waits for the loop, not the loop
# for them.  CFS weighs a thread at -10 about nine times one at 0, so it gets the CPU it
# needs (a robot takes 0.1-0.3 of a core) without ever taking it all away from the others.
CONTROL_NICENESS = -10


def add_nice_arg(p: argparse.ArgumentParser, what: str) -> None:
    """The ``--nice`` option of a process that must not wait for others (``what`` runs in it)."""
    p.add_argument("--nice", type=int, default=CONTROL_NICENESS, metavar="N",
                   help=f"run {what} at this niceness, ahead of ordinary work, when allowed (root or "
                        f"CAP_SYS_NICE; default {CONTROL_NICENESS}; 0 keeps the ordinary priority)")


def run_ahead(niceness: int = CONTROL_NICENESS) -> str:
    """Lower every thread of this process to ``niceness``; a phrase saying what it runs at.

    On Linux niceness is each thread's own and a new thread inherits its creator's: called
    before the Zenoh session opens, the network threads run ahead too.  Lowering it needs
    the right to (root, CAP_SYS_NICE or an RLIMIT_NICE allowance): without it the process
    keeps its niceness and the phrase says why.  Never raises the niceness it has.
    """
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if niceness >= current:
        return f"niceness {current}"
    try:
        tasks = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread only
        tasks = [0]
    for tid in tasks:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, niceness)
        except PermissionError:
            return f"niceness {current} (not permitted to lower it to {niceness}: needs root or CAP_SYS_NICE)"
        except ProcessLookupError:  # a thread that ended meanwhile
            pass
    return f"niceness {niceness}"
