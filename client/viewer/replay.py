"""Replays of the paper's Fig. 3 on the live simulated field, with the selected robot.

A :class:`Replay` is data: a start pose, then :class:`Step` s at times after
the scenario's first command, and a duration.  The numbers are the lockstep
scenarios' (``racbot.sim.scenarios``), so the live run and ``racbot scenario``
show the same experiment:

- Fig. 3A: setPosition (0, 0, 0) from (−0.75, 0.55, −0.4) against a 1.5 N
  cable pulling towards (−3, 2).
- Fig. 3B: from (−2, 0, 0), setVelocity 0.3 m/s at 0 rad (renewed); the left
  wheel held for 0.8 s at +3 s and +7 s, the marker hidden for 1 s at +5 s;
  11 s, then halt.
- Fig. 3C: from (−2, −1, 0.5), setVelocity 0.3 m/s at 0 rad, at 1.3 rad after
  2.3 s, again at 1.3 rad after 4.3 s, halt at 6.3 s.

:class:`ReplayRunner` runs one at a time on a daemon thread: it drives the
robot to the start (``set_position(wait=True)``), clears the robot's track
and dots, then sends each step on time through the client library (commands)
and ``disturb`` (``wire.Disturb`` on ``sim/disturb``).  From the start pose
to the end (or a stop) the robot's path is recorded as its replay track,
which stays on the field until the user clears it.  Progress and every
answer go to :class:`~racbot.client.viewer.model.Telemetry`; nothing here
touches viser.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

from racbot.wire import codec as wire
from racbot.client.api import Outcome, Robot
from racbot.client.viewer.model import ReplayStatus, Telemetry
from racbot.client.viewer.text import POSE_UNITS, position_call, quantities, velocity_call
from racbot.sim.scenarios import (FIG3A_DRAG_N, FIG3A_START, FIG3B_BLOCKS, FIG3B_OCCLUSION, FIG3B_START,
                                  FIG3C_COMMANDS, FIG3C_HALT_S, FIG3C_START)

log = logging.getLogger("racbot.viewer")

FIG3A_ANCHOR = (-3.0, 2.0)  # the cable's anchor in ``fig3a_setpoint``
FIG3_SPEED_MPS = 0.3
START_TIMEOUT_S = 30.0  # to the start: a loaded machine's robot can take longer than a quiet one's 3 s
_PROGRESS_PERIOD_S = 0.2
STEP_UNITS = {"position": POSE_UNITS, "velocity": ("m/s", "rad"), "halt": (), "block": ("s",), "hide": ("s",),
              "drag": ("N", "m", "m", "s"), "clear": ()}


@dataclass(frozen=True, slots=True)
class Step:
    """One action at ``t_s`` after the scenario's first command.

    ``kind``: ``position`` (x, y, h), ``velocity`` (v, angle), ``halt``,
    ``block`` (duration: the left wheel), ``hide`` (duration), ``drag``
    (force, anchor x, anchor y, duration), ``clear``.
    """

    t_s: float
    kind: str
    values: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class Replay:
    name: str
    start: tuple[float, float, float]
    steps: tuple[Step, ...]
    duration_s: float


def _fig3a() -> Replay:
    return Replay("Fig. 3A", (FIG3A_START.x, FIG3A_START.y, FIG3A_START.h),
                  (Step(0.0, "drag", (FIG3A_DRAG_N, *FIG3A_ANCHOR, 8.0)),
                   Step(0.0, "position", (0.0, 0.0, 0.0)),
                   Step(6.0, "clear")), 6.0)


def _fig3b() -> Replay:
    (b0, b1), (b2, b3) = FIG3B_BLOCKS
    return Replay("Fig. 3B", (FIG3B_START.x, FIG3B_START.y, FIG3B_START.h),
                  (Step(0.0, "velocity", (FIG3_SPEED_MPS, 0.0)),
                   Step(b0, "block", (b1 - b0,)),
                   Step(FIG3B_OCCLUSION[0], "hide", (FIG3B_OCCLUSION[1] - FIG3B_OCCLUSION[0],)),
                   Step(b2, "block", (b3 - b2,)),
                   Step(11.0, "halt")), 11.0)


def _fig3c() -> Replay:
    t_first = FIG3C_COMMANDS[0][0]
    steps = [Step(t - t_first, "velocity", (FIG3_SPEED_MPS, angle)) for t, angle in FIG3C_COMMANDS]
    steps.append(Step(FIG3C_HALT_S - t_first, "halt"))
    return Replay("Fig. 3C", (FIG3C_START.x, FIG3C_START.y, FIG3C_START.h), tuple(steps),
                  FIG3C_HALT_S - t_first + 1.5)


REPLAYS: dict[str, Replay] = {r.name: r for r in (_fig3a(), _fig3b(), _fig3c())}


def step_text(step: Step) -> str:
    """How the replay's progress line writes a step: ``block 0.8 s``, ``drag 1.5 N, -3 m, 2 m, 8 s``."""
    return f"{step.kind} {quantities(step.values, STEP_UNITS[step.kind])}".rstrip()


