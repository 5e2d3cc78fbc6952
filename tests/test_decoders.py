"""Every decoder of client/wire.py under hostile input, and every message round-tripped.

The contract (protocol.md, "Limits and versions"): whatever the bytes, a
decoder returns its typed message, holding only finite numbers and 64-bit
integers, or raises ``DecodeError`` with a short reason; never any other
exception (no KeyError, no TypeError, no RecursionError, no MemoryError).
Hostile input here: arbitrary bytes, arbitrary MessagePack structures, valid
messages with one field replaced or removed, nesting thousands deep (built
as raw bytes: ``msgpack.packb`` cannot), headers claiming gigabytes, sizes at
and over the limits, duplicate keys (raw bytes again: a Python dict cannot
hold them), unknown keys and wrong versions.  Hypothesis runs derandomized
and without its example database, so a run is the same every time.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import sys
from functools import partial
from typing import Any, Callable

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from racbot.wire import codec as wire
from racbot.wire.commands import Dribble, Halt, Kick, SetPosition, SetVelocity

# protocol.md's bounds, written out so that a test fails if the code drifts from the document.
MAX_DEPTH = 8
MAX_REASON_CHARS = 300
INT64_MIN, INT64_MAX = -2**63, 2**63 - 1
TOO_DEEP = "payload nests deeper than 8 levels of maps and lists"

FUZZ = settings(deadline=None, max_examples=200, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ROUND_TRIP = settings(deadline=None, max_examples=100, derandomize=True, database=None,
                      suppress_health_check=[HealthCheck.too_slow])

# name -> (decoder, what it returns, its size limit)
DECODERS: dict[str, tuple[Callable[[bytes], Any], type | tuple[type, ...], int]] = {
    "setPosition": (partial(wire.decode_command, "setPosition"), SetPosition, 1024),
    "setVelocity": (partial(wire.decode_command, "setVelocity"), SetVelocity, 1024),
    "halt": (partial(wire.decode_command, "halt"), Halt, 1024),
    "kick": (partial(wire.decode_command, "kick"), Kick, 1024),
    "dribble": (partial(wire.decode_command, "dribble"), Dribble, 1024),
    "unknown command": (partial(wire.decode_command, "jump"), (), 1024),  # never succeeds
    "VisionFrame": (wire.VisionFrame.decode, wire.VisionFrame, 16384),
    "State": (wire.State.decode, wire.State, 16384),
    "Event": (wire.Event.decode, wire.Event, 1024),
    "Torque": (wire.Torque.decode, wire.Torque, 1024),
    "Encoder": (wire.Encoder.decode, wire.Encoder, 1024),
    "Truth": (wire.Truth.decode, wire.Truth, 1024),
    "Disturb": (wire.Disturb.decode, wire.Disturb, 1024),
    "BallTruth": (wire.BallTruth.decode, wire.BallTruth, 1024),
    "PlaceBall": (wire.PlaceBall.decode, wire.PlaceBall, 1024),
    "config set": (wire.decode_config_set, dict, 1024),
    "config reply": (wire.decode_config_reply, tuple, 16384),
    "GameState": (wire.GameState.decode, wire.GameState, 1024),
    "referee command": (wire.decode_referee_command, tuple, 1024),
    "referee reply": (wire.decode_referee_reply, tuple, 1024),
}
NAMES = list(DECODERS)
# Robot-published messages ignore fields they do not know (protocol.md's version rule).
LENIENT = {"State", "Event", "config reply", "GameState", "referee reply"}


def packed(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


STATE = wire.State(1797000000.02, "blue", 3, "position", (1.0, -2.0, 0.5), (0.4, 0.1), (2.0, 1.0, 0.0),
                   localized=True, cov=tuple(float(k) for k in range(9)), ref=(1.0, 2.0, 0.1, 0.5, 0.0),
                   error=(0.01, -0.02, 0.003), vel_desired=(0.5, 0.1), torque=(0.02, -0.01),
                   theta_v=(2.0, 0.3, 0.0), theta_w=(0.01, 0.002, 0.0), arrived=False, vision_age=0.02,
                   gating={"applied": 10, "outliers": 1}, loop={"rate_hz": 500.0, "ticks": 1000})
GAME = wire.GameState(1797000000.5, "NORMAL_FIRST_HALF", "STOP", 4, 1797000000.1, (2, 1), 95.5,
                      blue_on_positive_half=True, placement=None, next_command="PREPARE_KICKOFF_YELLOW")
VALID: dict[str, bytes] = {
    "setPosition": wire.encode_set_position(1.0, -0.5, 1.5, seq=7, v_max=1.0),
    "setVelocity": wire.encode_set_velocity(0.3, 1.3, seq=8, ttl=0.5),
    "halt": wire.encode_halt(seq=9),
    "kick": wire.encode_kick(4.5, seq=11, ttl=2.0),
    "dribble": wire.encode_dribble(True, seq=12),
    "unknown command": wire.encode_halt(seq=10),
    "VisionFrame": wire.VisionFrame(12, 1, 1797000000.5, 1797000000.54,
                                    (wire.Detection("blue", 0, 1.0, 2.0, 0.5, 0.9),
                                     wire.Detection("yellow", 15, -1.0, 0.0, -3.0)),
                                    (wire.BallDetection(0.3, -0.2, 0.8),)).encode(),
    "State": STATE.encode(),
    "Event": wire.Event(1797000000.25, "rejected", 7, "setPosition: missing field 'y'", "setPosition").encode(),
    "Torque": packed({"t": 1.0, "tau": [0.1, -0.2], "brake": True, "kick": [3, 4.5], "dribble": True}),
    "Encoder": wire.Encoder(1.0, 12, -40, kicked=3).encode(),
    "Truth": wire.Truth(1.0, "yellow", 1, (0.5, 0.5, 3.0), (0.0, 1.0)).encode(),
    "Disturb": wire.Disturb("drag", "blue", 1, force=1.5, anchor=(-3.0, 2.0), duration=4.0).encode(),
    "BallTruth": wire.BallTruth(1.0, (0.2, -0.1), (3.0, 0.5)).encode(),
    "PlaceBall": wire.PlaceBall((0.0, 0.0), (1.0, -2.0)).encode(),
    "config set": wire.encode_config_set({"kinematic.k_x_ps": 4.0, "adaptive.enabled": True, "limits.n": 3}),
    "config reply": wire.encode_config_reply(True, {"kinematic.k_x_ps": 4.0, "adaptive.enabled": False}, "applied"),
    "GameState": GAME.encode(),
    "referee command": wire.encode_referee_command("BALL_PLACEMENT_YELLOW", (1.5, -2.0)),
    "referee reply": wire.encode_referee_reply(True, "HALT given (counter 4)", GAME),
}
BASE: dict[str, dict[str, Any]] = {name: msgpack.unpackb(data) for name, data in VALID.items()}
FIELD_NAMES = sorted({key for obj in BASE.values() for key in obj} | set(wire.VisionFrame.DETECTION_FIELDS)
                     | {"ver", "seq"})


def _leaves(value: Any) -> list[Any]:
    """Every scalar inside a decoded message (dataclasses, tuples, dicts), without recursion."""
    out, stack = [], [value]
    while stack:
        item = stack.pop()
        if dataclasses.is_dataclass(item):
            stack.extend(getattr(item, f.name) for f in dataclasses.fields(item))
        elif isinstance(item, (tuple, list)):
            stack.extend(item)
        elif isinstance(item, dict):
            assert all(type(k) is str for k in item)
            stack.extend(item.values())
        else:
            out.append(item)
    return out


def outcome(name: str, data: bytes) -> Any:
    """The decoder's message, or its DecodeError; anything else fails the test."""
    decode, kind, _ = DECODERS[name]
    try:
        value = decode(data)
    except wire.DecodeError as exc:
        assert isinstance(exc.reason, str) and str(exc) == exc.reason
        assert 0 < len(exc.reason) <= MAX_REASON_CHARS, exc.reason[:400]
        assert exc.seq is None or (type(exc.seq) is int and INT64_MIN <= exc.seq <= INT64_MAX)
        return exc
    assert isinstance(value, kind), (name, value)
    for leaf in _leaves(value):
        # Plain scalars, or the string enums a state's mode and an event's kind are decoded to.
        assert leaf is None or type(leaf) in (str, bool, int, float, wire.RobotMode, wire.EventKind), (name, leaf)
        if type(leaf) is float:
            assert math.isfinite(leaf), (name, value)
        if type(leaf) is int:
            assert INT64_MIN <= leaf <= INT64_MAX, (name, value)
    return value


