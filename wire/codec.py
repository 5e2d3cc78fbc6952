"""The wire contract: key expressions, message types and the MessagePack codec.

This module is the single source of truth for what crosses the network; the
robot server, the simulated field, the client library, the viewer and the
tests all import it, and ``protocol.md`` is checked against it by a test.

Every payload is a MessagePack map with string keys, SI units and radians.
Times (``t``, ``t_capture``, ``t_sent``) are UNIX seconds, as in SSL-Vision.
An optional ``"ver"`` key (an integer) carries the protocol's major version
(1 when absent); another version is rejected.

Every decoder is bounded and strict, in both directions: the size is checked
before decoding, nesting (at most MAX_DEPTH maps and lists) before anything
else looks at the value and without recursion; duplicate or non-string keys,
bin and ext values, missing fields, wrong types, integers outside signed 64
bits and non-finite numbers raise :class:`DecodeError`, never anything else,
with a short reason a person understands (untrusted values appear in it only
through :func:`describe`) and, where it could be read, the command's ``seq``.
Commands, vision frames and the simulated field's messages reject unknown
fields; states, events and config replies (robot-published) ignore them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Mapping, NamedTuple

import msgpack

from racbot.wire.commands import (GAME_RULES, KICK_MAX_MPS, REFEREE_COMMANDS, REFEREE_SILENT_S,  # noqa: F401
                                  STAGES, STOP_SPEED_MPS, Dribble, EventKind, Halt, Kick, RobotMode, SetPosition,
                                  SetVelocity, game_rule)
# The key expressions are the contract's too: re-exported, so ``codec.Keys`` is ``keys.Keys``.
from racbot.wire.keys import (COMMANDS, DEFAULT_PREFIX, KEY_TABLE, MAX_ROBOT_ID, TEAMS, Keys,  # noqa: F401
                              _ELLIPSIS, _type_name, check_robot, describe)

PROTOCOL_VERSION = 1
# Commands, events and config requests larger than this are rejected unread.
MAX_COMMAND_BYTES = 1024
# A team's Torques or Encoders bundle: up to 16 robots' entries.
MAX_BUNDLE_BYTES = 16 * MAX_COMMAND_BYTES
# Vision frames carry up to 32 robots: 16 a team.
MAX_FRAME_BYTES = 16 * 1024
# setVelocity ttl: default when absent, and the largest accepted.
DEFAULT_TTL_S = 0.5
MAX_TTL_S = 5.0
# kick ttl: how long the kicker stays armed, by default (at most MAX_TTL_S too).
DEFAULT_KICK_TTL_S = 1.0

# The fields each command may carry (protocol.md's command tables are checked against these).
COMMAND_FIELDS: dict[str, tuple[str, ...]] = {
    "setPosition": ("x", "y", "h", "seq", "v_max", "ver"),
    "setVelocity": ("v", "angle", "seq", "ttl", "ver"),
    "halt": ("seq", "ver"),
    "kick": ("speed", "seq", "ttl", "ver"),
    "dribble": ("on", "seq", "ver"),
}


class FieldPose(NamedTuple):
    """A pose in the field frame: ``x``, ``y`` (m, origin at the centre), heading ``h`` (rad, from +x)."""

    x: float
    y: float
    h: float


MODES = tuple(mode.value for mode in RobotMode)
EVENT_KINDS = tuple(kind.value for kind in EventKind)
DISTURBANCES = ("block_wheel", "hide", "push", "drag", "slip", "clear")


class DecodeError(ValueError):
    """A payload that cannot be honoured; ``seq`` is the command's, where it could be read."""

    def __init__(self, reason: str, seq: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.seq = seq


# --- codec helpers -------------------------------------------------------------

# Containers may nest this deep; the payload's own map is level 1 (a vision
# frame needs 3: the frame, its robots list, a detection).
MAX_DEPTH = 8
# Integer fields (seq, ids, counts, ...) are signed 64-bit.
INT64_MIN, INT64_MAX = -2**63, 2**63 - 1
# A state's fault_reason is cut to this many UTF-8 bytes on encode.
MAX_FAULT_REASON_BYTES = 256
# A reason quotes at most this many characters of an untrusted string.
_SCALARS = frozenset((str, int, float, bool, type(None)))
def pack(obj: Mapping[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _fields(pairs: list[tuple[Any, Any]]) -> dict[str, Any]:
    """msgpack's object_pairs_hook, for every map as it is built: string keys, none twice.

    (Left to itself msgpack would build the dict and silently keep the last of two values.)
    """
    for key, _ in pairs:
        if type(key) is not str:
            raise DecodeError(f"field names must be strings, got {describe(key)}")
    obj = dict(pairs)
    if len(obj) < len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise DecodeError(f"duplicate field {describe(key)}")
            seen.add(key)
    return obj


def _check_tree(obj: dict[str, Any]) -> None:
    """At most MAX_DEPTH levels of maps and lists, holding only plain values; level by level, no recursion."""
    if _SCALARS.issuperset(map(type, obj.values())):  # the common case: a flat map
        return
    level: list[Any] = [obj]
    for _ in range(MAX_DEPTH):
        below = []
        for node in level:
            values = node.values() if type(node) is dict else node
            if _SCALARS.issuperset(map(type, values)):
                continue
            for value in values:
                kind = type(value)
                if kind is dict or kind is list:
                    below.append(value)
                elif kind not in _SCALARS:
                    raise DecodeError("payload may hold only maps, lists, strings, numbers, booleans and nil, "
                                      f"got {describe(value)}", _seq_of(obj))
        if not below:
            return
        level = below
    raise DecodeError(f"payload nests deeper than {MAX_DEPTH} levels of maps and lists", _seq_of(obj))


def unpack(data: bytes, limit: int) -> dict[str, Any]:
    """Bytes to a map with string keys, or DecodeError.

    The size is checked before decoding; msgpack is told that no string,
    array, map or extension is larger than the payload; every map is checked
    for non-string and duplicate keys as it is built; then the depth and the
    value types, without recursion, before anything else looks at the value.
    """
    size = len(data)
    if size > limit:
        raise DecodeError(f"payload of {size} bytes exceeds the {limit}-byte limit")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=False, object_pairs_hook=_fields,
                              max_str_len=size, max_bin_len=size, max_ext_len=size,
                              max_array_len=size, max_map_len=size // 2)
    except DecodeError:
        raise
    except msgpack.StackError:  # deeper than msgpack's own stack (1024)
        raise DecodeError(f"payload nests deeper than {MAX_DEPTH} levels of maps and lists") from None
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(f"payload is not valid MessagePack ({type(exc).__name__})") from None
    if type(obj) is not dict:
        raise DecodeError(f"payload must be a MessagePack map, got {_type_name(obj)}")
    _check_tree(obj)
    return obj


def _fit(text: str, max_bytes: int) -> str:
    """``text`` cut, with an ellipsis, to at most ``max_bytes`` of UTF-8 (a lone surrogate becomes '?')."""
    raw = text.encode("utf-8", "replace")
    if len(raw) <= max_bytes:
        return raw.decode("utf-8")
    keep = max(0, max_bytes - len(_ELLIPSIS.encode("utf-8")))
    return raw[:keep].decode("utf-8", "ignore") + _ELLIPSIS


def _seq_of(obj: Mapping[str, Any]) -> int | None:
    seq = obj.get("seq")
    return seq if type(seq) is int and INT64_MIN <= seq <= INT64_MAX else None


_field_set = functools.cache(frozenset)  # a message's allowed fields, for a fast subset test
_REQUIRED: Any = object()  # a field's default: it must be present
_ABSENT: Any = object()


class _Reader:
    """Typed field access to one decoded map; every problem is a DecodeError naming the message and field.

    ``allowed``: the fields the map may carry, or None to ignore the ones it
    does not know (robot-published messages, protocol.md's version rule).  An
    optional ``ver`` is checked for every message.  Each getter takes the
    field's ``default`` (absent: required) and ``nil`` (whether nil stands for None).
    """

    __slots__ = ("obj", "what", "seq")

    def __init__(self, obj: Mapping[str, Any], what: str, allowed: tuple[str, ...] | None,
                 side: str = "robot") -> None:
        self.obj, self.what = obj, what
        self.seq = _seq_of(obj)
        if allowed is not None and not _field_set(allowed).issuperset(obj):
            unknown = obj.keys() - allowed
            if unknown:
                raise DecodeError(f"{what}: unknown field {describe(min(unknown))} (allowed: {', '.join(allowed)})",
                                  self.seq)
        if "ver" in obj:
            ver = obj["ver"]
            if type(ver) is not int:
                raise DecodeError(f"{what}: field 'ver' must be an integer, got {describe(ver)}", self.seq)
            if ver != PROTOCOL_VERSION:
                raise DecodeError(f"{what}: unsupported protocol version {describe(ver)} "
                                  f"(this {side} speaks {PROTOCOL_VERSION})", self.seq)

    def fail(self, problem: str) -> DecodeError:
        return DecodeError(f"{self.what}: {problem}", self.seq)

    def _absent(self, name: str, default: Any) -> Any:
        if default is _REQUIRED:
            raise self.fail(f"missing field {name!r}")
        return default

    def _finite(self, name: str, value: Any) -> float:
        kind = type(value)
        if kind is float:
            if math.isfinite(value):
                return value
            raise self.fail(f"field {name!r} must be finite, got {describe(value)}")
        if kind is int:
            return float(value)
        raise self.fail(f"field {name!r} must be a number, got {_type_name(value)}")

    def number(self, name: str, default: Any = _REQUIRED, nil: bool = False) -> Any:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if value is None and nil:
            return None
        return self._finite(name, value)

    def integer(self, name: str, default: Any = _REQUIRED, nil: bool = False,
                lo: int = INT64_MIN, hi: int = INT64_MAX) -> Any:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if value is None and nil:
            return None
        if type(value) is not int:
            raise self.fail(f"field {name!r} must be an integer, got {describe(value)}")
        if not lo <= value <= hi:
            span = "a signed 64-bit integer" if (lo, hi) == (INT64_MIN, INT64_MAX) else f"an integer {lo}-{hi}"
            raise self.fail(f"field {name!r} must be {span}, got {describe(value)}")
        return value

    def text(self, name: str, choices: tuple[str, ...] | None = None, default: Any = _REQUIRED,
             nil: bool = False) -> Any:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if value is None and nil:
            return None
        if type(value) is not str:
            raise self.fail(f"field {name!r} must be a string, got {describe(value)}")
        if choices is not None and value not in choices:
            raise self.fail(f"field {name!r} must be one of {', '.join(choices)}, got {describe(value)}")
        return value

    def boolean(self, name: str, default: Any = _REQUIRED) -> Any:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if type(value) is not bool:
            raise self.fail(f"field {name!r} must be true or false, got {describe(value)}")
        return value

    def array(self, name: str) -> list[Any]:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, _REQUIRED)  # type: ignore[no-any-return]
        if type(value) is not list:
            raise self.fail(f"field {name!r} must be a list, got {describe(value)}")
        return value  # type: ignore[no-any-return]

    def numbers(self, name: str, lengths: tuple[int, ...], default: Any = _REQUIRED, nil: bool = False) -> Any:
        """A list of finite numbers, as a tuple of floats, of one of ``lengths``."""
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if value is None and nil:
            return None
        if type(value) is not list or len(value) not in lengths:
            raise self.fail(f"field {name!r} must be a list of {' or '.join(map(str, lengths))} numbers, "
                            f"got {describe(value)}")
        return tuple([self._finite(name, v) for v in value])

    def integers(self, name: str, length: int) -> tuple[int, ...]:
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, _REQUIRED)  # type: ignore[no-any-return]
        if (type(value) is not list or len(value) != length
                or not all(type(v) is int and INT64_MIN <= v <= INT64_MAX for v in value)):
            raise self.fail(f"field {name!r} must be a list of {length} signed 64-bit integers, got {describe(value)}")
        return tuple(value)

    def table(self, name: str, booleans: bool = False, default: Any = _REQUIRED) -> Any:
        """A map of names to finite numbers (and booleans, if ``booleans``), as a new dict."""
        value = self.obj.get(name, _ABSENT)
        if value is _ABSENT:
            return self._absent(name, default)
        if type(value) is not dict:
            raise self.fail(f"field {name!r} must be a map, got {describe(value)}")
        for key, item in value.items():
            kind = type(item)
            if not ((kind is int and INT64_MIN <= item <= INT64_MAX) or (kind is float and math.isfinite(item))
                    or (kind is bool and booleans)):
                what = "a finite number or a boolean" if booleans else "a finite number"
                raise self.fail(f"field {name!r}: {describe(key)} must be {what}, got {describe(item)}")
        return dict(value)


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


def encode_kick(speed: float, seq: int | None = None, ttl: float | None = None) -> bytes:
    msg: dict[str, Any] = {"speed": float(speed)}
    if seq is not None:
        msg["seq"] = int(seq)
    if ttl is not None:
        msg["ttl"] = float(ttl)
    return pack(msg)


def encode_dribble(on: bool, seq: int | None = None) -> bytes:
    msg: dict[str, Any] = {"on": bool(on)}
    if seq is not None:
        msg["seq"] = int(seq)
    return pack(msg)


def decode_command(name: str, data: bytes) -> SetPosition | SetVelocity | Halt | Kick | Dribble:
    """A command payload to the controller's command value (``name`` from the key)."""
    obj = unpack(data, MAX_COMMAND_BYTES)
    if name not in COMMAND_FIELDS:
        raise DecodeError(f"unknown command {describe(name)} (known: {', '.join(COMMANDS)})", _seq_of(obj))
    r = _Reader(obj, name, COMMAND_FIELDS[name])
    seq = r.integer("seq", None)
    if name == "setPosition":
        v_max = r.number("v_max", None)
        if v_max is not None and v_max <= 0:
            raise r.fail(f"v_max must be > 0, got {describe(v_max)}")
        return SetPosition(r.number("x"), r.number("y"), r.number("h", None), v_max_mps=v_max, seq=seq)
    if name == "setVelocity":
        ttl = r.number("ttl", DEFAULT_TTL_S)
        if not 0 < ttl <= MAX_TTL_S:
            raise r.fail(f"ttl must be in (0, {MAX_TTL_S}] s, got {describe(ttl)}")
        return SetVelocity(r.number("v"), r.number("angle"), seq=seq, ttl_s=ttl)
    if name == "kick":
        speed = r.number("speed")
        if not 0 < speed <= KICK_MAX_MPS:
            raise r.fail(f"speed must be in (0, {KICK_MAX_MPS}] m/s (the SSL limit), got {describe(speed)}")
        ttl = r.number("ttl", DEFAULT_KICK_TTL_S)
        if not 0 < ttl <= MAX_TTL_S:
            raise r.fail(f"ttl must be in (0, {MAX_TTL_S}] s, got {describe(ttl)}")
        return Kick(speed, ttl, seq=seq)
    if name == "dribble":
        return Dribble(r.boolean("on"), seq=seq)
    return Halt(seq=seq)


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
class BallDetection:
    x: float
    y: float
    conf: float = 1.0


@dataclass(frozen=True, slots=True)
class VisionFrame:
    """After SSL-Vision's detection frame: one camera's robots and balls at ``t_capture``."""

    frame: int
    camera: int
    t_capture: float
    t_sent: float
    robots: tuple[Detection, ...] = ()
    balls: tuple[BallDetection, ...] = ()

    FIELDS = ("frame", "camera", "t_capture", "t_sent", "robots", "balls")
    DETECTION_FIELDS = ("team", "id", "x", "y", "h", "conf")
    BALL_FIELDS = ("x", "y", "conf")

    def encode(self) -> bytes:
        return pack({"frame": self.frame, "camera": self.camera, "t_capture": self.t_capture,
                     "t_sent": self.t_sent,
                     "robots": [{"team": d.team, "id": d.id, "x": d.x, "y": d.y, "h": d.h, "conf": d.conf}
                                for d in self.robots],
                     "balls": [{"x": b.x, "y": b.y, "conf": b.conf} for b in self.balls]})

    @staticmethod
    def decode(data: bytes) -> "VisionFrame":
        obj = unpack(data, MAX_FRAME_BYTES)
        r = _Reader(obj, "vision frame", VisionFrame.FIELDS + ("ver",))
        balls = r.array("balls") if "balls" in obj else []
        return VisionFrame(r.integer("frame"), r.integer("camera"), r.number("t_capture"), r.number("t_sent"),
                           tuple([_detection(i, item) for i, item in enumerate(r.array("robots"))]),
                           tuple([_ball_detection(i, item) for i, item in enumerate(balls)]))


def _confidence(d: "_Reader") -> float:
    conf = d.number("conf", 1.0)
    if not 0.0 <= conf <= 1.0:
        raise d.fail(f"field 'conf' must be in [0, 1], got {describe(conf)}")
    return conf


def _detection(i: int, item: Any) -> Detection:
    if type(item) is not dict:
        raise DecodeError(f"vision frame: robots[{i}] must be a map, got {describe(item)}")
    d = _Reader(item, f"vision frame robots[{i}]", VisionFrame.DETECTION_FIELDS)
    conf = _confidence(d)
    return Detection(d.text("team", TEAMS), d.integer("id", lo=0, hi=MAX_ROBOT_ID),
                     d.number("x"), d.number("y"), d.number("h"), conf)


def _ball_detection(i: int, item: Any) -> BallDetection:
    if type(item) is not dict:
        raise DecodeError(f"vision frame: balls[{i}] must be a map, got {describe(item)}")
    d = _Reader(item, f"vision frame balls[{i}]", VisionFrame.BALL_FIELDS)
    conf = _confidence(d)
    return BallDetection(d.number("x"), d.number("y"), conf)


# --- robot telemetry -----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class State:
    """A robot's telemetry (``racbot/robot/<team>/<id>/state``).

    ``fault_reason`` says why the robot is in mode ``fault`` (None otherwise);
    it is cut to MAX_FAULT_REASON_BYTES on encode.
    """

    t: float
    team: str
    id: int
    mode: RobotMode
    pose: FieldPose
    vel: tuple[float, float]
    target: FieldPose | None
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
    fault_reason: str | None = None
    game: str = "none"

    FIELDS = ("t", "team", "id", "mode", "pose", "vel", "target", "localized", "cov", "ref", "error",
              "vel_desired", "torque", "theta_v", "theta_w", "arrived", "vision_age", "gating", "loop",
              "fault_reason", "game")

    def encode(self) -> bytes:
        msg = {name: getattr(self, name) for name in self.FIELDS}
        if self.fault_reason is not None:
            msg["fault_reason"] = _fit(self.fault_reason, MAX_FAULT_REASON_BYTES)
        return pack(msg)

    @staticmethod
    def decode(data: bytes) -> "State":
        """Every field this version knows is checked; fields it does not know are ignored."""
        r = _Reader(unpack(data, MAX_FRAME_BYTES), "state", None, side="client")
        d = _STATE_DEFAULTS
        return State(
            t=r.number("t"), team=r.text("team", TEAMS), id=r.integer("id", lo=0, hi=MAX_ROBOT_ID),
            mode=RobotMode(r.text("mode", MODES)), pose=FieldPose(*r.numbers("pose", (3,))),
            vel=r.numbers("vel", (2,)), target=_field_pose(r.numbers("target", (3,), nil=True)),
            localized=r.boolean("localized"),
            cov=r.numbers("cov", (0, 9), d["cov"]), ref=r.numbers("ref", (5,), d["ref"]),
            error=r.numbers("error", (3,), d["error"]), vel_desired=r.numbers("vel_desired", (2,), d["vel_desired"]),
            torque=r.numbers("torque", (2,), d["torque"]), theta_v=r.numbers("theta_v", (3,), d["theta_v"]),
            theta_w=r.numbers("theta_w", (3,), d["theta_w"]), arrived=r.boolean("arrived", d["arrived"]),
            vision_age=r.number("vision_age", None, nil=True), gating=r.table("gating", default={}),
            loop=r.table("loop", default={}), fault_reason=r.text("fault_reason", default=None, nil=True),
            game=r.text("game", GAME_RULES, d["game"]),
        )


def _field_pose(xyh: tuple[float, float, float] | None) -> FieldPose | None:
    return None if xyh is None else FieldPose(*xyh)


def _defaults(cls: type) -> dict[str, Any]:
    """A dataclass's plain field defaults (with slots, ``cls.name`` is the slot, not the default)."""
    return {f.name: f.default for f in fields(cls) if f.default is not MISSING}


_STATE_DEFAULTS = _defaults(State)


@dataclass(frozen=True, slots=True)
class Event:
    """One message per accepted or rejected command, arrival, halt, timeout or fault."""

    t: float
    kind: EventKind
    seq: int | None
    reason: str
    command: str | None = None

    FIELDS = ("t", "kind", "seq", "reason", "command")

    def encode(self) -> bytes:
        """At most MAX_COMMAND_BYTES: a reason too long for that is cut, with an ellipsis."""
        msg = {"t": self.t, "kind": self.kind, "seq": self.seq, "reason": _fit(self.reason, MAX_COMMAND_BYTES),
               "command": self.command}
        data = pack(msg)
        excess = len(data) - MAX_COMMAND_BYTES
        if excess > 0:  # a shorter string never has a longer header, so one cut is enough
            msg["reason"] = _fit(msg["reason"], len(msg["reason"].encode("utf-8")) - excess)
            data = pack(msg)
            if len(data) > MAX_COMMAND_BYTES:
                raise ValueError(f"event: {len(data)} bytes even with an empty reason (kind or command too long)")
        return data

    @staticmethod
    def decode(data: bytes) -> "Event":
        """Every field this version knows is checked; fields it does not know are ignored."""
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "event", None, side="client")
        return Event(r.number("t"), EventKind(r.text("kind", EVENT_KINDS)), r.integer("seq", None, nil=True),
                     r.text("reason"), r.text("command", COMMANDS, default=None, nil=True))


