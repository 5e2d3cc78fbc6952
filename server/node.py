"""The robot process: robots' controllers on the network, in real time.

This is the edge of the sans-I/O core: it owns the Zenoh session, the codec
and the clocks.  The controller runs on ``time.monotonic()``; UNIX stamps
are converted at this edge (vision capture times through the camera's own
clock, see :mod:`racbot.server.timebase`; the stamps this robot publishes
from its wall clock), so a wall-clock step changes no ttl and no reference.

Halts, vision frames and config queries arrive through Zenoh callbacks that
never block and never raise: they append raw payloads to bounded queues and
wake the loop (vision frames do not: they are fused at the next tick, at
their capture time, for four cameras' 240 frames a second would otherwise
add a tick of every robot for each of half of them).  Halts have a queue of their own, drained first and always
woken for, so no flood of other commands can delay or drop one.  The robot's
other commands wait in a Zenoh FIFO channel that the loop empties each tick
(no Python thread runs per command, so a flood of them does not fight the
loop for the GIL); every command is answered or counted (of more than
``_INBOX`` waiting in one tick the older are dropped unread, counted and
answered by one ``rejected`` for the lot).  The loop decodes, ticks the
:class:`~racbot.server.controller.Controller` and hands what it publishes
(events, states, config replies) to an :class:`Outbox` thread, so a tick
never waits on the network.

Subscriptions: this robot's ``cmd/*``, its team's and everyone's ``halt``,
and ``vision/*``.  Publications: ``state`` (50 Hz by default), ``event`` (one a
command, arrival, halt, timeout, fault), the ``alive`` liveliness token and
the ``config`` queryable (applied by the loop, answered once applied).
A tick that raises brakes the wheels and faults the robot; the loop goes on
serving halts and state.  A drive that goes quiet for ``drive_timeout_s``
faults the robot (wheels braked); when it answers again the robot holds
where it is, ``halted``, until a new command.

One process can run several robots (``racbot robot --team blue --id 0-5``):
a :class:`RobotHost` holds what they share (the Zenoh session, one
real-time loop ticking every robot in turn, the vision subscription, each
frame decoded once for all of them, and the outbox); each
:class:`RobotNode` keeps its own keys, state, events, liveliness token,
config and drive exactly as protocol.md says, so a client cannot tell how
robots are spread over processes.  One robot's fault or exception stops no
other.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import queue
import signal
import sys
import threading
import time
import traceback
from collections import deque
from typing import Any, Callable

import zenoh

from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, add_net_args, event_publisher, net_from_args, open_session, stream_publisher
from racbot.wire.commands import Command, Dribble, Halt, Kick
from racbot.wire.keys import parse_robots
from racbot.server.geometry import VisionPose
from racbot.server.config import (DIVISIONS, ConfigError, ControllerConfig, default_config, flatten, load_config,
                                  with_changes)
from racbot.server.controller import COMMAND_NAMES, Controller, ControllerEvent, Mode, Snapshot, TickResult
from racbot.server.drive import Drive
from racbot.server.field_drive import FieldDrive, TeamDrive
from racbot.server.loop import RealTimeLoop, add_nice_arg, run_ahead
from racbot.server.timebase import RemoteClock

_INBOX = 256          # setPosition/setVelocity (and unknown commands) taken per tick, the newest; older ones dropped
# Commands wait for the loop in a Zenoh FIFO channel this deep.  Full, it would hold
# up the session's receiving (halts too): 1.6 s of a 10 kHz flood, longer than a
# stall that already brakes the robot (SAFETY.md 6).
_COMMAND_CHANNEL = 16384
_HALT_INBOX = 64      # halts waiting for the next tick: their own queue, drained first
_VISION_INBOX = 32    # vision frames waiting for the next tick
_CONFIG_INBOX = 8     # config queries waiting for the loop
_OUTBOX = 8192        # publications waiting beyond which states and motion answers are dropped (counted)
_SHUTDOWN_BRAKE_S = 2.5
# A drive that has not answered for this long faults the robot (protocol.md, SAFETY.md).
DRIVE_TIMEOUT_S = 1.0
# Vision: the camera clock is mapped onto ours over this window; frames whose own
# age (t_sent - t_capture) is negative or beyond the limit are counted as bad.
_VISION_CLOCK_WINDOW_S = 2.0
_VISION_AGE_MAX_S = 1.0
_MAX_CAMERAS = 16
# How long the loop waits for an answer to "is this robot already running?".
DUPLICATE_CHECK_S = 1.0
_PERCENTILES_EVERY_S = 0.25  # the vision-to-estimate percentiles, recomputed at most this often
_ERRORS_LOGGED = 3    # tracebacks printed in full; later ones are counted


class RobotAlreadyRunning(RuntimeError):
    """Another process already answers as this robot."""


_WAKE, _CLOSE = object(), object()  # the outbox's markers


class Outbox:
    """One thread that publishes what the loop hands it, so the loop never blocks.

    ``send(fn, *args)`` queues a call (a ``put`` or a query ``reply``).  What a
    later message supersedes is ``droppable`` (states, and answers to
    setPosition/setVelocity): it is dropped once ``backlog`` calls wait
    (counted in ``dropped``).  The rest (halts' answers, ``halted``,
    ``fault``, ``timeout``, ``arrived``, config replies) is always sent, in
    order, ahead of any droppable call still waiting, so a flood of motion
    answers never holds up a halt's.
    """

    def __init__(self, name: str, backlog: int = _OUTBOX) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()   # droppable calls and markers
        self._urgent: deque[tuple[Callable[..., Any], tuple[Any, ...]]] = deque()
        self._backlog = backlog
        self.dropped = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def send(self, fn: Callable[..., Any], *args: Any, droppable: bool = False) -> None:
        if not droppable:
            self._urgent.append((fn, args))
            self._queue.put(_WAKE)
        elif self._queue.qsize() < self._backlog:
            self._queue.put((fn, args))
        else:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            while self._urgent:
                self._call(*self._urgent.popleft())
            if item is _CLOSE:
                return
            if item is not _WAKE:
                self._call(*item)

    def _call(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a closed session at shutdown, a reply to a gone query
            self.failed += 1
            if self.failed <= _ERRORS_LOGGED:
                print(f"outbox: {fn.__qualname__} failed: {exc!r}", file=sys.stderr)

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued (up to ``timeout_s``), then end the thread."""
        self._queue.put(_CLOSE)
        self._thread.join(timeout_s)