def reason(name: str, data: bytes) -> str:
    result = outcome(name, data)
    assert isinstance(result, wire.DecodeError), (name, result)
    return result.reason


class Raw(bytes):
    """MessagePack bytes to embed as they are, in ``raw_map``."""


def raw_map(*pairs: tuple[Any, Any]) -> bytes:
    """A MessagePack map of exactly these pairs, in order, duplicates and all (a dict cannot hold those)."""
    def one(item: Any) -> bytes:
        return bytes(item) if isinstance(item, Raw) else packed(item)
    head = bytes([0x80 | len(pairs)]) if len(pairs) < 16 else b"\xde" + len(pairs).to_bytes(2, "big")
    return head + b"".join(one(k) + one(v) for k, v in pairs)


# --- hostile input, everywhere ----------------------------------------------------------

ints = st.integers(INT64_MIN, 2**64 - 1) | st.sampled_from([0, 1, -1, 15, 16, INT64_MAX, INT64_MAX + 1, 2**64 - 1])
floats = st.floats() | st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324, 0.5, 1.0])
texts = st.text(max_size=40) | st.sampled_from(FIELD_NAMES + list(wire.TEAMS + wire.MODES + wire.EVENT_KINDS
                                                                  + wire.COMMANDS + wire.DISTURBANCES))