# --- the simulated drive ----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Torque:
    """Robot -> field: wheel torques (N·m) to apply from now on; ``brake``: hold the wheels still instead.

    ``hold`` (s, optional): apply them at most this long after they arrive,
    then let the wheels coast (zero torque) until the next Torque.
    ``kick`` (optional): the armed kicker, ``(kick id, speed m/s)``: the field
    fires each kick id at most once, when the ball is at the kicker face.
    ``dribble``: the dribbler is on.
    """

    t: float
    left: float
    right: float
    brake: bool = False
    hold: float | None = None
    kick: tuple[int, float] | None = None
    dribble: bool = False

    FIELDS = ("t", "tau", "brake", "hold", "kick", "dribble", "ver")

    def encode(self) -> bytes:
        return pack(self.as_map())

    def as_map(self, **first: Any) -> dict[str, Any]:
        """The message's map (``first``'s entries ahead of its own: a Torques entry's ``id``)."""
        msg: dict[str, Any] = {**first, "t": self.t, "tau": [self.left, self.right]}
        if self.brake:
            msg["brake"] = True
        if self.hold is not None:
            msg["hold"] = self.hold
        if self.kick is not None:
            msg["kick"] = [self.kick[0], self.kick[1]]
        if self.dribble:
            msg["dribble"] = True
        return msg

    @staticmethod
    def decode(data: bytes) -> "Torque":
        return Torque.read(_Reader(unpack(data, MAX_COMMAND_BYTES), "torque", Torque.FIELDS, side="field"))

    @staticmethod
    def read(r: "_Reader") -> "Torque":
        """A Torque from its map (a message, or an entry of a Torques bundle)."""
        left, right = r.numbers("tau", (2,))
        hold = r.number("hold", default=None)
        if hold is not None and not hold > 0:
            raise r.fail(f"hold must be > 0 s, got {describe(hold)}")
        kick = r.obj.get("kick")
        if kick is not None:
            if (type(kick) is not list or len(kick) != 2 or type(kick[0]) is not int or not 0 < kick[0] <= INT64_MAX
                    or type(kick[1]) not in (int, float) or not 0 < kick[1] <= KICK_MAX_MPS):
                raise r.fail(f"kick must be [id > 0, speed in (0, {KICK_MAX_MPS}] m/s], got {describe(kick)}")
            kick = (kick[0], float(kick[1]))
        return Torque(r.number("t"), left, right, r.boolean("brake", False), hold, kick, r.boolean("dribble", False))


