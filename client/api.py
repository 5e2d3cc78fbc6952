"""The typed client library for strategy software: find robots, command them, read them.

::

    from racbot.client.api import Field

    with Field(connect="tcp/127.0.0.1:7447") as field:
        print(field.robots())                                  # [RobotRef(team='blue', id=0), ...]
        robot = field.robot("blue", 0)
        print(robot.set_position(1.0, 0.5, wait=True))         # accepted seq=..., arrived: ...
        robot.set_velocity(0.3, 0.0)                           # renewed in the background
        robot.halt()

A :class:`Field` is one Zenoh session on a field's network.  Every command
carries a ``seq`` from a per-Field counter (random 31-bit start) and waits for
the robot's ``accepted``/``rejected`` event echoing it (``answer_timeout``,
2 s by default); ``set_position(wait=True)`` then also waits for ``arrived``.
Payloads are built and parsed by :mod:`racbot.wire.codec` only.

Threads.  Zenoh delivers states, events and liveliness changes on its own
threads (one per subscription); the callbacks given to ``on_state``,
``on_event`` and ``on_robots`` run there, must be quick, and their exceptions
are logged (logger ``racbot.client``), never raised.  A robot's blocking calls
(commands, ``wait_state``) cannot be made from that same robot's event or
state callback: they would wait for a message their own thread has to deliver,
so they raise :class:`RuntimeError` instead.  ``set_velocity(renew=True)``
starts one daemon thread that re-sends the command every ttl/3; it stops on
``cancel_velocity()``, on any other command from this Field, when the robot
accepts a command from someone else (a referee's halt) or faults, and on
``close()``.  If this process dies the renewals stop with it and the robot
brakes ``ttl`` seconds after the last one.

Units: metres, radians, seconds, m/s; angles are world-frame, counter-clockwise
from +x.
"""

from __future__ import annotations

import dataclasses
import random
import threading
import time
from typing import Any, Callable, NamedTuple

import zenoh

from racbot.wire import codec as wire
from racbot.wire.net import DEFAULT_ENDPOINT, NetConfig, command_publisher, open_session
from racbot.client.robot import Robot
from racbot.client.values import (ConfigRefused, Outcome, Registration, RobotRef, check_timeout, log, registered,
                                  safe_call)

__all__ = ["ConfigRefused", "Field", "Outcome", "Registration", "Robot", "RobotRef", "Team", "World"]

ANSWER_TIMEOUT_S = 2.0
LIVELINESS_TIMEOUT_S = 1.0
_SEQ_MODULUS = 2 ** 31


class World(NamedTuple):
    """What a strategy sees at one moment (:meth:`Field.world`).

    ``robots``: every robot's latest state (both teams); ``ball``: the
    likeliest ball of the latest vision frame that saw one, ``ball_t`` its
    capture time (UNIX s); ``game``: the referee's latest state (None: no
    referee heard).
    """

    robots: dict[RobotRef, wire.State]
    ball: tuple[float, float] | None
    ball_t: float | None
    game: wire.GameState | None


