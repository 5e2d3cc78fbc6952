"""One robot as strategy software sees it: commands, state, events, run-time config.

Get a :class:`Robot` from :meth:`racbot.client.api.Field.robot`; the module
docstring of :mod:`racbot.client.api` says which thread runs what.
``set_velocity(renew=True)`` keeps a :class:`_Renewal` thread re-sending the
command every ttl/3, until the robot has answered none of them for two ttls
and at least 3 s (the link is cut: the robot has braked, and a renewal
arriving when the link returns must not restart it).  A renewal that was
merely late (the robot timed out and braked) goes on: the next one restarts
the robot, as the strategy still asks.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any, Callable, Mapping

import zenoh

from racbot.wire import codec as wire
from racbot.client.values import (ConfigRefused, Named, Outcome, Registration, RobotRef, check_kick, check_position,
                                  check_switch, check_timeout, check_velocity, log, registered, safe_call)

if TYPE_CHECKING:
    from racbot.client.api import Field

ARRIVAL_TIMEOUT_S = 15.0
STATE_TIMEOUT_S = 2.0
CONFIG_TIMEOUT_S = 2.0
RENEWALS_PER_TTL = 3
# Longest a command call waits for a renewal thread to finish its current send.
_JOIN_TIMEOUT_S = 3.0
# A renewal stops when the robot has accepted none of its sends for this many ttls, and
# at least this long (a loaded machine can delay answers by a second).
_SILENT_TTLS = 2.0
_SILENT_MIN_S = 3.0
# Renewal seqs remembered to tell the robot's answers to them from other senders' commands.
_RENEWAL_SEQS_KEPT = 64


_ACTUATORS = ("kick", "dribble")  # commands that leave the motion as it is


class _Renewal:
    """Re-sends one setVelocity every ttl/3 on a daemon thread until stopped."""

    def __init__(self, robot: "Robot", v: float, angle: float, ttl_s: float, seq: int) -> None:
        self.robot, self.ttl_s = robot, ttl_s
        self.vector = (v, angle)  # replaced whole by retarget(): the thread reads one tuple
        self.period_s = ttl_s / RENEWALS_PER_TTL
        self.t0 = time.monotonic()
        self.reason: str | None = None
        self._answered_s = self.t0  # when the robot last accepted one of ours (the first send's answer)
        self._seqs: deque[int] = deque([seq], maxlen=_RENEWAL_SEQS_KEPT)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    def observe(self, event: wire.Event) -> None:
        """Stop when the robot turns to something else (called on the event thread)."""
        with self._lock:
            ours = event.seq in self._seqs
        if event.kind == "accepted" and ours:
            self._answered_s = time.monotonic()
        elif event.kind == "rejected" and ours:
            self.stop(f"renewal rejected: {event.reason}")
        elif event.kind == "accepted" and not ours and event.command not in _ACTUATORS:
            self.stop(f"superseded by {event.command or 'a command'} seq={event.seq}")
        elif event.kind == "fault":
            self.stop(f"fault: {event.reason}")

    def retarget(self, v: float, angle: float, seq: int) -> None:
        """Renew ``(v, angle)`` from now on; ``seq`` (its first send, made by the caller) counts as ours."""
        with self._lock:
            self._seqs.append(seq)
        self.vector = (v, angle)

    def stop(self, reason: str) -> None:
        if not self._stop.is_set():
            self.reason = reason
            self._stop.set()
            log.debug("%s: velocity renewal stopped (%s)", self.robot.ref, reason)

    def start(self) -> bool:
        if self._stop.is_set():
            return False
        self._thread = threading.Thread(target=self._run, name=f"racbot-renew-{self.robot.ref}", daemon=True)
        self._thread.start()
        return True

    def join(self, timeout: float) -> None:
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def _run(self) -> None:
        robot = self.robot
        key = robot.field.keys.command(robot.ref.team, robot.ref.id, "setVelocity")
        k = 1
        try:
            while not self._stop.wait(max(0.0, self.t0 + k * self.period_s - time.monotonic())):
                silent_s = time.monotonic() - self._answered_s
                if silent_s > max(_SILENT_TTLS * self.ttl_s, _SILENT_MIN_S):
                    # Cut off: the robot has braked on its ttl.  Renewing blindly would
                    # restart it the moment the link returns, on a command nobody re-issued.
                    self.stop(f"no answer from the robot for {silent_s:.1f} s: it braked when its ttl ran out")
                    return
                seq = robot.field.next_seq()
                with self._lock:
                    self._seqs.append(seq)
                v, angle = self.vector
                robot.field._put(key, wire.encode_set_velocity(v, angle, seq=seq, ttl=self.ttl_s),
                                 time.monotonic() + self.period_s)
                # After a stall, resume the schedule from now rather than sending a burst.
                k = max(k + 1, math.floor((time.monotonic() - self.t0) / self.period_s) + 1)
        except Exception:
            self._stop.set()
            if not robot.field.closed:
                log.exception("%s: velocity renewal failed", robot.ref)


class Robot(Named):
    """One robot: commands, its latest state, its events and its run-time config.

    Get one from :meth:`Field.robot`.  Commands block until the robot answers
    (at most the Field's ``answer_timeout``) and return an :class:`Outcome`.
    """

    def __init__(self, field: Field, ref: RobotRef) -> None:
        self.field = field
        self.ref = ref
        self._lock = threading.Lock()
        self._state_cond = threading.Condition(threading.Lock())
        self._state: wire.State | None = None
        self._state_count = 0
        self._bad_state_logged = False
        self._state_cbs: list[Callable[[wire.State], None]] = []
        self._event_cbs: list[Callable[[wire.Event], None]] = []
        self._inboxes: list[queue.SimpleQueue[wire.Event]] = []
        self._renewal: _Renewal | None = None
        self._dispatch = threading.local()
        keys, session = field.keys, field._session
        self._event_sub = session.declare_subscriber(keys.event(ref.team, ref.id), self._on_event_sample)
        self._state_sub = session.declare_subscriber(keys.state(ref.team, ref.id), self._on_state_sample)

    def _close(self) -> None:
        self._stop_renewal("field closed", join=True)
        for sub in (self._event_sub, self._state_sub):
            try:
                sub.undeclare()
            except Exception:
                log.exception("%s: undeclaring a subscriber failed", self.ref)

    # --- incoming -------------------------------------------------------------------

    def _on_event_sample(self, sample: zenoh.Sample) -> None:
        try:
            event = wire.Event.decode(sample.payload.to_bytes())
        except wire.DecodeError as exc:
            log.warning("%s: undecodable event: %s", self.ref, exc)
            return
        except Exception:
            log.exception("%s: reading an event failed", self.ref)
            return
        self._dispatch.where = "event"
        try:
            with self._lock:
                inboxes, renewal, callbacks = list(self._inboxes), self._renewal, list(self._event_cbs)
            for inbox in inboxes:
                inbox.put(event)
            if renewal is not None:
                renewal.observe(event)
            for callback in callbacks:
                safe_call(callback, event)
        except Exception:
            log.exception("%s: dispatching an event failed", self.ref)
        finally:
            self._dispatch.where = None

    def _on_state_sample(self, sample: zenoh.Sample) -> None:
        try:
            state = wire.State.decode(sample.payload.to_bytes())
        except Exception as exc:
            # At 50 Hz a broken sender would flood the log: warn once, then debug.
            level = logging.DEBUG if self._bad_state_logged else logging.WARNING
            self._bad_state_logged = True
            log.log(level, "%s: undecodable state: %s", self.ref, exc)
            return
        self._dispatch.where = "state"
        try:
            with self._state_cond:
                self._state = state
                self._state_count += 1
                self._state_cond.notify_all()
            with self._lock:
                callbacks = list(self._state_cbs)
            for callback in callbacks:
                safe_call(callback, state)
        except Exception:
            log.exception("%s: dispatching a state failed", self.ref)
        finally:
            self._dispatch.where = None

    def _refuse_inside(self, where: str, what: str) -> None:
        if getattr(self._dispatch, "where", None) == where:
            raise RuntimeError(f"{self.ref}: {what} cannot wait inside this robot's own {where} callback "
                               f"(it would wait for a message this thread delivers)")

    @property
    def state(self) -> wire.State | None:
        """The latest state received, ``None`` before the first."""
        with self._state_cond:
            return self._state

    def wait_state(self, timeout: float = STATE_TIMEOUT_S) -> wire.State:
        """The next state to arrive after this call; TimeoutError after ``timeout`` s."""
        self._refuse_inside("state", "wait_state")
        with self._state_cond:
            count = self._state_count
            if not self._state_cond.wait_for(lambda: self._state_count > count, check_timeout("timeout", timeout)):
                raise TimeoutError(f"no state from {self.ref} within {timeout:.1f} s")
            assert self._state is not None
            return self._state

    def on_state(self, callback: Callable[[wire.State], None]) -> Registration:
        """Call ``callback(state)`` for every state received (on a Zenoh thread, 50 Hz; keep it quick).

        Returns its :class:`Registration`: ``.remove()`` stops it.
        """
        return registered(self._lock, self._state_cbs, callback)

    def on_event(self, callback: Callable[[wire.Event], None]) -> Registration:
        """Call ``callback(event)`` for every event of this robot, from any sender's commands (``.remove()`` stops it)."""
        return registered(self._lock, self._event_cbs, callback)

    # --- commands -------------------------------------------------------------------

    @staticmethod
    def _next(inbox: queue.SimpleQueue[wire.Event], deadline: float) -> wire.Event | None:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        try:
            return inbox.get(timeout=remaining)
        except queue.Empty:
            return None

    def _exchange(self, name: str, seq: int, payload: bytes, wait_arrival: bool = False,
                  timeout: float = ARRIVAL_TIMEOUT_S) -> Outcome:
        """Publish one command and wait for its answer (and, for ``wait_arrival``, its arrival)."""
        self._refuse_inside("event", name)
        self.field._check_open()
        key = self.field.keys.command(self.ref.team, self.ref.id, name)
        start = time.monotonic()
        inbox: queue.SimpleQueue[wire.Event] = queue.SimpleQueue()
        with self._lock:
            self._inboxes.append(inbox)  # subscribed before publishing: the answer cannot slip past
        try:
            answer_deadline = start + self.field.answer_timeout
            matched = self.field._put(key, payload, answer_deadline)
            not_arrived = False if wait_arrival else None
            while (answer := self._next(inbox, answer_deadline)) is not None:
                if answer.seq == seq and answer.kind in ("accepted", "rejected"):
                    break
            else:
                reason = f"no answer from {self.ref} within {self.field.answer_timeout:.1f} s"
                if not matched:
                    reason += f" (nothing subscribes to {key})"
                return Outcome(False, reason, seq, not_arrived, None)
            if answer.kind == "rejected":
                return Outcome(False, answer.reason, seq, not_arrived, answer)
            if not wait_arrival:
                return Outcome(True, answer.reason, seq, None, answer)
            return self._await_arrival(inbox, seq, answer, start + timeout, timeout)
        finally:
            with self._lock:
                self._inboxes.remove(inbox)

    def _await_arrival(self, inbox: queue.SimpleQueue[wire.Event], seq: int, accepted: wire.Event,
                       deadline: float, timeout: float) -> Outcome:
        while (event := self._next(inbox, deadline)) is not None:
            if event.kind == "arrived" and event.seq in (None, seq):
                return Outcome(True, event.reason or "arrived", seq, True, event)
            if event.kind == "rejected" and event.seq == seq:
                return Outcome(True, f"rejected after acceptance: {event.reason}", seq, False, event)
            if event.kind == "accepted" and event.seq != seq and event.command not in _ACTUATORS:
                return Outcome(True, f"superseded by {event.command or 'a command'} seq={event.seq}", seq, False,
                               event)
            if event.kind == "fault":
                return Outcome(True, f"fault: {event.reason}", seq, False, event)
        return Outcome(True, f"did not arrive within {timeout:.1f} s", seq, False, accepted)

    def set_position(self, x: float, y: float, h: float | None = None, *, v_max: float | None = None,
                     wait: bool = False, timeout: float = ARRIVAL_TIMEOUT_S) -> Outcome:
        """Drive to (x, y) [m], arriving with heading ``h`` [rad] when given, at most ``v_max`` [m/s].

        Returns once the robot accepts or rejects it; with ``wait`` once it
        also arrives (``Outcome.arrived``), or fails to within ``timeout`` s of
        this call, faults, or gets another command (a halt included, from
        anyone).  Stops this
        robot's velocity renewal.
        """
        check_position(x, y, h, v_max)
        check_timeout("timeout", timeout)
        self._stop_renewal("setPosition", join=True)
        seq = self.field.next_seq()
        return self._exchange("setPosition", seq, wire.encode_set_position(x, y, h, seq=seq, v_max=v_max),
                              wait_arrival=wait, timeout=timeout)

    def set_velocity(self, v: float, angle: float, *, ttl: float = wire.DEFAULT_TTL_S, renew: bool = True) -> Outcome:
        """Drive along the world-frame direction ``angle`` [rad] at ``v`` [m/s] (v < 0: backwards).

        The robot holds it for ``ttl`` s (at most ``wire.MAX_TTL_S``).  With
        ``renew`` (and once accepted) a daemon thread re-sends it every ttl/3
        until :meth:`cancel_velocity`, another command, a halt or a command
        from another sender, two ttls (at least 3 s) without an answer (cut
        off: the robot has braked), or :meth:`Field.close`;
        without, the robot brakes after ``ttl``.  Returns the first send's answer.
        Called again while its renewal runs (same ``ttl``), the new vector replaces
        the renewed one in place: one send, no thread stopped or started (a
        strategy may call it every frame).
        """
        check_velocity(v, angle, ttl)
        with self._lock:
            running = self._renewal
        if renew and running is not None and running.running and running.ttl_s == float(ttl):
            # Streaming: the running renewal takes the new vector in place (no thread stopped or started).
            seq = self.field.next_seq()
            running.retarget(float(v), float(angle), seq)
            outcome = self._exchange("setVelocity", seq, wire.encode_set_velocity(v, angle, seq=seq, ttl=ttl))
            if not outcome.accepted:
                self._stop_renewal("not accepted", join=False, only=running)
            return outcome
        self._stop_renewal("setVelocity", join=True)
        seq = self.field.next_seq()
        renewal = _Renewal(self, float(v), float(angle), float(ttl), seq) if renew else None
        if renewal is not None:
            with self._lock:
                self._renewal = renewal  # watches the answers from before the first send
        try:
            outcome = self._exchange("setVelocity", seq, wire.encode_set_velocity(v, angle, seq=seq, ttl=ttl))
        except BaseException:
            if renewal is not None:
                self._stop_renewal("send failed", join=False, only=renewal)
            raise
        if renewal is not None and not (outcome.accepted and renewal.start()):
            self._stop_renewal("not accepted", join=False, only=renewal)
        return outcome

    # --- streaming: one command a frame, no waiting ----------------------------------------

    def _stream(self, name: str, payload_of: Callable[[int], bytes]) -> int:
        self.field._check_open()
        if name not in _ACTUATORS:  # a kick leaves the motion (and its renewal) running
            self._stop_renewal(f"streamed {name}", join=False)
        seq = self.field.next_seq()
        self.field._put(self.field.keys.command(self.ref.team, self.ref.id, name), payload_of(seq), time.monotonic())
        return seq

    def send_velocity(self, v: float, angle: float, *, ttl: float = wire.DEFAULT_TTL_S) -> int:
        """Send a setVelocity without waiting for the answer; returns its seq (the answer comes to :meth:`on_event`).

        For a strategy that sends every vision frame: each send replaces the
        robot's running command; stop sending and it brakes after ``ttl``.
        """
        check_velocity(v, angle, ttl)
        return self._stream("setVelocity", lambda seq: wire.encode_set_velocity(v, angle, seq=seq, ttl=ttl))

    def send_position(self, x: float, y: float, h: float | None = None, *, v_max: float | None = None) -> int:
        """Send a setPosition without waiting for the answer; returns its seq (see :meth:`send_velocity`)."""
        check_position(x, y, h, v_max)
        return self._stream("setPosition", lambda seq: wire.encode_set_position(x, y, h, seq=seq, v_max=v_max))

    def send_kick(self, speed: float, *, ttl: float = wire.DEFAULT_KICK_TTL_S) -> int:
        """Arm the kicker without waiting for the answer; returns its seq (see :meth:`kick`)."""
        check_kick(speed, ttl)
        return self._stream("kick", lambda seq: wire.encode_kick(speed, seq=seq, ttl=ttl))

    def send_halt(self) -> int:
        """Halt without waiting for the answer; returns its seq (see :meth:`halt`; it stops this robot's renewal)."""
        return self._stream("halt", lambda seq: wire.encode_halt(seq))

    def send_dribble(self, on: bool = True) -> int:
        """Switch the dribbler on (or off) without waiting for the answer; returns its seq (see :meth:`dribble`)."""
        check_switch(on)
        return self._stream("dribble", lambda seq: wire.encode_dribble(on, seq=seq))

    @property
    def renewing(self) -> bool:
        """Whether a velocity renewal is running for this robot."""
        with self._lock:
            renewal = self._renewal
        return renewal is not None and renewal.running

    def cancel_velocity(self) -> None:
        """Stop renewing the velocity command: the robot brakes when its ttl runs out."""
        self._stop_renewal("cancelled", join=True)

    def _stop_renewal(self, reason: str, *, join: bool, only: _Renewal | None = None) -> None:
        with self._lock:
            renewal = self._renewal
            if renewal is None or (only is not None and renewal is not only):
                return
            self._renewal = None
        renewal.stop(reason)
        if join:
            renewal.join(_JOIN_TIMEOUT_S)

    def halt(self) -> Outcome:
        """Brake at the maximum deceleration and hold the pose; returns the robot's answer."""
        self._stop_renewal("halt", join=True)
        seq = self.field.next_seq()
        return self._exchange("halt", seq, wire.encode_halt(seq))

    def kick(self, speed: float, *, ttl: float = wire.DEFAULT_KICK_TTL_S) -> Outcome:
        """Arm the kicker: the ball leaves at ``speed`` [m/s] the first time it is at the kicker face.

        The robot rejects speeds above the SSL's 6.5 m/s (``wire.KICK_MAX_MPS``)
        with a reason.  It stays armed for ``ttl`` s; the robot then sends a
        ``kicked`` event when it fires, or ``timeout`` when the ttl ran out
        first; a halt or a fault disarms it.  Returns the robot's answer; the
        motion the robot is carrying out goes on.
        """
        check_kick(speed, ttl)
        seq = self.field.next_seq()
        return self._exchange("kick", seq, wire.encode_kick(speed, seq=seq, ttl=ttl))

    def dribble(self, on: bool = True) -> Outcome:
        """Switch the dribbler on (or off); a halt or a fault switches it off.  Returns the robot's answer."""
        check_switch(on)
        seq = self.field.next_seq()
        return self._exchange("dribble", seq, wire.encode_dribble(on, seq=seq))

    # --- configuration --------------------------------------------------------------

    def _query_config(self, payload: bytes | None, timeout: float) -> tuple[bool, dict[str, Any], str] | None:
        self.field._check_open()
        key = self.field.keys.config(self.ref.team, self.ref.id)
        for reply in self.field._session.get(key, payload=payload, timeout=check_timeout("timeout", timeout)):
            if reply.ok is None:
                log.warning("%s: config query failed: %r", self.ref, reply.err.payload.to_bytes() if reply.err else None)
                continue
            try:
                return wire.decode_config_reply(reply.ok.payload.to_bytes())
            except wire.DecodeError as exc:
                log.warning("%s: undecodable config reply: %s", self.ref, exc)
        return None

    def get_config(self, timeout: float = CONFIG_TIMEOUT_S) -> dict[str, Any]:
        """The running config as flat ``{"section.key": value}``; TimeoutError, or ConfigRefused when refused."""
        answer = self._query_config(None, timeout)
        if answer is None:
            raise TimeoutError(f"no config reply from {self.ref} within {timeout:.1f} s")
        ok, config, reason = answer
        if not ok:
            raise ConfigRefused(reason)
        return config

    def set_config(self, changes: Mapping[str, float | int | bool], timeout: float = CONFIG_TIMEOUT_S) -> Outcome:
        """Validate and apply ``{"section.key": value}`` on the robot (the robot's rules decide).

        ``Outcome.accepted`` is the robot's ``ok`` and ``reason`` its reason;
        ``seq`` is None (config queries carry none).
        """
        answer = self._query_config(wire.encode_config_set(changes), timeout)
        if answer is None:
            return Outcome(False, f"no answer from {self.ref} within {timeout:.1f} s", None)
        ok, _config, reason = answer
        return Outcome(ok, reason, None)
