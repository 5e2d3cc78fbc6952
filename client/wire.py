"""The wire contract: key expressions, message types and the MessagePack codec.

This module is the single source of truth for what crosses the network; the
robot server, the simulated field, the client library, the viewer and the
tests all import it, and ``protocol.md`` is checked against it by a test.

Every payload is a MessagePack map with string keys, SI units and radians.
Times (``t``, ``t_capture``, ``t_sent``) are UNIX seconds, as in SSL-Vision.
An optional ``"ver"`` key carries the protocol's major version (1 when
absent); another version is rejected.  Decoding is strict: bytes that are not
a map, unknown or missing fields, wrong types and non-finite numbers raise
:class:`DecodeError` with a reason a person understands and, where it could
be read, the command's ``seq``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import msgpack

from racbot.server.commands import Halt, SetPosition, SetVelocity

PROTOCOL_VERSION = 1
DEFAULT_PREFIX = "racbot"
TEAMS = ("blue", "yellow")
MAX_ROBOT_ID = 15
# Commands, events and config requests larger than this are rejected unread.
MAX_COMMAND_BYTES = 1024
# Vision frames carry up to 32 robots: 16 a team.
MAX_FRAME_BYTES = 16 * 1024
# setVelocity ttl: default when absent, and the largest accepted.
DEFAULT_TTL_S = 0.5
MAX_TTL_S = 5.0

# The fields each command may carry (protocol.md's command tables are checked against these).
COMMAND_FIELDS: dict[str, tuple[str, ...]] = {
    "setPosition": ("x", "y", "h", "seq", "v_max", "ver"),
    "setVelocity": ("v", "angle", "seq", "ttl", "ver"),
    "halt": ("seq", "ver"),
}

MODES = ("idle", "position", "velocity", "halting", "halted", "fault")
EVENT_KINDS = ("accepted", "rejected", "arrived", "halted", "timeout", "fault")
COMMANDS = ("setPosition", "setVelocity", "halt")
DISTURBANCES = ("block_wheel", "hide", "push", "drag", "slip", "clear")


class DecodeError(ValueError):
    """A payload that cannot be honoured; ``seq`` is the command's, where it could be read."""

    def __init__(self, reason: str, seq: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.seq = seq


# --- key expressions ---------------------------------------------------------

_PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_robot(team: str, robot_id: int) -> None:
    if team not in TEAMS:
        raise ValueError(f"team must be one of {', '.join(TEAMS)}, got {team!r}")
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or not 0 <= robot_id <= MAX_ROBOT_ID:
        raise ValueError(f"robot id must be an integer 0-{MAX_ROBOT_ID}, got {robot_id!r}")


@dataclass(frozen=True, slots=True)
class Keys:
    """Every key expression of one field, under ``prefix`` (several fields can share a network)."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX_RE.match(self.prefix):
            raise ValueError(f"prefix must be '/'-separated words of letters, digits, '-' or '_', got {self.prefix!r}")

    def _robot(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/robot/{team}/{robot_id}"

    # Strategy and referee -> robot.
    def command(self, team: str, robot_id: int, name: str) -> str:
        if name not in COMMANDS:
            raise ValueError(f"unknown command {name!r}")
        return f"{self._robot(team, robot_id)}/cmd/{name}"

    def team_halt(self, team: str) -> str:
        if team not in TEAMS:
            raise ValueError(f"team must be one of {', '.join(TEAMS)}, got {team!r}")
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

    def sim_truth(self, team: str, robot_id: int) -> str:
        check_robot(team, robot_id)
        return f"{self.prefix}/sim/{team}/{robot_id}/truth"

    def sim_disturb(self) -> str:
        return f"{self.prefix}/sim/disturb"

    def sim_alive(self) -> str:
        return f"{self.prefix}/sim/alive"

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
            raise ValueError(f"not a robot key: {key!r}")
        team, rid = parts[base + 1], parts[base + 2]
        if not rid.isdigit():
            raise ValueError(f"not a robot key: {key!r}")
        check_robot(team, int(rid))
        return team, int(rid), "/".join(parts[base + 3:])


# Every key, its publisher and what it carries: protocol.md's key table is checked against this.
KEY_TABLE: tuple[tuple[str, str, str], ...] = (
    ("{prefix}/vision/<camera>", "camera (the field sim or a vision bridge)", "VisionFrame"),
    ("{prefix}/robot/<team>/<id>/cmd/setPosition", "strategy", "setPosition"),
    ("{prefix}/robot/<team>/<id>/cmd/setVelocity", "strategy", "setVelocity"),
    ("{prefix}/robot/<team>/<id>/cmd/halt", "strategy, referee", "halt"),
    ("{prefix}/team/<team>/cmd/halt", "strategy, referee", "halt"),
    ("{prefix}/cmd/halt", "referee", "halt"),
    ("{prefix}/robot/<team>/<id>/state", "robot", "State"),
    ("{prefix}/robot/<team>/<id>/event", "robot", "Event"),
    ("{prefix}/robot/<team>/<id>/alive", "robot", "liveliness token"),
    ("{prefix}/robot/<team>/<id>/config", "robot (queryable)", "ConfigReply"),
    ("{prefix}/sim/<team>/<id>/torque", "robot (drive = field)", "Torque"),
    ("{prefix}/sim/<team>/<id>/encoder", "field sim", "Encoder"),
    ("{prefix}/sim/<team>/<id>/truth", "field sim", "Truth"),
    ("{prefix}/sim/disturb", "viewer, tests, strategy", "Disturb"),
    ("{prefix}/sim/alive", "field sim", "liveliness token"),
)


# --- codec helpers -------------------------------------------------------------

def pack(obj: Mapping[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: bytes, limit: int) -> dict[str, Any]:
    """Bytes to a map with string keys, or DecodeError (the size is checked before decoding)."""
    if len(data) > limit:
        raise DecodeError(f"payload of {len(data)} bytes exceeds the {limit}-byte limit")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(f"payload is not valid MessagePack ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"payload must be a MessagePack map, got {type(obj).__name__}")
    return obj


def _seq_of(obj: Mapping[str, Any]) -> int | None:
    seq = obj.get("seq")
    if isinstance(seq, int) and not isinstance(seq, bool):
        return seq
    return None


class _Reader:
    """Typed field access that turns every problem into a DecodeError naming the field."""

    def __init__(self, obj: Mapping[str, Any], what: str, allowed: tuple[str, ...]) -> None:
        self.obj, self.what = obj, what
        self.seq = _seq_of(obj)
        unknown = sorted(k for k in obj if k not in allowed)
        if unknown:
            raise DecodeError(f"{what}: unknown field {unknown[0]!r} (allowed: {', '.join(allowed)})", self.seq)
        ver = obj.get("ver", PROTOCOL_VERSION)
        if ver != PROTOCOL_VERSION or isinstance(ver, bool):
            raise DecodeError(f"{what}: unsupported protocol version {ver!r} (this robot speaks {PROTOCOL_VERSION})",
                              self.seq)

    def number(self, name: str, required: bool = True) -> float | None:
        if name not in self.obj:
            if required:
                raise DecodeError(f"{self.what}: missing field {name!r}", self.seq)
            return None
        value = self.obj[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DecodeError(f"{self.what}: field {name!r} must be a number, got {type(value).__name__}", self.seq)
        if not math.isfinite(value):
            raise DecodeError(f"{self.what}: field {name!r} must be finite, got {value!r}", self.seq)
        return float(value)

    def integer(self, name: str, required: bool = True) -> int | None:
        if name not in self.obj:
            if required:
                raise DecodeError(f"{self.what}: missing field {name!r}", self.seq)
            return None
        value = self.obj[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise DecodeError(f"{self.what}: field {name!r} must be an integer, got {value!r}", self.seq)
        return value

    def text(self, name: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.obj.get(name)
        if not isinstance(value, str):
            raise DecodeError(f"{self.what}: field {name!r} must be a string", self.seq)
        if choices is not None and value not in choices:
            raise DecodeError(f"{self.what}: field {name!r} must be one of {', '.join(choices)}, got {value!r}",
                              self.seq)
        return value


# --- commands -------------------------------------------------------------------

def encode_set_position(x: float, y: float, h: float | None = None, seq: int | None = None,
                        v_max: float | None = None) -> bytes:
    msg: dict[str, Any] = {"x": float(x), "y": float(y)}
    if h is not None:
        msg["h"] = float(h)
    if seq is not None:
        msg["seq"] = int(seq)
    if v_max is not None:
        msg["v_max"] = float(v_max)
    return pack(msg)


def encode_set_velocity(v: float, angle: float, seq: int | None = None, ttl: float | None = None) -> bytes:
    msg: dict[str, Any] = {"v": float(v), "angle": float(angle)}
    if seq is not None:
        msg["seq"] = int(seq)
    if ttl is not None:
        msg["ttl"] = float(ttl)
    return pack(msg)


def encode_halt(seq: int | None = None) -> bytes:
    return pack({} if seq is None else {"seq": int(seq)})


def decode_command(name: str, data: bytes) -> SetPosition | SetVelocity | Halt:
    """A command payload to the controller's command value (``name`` from the key)."""
    obj = unpack(data, MAX_COMMAND_BYTES)
    if name == "setPosition":
        r = _Reader(obj, name, COMMAND_FIELDS[name])
        seq = r.integer("seq", required=False)
        v_max = r.number("v_max", required=False)
        if v_max is not None and v_max <= 0:
            raise DecodeError(f"setPosition: v_max must be > 0, got {v_max!r}", seq)
        return SetPosition(r.number("x"), r.number("y"), r.number("h", required=False),  # type: ignore[arg-type]
                           v_max_mps=v_max, seq=seq)
    if name == "setVelocity":
        r = _Reader(obj, name, COMMAND_FIELDS[name])
        seq = r.integer("seq", required=False)
        ttl = r.number("ttl", required=False)
        if ttl is None:
            ttl = DEFAULT_TTL_S
        if not 0 < ttl <= MAX_TTL_S:
            raise DecodeError(f"setVelocity: ttl must be in (0, {MAX_TTL_S}] s, got {ttl!r}", seq)
        return SetVelocity(r.number("v"), r.number("angle"), seq=seq, ttl_s=ttl)  # type: ignore[arg-type]
    if name == "halt":
        r = _Reader(obj, name, COMMAND_FIELDS[name])
        return Halt(seq=r.integer("seq", required=False))
    raise DecodeError(f"unknown command {name!r} (known: {', '.join(COMMANDS)})", _seq_of(obj))


# --- vision -----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Detection:
    team: str
    id: int
    x: float
    y: float
    h: float
    conf: float = 1.0


@dataclass(frozen=True, slots=True)
class VisionFrame:
    """After SSL-Vision's detection frame: one camera's robots at ``t_capture``."""

    frame: int
    camera: int
    t_capture: float
    t_sent: float
    robots: tuple[Detection, ...] = ()

    FIELDS = ("frame", "camera", "t_capture", "t_sent", "robots")
    DETECTION_FIELDS = ("team", "id", "x", "y", "h", "conf")

    def encode(self) -> bytes:
        return pack({"frame": self.frame, "camera": self.camera, "t_capture": self.t_capture,
                     "t_sent": self.t_sent,
                     "robots": [{"team": d.team, "id": d.id, "x": d.x, "y": d.y, "h": d.h, "conf": d.conf}
                                for d in self.robots]})

    @staticmethod
    def decode(data: bytes) -> "VisionFrame":
        obj = unpack(data, MAX_FRAME_BYTES)
        r = _Reader(obj, "vision frame", VisionFrame.FIELDS + ("ver",))
        robots = obj.get("robots")
        if not isinstance(robots, list):
            raise DecodeError("vision frame: field 'robots' must be a list")
        dets = []
        for i, item in enumerate(robots):
            if not isinstance(item, dict):
                raise DecodeError(f"vision frame: robots[{i}] must be a map")
            d = _Reader(item, f"vision frame robots[{i}]", VisionFrame.DETECTION_FIELDS)
            team = d.text("team", TEAMS)
            rid = d.integer("id")
            if not 0 <= rid <= MAX_ROBOT_ID:  # type: ignore[operator]
                raise DecodeError(f"vision frame robots[{i}]: id must be 0-{MAX_ROBOT_ID}, got {rid}")
            conf = d.number("conf", required=False)
            dets.append(Detection(team, rid, d.number("x"), d.number("y"), d.number("h"),  # type: ignore[arg-type]
                                  1.0 if conf is None else conf))
        return VisionFrame(r.integer("frame"), r.integer("camera"), r.number("t_capture"),  # type: ignore[arg-type]
                           r.number("t_sent"), tuple(dets))  # type: ignore[arg-type]


# --- robot telemetry -----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class State:
    """A robot's telemetry (``racbot/robot/<team>/<id>/state``)."""

    t: float
    team: str
    id: int
    mode: str
    pose: tuple[float, float, float]
    vel: tuple[float, float]
    target: tuple[float, float, float] | None
    localized: bool = True
    cov: tuple[float, ...] = ()
    ref: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_desired: tuple[float, float] = (0.0, 0.0)
    torque: tuple[float, float] = (0.0, 0.0)
    theta_v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    theta_w: tuple[float, float, float] = (0.0, 0.0, 0.0)
    arrived: bool = False
    vision_age: float | None = None
    gating: dict[str, int] = field(default_factory=dict)
    loop: dict[str, float] = field(default_factory=dict)

    FIELDS = ("t", "team", "id", "mode", "pose", "vel", "target", "localized", "cov", "ref", "error",
              "vel_desired", "torque", "theta_v", "theta_w", "arrived", "vision_age", "gating", "loop")

    def encode(self) -> bytes:
        return pack({name: getattr(self, name) for name in self.FIELDS})

    @staticmethod
    def decode(data: bytes) -> "State":
        obj = unpack(data, MAX_FRAME_BYTES)
        missing = [k for k in ("t", "team", "id", "mode", "pose", "vel", "target") if k not in obj]
        if missing:
            raise DecodeError(f"state: missing field {missing[0]!r}")
        values = {k: obj[k] for k in State.FIELDS if k in obj}
        for name in ("pose", "vel", "cov", "ref", "error", "vel_desired", "torque", "theta_v", "theta_w"):
            if name in values:
                values[name] = tuple(values[name])
        if values.get("target") is not None:
            values["target"] = tuple(values["target"])
        return State(**values)


@dataclass(frozen=True, slots=True)
class Event:
    """One message per accepted or rejected command, arrival, halt, timeout or fault."""

    t: float
    kind: str
    seq: int | None
    reason: str
    command: str | None = None

    FIELDS = ("t", "kind", "seq", "reason", "command")

    def encode(self) -> bytes:
        return pack({"t": self.t, "kind": self.kind, "seq": self.seq, "reason": self.reason,
                     "command": self.command})

    @staticmethod
    def decode(data: bytes) -> "Event":
        obj = unpack(data, MAX_COMMAND_BYTES * 4)
        r = _Reader(obj, "event", ("t", "kind", "seq", "reason", "command", "ver"))
        command = obj.get("command")
        return Event(r.number("t"), r.text("kind", EVENT_KINDS), obj.get("seq"), r.text("reason"),  # type: ignore[arg-type]
                     command if isinstance(command, str) else None)


# --- the simulated drive ----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Torque:
    """Robot -> field: wheel torques (N·m) to apply from now on."""

    t: float
    left: float
    right: float

    def encode(self) -> bytes:
        return pack({"t": self.t, "tau": [self.left, self.right]})

    @staticmethod
    def decode(data: bytes) -> "Torque":
        obj = unpack(data, MAX_COMMAND_BYTES)
        r = _Reader(obj, "torque", ("t", "tau"))
        tau = obj.get("tau")
        if (not isinstance(tau, list) or len(tau) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in tau)):
            raise DecodeError("torque: field 'tau' must be two finite numbers [left, right]")
        return Torque(r.number("t"), float(tau[0]), float(tau[1]))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Encoder:
    """Field -> robot: whole encoder counts of both wheels since the field started."""

    t: float
    left: int
    right: int

    def encode(self) -> bytes:
        return pack({"t": self.t, "counts": [self.left, self.right]})

    @staticmethod
    def decode(data: bytes) -> "Encoder":
        obj = unpack(data, MAX_COMMAND_BYTES)
        r = _Reader(obj, "encoder", ("t", "counts"))
        counts = obj.get("counts")
        if (not isinstance(counts, list) or len(counts) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in counts)):
            raise DecodeError("encoder: field 'counts' must be two integers [left, right]")
        return Encoder(r.number("t"), counts[0], counts[1])  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Truth:
    """Field -> everyone: a simulated robot's true pose and velocities."""

    t: float
    team: str
    id: int
    pose: tuple[float, float, float]
    vel: tuple[float, float]

    def encode(self) -> bytes:
        return pack({"t": self.t, "team": self.team, "id": self.id, "pose": list(self.pose), "vel": list(self.vel)})

    @staticmethod
    def decode(data: bytes) -> "Truth":
        obj = unpack(data, MAX_COMMAND_BYTES)
        r = _Reader(obj, "truth", ("t", "team", "id", "pose", "vel"))
        return Truth(r.number("t"), r.text("team", TEAMS), r.integer("id"),  # type: ignore[arg-type]
                     tuple(obj["pose"]), tuple(obj["vel"]))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Disturb:
    """To the field sim: script a disturbance on one robot, now.

    ``kind``: ``block_wheel`` (``side``, ``duration``), ``hide`` from vision
    (``duration``), ``push`` (``ix``, ``iy`` in N·s), ``drag`` (``force`` N
    towards ``anchor`` [x, y], ``duration``), ``slip`` (``side``, ``ratio``,
    ``duration``), ``clear`` (end every disturbance of the robot).
    """

    kind: str
    team: str
    id: int
    side: str = "left"
    duration: float = 1.0
    ix: float = 0.0
    iy: float = 0.0
    force: float = 0.0
    anchor: tuple[float, float] = (0.0, 0.0)
    ratio: float = 0.5

    FIELDS = ("kind", "team", "id", "side", "duration", "ix", "iy", "force", "anchor", "ratio")

    def encode(self) -> bytes:
        return pack({name: (list(v) if isinstance(v := getattr(self, name), tuple) else v) for name in self.FIELDS})

    @staticmethod
    def decode(data: bytes) -> "Disturb":
        obj = unpack(data, MAX_COMMAND_BYTES)
        r = _Reader(obj, "disturb", Disturb.FIELDS + ("ver",))
        values: dict[str, Any] = {"kind": r.text("kind", DISTURBANCES), "team": r.text("team", TEAMS),
                                  "id": r.integer("id")}
        if "side" in obj:
            values["side"] = r.text("side", ("left", "right"))
        for name in ("duration", "ix", "iy", "force", "ratio"):
            if name in obj:
                values[name] = r.number(name)
        if "anchor" in obj:
            anchor = obj["anchor"]
            if not (isinstance(anchor, list) and len(anchor) == 2
                    and all(isinstance(v, (int, float)) and math.isfinite(v) for v in anchor)):
                raise DecodeError("disturb: field 'anchor' must be [x, y]")
            values["anchor"] = (float(anchor[0]), float(anchor[1]))
        if not 0 <= values["id"] <= MAX_ROBOT_ID:
            raise DecodeError(f"disturb: id must be 0-{MAX_ROBOT_ID}")
        if values.get("duration", 1.0) < 0 or not 0 <= values.get("ratio", 0.5) < 1:
            raise DecodeError("disturb: duration must be >= 0 and ratio in [0, 1)")
        return Disturb(**values)