@dataclass(frozen=True, slots=True)
class Encoder:
    """Field -> robot: whole encoder counts of both wheels since the field started.

    ``kicked``: the id of the last kick the robot's kicker fired (0: none yet).
    ``torque_t``: the ``t`` of the Torque driving the wheels when the counts were
    sampled (None: none did, the wheels coasted or braked), so the robot can
    time its loop on its own clock.
    """

    t: float
    left: int
    right: int
    kicked: int = 0
    torque_t: float | None = None

    FIELDS = ("t", "counts", "kicked", "torque_t", "ver")

    def encode(self) -> bytes:
        return pack({"t": self.t, **self.as_map()})

    def as_map(self, **first: Any) -> dict[str, Any]:
        """The map's entries but ``t`` (``first``'s ahead of them: an Encoders entry's ``id``)."""
        msg: dict[str, Any] = {**first, "counts": [self.left, self.right]}
        if self.kicked:
            msg["kicked"] = self.kicked
        if self.torque_t is not None:
            msg["torque_t"] = self.torque_t
        return msg

    @staticmethod
    def decode(data: bytes) -> "Encoder":
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "encoder", Encoder.FIELDS)
        left, right = r.integers("counts", 2)
        return Encoder(r.number("t"), left, right, r.integer("kicked", 0, lo=0), r.number("torque_t", None))