class Field:
    """A connection to a field's network; use as a context manager.

    ``net``: where to join (default: connect to ``tcp/127.0.0.1:7447``);
    ``connect`` replaces its connect endpoints, ``prefix`` its key prefix.
    ``answer_timeout``: how long a command waits for the robot's
    accepted/rejected event.  Raises ConnectionError when no endpoint answers.  :meth:`close` (or leaving the ``with`` block)
    stops renewals and undeclares everything this Field declared.
    """

    def __init__(self, net: NetConfig | None = None, *, connect: str | None = None, prefix: str | None = None,
                 answer_timeout: float = ANSWER_TIMEOUT_S) -> None:
        if net is None:
            net = NetConfig(connect=(connect or DEFAULT_ENDPOINT,), prefix=prefix or wire.DEFAULT_PREFIX)
        else:
            if connect is not None:
                net = dataclasses.replace(net, connect=(connect,))
            if prefix is not None:
                net = dataclasses.replace(net, prefix=prefix)
        self.net = net
        self.keys = wire.Keys(net.prefix)
        self.answer_timeout = check_timeout("answer_timeout", answer_timeout)
        self._lock = threading.Lock()
        self._seq = random.SystemRandom().randrange(_SEQ_MODULUS)
        self._robots: dict[RobotRef, Robot] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[Any] = []
        self._game: wire.GameState | None = None
        self._game_sub: Any = None
        self._game_callbacks: list[Callable[[wire.GameState], None]] = []
        self._world_subs: list[Any] = []
        self._vision_callbacks: list[Callable[[wire.VisionFrame], None]] = []
        self._states: dict[RobotRef, wire.State] = {}
        self._ball: tuple[float, float, float] | None = None
        self._closed = False
        try:
            self._session = open_session(net)
        except zenoh.ZError as exc:
            raise ConnectionError(f"cannot join the field network ({', '.join(net.connect) or 'no endpoint'}): "
                                  f"{str(exc).split(' at ')[0]}") from exc

    # --- lifetime ---------------------------------------------------------------

    def __enter__(self) -> "Field":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Field(connect={list(self.net.connect)}, prefix={self.net.prefix!r})"

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session, for what this library does not wrap (the referee declares its keys on it)."""
        return self._session

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    def close(self) -> None:
        """Stop every renewal, undeclare every subscriber and publisher, close the session (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            robots = list(self._robots.values())
            declared = self._subscribers + list(self._publishers.values())
            self._subscribers, self._publishers = [], {}
        for robot in robots:
            robot._close()
        for entity in declared:
            try:
                entity.undeclare()
            except Exception:
                log.exception("undeclaring %r failed", entity)
        try:
            self._session.close()
        except Exception:
            log.exception("closing the Zenoh session failed")

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this Field is closed")

    # --- sequence numbers and publishing ------------------------------------------

    def next_seq(self) -> int:
        """A fresh command sequence number (31-bit, wrapping); thread-safe."""
        with self._lock:
            seq = self._seq
            self._seq = (seq + 1) % _SEQ_MODULUS
        return seq

    def _publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            if self._closed:
                raise RuntimeError("this Field is closed")
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = command_publisher(self._session, key)
            return pub

    def _put(self, key: str, payload: bytes, deadline: float) -> bool:
        """Publish a command once a subscriber matches (or ``deadline`` passed); whether one matched."""
        pub = self._publisher(key)
        matched = pub.matching_status.matching or self._wait_matching(pub, deadline)
        pub.put(payload)
        return matched

    @staticmethod
    def _wait_matching(pub: zenoh.Publisher, deadline: float) -> bool:
        matched = threading.Event()

        def on_status(status: zenoh.MatchingStatus) -> None:
            try:
                if status.matching:
                    matched.set()
            except Exception:
                log.exception("matching listener failed")

        listener = pub.declare_matching_listener(on_status)
        try:
            return pub.matching_status.matching or matched.wait(max(0.0, deadline - time.monotonic()))
        finally:
            listener.undeclare()

    # --- the referee -------------------------------------------------------------------

    def _watch_game(self) -> None:
        with self._lock:
            if self._game_sub is not None or self._closed:
                return

            def on_sample(sample: zenoh.Sample) -> None:
                if sample.kind == zenoh.SampleKind.DELETE:  # the referee ended cleanly: none now
                    self._game = None
                    return
                try:
                    state = wire.GameState.decode(sample.payload.to_bytes())
                except wire.DecodeError as exc:
                    log.warning("undecodable game state: %s", exc)
                    return
                self._game = state
                for callback in tuple(self._game_callbacks):  # no lock in a Zenoh callback
                    safe_call(callback, state)

            self._game_sub = self._session.declare_subscriber(self.keys.referee(), on_sample)
            self._subscribers.append(self._game_sub)

    def game(self, timeout: float = 0.0) -> wire.GameState | None:
        """The referee's latest game state, or None when none is heard (none yet, or it ended) (waits up to ``timeout`` s)."""
        self._check_open()
        self._watch_game()
        deadline = time.monotonic() + max(0.0, timeout)
        while self._game is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return self._game

    def on_game(self, callback: Callable[[wire.GameState], None]) -> Registration:
        """Call ``callback(state)`` for every game state the referee publishes (on a Zenoh thread; ``.remove()`` stops it)."""
        self._check_open()
        registration = registered(self._lock, self._game_callbacks, callback)
        self._watch_game()
        return registration

    def on_vision(self, callback: Callable[[wire.VisionFrame], None]) -> Registration:
        """Call ``callback(frame)`` for every vision frame of every camera (on a Zenoh thread; ``.remove()`` stops it).

        For a strategy that decides once a frame: call :meth:`world` inside it.
        """
        self._check_open()
        registration = registered(self._lock, self._vision_callbacks, callback)
        self._watch_world()
        return registration

    def referee(self, command: str, placement: tuple[float, float] | None = None,
                timeout: float = ANSWER_TIMEOUT_S) -> Outcome:
        """Give the referee ``command`` (``wire.REFEREE_COMMANDS``; a placement [x, y] with BALL_PLACEMENT_*).

        ``Outcome.accepted`` is the referee's ``ok``, ``reason`` its words.
        """
        self._check_open()
        payload = wire.encode_referee_command(command, placement)
        for reply in self._session.get(self.keys.referee_command(), payload=payload,
                                       timeout=check_timeout("timeout", timeout)):
            if reply.ok is None:
                continue
            try:
                ok, reason, _counter, _command = wire.decode_referee_reply(reply.ok.payload.to_bytes())
            except wire.DecodeError as exc:
                log.warning("undecodable referee reply: %s", exc)
                continue
            return Outcome(ok, reason, None)
        return Outcome(False, f"no referee answered within {timeout:.1f} s (is racbot referee running?)", None)

    # --- the world at a glance -----------------------------------------------------------

    def _watch_world(self) -> None:
        with self._lock:
            if self._world_subs or self._closed:
                return

            def on_state(sample: zenoh.Sample) -> None:
                try:
                    state = wire.State.decode(sample.payload.to_bytes())
                except wire.DecodeError as exc:
                    log.warning("undecodable state on %s: %s", sample.key_expr, exc)
                    return
                self._states[RobotRef(state.team, state.id)] = state

            def on_vision(sample: zenoh.Sample) -> None:
                try:
                    frame = wire.VisionFrame.decode(sample.payload.to_bytes())
                except wire.DecodeError as exc:
                    log.warning("undecodable vision frame: %s", exc)
                    return
                if frame.balls:
                    best = max(frame.balls, key=lambda b: b.conf)
                    self._ball = (best.x, best.y, frame.t_capture)
                for callback in tuple(self._vision_callbacks):  # no lock in a Zenoh callback
                    safe_call(callback, frame)

            self._world_subs = [self._session.declare_subscriber(self.keys.all_states(), on_state),
                                self._session.declare_subscriber(self.keys.vision("*"), on_vision)]
            self._subscribers.extend(self._world_subs)
        self._watch_game()

    def world(self) -> World:
        """Every robot's latest state, the ball and the game state, in one call (cheap: call it every frame).

        The first call subscribes; what arrives from then on is in later calls.
        """
        self._check_open()
        self._watch_world()
        ball = self._ball
        return World(dict(self._states), None if ball is None else (ball[0], ball[1]),
                     None if ball is None else ball[2], self._game)

    # --- robots ---------------------------------------------------------------------

    def _ref_of(self, key: str) -> RobotRef | None:
        try:
            team, rid, rest = self.keys.parse_robot(key)
        except ValueError:
            return None
        return RobotRef(team, rid) if rest == "alive" else None

    def robots(self, timeout: float = LIVELINESS_TIMEOUT_S) -> list[RobotRef]:
        """The robots alive now (their liveliness tokens), sorted; waits at most ``timeout`` s."""
        self._check_open()
        refs: set[RobotRef] = set()
        for reply in self._session.liveliness().get(self.keys.all_alive(), timeout=check_timeout("timeout", timeout)):
            sample = reply.ok
            if sample is not None and (ref := self._ref_of(str(sample.key_expr))) is not None:
                refs.add(ref)
        return sorted(refs)

    def on_robots(self, callback: Callable[[RobotRef, bool], None]) -> Registration:
        """Call ``callback(ref, True)`` for every robot alive now and appearing later, ``(ref, False)`` when one vanishes.

        Returns its :class:`Registration`: ``.remove()`` stops it.
        """
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                ref = self._ref_of(str(sample.key_expr))
                if ref is not None:
                    callback(ref, sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("on_robots callback failed")

        sub = self._session.liveliness().declare_subscriber(self.keys.all_alive(), on_sample, history=True)
        with self._lock:
            self._subscribers.append(sub)

        def undo() -> None:
            with self._lock:
                if sub not in self._subscribers:  # the Field closed it already
                    return
                self._subscribers.remove(sub)
            sub.undeclare()
        return Registration(undo)

    def robot(self, team: str, id: int) -> "Robot":
        """The robot ``team/id`` (one object per robot and Field; it subscribes to its state and events)."""
        wire.check_robot(team, id)
        ref = RobotRef(team, id)
        with self._lock:
            if self._closed:
                raise RuntimeError("this Field is closed")
            robot = self._robots.get(ref)
            if robot is None:
                robot = self._robots[ref] = Robot(self, ref)
            return robot

    def team(self, team: str) -> "Team":
        """The robots of one team, to halt together."""
        if team not in wire.TEAMS:
            raise ValueError(f"team must be one of {', '.join(wire.TEAMS)}, got {team!r}")
        return Team(self, team)

    def _halt_group(self, key: str, team: str | None, seq: int | None) -> int:
        self._check_open()
        with self._lock:
            robots = [r for ref, r in self._robots.items() if team is None or ref.team == team]
        for robot in robots:
            robot._stop_renewal("group halt", join=True)
        seq = self.next_seq() if seq is None else int(seq)
        self._put(key, wire.encode_halt(seq), time.monotonic() + self.answer_timeout)
        return seq

    def halt_all(self, seq: int | None = None) -> int:
        """Halt every robot on the field (``keys.all_halt()``); returns the seq sent.

        Renewals of this Field stop first.  Each robot answers on its own event
        key, echoing ``seq``: pass one from :meth:`next_seq` and watch
        ``Robot.on_event`` to collect the answers.
        """
        return self._halt_group(self.keys.all_halt(), None, seq)


class Team:
    """One team's robots on a :class:`Field`."""

    def __init__(self, field: Field, name: str) -> None:
        self.field = field
        self.name = name

    def __repr__(self) -> str:
        return f"Team({self.name!r})"

    def robots(self, timeout: float = LIVELINESS_TIMEOUT_S) -> list[RobotRef]:
        """The team's robots alive now, sorted."""
        return [ref for ref in self.field.robots(timeout) if ref.team == self.name]

    def robot(self, id: int) -> "Robot":
        """The robot ``name/id``."""
        return self.field.robot(self.name, id)

    def halt(self, seq: int | None = None) -> int:
        """Halt every robot of the team (``keys.team_halt``); returns the seq sent (see :meth:`Field.halt_all`)."""
        return self.field._halt_group(self.field.keys.team_halt(self.name), self.name, seq)