class ReplayRunner:
    """Runs one replay at a time; ``disturb`` publishes a ``wire.Disturb`` to the field."""

    def __init__(self, telemetry: Telemetry, disturb: Callable[[wire.Disturb], None]) -> None:
        self.telemetry = telemetry
        self._disturb = disturb
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def running(self) -> bool:
        thread = self._thread
        return thread is not None and thread.is_alive()

    def start(self, replay: Replay, robot: Robot) -> bool:
        """Start ``replay`` with ``robot``; False if one is already running."""
        with self._lock:
            if self.running:
                return False
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, args=(replay, robot, self._stop),
                                            name=f"racbot-replay-{replay.name}", daemon=True)
            self._thread.start()
            return True

    def stop(self, join_s: float = 5.0) -> None:
        """Abort the running replay (the robot is halted) and wait for its thread."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(join_s)

    # --- the replay thread -------------------------------------------------------------

    def _status(self, replay: Replay, text: str, fraction: float, running: bool = True) -> None:
        self.telemetry.set_replay(ReplayStatus(replay.name, text, fraction, running))

    def _answer(self, robot: Robot, what: str, outcome: Outcome) -> None:
        self.telemetry.answer(f"{robot.ref} {what} [replay]: {outcome}", outcome.accepted, outcome.seq)

    def _run(self, replay: Replay, robot: Robot, stop: threading.Event) -> None:
        try:
            self._replay(replay, robot, stop)
        except Exception as exc:
            log.exception("replay %s failed", replay.name)
            self._status(replay, f"failed: {exc}", 0.0, running=False)
        finally:
            self.telemetry.record_replay_track(robot.ref, False)

    def _replay(self, replay: Replay, robot: Robot, stop: threading.Event) -> None:
        ref = robot.ref
        self.telemetry.clear_traces(ref)
        self._disturb(wire.Disturb("clear", ref.team, ref.id))
        x, y, h = replay.start
        self._status(replay, f"driving {ref} to the start ({quantities(replay.start, POSE_UNITS)})", 0.0)
        state = robot.state
        deadline = time.monotonic() + 3.0
        while state is not None and state.mode == "halting" and time.monotonic() < deadline and not stop.is_set():
            state = robot.wait_state()  # a halting robot refuses commands until it reports halted
        outcome = robot.set_position(x, y, h, wait=True, timeout=START_TIMEOUT_S)
        self._answer(robot, "setPosition to the start", outcome)
        if not (outcome.accepted and outcome.arrived):
            self._status(replay, f"could not reach the start: {outcome.reason}", 0.0, running=False)
            return
        self.telemetry.clear_traces(ref)
        self.telemetry.record_replay_track(ref, True)
        t0 = time.monotonic()
        for step in replay.steps:
            if not self._wait_until(replay, t0, step.t_s, stop):
                self._abort(replay, robot)
                return
            self._do(replay, robot, step)
        if not self._wait_until(replay, t0, replay.duration_s, stop):
            self._abort(replay, robot)
            return
        self._status(replay, f"done ({replay.duration_s:.1f} s)", 1.0, running=False)

    def _wait_until(self, replay: Replay, t0: float, t_s: float, stop: threading.Event) -> bool:
        """Wait until ``t_s`` after ``t0``, reporting progress; False if stopped."""
        while True:
            elapsed = time.monotonic() - t0
            remaining = t_s - elapsed
            if remaining <= 0:
                return True
            self._status(replay, f"t = {elapsed:.1f} s of {replay.duration_s:.1f} s",
                         elapsed / replay.duration_s)
            if stop.wait(min(remaining, _PROGRESS_PERIOD_S)):
                return False

    def _abort(self, replay: Replay, robot: Robot) -> None:
        self._answer(robot, "halt", robot.halt())
        self._disturb(wire.Disturb("clear", robot.ref.team, robot.ref.id))
        self._status(replay, "stopped", 0.0, running=False)

    def _do(self, replay: Replay, robot: Robot, step: Step) -> None:
        team, rid = robot.ref
        v = step.values
        if step.kind == "position":
            self._answer(robot, position_call(*v), robot.set_position(*v))
        elif step.kind == "velocity":
            self._answer(robot, velocity_call(*v), robot.set_velocity(v[0], v[1]))
        elif step.kind == "halt":
            self._answer(robot, "halt", robot.halt())
        elif step.kind == "block":
            self._disturb(wire.Disturb("block_wheel", team, rid, side="left", duration=v[0]))
        elif step.kind == "hide":
            self._disturb(wire.Disturb("hide", team, rid, duration=v[0]))
        elif step.kind == "drag":
            self._disturb(wire.Disturb("drag", team, rid, force=v[0], anchor=(v[1], v[2]), duration=v[3]))
        elif step.kind == "clear":
            self._disturb(wire.Disturb("clear", team, rid))
        else:  # pragma: no cover - the replays above use only these kinds
            raise ValueError(f"unknown replay step {step.kind!r}")
        self.telemetry.set_replay(ReplayStatus(replay.name, step_text(step), self.telemetry.replay.fraction, True))