def _entries(obj: Mapping[str, Any], what: str) -> list[tuple[int, Mapping[str, Any]]]:
    """A bundle's ``robots``: a non-empty list of maps, each with its own robot ``id``, no id twice."""
    entries = obj.get("robots", _ABSENT)
    if entries is _ABSENT:
        raise DecodeError(f"{what}: missing field 'robots'")
    if type(entries) is not list or not 0 < len(entries) <= MAX_ROBOT_ID + 1:
        raise DecodeError(f"{what}: 'robots' must be a list of 1-{MAX_ROBOT_ID + 1} maps, got {describe(entries)}")
    out: list[tuple[int, Mapping[str, Any]]] = []
    for entry in entries:
        rid = entry.get("id", _ABSENT) if type(entry) is dict else _ABSENT
        if type(rid) is not int or not 0 <= rid <= MAX_ROBOT_ID:
            raise DecodeError(f"{what}: each robot is a map with an 'id' in 0-{MAX_ROBOT_ID}, got {describe(entry)}")
        if any(rid == seen for seen, _ in out):
            raise DecodeError(f"{what}: robot id {rid} appears twice")
        out.append((rid, entry))
    return out


@dataclass(frozen=True, slots=True)
class Torques:
    """Robot process -> field: the Torques of several robots of one team (the key's), one message a tick.

    ``robots``: ``(id, Torque)`` pairs; each entry means what a Torque on that
    robot's own key would.  A process hosting several robots sends these instead of
    one Torque a robot: one put a tick, not one a robot.
    """

    robots: tuple[tuple[int, Torque], ...]

    FIELDS = ("robots", "ver")
    ENTRY_FIELDS = ("id", *Torque.FIELDS[:-1])

    def encode(self) -> bytes:
        return pack({"robots": [tq.as_map(id=rid) for rid, tq in self.robots]})

    @staticmethod
    def decode(data: bytes) -> "Torques":
        """Every entry is checked as a Torque is; one bad entry rejects the whole message."""
        obj = unpack(data, MAX_BUNDLE_BYTES)
        _Reader(obj, "torques", Torques.FIELDS, side="field")
        return Torques(tuple((rid, Torque.read(_Reader(entry, f"torques: robot {rid}", Torques.ENTRY_FIELDS,
                                                       side="field")))
                             for rid, entry in _entries(obj, "torques")))