leaves = (st.none() | st.booleans() | ints | floats | texts | st.binary(max_size=16)
          | st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=8)))
keys = st.sampled_from(FIELD_NAMES) | st.text(max_size=12)


def _containers(inner: st.SearchStrategy) -> st.SearchStrategy:
    return st.lists(inner, max_size=6) | st.dictionaries(keys | ints, inner, max_size=6)


values = st.recursive(leaves, _containers, max_leaves=24)


@FUZZ
@given(st.binary(max_size=1100))
def test_arbitrary_bytes_decode_or_raise_decode_error(data):
    for name in NAMES:
        outcome(name, data)


@FUZZ
@given(st.dictionaries(keys, values, max_size=8) | values)
def test_arbitrary_structures_decode_or_raise_decode_error(obj):
    data = packed(obj)
    for name in NAMES:
        outcome(name, data)


@FUZZ
@given(st.sampled_from(NAMES), st.data())
def test_every_known_field_present_each_holding_anything(name, data):
    # Random maps rarely carry all of a message's required fields; these always do, so each field's check runs.
    obj = data.draw(st.fixed_dictionaries({key: values for key in BASE[name]}), label="message")
    outcome(name, packed(obj))


def _paths(obj: Any) -> list[tuple[Any, ...]]:
    """Every key path in a decoded map, nested maps and lists included."""
    out, stack = [], [((), obj)]
    while stack:
        path, item = stack.pop()
        children = item.items() if isinstance(item, dict) else enumerate(item) if isinstance(item, list) else ()
        for key, child in children:
            out.append(path + (key,))
            stack.append((path + (key,), child))
    return sorted(out, key=repr)


DELETE = object()


def _replaced(obj: Any, path: tuple[Any, ...], value: Any) -> Any:
    """A deep copy of ``obj`` with ``path`` set to ``value`` (or deleted, for the DELETE marker)."""
    copy = msgpack.unpackb(packed(obj))
    parent = copy
    for key in path[:-1]:
        parent = parent[key]
    if value is DELETE:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return copy


PATHS = {name: _paths(obj) for name, obj in BASE.items()}


@FUZZ
@given(st.sampled_from(NAMES), st.data())
def test_valid_messages_with_one_field_broken(name, data):
    path = data.draw(st.sampled_from(PATHS[name]), label="path")
    value = data.draw(values | st.just(DELETE), label="value")
    outcome(name, packed(_replaced(BASE[name], path, value)))


NASTY = [None, True, False, 0, -1, 16, INT64_MAX + 1, 2**64 - 1, INT64_MIN, math.nan, math.inf, -math.inf, -0.0,
         1e308, "", "red", "x" * 900, "é😀" * 200, b"\x00" * 8, msgpack.ExtType(1, b"ab"), [], [0.0] * 9,
         ["a"] * 3, [math.nan] * 3, [[[[[[[0]]]]]]], {}, {"a": 1}, {"a": math.nan}, {"k" * 900: 1}]


@pytest.mark.parametrize("name", NAMES)
def test_every_field_of_every_message_against_every_nasty_value(name):
    """Each field and nested field of a valid message replaced by each value above, or removed."""
    for path in PATHS[name]:
        for value in NASTY + [DELETE]:
            outcome(name, packed(_replaced(BASE[name], path, value)))


