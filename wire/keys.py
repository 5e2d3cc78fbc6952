"""Key expressions of one field, the teams and the robot ids: no codec, no Zenoh.

:class:`Keys` spells every key (``protocol.md``'s key table is checked
against :data:`KEY_TABLE`); :func:`describe` quotes an untrusted value safely
in an error.  Imported by the codec (:mod:`racbot.wire.codec`, which
re-exports these names) and by the sans-I/O simulator, which needs no codec.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "racbot"
TEAMS = ("blue", "yellow")
MAX_ROBOT_ID = 15
COMMANDS = ("setPosition", "setVelocity", "halt", "kick", "dribble")

_PREVIEW_CHARS = 24
_ELLIPSIS = "\u2026"
_TYPE_NAMES = {type(None): "nil", dict: "map", bytes: "bin"}


def _type_name(value: object) -> str:
    return _TYPE_NAMES.get(type(value)) or type(value).__name__[:_PREVIEW_CHARS]


def describe(value: object) -> str:
    """An untrusted value, described safely for a reason in at most ~40 characters.

    Scalars as a bounded repr, which shows their type (``'red'``, ``1.5``,
    ``True``, ``None``); anything else by its type and size (``list of 3
    items``, ``map of 2 fields``, ``bin of 4 bytes``).  Never recurses.
    """
    kind = type(value)
    if kind is str:
        text = repr(value[:_PREVIEW_CHARS + 1])
        if len(text) <= _PREVIEW_CHARS:
            return text
        return f"{text[:_PREVIEW_CHARS - 1]}{_ELLIPSIS} ({len(value)} chars)"  # type: ignore[arg-type]
    if kind is int:
        return repr(value) if value.bit_length() <= 64 else f"int of {value.bit_length()} bits"  # type: ignore
    if kind is float or kind is bool or value is None:
        return repr(value)
    if kind is list or kind is dict or kind is bytes:
        size = len(value)  # type: ignore[arg-type]
        unit = {list: "item", dict: "field", bytes: "byte"}[kind]
        return f"{_type_name(value)} of {size} {unit}{'' if size == 1 else 's'}"
    return _type_name(value)


# --- key expressions ---------------------------------------------------------

_PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_robot(team: str, robot_id: int) -> None:
    if team not in TEAMS:
        raise ValueError(f"team must be one of {', '.join(TEAMS)}, got {describe(team)}")
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or not 0 <= robot_id <= MAX_ROBOT_ID:
        raise ValueError(f"robot id must be an integer 0-{MAX_ROBOT_ID}, got {describe(robot_id)}")


@dataclass(frozen=True, slots=True)
class Keys:
    """Every key expression of one field, under ``prefix`` (several fields can share a network)."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX_RE.match(self.prefix):
            raise ValueError("prefix must be '/'-separated words of letters, digits, '-' or '_', "
                             f"got {describe(self.prefix)}")

    def _robot(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/robot/{team}/{robot_id}"

    # Strategy and referee -> robot.
    def command(self, team: str, robot_id: int, name: str) -> str:
        if name not in COMMANDS:
            raise ValueError(f"unknown command {describe(name)}")
        return f"{self._robot(team, robot_id)}/cmd/{name}"

    def team_halt(self, team: str) -> str:
        if team not in TEAMS:
            raise ValueError(f"team must be one of {', '.join(TEAMS)}, got {describe(team)}")
        return f"{self.prefix}/team/{team}/cmd/halt"

    def all_halt(self) -> str:
        return f"{self.prefix}/cmd/halt"

    # Robot -> everyone.
    def state(self, team: str, robot_id: int) -> str:
        return f"{self._robot(team, robot_id)}/state"

    def event(self, team: str, robot_id: int) -> str:
        return f"{self._robot(team, robot_id)}/event"

    def alive(self, team: str, robot_id: int) -> str:
        return f"{self._robot(team, robot_id)}/alive"

    def config(self, team: str, robot_id: int) -> str:
        return f"{self._robot(team, robot_id)}/config"

    # Vision.
    def vision(self, camera: int | str = "*") -> str:
        return f"{self.prefix}/vision/{camera}"

    # The simulated field.
    def sim_torque(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/sim/{team}/{robot_id}/torque"

    def sim_encoder(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/sim/{team}/{robot_id}/encoder"

    def sim_torques(self, team: str) -> str:
        """A team's Torques bundle: a process hosting several of its robots sends one a tick."""
        check_robot(team, 0)
        return f"{self.prefix}/sim/{team}/torques"

    def sim_encoders(self, team: str) -> str:
        """A team's Encoders bundle: every robot of that team on the field, one a wake."""
        check_robot(team, 0)
        return f"{self.prefix}/sim/{team}/encoders"

    def sim_truth(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/sim/{team}/{robot_id}/truth"

    def sim_disturb(self) -> str:
        return f"{self.prefix}/sim/disturb"

    def sim_ball_truth(self) -> str:
        return f"{self.prefix}/sim/ball/truth"

    def sim_ball_place(self) -> str:
        return f"{self.prefix}/sim/ball/place"

    def sim_alive(self) -> str:
        return f"{self.prefix}/sim/alive"

    # The referee.
    def referee(self) -> str:
        return f"{self.prefix}/referee"

    def referee_command(self) -> str:
        return f"{self.prefix}/referee/cmd"

    # Wildcards.
    def all_alive(self) -> str:
        return f"{self.prefix}/robot/*/*/alive"

    def all_states(self) -> str:
        return f"{self.prefix}/robot/*/*/state"

    def all_events(self) -> str:
        return f"{self.prefix}/robot/*/*/event"

    def all_truth(self) -> str:
        return f"{self.prefix}/sim/*/*/truth"

    def parse_robot(self, key: str) -> tuple[str, int, str]:
        """``(team, id, rest)`` of a robot or sim key, e.g. ``racbot/robot/blue/3/state``."""
        parts = key.split("/")
        base = len(self.prefix.split("/"))
        if len(parts) < base + 4 or parts[base] not in ("robot", "sim"):
            raise ValueError(f"not a robot key: {describe(key)}")
        team, rid = parts[base + 1], parts[base + 2]
        if not (rid.isascii() and rid.isdigit()):
            raise ValueError(f"not a robot key: {describe(key)}")
        check_robot(team, int(rid))
        return team, int(rid), "/".join(parts[base + 3:])


# Every key, its publisher and what it carries: protocol.md's key table is checked against this.
KEY_TABLE: tuple[tuple[str, str, str], ...] = (
    ("{prefix}/vision/<camera>", "camera (the field sim or a vision bridge)", "VisionFrame"),
    ("{prefix}/robot/<team>/<id>/cmd/setPosition", "strategy", "setPosition"),
    ("{prefix}/robot/<team>/<id>/cmd/setVelocity", "strategy", "setVelocity"),
    ("{prefix}/robot/<team>/<id>/cmd/halt", "strategy, referee", "halt"),
    ("{prefix}/robot/<team>/<id>/cmd/kick", "strategy", "kick"),
    ("{prefix}/robot/<team>/<id>/cmd/dribble", "strategy", "dribble"),
    ("{prefix}/team/<team>/cmd/halt", "strategy, referee", "halt"),
    ("{prefix}/cmd/halt", "referee", "halt"),
    ("{prefix}/robot/<team>/<id>/state", "robot", "State"),
    ("{prefix}/robot/<team>/<id>/event", "robot", "Event"),
    ("{prefix}/robot/<team>/<id>/alive", "robot", "liveliness token"),
    ("{prefix}/robot/<team>/<id>/config", "robot (queryable)", "ConfigReply"),
    ("{prefix}/sim/<team>/<id>/torque", "robot (drive = field)", "Torque"),
    ("{prefix}/sim/<team>/<id>/encoder", "field sim", "Encoder"),
    ("{prefix}/sim/<team>/torques", "robot process hosting several (drive = field)", "Torques"),
    ("{prefix}/sim/<team>/encoders", "field sim", "Encoders"),
    ("{prefix}/sim/<team>/<id>/truth", "field sim", "Truth"),
    ("{prefix}/sim/disturb", "viewer, tests, strategy", "Disturb"),
    ("{prefix}/sim/ball/truth", "field sim (with a ball)", "BallTruth"),
    ("{prefix}/sim/ball/place", "referee, viewer, tests", "PlaceBall"),
    ("{prefix}/sim/alive", "field sim", "liveliness token"),
    ("{prefix}/referee", "referee", "GameState"),
    ("{prefix}/referee/cmd", "referee (queryable)", "RefereeReply"),
)


def parse_robots(spec: str) -> list[tuple[str, int]]:
    """``"blue:0-2,yellow:0"`` -> ``[("blue", 0), ("blue", 1), ("blue", 2), ("yellow", 0)]``."""
    keys: list[tuple[str, int]] = []
    items = [item.strip() for item in spec.split(",")]
    if not any(items):
        raise ValueError("robots: empty list (expected e.g. 'blue:0-2,yellow:0')")
    for item in items:
        team, sep, ids = (part.strip() for part in item.partition(":"))
        if not sep or not ids:
            raise ValueError(f"robots: {item!r} is not TEAM:ID or TEAM:FIRST-LAST (e.g. 'blue:0-2')")
        if team not in TEAMS:
            raise ValueError(f"robots: unknown team {team!r} in {item!r} (teams: {', '.join(TEAMS)})")
        first, dash, last = (part.strip() for part in ids.partition("-"))
        if not first.isdigit() or (dash and not last.isdigit()):
            raise ValueError(f"robots: bad id or range {ids!r} in {item!r} (expected N or N-M)")
        lo, hi = int(first), int(last) if dash else int(first)
        for rid in (lo, hi):
            if rid > MAX_ROBOT_ID:
                raise ValueError(f"robots: id {rid} in {item!r} is outside 0-{MAX_ROBOT_ID}")
        if hi < lo:
            raise ValueError(f"robots: range {ids!r} in {item!r} runs backwards")
        for rid in range(lo, hi + 1):
            if (team, rid) in keys:
                raise ValueError(f"robots: {team}:{rid} is listed twice")
            keys.append((team, rid))
    return keys