# --- run-time configuration ---------------------------------------------------------------

def encode_config_set(changes: Mapping[str, float | int | bool]) -> bytes:
    """A config query payload: ``{"set": {"section.key": value, ...}}``."""
    return pack({"set": dict(changes)})


def decode_config_set(data: bytes | None) -> dict[str, float | int | bool]:
    """The changes of a config query; an empty payload is a plain get."""
    if not data:
        return {}
    obj = unpack(data, MAX_COMMAND_BYTES)
    _Reader(obj, "config", ("set", "ver"))
    changes = obj.get("set", {})
    if not isinstance(changes, dict) or not all(isinstance(k, str) and "." in k for k in changes):
        raise DecodeError("config: 'set' must map 'section.key' names to values")
    for key, value in changes.items():
        if not isinstance(value, (int, float, bool)) or (isinstance(value, float) and not math.isfinite(value)):
            raise DecodeError(f"config: {key} must be a finite number or a boolean")
    return changes


def encode_config_reply(ok: bool, config: Mapping[str, Any], reason: str = "") -> bytes:
    return pack({"ok": ok, "reason": reason, "config": dict(config)})


def decode_config_reply(data: bytes) -> tuple[bool, dict[str, Any], str]:
    obj = unpack(data, 64 * 1024)
    return bool(obj.get("ok")), dict(obj.get("config", {})), str(obj.get("reason", ""))