@pytest.mark.parametrize("name", NAMES)
def test_valid_examples_decode(name):
    assert not isinstance(outcome(name, VALID[name]), wire.DecodeError) or name == "unknown command"


# --- deep nesting, built as raw bytes ------------------------------------------------------

def nested(depth: int, kind: str) -> bytes:
    """``depth`` containers, one inside the other, around a nil: packb cannot build these."""
    level = b"\x91" if kind == "list" else b"\x81\xa1k"
    return level * depth + b"\xc0"


def map_with(field: str, raw_value: bytes) -> bytes:
    return raw_map((field, Raw(raw_value)))


@pytest.mark.parametrize("depth", [MAX_DEPTH, 64, 1000, 1100, 5000])
@pytest.mark.parametrize("kind", ["list", "map"])
@pytest.mark.parametrize("name", NAMES)
def test_deep_nesting_is_rejected_without_recursion(name, kind, depth):
    field = "seq" if name in ("setPosition", "setVelocity", "halt") else next(iter(BASE[name]))
    data = map_with(field, nested(depth, kind))
    limit = DECODERS[name][2]
    expected = f"payload of {len(data)} bytes exceeds the {limit}-byte limit" if len(data) > limit else TOO_DEEP
    assert reason(name, data) == expected


def test_the_1006_byte_halt_that_killed_every_robot():
    data = map_with("seq", nested(1000, "list"))
    assert len(data) == 1006
    # With 40 frames to spare on the stack, anything that recursed into the value would overflow it.
    saved = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack(0)) + 40)
    try:
        result = outcome("halt", data)
    finally:
        sys.setrecursionlimit(saved)
    assert isinstance(result, wire.DecodeError) and result.reason == TOO_DEEP


def test_eight_levels_pass_nine_do_not():
    # The state's own map is level 1; an unknown field holding 7 lists reaches level 8.
    fields = list(BASE["State"].items())
    eight = raw_map(*fields, ("extra", Raw(nested(7, "list"))))
    nine = raw_map(*fields, ("extra", Raw(nested(8, "list"))))
    assert outcome("State", eight) == wire.State.decode(VALID["State"])
    assert reason("State", nine) == TOO_DEEP
    assert wire.unpack(map_with("k", nested(MAX_DEPTH - 1, "map")), 1024)
    with pytest.raises(wire.DecodeError, match="deeper than 8 levels"):
        wire.unpack(map_with("k", nested(MAX_DEPTH, "map")), 1024)


# --- sizes at and over the limits, and headers that lie ----------------------------------------

def sized(total: int) -> bytes:
    """A map {"pad": "aaa…"} of exactly ``total`` bytes."""
    for n in range(total, -1, -1):
        data = packed({"pad": "a" * n})
        if len(data) == total:
            return data
        if len(data) < total:
            break
    raise AssertionError(total)