@dataclass(frozen=True, slots=True)
class Encoders:
    """Field -> robot processes: every robot of one team's Encoder, sampled at ``t``, one message a wake.

    ``robots``: ``(id, Encoder)`` pairs, each Encoder's ``t`` the bundle's.
    """

    t: float
    robots: tuple[tuple[int, Encoder], ...]

    FIELDS = ("t", "robots", "ver")
    ENTRY_FIELDS = ("id", *Encoder.FIELDS[1:-1])

    def encode(self) -> bytes:
        return pack({"t": self.t, "robots": [enc.as_map(id=rid) for rid, enc in self.robots]})

    @staticmethod
    def decode(data: bytes) -> "Encoders":
        obj = unpack(data, MAX_BUNDLE_BYTES)
        t = _Reader(obj, "encoders", Encoders.FIELDS).number("t")
        robots = []
        for rid, entry in _entries(obj, "encoders"):
            r = _Reader(entry, f"encoders: robot {rid}", Encoders.ENTRY_FIELDS)
            left, right = r.integers("counts", 2)
            robots.append((rid, Encoder(t, left, right, r.integer("kicked", 0, lo=0), r.number("torque_t", None))))
        return Encoders(t, tuple(robots))


@dataclass(frozen=True, slots=True)
class Truth:
    """Field -> everyone: a simulated robot's true pose and velocities."""

    t: float
    team: str
    id: int
    pose: tuple[float, float, float]
    vel: tuple[float, float]

    FIELDS = ("t", "team", "id", "pose", "vel", "ver")

    def encode(self) -> bytes:
        return pack({"t": self.t, "team": self.team, "id": self.id, "pose": list(self.pose), "vel": list(self.vel)})

    @staticmethod
    def decode(data: bytes) -> "Truth":
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "truth", Truth.FIELDS, side="client")
        return Truth(r.number("t"), r.text("team", TEAMS), r.integer("id", lo=0, hi=MAX_ROBOT_ID),
                     r.numbers("pose", (3,)), r.numbers("vel", (2,)))


