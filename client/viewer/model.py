"""What the viewer knows: the newest telemetry of every robot, stored by Zenoh callbacks.

:class:`Telemetry` is the only thing Zenoh callbacks (and the command and
replay threads) touch.  Each store takes one lock, replaces the newest value
or appends to a bounded deque and bumps a counter; nothing is drawn there.
The render thread compares the counters with the ones it drew last and reads
only what changed.  Nothing here imports viser or zenoh or reads a clock
except through the ``clock`` passed in.

Per robot (:class:`RobotData`):

- ``state``, ``truth``: the newest State and simulated Truth, with counters.
- ``dots``: the last ``DOTS_KEPT`` vision detections (x, y) [m].
- ``track``: estimated positions (t [s], x, y [m]) of the last
  ``WINDOW_S``, one every ``TRACK_STEP_M`` of travel.
- ``replay_track``: the estimated positions (x, y [m]) of the robot's last
  replay, the whole run, kept until :meth:`Telemetry.clear_replay_tracks`.
- ``history``: one :data:`HISTORY_COLUMNS` row per state for the plots.
- ``events``: the robot's last events, newest last.

Field-wide: liveliness of every robot and of the simulated field, the answers
to this viewer's commands (and rejections of anyone's), replay progress.
Units: SI, radians, UNIX seconds.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from racbot.wire import codec as wire
from racbot.client.api import RobotRef

WINDOW_S = 10.0  # track and plot history
DOTS_KEPT = 300  # vision detections kept per robot, as the paper's tracking tool
TRACK_STEP_M = 0.005  # a new track point after this much travel
EVENTS_KEPT = 8
ANSWERS_KEPT = 12
# One row per state, for the plots (metres, radians, m/s, rad/s, N·m).
HISTORY_COLUMNS = ("t", "e_xy", "e_h", "v", "w", "v_ref", "w_ref", "tau_l", "tau_r")
_HISTORY_KEPT = int(WINDOW_S * 50 * 1.5)  # 50 Hz states, with room for jitter


@dataclass
class RobotData:
    """Everything stored about one robot (read and written under ``Telemetry.lock``)."""

    ref: RobotRef
    alive: bool = False
    state: wire.State | None = None
    state_n: int = 0
    truth: wire.Truth | None = None
    truth_n: int = 0
    dots: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=DOTS_KEPT))
    dots_n: int = 0
    track: deque[tuple[float, float, float]] = field(default_factory=deque)
    track_n: int = 0
    replay_track: list[tuple[float, float]] = field(default_factory=list)
    replay_track_n: int = 0
    recording: bool = False  # a replay runs: its positions go to replay_track
    history: deque[tuple[float, ...]] = field(default_factory=lambda: deque(maxlen=_HISTORY_KEPT))
    events: deque[wire.Event] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    events_n: int = 0


@dataclass(frozen=True, slots=True)
class Answer:
    """One line for the page: what became of a command, or a rejection seen on the wire."""

    n: int
    t: float
    text: str
    ok: bool


@dataclass(frozen=True, slots=True)
class ReplayStatus:
    name: str | None = None  # None: no replay has run
    text: str = "no replay running"
    fraction: float = 0.0
    running: bool = False


class Telemetry:
    """Thread-safe store of the newest data; every ``*_n`` counter bumps when its value changes."""

    def __init__(self, clock: Callable[[], float] = time.time, reject_grace_s: float = 2.5) -> None:
        self.lock = threading.Lock()
        self._clock = clock
        self.robots: dict[RobotRef, RobotData] = {}
        self.alive_n = 0
        self.sim_alive = False
        self.answers: deque[Answer] = deque(maxlen=ANSWERS_KEPT)
        self.answer_n = 0
        self.replay = ReplayStatus()
        self.replay_n = 0
        self.ball: wire.BallTruth | None = None  # the simulated ball, on a field that has one
        self.ball_n = 0
        # Each camera's coverage as seen: the bounds (x0, y0, x1, y1) of everything it has reported.
        self.coverage: dict[int, tuple[float, float, float, float]] = {}
        self.coverage_n = 0
        self.game: wire.GameState | None = None  # the referee's latest state (None: no referee heard)
        # Rejections seen on event keys wait ``reject_grace_s`` (longer than a
        # command's answer timeout): if one of this viewer's commands had that
        # seq, its Outcome already said so and the event is not repeated.
        self._reject_grace_s = reject_grace_s
        self._pending_rejects: deque[tuple[float, RobotRef, wire.Event]] = deque(maxlen=64)
        self._own_seqs: deque[int] = deque(maxlen=256)

    def _robot(self, ref: RobotRef) -> RobotData:
        data = self.robots.get(ref)
        if data is None:
            data = self.robots[ref] = RobotData(ref)
        return data

    # --- stores (Zenoh callbacks, command and replay threads) -------------------

    def set_alive(self, ref: RobotRef, alive: bool) -> None:
        with self.lock:
            data = self._robot(ref)
            if data.alive != alive:
                data.alive = alive
                self.alive_n += 1

    def set_sim_alive(self, alive: bool) -> None:
        with self.lock:
            self.sim_alive = alive

    def add_state(self, state: wire.State) -> None:
        ref = RobotRef(state.team, state.id)
        x, y, _h = state.pose
        row = (state.t, math.hypot(state.error[0], state.error[1]), state.error[2], state.vel[0], state.vel[1],
               state.ref[3], state.ref[4], state.torque[0], state.torque[1])
        with self.lock:
            data = self._robot(ref)
            data.state = state
            data.state_n += 1
            data.history.append(row)
            track = data.track
            if state.localized and (not track or math.hypot(x - track[-1][1], y - track[-1][2]) >= TRACK_STEP_M):
                track.append((state.t, x, y))
                data.track_n += 1
            while track and track[0][0] < state.t - WINDOW_S:
                track.popleft()
                data.track_n += 1
            kept = data.replay_track
            if data.recording and state.localized and (not kept or math.dist((x, y), kept[-1]) >= TRACK_STEP_M):
                kept.append((x, y))
                data.replay_track_n += 1

    def add_truth(self, truth: wire.Truth) -> None:
        with self.lock:
            data = self._robot(RobotRef(truth.team, truth.id))
            data.truth = truth
            data.truth_n += 1

    def add_ball(self, ball: wire.BallTruth) -> None:
        with self.lock:
            self.ball = ball
            self.ball_n += 1

    def add_frame(self, frame: wire.VisionFrame) -> None:
        with self.lock:
            for d in frame.robots:
                data = self._robot(RobotRef(d.team, d.id))
                data.dots.append((d.x, d.y))
                data.dots_n += 1
            points = [(d.x, d.y) for d in frame.robots] + [(b.x, b.y) for b in frame.balls]
            if points:
                xs, ys = [p[0] for p in points], [p[1] for p in points]
                old = self.coverage.get(frame.camera)
                new = (min(xs), min(ys), max(xs), max(ys)) if old is None else \
                    (min(old[0], *xs), min(old[1], *ys), max(old[2], *xs), max(old[3], *ys))
                if new != old:
                    self.coverage[frame.camera] = new
                    self.coverage_n += 1

    def add_event(self, ref: RobotRef, event: wire.Event) -> None:
        with self.lock:
            data = self._robot(ref)
            data.events.append(event)
            data.events_n += 1
            if event.kind == "rejected":
                self._pending_rejects.append((self._clock(), ref, event))

    def answer(self, text: str, ok: bool, seq: int | None = None) -> None:
        """Record what became of one of this viewer's commands (``seq``: the command's)."""
        with self.lock:
            if seq is not None:
                self._own_seqs.append(seq)
            self.answer_n += 1
            self.answers.append(Answer(self.answer_n, self._clock(), text, ok))

    def set_replay(self, status: ReplayStatus) -> None:
        with self.lock:
            self.replay = status
            self.replay_n += 1

    def record_replay_track(self, ref: RobotRef, on: bool) -> None:
        """Start the robot's replay track afresh and record into it (``on``), or stop recording (it stays)."""
        with self.lock:
            data = self._robot(ref)
            if on:
                data.replay_track.clear()
                data.replay_track_n += 1
            data.recording = on

    def clear_replay_tracks(self) -> None:
        """Forget every robot's replay track ("clear track"); one being recorded starts again, empty."""
        with self.lock:
            for data in self.robots.values():
                if data.replay_track:
                    data.replay_track.clear()
                    data.replay_track_n += 1

    def clear_traces(self, ref: RobotRef) -> None:
        """Forget a robot's track, vision dots and plot history (a replay starts afresh)."""
        with self.lock:
            data = self._robot(ref)
            data.dots.clear()
            data.track.clear()
            data.history.clear()
            data.dots_n += 1
            data.track_n += 1

    # --- reads (the render thread) --------------------------------------------------

    def flush_rejections(self) -> None:
        """Turn rejections nobody's Outcome reported (others' commands, renewals) into answers."""
        with self.lock:
            now = self._clock()
            while self._pending_rejects and self._pending_rejects[0][0] <= now - self._reject_grace_s:
                _t, ref, event = self._pending_rejects.popleft()
                if event.seq in self._own_seqs:
                    continue
                self.answer_n += 1
                what = event.command or "a command"
                self.answers.append(Answer(self.answer_n, now, f"{ref} rejected {what} seq={event.seq} "
                                           f"(sent by another client or a renewal): {event.reason}", False))

    def alive_refs(self) -> list[RobotRef]:
        with self.lock:
            return sorted(ref for ref, data in self.robots.items() if data.alive)

    def get(self, ref: RobotRef) -> RobotData | None:
        """The robot's record; read its immutable fields (``state``, ``truth``, counters) without the lock."""
        with self.lock:
            return self.robots.get(ref)

    def dots(self, ref: RobotRef) -> np.ndarray:
        """The robot's vision dots, shape (N, 2)."""
        with self.lock:
            data = self.robots.get(ref)
            pts = list(data.dots) if data is not None else []
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def track(self, ref: RobotRef) -> np.ndarray:
        """The robot's recent estimated positions, shape (N, 2)."""
        with self.lock:
            data = self.robots.get(ref)
            pts = [(x, y) for _t, x, y in data.track] if data is not None else []
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def replay_track(self, ref: RobotRef) -> np.ndarray:
        """The positions of the robot's last replay, shape (N, 2)."""
        with self.lock:
            data = self.robots.get(ref)
            pts = list(data.replay_track) if data is not None else []
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def history(self, ref: RobotRef) -> np.ndarray:
        """The robot's plot rows of the last ``WINDOW_S``, shape (N, len(HISTORY_COLUMNS))."""
        with self.lock:
            data = self.robots.get(ref)
            rows = list(data.history) if data is not None else []
        out = np.asarray(rows, dtype=np.float64).reshape(-1, len(HISTORY_COLUMNS))
        if len(out):
            out = out[out[:, 0] >= out[-1, 0] - WINDOW_S]
        return out

    def events(self, ref: RobotRef) -> list[wire.Event]:
        with self.lock:
            data = self.robots.get(ref)
            return list(data.events) if data is not None else []

    def answers_since(self, n: int) -> list[Answer]:
        with self.lock:
            return [a for a in self.answers if a.n > n]