@pytest.mark.parametrize("name", NAMES)
def test_sizes_at_and_over_the_limit(name):
    limit = DECODERS[name][2]
    at = reason(name, sized(limit))
    assert "exceeds" not in at
    assert reason(name, sized(limit + 1)) == f"payload of {limit + 1} bytes exceeds the {limit}-byte limit"
    # The largest arrays and strings that fit, in a field of the message.
    field = next(iter(BASE[name]))
    for big in ([0] * (limit - 16), [0.5] * (limit // 9 - 2), "é" * (limit // 2 - 16), [[]] * (limit - 16)):
        data = packed({field: big})
        assert len(data) <= limit
        outcome(name, data)


LYING_HEADERS = [
    b"\xdd\x7f\xff\xff\xff",          # array32 of 2**31 - 1 items
    b"\xdc\xff\xff",                  # array16 of 65535 items
    b"\xdf\x7f\xff\xff\xff",          # map32
    b"\xdb\x7f\xff\xff\xff",          # str32 of 2 GiB
    b"\xc6\x7f\xff\xff\xff",          # bin32
    b"\xc9\x7f\xff\xff\xff\x01",      # ext32
]


@pytest.mark.parametrize("header", LYING_HEADERS)
@pytest.mark.parametrize("name", NAMES)
def test_headers_claiming_more_than_the_payload_holds(name, header):
    assert reason(name, header).startswith("payload is not valid MessagePack")
    assert reason(name, map_with("x", header)).startswith("payload is not valid MessagePack")


# --- duplicate keys, non-string keys, bin and ext ---------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_duplicate_keys_are_rejected_at_any_depth(name):
    assert reason(name, raw_map(("x", 1), ("x", 2))) == "duplicate field 'x'"
    base = BASE[name]
    first = next(iter(base))
    # The message's own first field twice, the second copy valid: the duplicate alone is the fault.
    assert reason(name, raw_map(*base.items(), (first, base[first]))) == f"duplicate field '{first}'"
    nested_dup = map_with(first, raw_map(("a", 1), ("a", 1)))
    assert reason(name, nested_dup) == "duplicate field 'a'"
    deep_dup = map_with(first, b"\x91\x91" + raw_map(("b", [1]), ("b", [1])))
    assert reason(name, deep_dup) == "duplicate field 'b'"


def test_a_duplicate_inside_a_detection_or_a_config_map():
    frame = BASE["VisionFrame"]
    det = raw_map(*frame["robots"][0].items(), ("id", 3))
    data = raw_map(*[(k, v) for k, v in frame.items() if k != "robots"], ("robots", Raw(b"\x91" + det)))
    assert reason("VisionFrame", data) == "duplicate field 'id'"
    assert reason("config set", map_with("set", raw_map(("a.b", 1.0), ("a.b", 2.0)))) == "duplicate field 'a.b'"


@pytest.mark.parametrize("name", NAMES)
def test_keys_must_be_strings(name):
    assert reason(name, b"\x81\x01\x02") == "field names must be strings, got 1"
    assert reason(name, b"\x81\x91\x01\x02") == "field names must be strings, got list of 1 item"
    assert reason(name, b"\x81\xc4\x01x\x02") == "field names must be strings, got bin of 1 byte"
    assert reason(name, map_with("x", b"\x81\xc0\x01")) == "field names must be strings, got None"


@pytest.mark.parametrize("value, shown", [(b"abcd", "bin of 4 bytes"), (msgpack.ExtType(5, b"ab"), "ExtType"),
                                          (msgpack.Timestamp(1, 0), "Timestamp")])
@pytest.mark.parametrize("name", NAMES)
def test_bin_and_ext_values_are_rejected(name, value, shown):
    expected = f"payload may hold only maps, lists, strings, numbers, booleans and nil, got {shown}"
    assert reason(name, packed({"seq": value})) == expected
    assert reason(name, packed({"x": [[{"y": value}]]})) == expected


# --- unknown keys and versions -------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_unknown_fields(name):
    data = packed({**BASE[name], "zz_new": [1, {"a": "b"}]})
    if name == "unknown command":
        assert reason(name, data).startswith("unknown command 'jump'")
    elif name in LENIENT:
        assert outcome(name, data) == outcome(name, VALID[name])
    else:
        assert "unknown field 'zz_new'" in reason(name, data)


@pytest.mark.parametrize("ver, problem", [
    (2, "unsupported protocol version 2"), (0, "unsupported protocol version 0"),
    (-1, "unsupported protocol version -1"), (INT64_MAX + 1, "unsupported protocol version 9223372036854775808"),
    (1.0, "field 'ver' must be an integer, got 1.0"), (True, "field 'ver' must be an integer, got True"),
    ("1", "field 'ver' must be an integer, got '1'"), (None, "field 'ver' must be an integer, got None"),
    ([1], "field 'ver' must be an integer, got list of 1 item"),
])
@pytest.mark.parametrize("name", [n for n in NAMES if n != "unknown command"])
def test_wrong_versions_are_rejected_by_every_decoder(name, ver, problem):
    assert problem in reason(name, packed({**BASE[name], "ver": ver}))


@pytest.mark.parametrize("name", [n for n in NAMES if n != "unknown command"])
def test_version_one_is_accepted_by_every_decoder(name):
    assert outcome(name, packed({**BASE[name], "ver": 1})) == outcome(name, VALID[name])


# --- golden reasons ------------------------------------------------------------------------------------

GOLDEN = [
    ("halt", packed({"seq": 2**64 - 1}), "halt: field 'seq' must be a signed 64-bit integer, got 18446744073709551615"),
    ("halt", packed({"seq": True}), "halt: field 'seq' must be an integer, got True"),
    ("setPosition", packed({"x": 1.0, "y": 1.0, "ver": 1.0, "seq": 4}),
     "setPosition: field 'ver' must be an integer, got 1.0"),
    ("setPosition", packed({"x": 1.0, "y": 2.0, "k" * 900: 0}),
     "setPosition: unknown field 'kkkkkkkkkkkkkkkkkkkkkk… (900 chars) (allowed: x, y, h, seq, v_max, ver)"),
    ("setVelocity", packed({"v": "x" * 900, "angle": 0.0}), "setVelocity: field 'v' must be a number, got str"),
    ("State", packed({"t": "x"}), "state: field 't' must be a number, got str"),
    ("State", packed({**BASE["State"], "team": "red"}), "state: field 'team' must be one of blue, yellow, got 'red'"),
    ("State", packed({**BASE["State"], "pose": "abc"}), "state: field 'pose' must be a list of 3 numbers, got 'abc'"),
    ("State", packed({**BASE["State"], "pose": [0.0, math.nan, 0.0]}), "state: field 'pose' must be finite, got nan"),
    ("State", packed({k: v for k, v in BASE["State"].items() if k != "localized"}), "state: missing field 'localized'"),
    ("State", packed({**BASE["State"], "localized": 1}), "state: field 'localized' must be true or false, got 1"),
    ("State", packed({**BASE["State"], "cov": [0.0] * 4}), "state: field 'cov' must be a list of 0 or 9 numbers, "
     "got list of 4 items"),
    ("State", packed({**BASE["State"], "id": 16}), "state: field 'id' must be an integer 0-15, got 16"),
    ("State", packed({**BASE["State"], "mode": "dancing"}),
     "state: field 'mode' must be one of idle, position, velocity, halting, halted, fault, got 'dancing'"),
    ("State", packed({**BASE["State"], "loop": {"ticks": "many"}}),
     "state: field 'loop': 'ticks' must be a finite number, got 'many'"),
    ("State", packed({**BASE["State"], "fault_reason": 3}), "state: field 'fault_reason' must be a string, got 3"),
    ("Event", packed({**BASE["Event"], "kind": "exploded"}),
     "event: field 'kind' must be one of accepted, rejected, arrived, halted, timeout, fault, kicked, got 'exploded'"),
    ("Event", packed({**BASE["Event"], "seq": "7"}), "event: field 'seq' must be an integer, got '7'"),
    ("Event", packed({**BASE["Event"], "command": "jump"}),
     "event: field 'command' must be one of setPosition, setVelocity, halt, kick, dribble, got 'jump'"),
    ("Truth", packed({}), "truth: missing field 't'"),
    ("Truth", packed({**BASE["Truth"], "pose": 5}), "truth: field 'pose' must be a list of 3 numbers, got 5"),
    ("Torque", packed({**BASE["Torque"], "tau": [math.inf, 0.0]}), "torque: field 'tau' must be finite, got inf"),
    ("Torque", packed({**BASE["Torque"], "brake": "yes"}), "torque: field 'brake' must be true or false, got 'yes'"),
    ("Encoder", packed({**BASE["Encoder"], "counts": [1.0, 2]}),
     "encoder: field 'counts' must be a list of 2 signed 64-bit integers, got list of 2 items"),
    ("Disturb", packed({**BASE["Disturb"], "anchor": [True, 1.0]}),
     "disturb: field 'anchor' must be a number, got bool"),
    ("VisionFrame", packed({**BASE["VisionFrame"], "robots": [{**BASE["VisionFrame"]["robots"][0], "conf": 2.0}]}),
     "vision frame robots[0]: field 'conf' must be in [0, 1], got 2.0"),
    ("VisionFrame", packed({**BASE["VisionFrame"], "balls": [{"x": 1.0}]}),
     "vision frame balls[0]: missing field 'y'"),
    ("VisionFrame", packed({**BASE["VisionFrame"], "balls": [3]}), "vision frame: balls[0] must be a map, got 3"),
    ("PlaceBall", packed({"pos": [0.0, 0.0], "vel": [11.0, 0.0]}),
     "place ball: vel: the ball's speed must be at most 10 m/s"),
    ("BallTruth", packed({"t": 1.0, "pos": [0.0], "vel": [0.0, 0.0]}),
     "ball truth: field 'pos' must be a list of 2 numbers, got list of 1 item"),
    ("VisionFrame", packed({**BASE["VisionFrame"], "robots": [7]}), "vision frame: robots[0] must be a map, got 7"),
    ("config set", packed({"set": {"a.b": math.inf}}), "config: field 'set': 'a.b' must be a finite number or a "
     "boolean, got inf"),
    ("config reply", packed({"ok": 1, "config": {}}), "config reply: field 'ok' must be true or false, got 1"),
    ("config reply", packed({"ok": True, "config": {"a.b": "x"}}),
     "config reply: field 'config': 'a.b' must be a finite number or a boolean, got 'x'"),
]


@pytest.mark.parametrize("name, data, expected", GOLDEN, ids=[f"{g[0]}-{i}" for i, g in enumerate(GOLDEN)])
def test_golden_reasons(name, data, expected):
    assert reason(name, data) == expected


def test_describe_is_short_and_never_recurses():
    deep: list[Any] = []
    for _ in range(10_000):
        deep = [deep]
    for value in (deep, "x" * 10_000, "\x00" * 500, 10**5000, b"x" * 10_000, {str(k): k for k in range(5000)},
                  msgpack.ExtType(1, b"x" * 1000), math.nan, -0.0):
        assert len(wire.describe(value)) <= 48, wire.describe(value)


@FUZZ
@given(values)
def test_describe_of_anything_is_short(value):
    assert len(wire.describe(value)) <= 48


# --- round trips ---------------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
seqs = st.none() | st.integers(INT64_MIN, INT64_MAX)
int64s = st.integers(INT64_MIN, INT64_MAX)
teams, robot_ids = st.sampled_from(wire.TEAMS), st.integers(0, wire.MAX_ROBOT_ID)


def triples(elements: st.SearchStrategy = finite) -> st.SearchStrategy:
    return st.tuples(elements, elements, elements)


@ROUND_TRIP
@given(finite, finite, st.none() | finite, seqs, st.none() | st.floats(0, 1e300, exclude_min=True))
def test_set_position_round_trips(x, y, h, seq, v_max):
    data = wire.encode_set_position(x, y, h, seq, v_max)
    assert wire.decode_command("setPosition", data) == SetPosition(x, y, h, v_max_mps=v_max, seq=seq)


@ROUND_TRIP
@given(finite, finite, seqs, st.none() | st.floats(0, wire.MAX_TTL_S, exclude_min=True))
def test_set_velocity_and_halt_round_trip(v, angle, seq, ttl):
    data = wire.encode_set_velocity(v, angle, seq, ttl)
    expected = SetVelocity(v, angle, seq=seq, ttl_s=wire.DEFAULT_TTL_S if ttl is None else ttl)
    assert wire.decode_command("setVelocity", data) == expected
    assert wire.decode_command("halt", wire.encode_halt(seq)) == Halt(seq=seq)


detections = st.builds(wire.Detection, teams, robot_ids, finite, finite, finite, st.floats(0, 1))


@ROUND_TRIP
@given(st.builds(wire.VisionFrame, int64s, int64s, finite, finite, st.lists(detections, max_size=32).map(tuple)))
def test_vision_frames_round_trip(frame):
    assert wire.VisionFrame.decode(frame.encode()) == frame


names = st.text(min_size=1, max_size=16)
states = st.builds(
    wire.State, finite, teams, robot_ids, st.sampled_from(wire.MODES), triples(), st.tuples(finite, finite),
    st.none() | triples(), localized=st.booleans(), cov=st.just(()) | st.tuples(*[finite] * 9),
    ref=st.tuples(*[finite] * 5), error=triples(), vel_desired=st.tuples(finite, finite),
    torque=st.tuples(finite, finite), theta_v=triples(), theta_w=triples(), arrived=st.booleans(),
    vision_age=st.none() | finite, gating=st.dictionaries(names, int64s, max_size=6),
    loop=st.dictionaries(names, finite | int64s, max_size=16), fault_reason=st.none() | st.text(max_size=60))


@ROUND_TRIP
@given(states)
def test_states_round_trip(state):
    assert wire.State.decode(state.encode()) == state


events = st.builds(wire.Event, finite, st.sampled_from(wire.EVENT_KINDS), seqs, st.text(max_size=200),
                   st.none() | st.sampled_from(wire.COMMANDS))


@ROUND_TRIP
@given(events)
def test_events_round_trip(event):
    assert wire.Event.decode(event.encode()) == event


@ROUND_TRIP
@given(st.builds(wire.Torque, finite, finite, finite, st.booleans()),
       st.builds(wire.Encoder, finite, int64s, int64s),
       st.builds(wire.Truth, finite, teams, robot_ids, triples(), st.tuples(finite, finite)),
       st.builds(wire.Disturb, st.sampled_from(wire.DISTURBANCES), teams, robot_ids,
                 side=st.sampled_from(("left", "right")), duration=st.floats(0, 1e9), ix=finite, iy=finite,
                 force=finite, anchor=st.tuples(finite, finite), ratio=st.floats(0, 1, exclude_max=True)))
def test_sim_messages_round_trip(torque, encoder, truth, disturb):
    assert wire.Torque.decode(torque.encode()) == torque
    assert wire.BallTruth.decode(wire.BallTruth(truth.t, truth.pose[:2], truth.vel).encode()) == \
        wire.BallTruth(truth.t, truth.pose[:2], truth.vel)
    assert wire.Encoder.decode(encoder.encode()) == encoder
    assert wire.Truth.decode(truth.encode()) == truth
    assert wire.Disturb.decode(disturb.encode()) == disturb


config_values = st.dictionaries(st.text(max_size=8).map(lambda s: f"section.{s}"), finite | int64s | st.booleans(),
                                max_size=12)


@ROUND_TRIP
@given(config_values, st.booleans(), st.text(max_size=100))
def test_config_messages_round_trip(changes, ok, text):
    assert wire.decode_config_set(wire.encode_config_set(changes)) == changes
    assert wire.decode_config_reply(wire.encode_config_reply(ok, changes, text)) == (ok, changes, text)


def test_an_empty_config_query_is_a_plain_get():
    assert wire.decode_config_set(b"") == {} and wire.decode_config_set(None) == {}


def test_brake_is_omitted_when_false():
    assert msgpack.unpackb(wire.Torque(1.0, 0.5, 0.5).encode()) == {"t": 1.0, "tau": [0.5, 0.5]}
    assert msgpack.unpackb(wire.Torque(1.0, 0.0, 0.0, brake=True).encode())["brake"] is True
    assert wire.Torque.decode(packed({"t": 1.0, "tau": [0.0, 0.0]})).brake is False


def test_a_torques_hold_round_trips_and_must_be_positive():
    assert wire.Torque.decode(wire.Torque(1.0, 0.1, 0.1, hold=0.02).encode()).hold == 0.02
    assert wire.Torque.decode(packed({"t": 1.0, "tau": [0.0, 0.0]})).hold is None  # absent: until replaced
    for bad in (0.0, -0.1, math.inf, "soon"):
        with pytest.raises(wire.DecodeError, match="hold"):
            wire.Torque.decode(packed({"t": 1.0, "tau": [0.0, 0.0], "hold": bad}))


# --- events and states stay under their limits -----------------------------------------------------------

@FUZZ
@given(st.text(max_size=3000)
       | st.text(st.characters(min_codepoint=0x80, exclude_categories=("Cs",)), min_size=300, max_size=1500),
       st.sampled_from(wire.EVENT_KINDS), seqs, st.none() | st.sampled_from(wire.COMMANDS))
def test_events_never_exceed_1024_bytes(text, kind, seq, command):
    data = wire.Event(-1e308, kind, seq, text, command).encode()
    assert len(data) <= 1024
    decoded = wire.Event.decode(data)
    if decoded.reason != text:  # cut: a prefix of the reason, then the ellipsis
        assert decoded.reason.endswith("…") and text.startswith(decoded.reason[:-1])
        assert len(data) > 1024 - 8  # and cut no more than it had to be


def test_an_event_that_cannot_fit_is_refused_not_sent():
    with pytest.raises(ValueError, match="even with an empty reason"):
        wire.Event(1.0, "x" * 2000, None, "why").encode()


def test_event_reasons_with_lone_surrogates_still_encode():
    assert wire.Event.decode(wire.Event(1.0, "fault", None, "a\ud800b" * 600).encode()).reason.startswith("a?b")


def test_fault_reason_is_bounded_on_encode():
    state = dataclasses.replace(STATE, mode="fault", fault_reason="encoder jump " + "é" * 10_000)
    data = state.encode()
    decoded = wire.State.decode(data)
    assert decoded.fault_reason.startswith("encoder jump é") and decoded.fault_reason.endswith("…")
    assert len(decoded.fault_reason.encode()) <= 256
    assert wire.State.decode(dataclasses.replace(STATE, fault_reason=None).encode()).fault_reason is None
