"""The values the client library hands out, and the checks of its arguments.

:class:`RobotRef` names a robot, :class:`Outcome` says what became of a
command, :class:`ConfigRefused` is a refused config read.  ``check_finite`` and
``check_timeout`` reject bad arguments before anything is sent;
``safe_call`` runs a user's callback on a Zenoh thread without letting it raise.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, NoReturn

from racbot.wire import codec as wire

log = logging.getLogger("racbot.client")


class ConfigRefused(RuntimeError):
    """The robot answered a config get with ``ok = False``; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Outcome:
    """What became of one command (or config change).

    ``accepted``: the robot accepted it.  ``reason``: the robot's words, or
    this library's when the robot did not answer.  ``seq``: the command's
    sequence number (``None`` for config changes, which carry none).
    ``arrived``: ``None`` when arrival was not waited for, else whether the
    robot reported ``arrived`` (False on rejection, timeout, halt, fault or
    a superseding command).  ``event``: the robot's last event that decided
    the outcome, ``None`` when there was no answer.
    """

    accepted: bool
    reason: str
    seq: int | None
    arrived: bool | None = None
    event: wire.Event | None = None

    def __str__(self) -> str:
        if self.accepted:
            verdict = "accepted"
        elif self.event is not None and self.event.kind == "rejected":
            verdict = "rejected"
        else:
            verdict = "not accepted"
        text = verdict if self.seq is None else f"{verdict} seq={self.seq}"
        if self.arrived is not None and self.accepted:
            text += ", arrived" if self.arrived else ", not arrived"
        return f"{text}: {self.reason}" if self.reason else text


class RobotRef(NamedTuple):
    """A robot's name on the field: ``RobotRef("blue", 0)``, printed ``blue/0``."""

    team: str
    id: int

    def __str__(self) -> str:
        return f"{self.team}/{self.id}"

    @classmethod
    def parse(cls, text: str) -> "RobotRef":
        """``"blue/0"`` -> ``RobotRef("blue", 0)``; ValueError for anything else."""
        team, sep, rid = text.partition("/")
        if not sep or not rid.isdigit():
            raise ValueError(f"a robot is written TEAM/ID, e.g. blue/0, got {text!r}")
        wire.check_robot(team, int(rid))
        return cls(team, int(rid))


class Named:
    """A robot handle's name: ``ref`` (a :class:`RobotRef`), its ``team`` and ``id``, and its repr."""

    ref: RobotRef

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.ref)!r})"

    @property
    def team(self) -> str:
        return self.ref.team

    @property
    def id(self) -> int:
        return self.ref.id


class Registration:
    """A callback given to an ``on_*`` method: :meth:`remove` stops it (idempotent).

    A call already running on a Zenoh thread finishes; none starts after
    ``remove`` returns.
    """

    __slots__ = ("_undo", "_lock")

    def __init__(self, undo: Callable[[], None]) -> None:
        self._undo: Callable[[], None] | None = undo
        self._lock = threading.Lock()

    def remove(self) -> None:
        with self._lock:
            undo, self._undo = self._undo, None
        if undo is not None:
            undo()

    @property
    def active(self) -> bool:
        return self._undo is not None


def registered(lock: threading.Lock, callbacks: list[Any], callback: Any) -> Registration:
    """Add ``callback`` to ``callbacks`` (guarded by ``lock``); its :class:`Registration` takes it out again."""
    with lock:
        callbacks.append(callback)

    def undo() -> None:
        with lock:
            if callback in callbacks:
                callbacks.remove(callback)
    return Registration(undo)


def leave(code: int) -> NoReturn:
    """End this process now with ``code``, its work done and its sessions closed.

    Output is flushed, then the interpreter's teardown is skipped: Zenoh's
    own threads may still be delivering a sample into a Python callback,
    and a thread caught in Rust code while the interpreter finalizes aborts
    the process ("FATAL: exception not rethrown", exit -6) after everything
    was said.  Only for the ends of ``racbot`` commands, never inside a library call.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed pipe: nothing more to say
            pass
    os._exit(code)


def safe_call(callback: Callable[..., Any], *args: Any) -> None:
    try:
        callback(*args)
    except Exception:
        log.exception("callback %r failed", callback)


def check_finite(**values: float | None) -> None:
    for name, value in values.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")


def check_timeout(name: str, value: float) -> float:
    check_finite(**{name: value})
    if value <= 0:
        raise ValueError(f"{name} must be > 0 s, got {value!r}")
    return float(value)


# The arguments of each command, checked the same wherever it is sent from (client.robot, client.match).

def check_velocity(v: float, angle: float, ttl: float) -> None:
    check_finite(v=v, angle=angle)
    check_timeout("ttl", ttl)
    if ttl > wire.MAX_TTL_S:
        raise ValueError(f"ttl must be at most {wire.MAX_TTL_S} s, got {ttl!r}")


def check_position(x: float, y: float, h: float | None, v_max: float | None) -> None:
    check_finite(x=x, y=y, h=h, v_max=v_max)
    if v_max is not None and v_max <= 0:
        raise ValueError(f"v_max must be > 0 m/s, got {v_max!r}")


def check_kick(speed: float, ttl: float) -> None:
    check_finite(speed=speed)
    check_timeout("ttl", ttl)


def check_switch(on: bool) -> None:
    if not isinstance(on, bool):
        raise TypeError(f"on must be True or False, got {on!r}")


def jsonable(value: Any) -> Any:
    """``value`` as JSON can hold it: non-finite floats as null, tuples as lists, keys as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    return value
