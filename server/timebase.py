"""Other machines' clocks on this process's monotonic clock.

The controller runs on ``time.monotonic()`` (a wall-clock step cannot
extend a ttl or jump the reference).  Stamps that come over the network --
a vision frame's ``t_capture`` and ``t_sent``, an encoder sample's ``t`` --
are UNIX seconds of *another* machine's clock, which need not agree with
ours.  :class:`RemoteClock` maps them onto the local monotonic clock by the
offset ``received_local - sent_remote``, taking the smallest offset seen over
a sliding window: the sample that crossed the network fastest is the best
estimate of the clocks' difference (transport delay, sub-millisecond on a
LAN, is taken as zero), and samples delivered late in a burst (after this
process was frozen, say) are not mistaken for fresh ones.  The window spans
``window_s`` of *observed* time: a silence (no samples, or this process
frozen) does not count, so the minimum from before it is kept until the
samples after it have filled a window, and a burst of stale samples after a
freeze cannot take its place.  A step of the remote clock is followed at
once when it moves the offset down and within one window when it moves it up.

Pure arithmetic on times passed in: nothing here reads a clock.
"""

from __future__ import annotations

from collections import deque


# A silence longer than this between two samples counts as this long in the window (s).
_MAX_COUNTED_GAP_S = 0.1


class RemoteClock:
    """Sliding-window minimum of ``local - remote`` over ``window_s`` of observed time."""

    def __init__(self, window_s: float) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.window_s = window_s
        # (observed time, offset), offsets increasing: the front is the window's minimum.
        self._mins: deque[tuple[float, float]] = deque()
        self._observed_s = 0.0           # local time with silences cut to _MAX_COUNTED_GAP_S
        self._last_local_s: float | None = None

    def observe(self, remote_s: float, local_s: float) -> float:
        """Record that a message stamped ``remote_s`` arrived at ``local_s``; returns the offset."""
        if self._last_local_s is not None:
            self._observed_s += min(max(local_s - self._last_local_s, 0.0), _MAX_COUNTED_GAP_S)
        self._last_local_s = local_s
        offset = local_s - remote_s
        now, mins = self._observed_s, self._mins
        while mins and mins[-1][1] >= offset:
            mins.pop()
        mins.append((now, offset))
        horizon = now - self.window_s
        while mins[0][0] < horizon:
            mins.popleft()
        return mins[0][1]

    @property
    def offset_s(self) -> float | None:
        """``local - remote`` (s), or None before the first observation."""
        return self._mins[0][1] if self._mins else None

    def to_local(self, remote_s: float) -> float:
        """A remote stamp on the local clock (call after at least one ``observe``)."""
        return remote_s + self._mins[0][1]