@dataclass(frozen=True, slots=True)
class BallTruth:
    """Field -> everyone: the simulated ball's true position and velocity."""

    t: float
    pos: tuple[float, float]
    vel: tuple[float, float]

    FIELDS = ("t", "pos", "vel", "ver")

    def encode(self) -> bytes:
        return pack({"t": self.t, "pos": list(self.pos), "vel": list(self.vel)})

    @staticmethod
    def decode(data: bytes) -> "BallTruth":
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "ball truth", BallTruth.FIELDS, side="client")
        return BallTruth(r.number("t"), r.numbers("pos", (2,)), r.numbers("vel", (2,)))


@dataclass(frozen=True, slots=True)
class PlaceBall:
    """To the field sim: put the ball at ``pos`` moving at ``vel`` (a referee's hand, a test's kick)."""

    pos: tuple[float, float]
    vel: tuple[float, float] = (0.0, 0.0)

    FIELDS = ("pos", "vel")
    MAX_SPEED_MPS = 10.0  # faster than any kick (the SSL limit is 6.5 m/s)

    def encode(self) -> bytes:
        return pack({"pos": list(self.pos), "vel": list(self.vel)})

    @staticmethod
    def decode(data: bytes) -> "PlaceBall":
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "place ball", PlaceBall.FIELDS + ("ver",), side="field")
        msg = PlaceBall(r.numbers("pos", (2,)), r.numbers("vel", (2,), (0.0, 0.0)))
        if math.hypot(*msg.vel) > PlaceBall.MAX_SPEED_MPS:
            raise r.fail(f"vel: the ball's speed must be at most {PlaceBall.MAX_SPEED_MPS:g} m/s")
        return msg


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
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "disturb", Disturb.FIELDS + ("ver",), side="field")
        d = _DISTURB_DEFAULTS
        msg = Disturb(r.text("kind", DISTURBANCES), r.text("team", TEAMS), r.integer("id", lo=0, hi=MAX_ROBOT_ID),
                      side=r.text("side", ("left", "right"), d["side"]), duration=r.number("duration", d["duration"]),
                      ix=r.number("ix", d["ix"]), iy=r.number("iy", d["iy"]), force=r.number("force", d["force"]),
                      anchor=r.numbers("anchor", (2,), d["anchor"]), ratio=r.number("ratio", d["ratio"]))
        if msg.duration < 0 or not 0 <= msg.ratio < 1:
            raise r.fail("duration must be >= 0 and ratio in [0, 1)")
        return msg


