"""The commands a robot obeys: setPosition, setVelocity, halt (motion); kick, dribble (the kicker).

Plain, validated values, the bottom of the wire contract: the codec
(:mod:`racbot.wire.codec`) decodes bytes into them and the controller
(:mod:`racbot.server.controller`) obeys them.  This module imports nothing
of ours and no codec, so the sans-I/O core can stand on it.

Units: metres, radians, seconds, m/s.  ``None`` means "not given".
"""

from __future__ import annotations

import math
from enum import StrEnum
from dataclasses import dataclass


class CommandError(ValueError):
    """A command or measurement carries a value that cannot be honoured."""


def _finite(owner: object, **values: float | None) -> None:
    for name, value in values.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise CommandError(f"{type(owner).__name__}: {name} must be a finite number, got {value!r}")


class RobotMode(StrEnum):
    """A robot's command mode, ``State.mode``; each member is the string on the wire (``== "halted"`` holds)."""

    IDLE = "idle"
    POSITION = "position"
    VELOCITY = "velocity"
    HALTING = "halting"
    HALTED = "halted"
    FAULT = "fault"


class EventKind(StrEnum):
    """What an event reports, ``Event.kind``; each member is the string on the wire."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"
    ARRIVED = "arrived"
    HALTED = "halted"
    TIMEOUT = "timeout"
    FAULT = "fault"
    KICKED = "kicked"


@dataclass(frozen=True, slots=True)
class SetPosition:
    """Go to (x, y), arriving with heading ``h`` when given, at most ``v_max_mps``."""

    x: float
    y: float
    h: float | None = None
    v_max_mps: float | None = None
    seq: int | None = None

    def __post_init__(self) -> None:
        _finite(self, x=self.x, y=self.y, h=self.h, v_max=self.v_max_mps)
        if self.v_max_mps is not None and self.v_max_mps <= 0:
            raise CommandError(f"SetPosition: v_max must be > 0, got {self.v_max_mps!r}")


@dataclass(frozen=True, slots=True)
class SetVelocity:
    """Drive along the world-frame direction ``angle`` at speed ``v`` (v < 0: backwards).

    The vector holds for ``ttl_s`` seconds unless renewed, then the robot
    brakes and reports a timeout; ``None`` means it holds until replaced.
    """

    v: float
    angle: float
    seq: int | None = None
    ttl_s: float | None = None

    def __post_init__(self) -> None:
        _finite(self, v=self.v, angle=self.angle, ttl_s=self.ttl_s)
        if self.ttl_s is not None and self.ttl_s <= 0:
            raise CommandError(f"SetVelocity: ttl must be > 0, got {self.ttl_s!r}")


@dataclass(frozen=True, slots=True)
class Halt:
    """Brake at the maximum deceleration, then hold the pose."""

    seq: int | None = None


# The SSL's limit on the ball's speed after a kick (m/s): the rules' 6.5 m/s.
KICK_MAX_MPS = 6.5


@dataclass(frozen=True, slots=True)
class Kick:
    """Arm the flat kicker: the ball leaves at ``speed_mps`` the first time it is at the kicker face.

    The kicker stays armed for ``ttl_s`` seconds (then the robot reports a
    timeout), until it fires, or until a halt or a fault disarms it.
    """

    speed_mps: float
    ttl_s: float
    seq: int | None = None

    def __post_init__(self) -> None:
        _finite(self, speed=self.speed_mps, ttl_s=self.ttl_s)
        if not 0 < self.speed_mps <= KICK_MAX_MPS:
            raise CommandError(f"Kick: speed must be in (0, {KICK_MAX_MPS}] m/s, got {self.speed_mps!r}")
        if self.ttl_s <= 0:
            raise CommandError(f"Kick: ttl must be > 0, got {self.ttl_s!r}")


@dataclass(frozen=True, slots=True)
class Dribble:
    """Switch the dribbler on or off (a halt or a fault switches it off)."""

    on: bool
    seq: int | None = None


Motion = SetPosition | SetVelocity | Halt
Command = SetPosition | SetVelocity | Halt | Kick | Dribble


# --- the referee -------------------------------------------------------------------

# The referee's commands, by the SSL game controller's names.
REFEREE_COMMANDS = ("HALT", "STOP", "NORMAL_START", "FORCE_START",
                    "PREPARE_KICKOFF_BLUE", "PREPARE_KICKOFF_YELLOW",
                    "BALL_PLACEMENT_BLUE", "BALL_PLACEMENT_YELLOW")
# The game's stages (a scrimmage plays one period).
STAGES = ("NORMAL_FIRST_HALF_PRE", "NORMAL_FIRST_HALF", "POST_GAME")
# Under STOP every robot keeps below this speed (m/s; the SSL rules' 1.5 m/s).
STOP_SPEED_MPS = 1.5
# A referee heard once and then silent for longer than this is obeyed as a STOP (s): a fail-safe.
REFEREE_SILENT_S = 1.0
# What a robot makes of the game: ``none`` (no referee heard: no restriction), ``run``, ``stop``
# (speed at most STOP_SPEED_MPS), ``halt`` (brake and stay still), ``silent`` (obeyed as stop).
GAME_RULES = ("none", "run", "stop", "halt", "silent")


def game_rule(command: str | None, silent: bool) -> str:
    """The rule a robot obeys under the referee's last ``command`` (None: never heard)."""
    if command is None:
        return "none"
    if command == "HALT":
        return "halt"  # a referee's HALT holds even if the referee then falls silent
    if silent:
        return "silent"
    return "stop" if command == "STOP" or command.startswith("BALL_PLACEMENT") else "run"