def _reply(query: zenoh.Query, payload: bytes) -> None:
    try:
        query.reply(query.key_expr, payload)
    finally:
        query.drop()


class RobotHost:
    """What the robots of one process share: session, real-time loop, vision, outbox.

    Vision frames are decoded once per tick for all the robots (their capture
    times mapped onto our clock per camera) and handed to each robot as its
    own detections.  :meth:`run` ticks every robot until ``stop`` is set,
    then brakes them all.
    """

    def __init__(self, net: NetConfig, rate_hz: float, session: zenoh.Session | None = None,
                 clock: Callable[[], float] = time.monotonic, name: str = "robots") -> None:
        self.keys = wire.Keys(net.prefix)
        self._own_session = session is None
        self.session = session if session is not None else open_session(net)
        self._clock = clock
        self.robots: list[RobotNode] = []
        self.loop = RealTimeLoop(rate_hz, self._tick, clock=clock)
        self.outbox = Outbox(f"racbot-outbox-{name}")
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._vision: deque[tuple[float, bytes]] = deque(maxlen=_VISION_INBOX)
        self._cameras: dict[int, RemoteClock] = {}
        self.bad_frames = 0
        self.vision_dropped = 0      # frames pushed out of the full vision queue unread
        self._vision_sub = self.session.declare_subscriber(self.keys.vision("*"), self._on_vision)
        # The referee: the last command heard and when (our clock); every robot obeys its rule.
        self.referee: tuple[str, float] | None = None
        self.bad_referee = 0
        self._referee_sub = self.session.declare_subscriber(self.keys.referee(), self._on_referee)
        self.buses: list[TeamDrive] = []  # drives shared by several robots: flushed once a tick

    def team_drive(self, team: str) -> TeamDrive:
        """The one bus (:class:`TeamDrive`) this process drives ``team``'s robots on a field through."""
        for bus in self.buses:
            if bus.team == team:
                return bus
        bus = TeamDrive(self.session, self.keys, team)
        self.buses.append(bus)
        return bus

    def check_unique(self, robots: list[tuple[str, int]]) -> None:
        """Refuse to be a second process for any of ``robots``: someone holding its token answers."""
        ours = {self.keys.alive(team, rid): f"{team}/{rid}" for team, rid in robots}
        for reply in self.session.liveliness().get(self.keys.all_alive(), timeout=DUPLICATE_CHECK_S):
            ok = getattr(reply, "ok", None)
            if ok is not None and str(ok.key_expr) in ours:
                key = str(ok.key_expr)
                raise RobotAlreadyRunning(f"robot {ours[key]} is already running (its alive token {key} answers): "
                                          "stop that process first, or pick another --id")

    def _on_vision(self, sample: zenoh.Sample) -> None:
        try:
            item = (time.monotonic(), sample.payload.to_bytes())
            with self._lock:
                if len(self._vision) == _VISION_INBOX:
                    self.vision_dropped += 1
                self._vision.append(item)
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"robots: vision callback failed: {exc!r}", file=sys.stderr)

    def _on_referee(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:  # the referee ended cleanly: no referee again
            self.referee = None
            self.loop.wake.set()
            return
        try:
            state = wire.GameState.decode(sample.payload.to_bytes())
        except wire.DecodeError:
            self.bad_referee += 1
            return
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"robots: referee callback failed: {exc!r}", file=sys.stderr)
            return
        changed = self.referee is None or self.referee[0] != state.command
        self.referee = (state.command, self._clock())  # one assignment: the loop reads it whole
        if changed:
            self.loop.wake.set()  # a HALT brakes from the next tick, not a period later

    def game_rule(self, now_s: float) -> str:
        """The rule every robot of ours obeys now (``wire.GAME_RULES``)."""
        heard = self.referee
        if heard is None:
            return "none"
        return wire.game_rule(heard[0], silent=now_s - heard[1] > wire.REFEREE_SILENT_S)

    def _hand_out_vision(self) -> None:
        """Decode the waiting frames once; give each robot of ours its detections (capture times on our clock)."""
        mine = {(r.team, r.id): r for r in self.robots}
        while self._vision:
            with self._lock:
                received_s, raw = self._vision.popleft()
            try:
                frame = wire.VisionFrame.decode(raw)
            except wire.DecodeError:
                self.bad_frames += 1
                continue
            age = frame.t_sent - frame.t_capture
            camera = self._cameras.get(frame.camera)
            if not 0.0 <= age <= _VISION_AGE_MAX_S or (camera is None and len(self._cameras) >= _MAX_CAMERAS):
                self.bad_frames += 1
                continue
            if camera is None:
                camera = self._cameras[frame.camera] = RemoteClock(_VISION_CLOCK_WINDOW_S)
            camera.observe(frame.t_sent, received_s)
            t_capture = camera.to_local(frame.t_capture)
            for d in frame.robots:
                robot = mine.get((d.team, d.id))
                if robot is not None:
                    robot.vision_in.append(VisionPose(t_capture, d.x, d.y, d.h))
                    robot.vision_sent.append(frame.t_sent)

    def _tick(self, early: bool) -> None:
        if self._vision:
            self._hand_out_vision()
        rule = self.game_rule(self._clock())
        for robot in self.robots:
            robot.controller.obey(rule)
            try:
                robot._tick(early)
            except Exception as exc:  # _tick faults its own robot; this is the last net for the others
                print(f"robot {robot.team}/{robot.id}: tick failed outside the control step: {exc!r}",
                      file=sys.stderr)
        self._flush()

    def _flush(self) -> None:
        for bus in self.buses:
            try:
                bus.flush()
            except Exception as exc:  # a put that fails (a session closing) must not stop the loop
                print(f"robots: torques for {bus.team} not sent: {exc!r}", file=sys.stderr)

    def run(self) -> None:
        """Run until ``stop`` is set, then brake every robot, publish a last state each and leave."""
        self.loop.run(self.stop)
        for robot in self.robots:
            robot._request_halt()
        end = time.monotonic() + _SHUTDOWN_BRAKE_S
        pause = threading.Event()
        while time.monotonic() < end:
            self._tick(False)
            if all(r.stopped() for r in self.robots):
                break
            pause.wait(self.loop.period_s)
        for robot in self.robots:
            robot._last_words()
        self._flush()

    def close(self) -> None:
        for robot in self.robots:
            robot._undeclare_inputs()
        self._vision_sub.undeclare()
        self._referee_sub.undeclare()
        self.outbox.close()
        for robot in self.robots:
            robot._close_outputs()
        for bus in self.buses:
            bus.close()
        self.loop.wake.close()
        if self._own_session:
            self.session.close()