_DISTURB_DEFAULTS = _defaults(Disturb)


# --- the referee ---------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class GameState:
    """Referee -> everyone (``{prefix}/referee``, about 40 a second), after the SSL game controller's.

    ``counter`` changes with each command; ``command_t`` is when it was given
    (UNIX s).  ``time_left``: seconds left of the stage.  ``placement``: where
    the ball is being placed (BALL_PLACEMENT_*), else None.
    ``blue_on_positive_half``: blue defends the goal at +x.
    """

    t: float
    stage: str
    command: str
    counter: int
    command_t: float
    score: tuple[int, int]  # (blue, yellow)
    time_left: float
    blue_on_positive_half: bool = False
    placement: tuple[float, float] | None = None
    next_command: str | None = None

    FIELDS = ("t", "stage", "command", "counter", "command_t", "score", "time_left",
              "blue_on_positive_half", "placement", "next_command")

    def encode(self) -> bytes:
        return pack({"t": self.t, "stage": self.stage, "command": self.command, "counter": self.counter,
                     "command_t": self.command_t, "score": {"blue": self.score[0], "yellow": self.score[1]},
                     "time_left": self.time_left, "blue_on_positive_half": self.blue_on_positive_half,
                     "placement": None if self.placement is None else list(self.placement),
                     "next_command": self.next_command})

    @staticmethod
    def decode(data: bytes) -> "GameState":
        """Every field this version knows is checked; fields it does not know are ignored."""
        r = _Reader(unpack(data, MAX_COMMAND_BYTES), "game state", None, side="client")
        score = r.table("score")
        if set(score) != {"blue", "yellow"} or not all(type(v) is int and v >= 0 for v in score.values()):
            raise r.fail("field 'score' must map blue and yellow to goals (integers >= 0)")
        msg = GameState(r.number("t"), r.text("stage", STAGES), r.text("command", REFEREE_COMMANDS),
                        r.integer("counter", lo=0), r.number("command_t"), (score["blue"], score["yellow"]),
                        r.number("time_left"), r.boolean("blue_on_positive_half", False),
                        r.numbers("placement", (2,), None, nil=True),
                        r.text("next_command", REFEREE_COMMANDS, None, nil=True))
        if msg.time_left < 0:
            raise r.fail(f"field 'time_left' must be >= 0, got {describe(msg.time_left)}")
        return msg


def encode_referee_command(command: str, placement: tuple[float, float] | None = None) -> bytes:
    """A query to the referee (``{prefix}/referee/cmd``): give ``command`` now."""
    msg: dict[str, Any] = {"command": command}
    if placement is not None:
        msg["placement"] = list(placement)
    return pack(msg)


def decode_referee_command(data: bytes | None) -> tuple[str, tuple[float, float] | None]:
    """``(command, placement)``; placement is required by BALL_PLACEMENT_* and refused by the others."""
    if not data:
        raise DecodeError("referee command: empty query (expected a map with 'command')")
    r = _Reader(unpack(data, MAX_COMMAND_BYTES), "referee command", ("command", "placement", "ver"), side="referee")
    command = r.text("command", REFEREE_COMMANDS)
    placement = r.numbers("placement", (2,), None, nil=True)
    if command.startswith("BALL_PLACEMENT") != (placement is not None):
        raise r.fail("'placement' [x, y] goes with BALL_PLACEMENT_* and only with them")
    return command, placement


def encode_referee_reply(ok: bool, reason: str, state: GameState) -> bytes:
    return pack({"ok": ok, "reason": reason, "counter": state.counter, "command": state.command})


def decode_referee_reply(data: bytes) -> tuple[bool, str, int, str]:
    """``(ok, reason, counter, command)``: the referee's answer and the command now in force."""
    r = _Reader(unpack(data, MAX_COMMAND_BYTES), "referee reply", None, side="client")
    return r.boolean("ok"), r.text("reason", default=""), r.integer("counter", lo=0), r.text("command", REFEREE_COMMANDS)


# --- run-time configuration ---------------------------------------------------------------

def encode_config_set(changes: Mapping[str, float | int | bool]) -> bytes:
    """A config query payload: ``{"set": {"section.key": value, ...}}``."""
    return pack({"set": dict(changes)})


def decode_config_set(data: bytes | None) -> dict[str, float | int | bool]:
    """The changes of a config query; an empty payload is a plain get."""
    if not data:
        return {}
    r = _Reader(unpack(data, MAX_COMMAND_BYTES), "config", ("set", "ver"))
    changes = r.table("set", booleans=True, default={})
    for key in changes:
        if "." not in key:
            raise r.fail(f"'set' must map 'section.key' names to values, got {describe(key)}")
    return changes  # type: ignore[no-any-return]


def encode_config_reply(ok: bool, config: Mapping[str, Any], reason: str = "") -> bytes:
    return pack({"ok": ok, "reason": reason, "config": dict(config)})


def decode_config_reply(data: bytes) -> tuple[bool, dict[str, Any], str]:
    """``(ok, config, reason)``; fields this version does not know are ignored."""
    r = _Reader(unpack(data, MAX_FRAME_BYTES), "config reply", None, side="client")
    return r.boolean("ok"), r.table("config", booleans=True), r.text("reason", default="")