class RobotNode:
    """One robot: controller, drive, Zenoh endpoints; ticked by its :class:`RobotHost`.

    Without a ``host`` the robot gets one of its own (its session, loop and
    outbox): ``run``, ``stop``, ``loop`` and ``close`` are then the host's.

    ``clock`` is the control clock (monotonic seconds), ``wall_clock`` the
    UNIX clock that stamps what this robot publishes; both injectable so a
    test can step the wall clock.
    """

    def __init__(self, net: NetConfig, team: str, robot_id: int, config: ControllerConfig,
                 drive_factory: Callable[[zenoh.Session, wire.Keys], Drive] | None = None,
                 state_rate_hz: float = 50.0, session: zenoh.Session | None = None,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time,
                 drive_timeout_s: float = DRIVE_TIMEOUT_S, host: RobotHost | None = None) -> None:
        wire.check_robot(team, robot_id)
        if not drive_timeout_s > 0:
            raise ValueError(f"drive_timeout_s must be > 0, got {drive_timeout_s!r}")
        self._own_host = host is None
        if host is None:
            host = RobotHost(net, config.control_rate_hz, session=session, clock=clock, name=f"{team}-{robot_id}")
            try:
                host.check_unique([(team, robot_id)])
            except BaseException:
                host.close()
                raise
        elif host.loop.rate_hz != config.control_rate_hz:
            raise ValueError(f"robot {team}/{robot_id} runs at {config.control_rate_hz} Hz, "
                             f"its process's loop at {host.loop.rate_hz} Hz")
        self._host = host
        self.team, self.id = team, robot_id
        self.keys = host.keys
        self.config = config
        self._clock, self._wall_clock = clock, wall_clock
        self.controller = Controller(config, now_s=clock())
        self.session = host.session
        factory = drive_factory or (lambda s, k: FieldDrive(s, k, team, robot_id,
                                                            hold_s=config.safety.torque_hold_s))
        self.drive: Drive = factory(self.session, self.keys)
        self.drive_timeout_s = drive_timeout_s
        self.loop = host.loop
        self.stop = host.stop
        self._state_every = max(1, round(config.control_rate_hz / state_rate_hz))
        self._min_early_gap_s = self.loop.period_s / 2
        self._scheduled = 0
        self._halts: deque[tuple[str, bytes]] = deque()
        self.vision_in: list[VisionPose] = []   # this robot's detections, handed out by the host
        self.vision_sent: list[float] = []      # and their frames' send times (UNIX)
        self._config_queries: deque[zenoh.Query] = deque()
        self._lock = threading.Lock()
        # Counters (protocol.md, the state's ``loop`` map).
        self.commands_received = 0   # every command payload, on every command key
        self.commands_answered = 0   # accepted/rejected events sent for them
        self.dropped_commands = 0    # answered `rejected` at once: their queue was full
        self.rejected = 0
        self.config_queries = 0
        self.tick_errors = 0
        self._vision_latency: deque[float] = deque(maxlen=600)
        self._vision_pct = (-math.inf, 0.0, 0.0)  # (when, p50, p99) of the latency, last computed
        self.last_snapshot: Snapshot | None = None
        self._last_tick_s = -float("inf")
        self._resumed_s = -float("inf")   # when the loop last came back from a stall
        self._drive_quiet_since: float | None = None
        self._in_flight: list[Command] = []
        self._wall_offset_s = wall_clock() - clock()

        k, s = self.keys, self.session
        self._outbox = host.outbox
        self._state_pub = stream_publisher(s, k.state(team, robot_id))
        self._event_pub = event_publisher(s, k.event(team, robot_id))
        self._commands = s.declare_subscriber(f"{k.prefix}/robot/{team}/{robot_id}/cmd/*",
                                              zenoh.handlers.FifoChannel(_COMMAND_CHANNEL))
        self._subs = [
            self._commands,  # halts on it are taken by their own subscriber, below
            s.declare_subscriber(k.command(team, robot_id, "halt"), self._on_halt),
            s.declare_subscriber(k.team_halt(team), self._on_halt),
            s.declare_subscriber(k.all_halt(), self._on_halt),
        ]
        self._queryable = s.declare_queryable(k.config(team, robot_id), self._on_config)
        self._token = s.liveliness().declare_token(k.alive(team, robot_id))
        host.robots.append(self)

    @property
    def bad_frames(self) -> int:
        return self._host.bad_frames

    @property
    def vision_dropped(self) -> int:
        return self._host.vision_dropped

    # -- Zenoh callbacks: hand over and return ---------------------------------

    def _on_halt(self, sample: zenoh.Sample) -> None:
        try:
            payload = sample.payload.to_bytes()
            with self._lock:
                self.commands_received += 1
                full = len(self._halts) >= _HALT_INBOX
                if full:
                    self.dropped_commands += 1
                    self.commands_answered += 1
                else:
                    self._halts.append(("halt", payload))
            if full:
                self._emit(wire.Event(self._wall_clock(), "rejected", None,
                                      f"robot's halt queue is full ({_HALT_INBOX} waiting): halt dropped", "halt"))
            else:
                self.loop.wake.set()
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"robot {self.team}/{self.id}: halt callback failed: {exc!r}", file=sys.stderr)

    def _on_vision(self, sample: zenoh.Sample) -> None:
        self._host._on_vision(sample)

    def _on_config(self, query: zenoh.Query) -> None:
        try:
            with self._lock:
                self.config_queries += 1
                full = len(self._config_queries) >= _CONFIG_INBOX
                if not full:
                    self._config_queries.append(query)
            if full:
                _reply(query, wire.encode_config_reply(False, flatten(self.config),
                                                       "robot is busy: too many config queries waiting; try again"))
            else:
                self.loop.wake.set()
        except Exception as exc:
            print(f"robot {self.team}/{self.id}: config callback failed: {exc!r}", file=sys.stderr)

    # -- the loop ------------------------------------------------------------------

    def _emit(self, event: wire.Event, urgent: bool = False) -> None:
        superseded = event.kind in ("accepted", "rejected") and event.command in ("setPosition", "setVelocity")
        self._outbox.send(self._event_pub.put, event.encode(), droppable=superseded and not urgent)

    def _serve_config(self) -> None:
        """Apply waiting config changes between ticks and answer each once applied."""
        while self._config_queries:
            with self._lock:
                query = self._config_queries.popleft()
            try:
                changes = wire.decode_config_set(query.payload.to_bytes() if query.payload is not None else b"")
                if changes:
                    new = with_changes(self.config, changes)
                    self.controller.reconfigure(new)
                    self.config = new
                    self.drive.hold_s = new.safety.torque_hold_s
            except (wire.DecodeError, ConfigError, ValueError) as exc:
                reply = wire.encode_config_reply(False, flatten(self.config), str(exc))
            else:
                reply = wire.encode_config_reply(True, flatten(self.config), "applied" if changes else "")
            self._outbox.send(_reply, query, reply)

    def _drain(self, now_s: float) -> list[Command]:
        """Decode the waiting commands, halts first; answer the undecodable ones."""
        with self._lock:
            items = list(self._halts)
            self._halts.clear()
        items.extend(self._take_commands(now_s))
        commands: list[Command] = []
        for name, payload in items:
            try:
                commands.append(wire.decode_command(name, payload))
            except wire.DecodeError as exc:
                self._answer(now_s, "rejected", exc.seq, exc.reason, name if name in wire.COMMANDS else None)
        return commands

    def _take_commands(self, now_s: float) -> list[tuple[str, bytes]]:
        """The commands waiting in the channel (not halts): the newest ``_INBOX``.

        Older ones beyond those (a flood the loop fell behind) are dropped
        unread, counted, and answered by one ``rejected`` event for the lot:
        their seqs are unread, so one answer per command would tell no sender
        more, and answering each would make the loop fall further behind.
        """
        waiting: list[tuple[str, zenoh.Sample]] = []
        for _ in range(_COMMAND_CHANNEL):  # at most what waited: a flood cannot hold the tick here
            sample = self._commands.try_recv()
            if sample is None:
                break
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            if name != "halt":  # halts are taken by their own subscriber
                waiting.append((name, sample))
        if self.stop.is_set():  # shutting down: braking, taking no new motion
            dropped, taken, why = waiting, [], "robot is shutting down: braking"
        else:
            dropped, taken = waiting[:-_INBOX], waiting[-_INBOX:]
            why = f"robot's command queue is full: the newest {_INBOX} of a tick are taken"
        items = [(name, sample.payload.to_bytes()) for name, sample in taken]  # only these are read
        with self._lock:
            self.commands_received += len(items) + len(dropped)
            self.dropped_commands += len(dropped)
        if dropped:
            names = {name for name, _ in dropped}
            command = names.pop() if len(names) == 1 and dropped[0][0] in wire.COMMANDS else None
            self._emit(wire.Event(now_s + self._wall_offset_s, "rejected", None,
                                  f"{why}: {len(dropped)} older command{'s' if len(dropped) > 1 else ''} "
                                  "dropped unread", command), urgent=True)
        return items

    def _emit_own(self, event: ControllerEvent) -> None:
        """A controller event that answers no command (arrived, halted, timeout, fault)."""
        self._emit(wire.Event(event.t_s + self._wall_offset_s, event.kind, event.seq, event.reason, None))

    def _answer(self, now_s: float, kind: str, seq: int | None, reason: str, command: str | None) -> None:
        if kind == "rejected":
            self.rejected += 1
        with self._lock:
            self.commands_answered += 1
        self._emit(wire.Event(now_s + self._wall_offset_s, kind, seq, reason, command))

    def _vision_poses(self) -> tuple[list[VisionPose], list[float]]:
        """This robot's detections handed out since the last tick, and their frames' send times."""
        poses, sent = self.vision_in, self.vision_sent
        if poses:
            self.vision_in, self.vision_sent = [], []
        return poses, sent

    def _tick(self, early: bool) -> None:
        now = self._clock()
        if early and not self._halts and now - self._last_tick_s < self._min_early_gap_s:
            return  # a burst of commands: the next scheduled tick takes them
        if now - self._last_tick_s > self.drive_timeout_s / 2:
            self._resumed_s = now  # back from a stall: give the drive time to be heard again
        self._last_tick_s = now
        self._wall_offset_s = self._wall_clock() - now
        try:
            self._control(now, early)
        except Exception as exc:
            self._tick_failed(now, exc)

    def _control(self, now: float, early: bool) -> None:
        self._serve_config()
        commands = self._drain(now)
        reading = self.drive.read(now)
        if reading is None:  # no encoder yet: the motors are off, nothing to control
            self._answer_before_drive(now, commands)
            return
        self._in_flight = commands
        self._watch_drive(now)
        vision, sent = self._vision_poses()
        vision += self.drive.vision(now)
        result = self.controller.tick(now, (reading.left, reading.right), vision, commands,
                                      encoder_time_s=reading.t_s, kicked=reading.kicked,
                                      torque_time_s=reading.torque_t_s)
        self.drive.write(now, result.torque_left_nm, result.torque_right_nm, brake=result.brake,
                         kick=result.kick, dribble=result.dribble)
        if sent:  # vision-to-estimate: frame sent -> estimate updated and torques out (UNIX clocks)
            done = self._wall_clock()
            self._vision_latency.extend(done - t for t in sent)
        self.last_snapshot = result.snapshot
        self._publish_events(result, commands)
        self._in_flight = []
        if not early:
            self._scheduled += 1
            if self._scheduled % self._state_every == 0:
                self._publish_state(result.snapshot)

    def _answer_before_drive(self, now: float, commands: list[Command]) -> None:
        for command in commands:
            name = _name(command)
            if isinstance(command, Halt):
                self._answer(now, "accepted", command.seq, "halt: the motors are off (the drive has not answered yet)",
                             name)
            else:
                self._answer(now, "rejected", command.seq,
                             "the robot's drive has not answered yet (no encoder reading): motors are off", name)

    def _watch_drive(self, now: float) -> None:
        """A drive silent for ``drive_timeout_s`` faults the robot; its return re-arms it, holding."""
        last = self.drive.last_data_s
        if last is None:
            return
        silent_s = now - max(last, self._resumed_s)
        event = None
        if self._drive_quiet_since is None and silent_s > self.drive_timeout_s:
            self._drive_quiet_since = last
            event = self.controller.fault(now, f"drive quiet: no encoder data for {now - last:.2f} s "
                                               f"(limit {self.drive_timeout_s:.2f} s): wheels braked")
        elif self._drive_quiet_since is not None and now - last <= self.drive_timeout_s:
            gap = last - self._drive_quiet_since
            self._drive_quiet_since = None
            event = self.controller.recover(now, f"drive answers again after {gap:.2f} s: "
                                                 "holding here; send a new command")
        if event is not None:
            self._emit_own(event)

    def _tick_failed(self, now: float, exc: Exception) -> None:
        """A tick raised: brake, fault with the reason, answer its commands; the loop goes on."""
        self.tick_errors += 1
        reason = f"internal error in the control tick: {type(exc).__name__}: {exc}"[:300]
        if self.tick_errors <= _ERRORS_LOGGED:
            print(f"robot {self.team}/{self.id}: {reason}\n{traceback.format_exc()}", file=sys.stderr, flush=True)
        try:
            self.drive.write(now, 0.0, 0.0, brake=True)
        except Exception:
            pass
        try:
            event = self.controller.fault(now, reason)
        except Exception:
            event = None
        if event is not None:
            self._emit_own(event)
        for command in self._in_flight:
            self._answer(now, "rejected", command.seq, f"robot is in fault: {reason}", _name(command))
        self._in_flight = []
        snap = self.last_snapshot
        if snap is not None:
            self.last_snapshot = snap._replace(t_s=now, mode=Mode.FAULT, fault_reason=reason,
                                               torque_left_nm=0.0, torque_right_nm=0.0)
            self._publish_state(self.last_snapshot)

    def _publish_events(self, result: TickResult, commands: list[Command]) -> None:
        # The controller answers each command in order, with other events after.
        names = iter(_name(c) for c in commands)
        for ev in result.events:
            if ev.kind in ("accepted", "rejected"):
                self._answer(ev.t_s, ev.kind, ev.seq, ev.reason, next(names, None))
            else:
                self._emit_own(ev)

    def _publish_state(self, snap: Snapshot) -> None:
        self._outbox.send(self._state_pub.put, self.state_message(snap).encode(), droppable=True)

    def counters(self) -> dict[str, float]:
        """The loop statistics and message counters published in the state's ``loop`` map."""
        loop = self.loop.stats().as_dict()
        with self._lock:
            loop.update(commands_received=self.commands_received, commands_answered=self.commands_answered,
                        dropped_commands=self.dropped_commands, config_queries=self.config_queries)
        loop.update(vision_dropped=self.vision_dropped)
        loop.update(bad_frames=self.bad_frames, tick_errors=self.tick_errors,
                    outbox_dropped=self._outbox.dropped)
        snap = self.last_snapshot
        if snap is not None:
            loop.update(replans=snap.replans, loop_delay=snap.loop_delay_s, gain_scale=snap.gain_scale)
        if self._vision_latency:
            now = self._clock()
            if now - self._vision_pct[0] >= _PERCENTILES_EVERY_S:  # as the loop's own: sorting is not free
                lat = sorted(self._vision_latency)
                self._vision_pct = (now, lat[len(lat) // 2], lat[min(len(lat) - 1, int(0.99 * len(lat)))])
            loop["vision_to_estimate_p50"], loop["vision_to_estimate_p99"] = self._vision_pct[1:]
        return loop

    def state_message(self, snap: Snapshot) -> wire.State:
        return state_message(snap, self.team, self.id, self._wall_offset_s, self.counters(), self.controller.game)

    # -- lifetime ----------------------------------------------------------------------

    def run(self) -> None:
        """Run until ``stop`` is set, then brake, publish a last state and leave (with a host of its own)."""
        if not self._own_host:
            raise RuntimeError(f"robot {self.team}/{self.id} runs in its host's loop: run the host")
        self._host.run()

    def _request_halt(self) -> None:
        with self._lock:
            self._halts.clear()
            self._halts.append(("halt", wire.encode_halt()))

    def stopped(self) -> bool:
        snap = self.last_snapshot
        return snap is None or snap.mode.value in ("halted", "idle", "fault")

    def _last_words(self) -> None:
        if self.last_snapshot is not None:
            self._publish_state(self.last_snapshot)
        self.drive.write(self._clock(), 0.0, 0.0, brake=True)

    def _undeclare_inputs(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()
        for sub in self._subs:
            sub.undeclare()

    def _close_outputs(self) -> None:
        self.drive.close()
        self._state_pub.undeclare()
        self._event_pub.undeclare()

    def close(self) -> None:
        """Close the robot with its own host (a shared host closes its robots itself)."""
        if self._own_host:
            self._host.close()


_NAMES: dict[type, str] = {**COMMAND_NAMES, Kick: "kick", Dribble: "dribble"}


def state_message(snap: Snapshot, team: str, robot_id: int, wall_offset_s: float, loop: dict[str, float],
                  game: str) -> wire.State:
    """The State message of a controller's ``snap`` (times moved by ``wall_offset_s``; ``loop``: its counters)."""
    ref = snap.reference
    est = snap.estimator
    target = None if snap.target is None else (snap.target.x, snap.target.y, snap.target.h)
    return wire.State(
        t=snap.t_s + wall_offset_s, team=team, id=robot_id, mode=snap.mode.value,
        pose=(snap.pose.x, snap.pose.y, snap.pose.h), vel=(snap.v_mps, snap.w_radps), target=target,
        localized=snap.localized, cov=snap.covariance, ref=(ref.x, ref.y, ref.h, ref.v, ref.w),
        error=(snap.error.x, snap.error.y, snap.error.h), vel_desired=(snap.v_desired_mps, snap.w_desired_radps),
        torque=(snap.torque_left_nm, snap.torque_right_nm), theta_v=snap.theta_v, theta_w=snap.theta_w,
        arrived=snap.arrived, vision_age=snap.vision_age_s,
        gating={"applied": est.frames_applied, "outliers": est.outliers_rejected, "too_late": est.too_late,
                "out_of_order": est.out_of_order, "resets": est.resets},
        loop=loop, fault_reason=snap.fault_reason, game=game,
    )


def _name(command: Command) -> str:
    return _NAMES[type(command)]


# --- racbot robot ---------------------------------------------------------------------

def add_robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--team", required=True, choices=wire.TEAMS)
    p.add_argument("--id", required=True, metavar="IDS",
                   help=f"robot id 0-{wire.MAX_ROBOT_ID}, or several (0-5, 0,2,4): one process, one loop, runs them all")
    p.add_argument("--drive", choices=("field", "sim"), default="field",
                   help="field: wheels simulated by `racbot field`; sim: a self-contained simulated robot (one --id)")
    p.add_argument("--drive-keys", choices=("bus", "robot"), default="bus",
                   help="with several --id on a field: bus (default) drives them as one, one Torques a tick on "
                        "sim/<team>/torques and one Encoders a wake; robot: each on its own torque and encoder "
                        "keys (for a field that speaks only those)")
    p.add_argument("--config", metavar="FILE.toml", help="robot config (default: the shipped robot)")
    p.add_argument("--rate", type=float, help="control rate in Hz (default: the config's, 500)")
    p.add_argument("--division", choices=tuple(DIVISIONS),
                   help="the SSL field it plays on: A (12 x 9 m) or B (9 x 6 m) (default: the config's, B)")
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "H"), default=(0.0, 0.0, 0.0),
                   help="start pose of the --drive sim body (m, m, rad)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--drive-timeout", type=float, default=DRIVE_TIMEOUT_S, metavar="S",
                   help=f"fault (wheels braked) when the drive sends no encoder data for this long (default {DRIVE_TIMEOUT_S})")
    add_nice_arg(p, "the control loop")
    add_net_args(p)


def robot_ids(team: str, spec: str) -> list[int]:
    """``--id``'s value: ``"3"``, ``"0-5"`` or ``"0,2,4-6"`` -> the ids, in order (ValueError with the reason)."""
    parts = [part.strip() for part in str(spec).split(",")]
    if not all(parts):
        raise ValueError(f"--id {spec!r}: expected an id, a range or a comma list (e.g. 0, 0-5, 0,2,4)")
    return [rid for _, rid in parse_robots(",".join(f"{team}:{part}" for part in parts))]


def main(args: argparse.Namespace) -> int:
    try:
        ids = robot_ids(args.team, args.id)
        config = load_config(args.config) if args.config else default_config()
        if args.rate:
            config = dataclasses.replace(config, control_rate_hz=float(args.rate))
        if args.division:
            config = dataclasses.replace(config, field=DIVISIONS[args.division])
        if args.drive == "sim" and len(ids) > 1:
            raise ValueError("--drive sim runs one self-contained robot: give one --id")
    except (ValueError, OSError) as exc:
        print(f"racbot robot: {exc}", file=sys.stderr)
        return 2
    # A self-contained sim robot needs no field: unless told where to connect, it is the router.
    net = net_from_args(args, listen_default=args.drive == "sim")
    factory = None
    if args.drive == "sim":
        from racbot.server.geometry import Pose
        from racbot.sim.field import SimDrive
        start = Pose(*args.start)
        t0 = time.monotonic()
        factory = lambda s, k: SimDrive(config.robot, start, t0, seed=args.seed,  # noqa: E731
                                        hold_s=config.safety.torque_hold_s)
    # Zenoh callbacks run on other threads: let the control loop take the GIL back
    # within 0.5 ms instead of Python's default 5 ms.
    sys.setswitchinterval(0.0005)
    niceness = run_ahead(args.nice)  # before the session's threads start: they inherit it
    names = [f"{args.team}/{rid}" for rid in ids]
    host = None
    try:
        host = RobotHost(net, config.control_rate_hz, name=f"{args.team}-{ids[0]}")
        host.check_unique([(args.team, rid) for rid in ids])
        for rid in ids:
            if factory is None and len(ids) > 1 and args.drive_keys == "bus":  # one message a tick, not one a robot
                bus = host.team_drive(args.team)
                own = lambda s, k, rid=rid: bus.drive(rid, hold_s=config.safety.torque_hold_s)  # noqa: E731
            else:
                own = factory
            RobotNode(net, args.team, rid, config, drive_factory=own, drive_timeout_s=args.drive_timeout, host=host)
    except (RobotAlreadyRunning, ValueError) as exc:
        if host is not None:
            host.close()
        print(f"racbot robot: {exc}", file=sys.stderr)
        return 3 if isinstance(exc, RobotAlreadyRunning) else 2
    except Exception as exc:  # zenoh.ZError: nothing listens there, an endpoint in use, a bad config file
        if host is not None:
            host.close()
        where = ", ".join(net.connect or net.listen)
        print(f"racbot robot: cannot join the network at {where}: {exc}\n"
              "  no field or router answers there: start one first, e.g. `racbot field --robots "
              f"{args.team}:{args.id}`, or give --connect ENDPOINT", file=sys.stderr)
        return 1
    # Everything built so far lives as long as the process: keep it out of the
    # cyclic collector so its full passes stay short inside the loop.
    gc.collect()
    gc.freeze()

    def request_stop(*_: object) -> None:
        host.stop.set()
        host.loop.wake.set()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    for name in names:
        print(f"robot {name}: {config.control_rate_hz:.0f} Hz, drive {args.drive}, prefix {net.prefix}, {niceness}"
              + (f", one process with {len(names) - 1} other robot{'s' if len(names) > 2 else ''}"
                 if len(names) > 1 else ""), file=sys.stderr, flush=True)
    try:
        host.run()
    finally:
        host.close()
    for name in names:
        print(f"robot {name}: stopped", file=sys.stderr, flush=True)
    return 0
