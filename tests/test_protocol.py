"""protocol.md against client/wire.py and the controller, golden bytes, round trips, rejections."""

import math
import re
from pathlib import Path

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from racbot.wire import codec as wire
from racbot.wire.commands import Halt, SetPosition, SetVelocity
from racbot.server.controller import TRANSITIONS

DOC = (Path(__file__).resolve().parent.parent / "protocol.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    start = DOC.index(title)
    nxt = DOC.find("\n#", start + len(title))
    return DOC[start: nxt if nxt >= 0 else len(DOC)]


def _table_rows(text: str) -> list[list[str]]:
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not re.match(r"^\|[-| ]+\|$", line):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows[1:]  # without the header


def test_key_table_matches_the_code():
    doc_keys = [row[0].strip("`") for row in _table_rows(_section("## Keys"))]
    code_keys = [key for key, _, _ in wire.KEY_TABLE]
    assert doc_keys == code_keys
    # And the templates are what Keys builds.
    k = wire.Keys("racbot")
    built = {
        k.vision(0), k.command("blue", 3, "setPosition"), k.command("blue", 3, "setVelocity"),
        k.command("blue", 3, "halt"), k.team_halt("blue"), k.all_halt(), k.state("blue", 3),
        k.event("blue", 3), k.alive("blue", 3), k.config("blue", 3), k.sim_torque("blue", 3),
        k.sim_encoder("blue", 3), k.sim_torques("blue"), k.sim_encoders("blue"), k.sim_truth("blue", 3), k.sim_disturb(), k.sim_alive(),
        k.sim_ball_truth(), k.sim_ball_place(), k.command("blue", 3, "kick"), k.command("blue", 3, "dribble"),
        k.referee(), k.referee_command(),
    }
    templated = {t.format(prefix="racbot").replace("<team>", "blue").replace("<id>", "3").replace("<camera>", "0")
                 for t in code_keys}
    assert built == templated


@pytest.mark.parametrize("name", list(wire.COMMAND_FIELDS))
def test_command_field_tables_match_the_decoder(name):
    rows = _table_rows(_section(f"### {name}"))
    assert tuple(row[0].strip("`") for row in rows) == wire.COMMAND_FIELDS[name]


def test_state_and_event_fields_are_documented():
    state_doc = " ".join(row[0] for row in _table_rows(_section("### State")))
    for name in wire.State.FIELDS:
        assert f"`{name}`" in state_doc, name
    event_doc = [row[0].strip("`") for row in _table_rows(_section("### Event ("))]
    assert tuple(event_doc) == wire.Event.FIELDS
    for kind in wire.EVENT_KINDS:
        assert kind in _section("### Event (")
    vision_doc = [row[0].strip("`") for row in _table_rows(_section("### VisionFrame"))]
    assert tuple(vision_doc) == wire.VisionFrame.FIELDS


def test_state_machine_table_is_the_controllers():
    rows = _table_rows(_section("## Command state machine"))
    doc = {(mode, cmd): nxt for mode, cmd, nxt in rows}
    code = {(m.value, c): n.value for (m, c), n in TRANSITIONS.items()}
    assert doc == code


def test_limits_in_the_document_are_the_codes():
    limits = _section("## Limits and versions")
    assert f"**{wire.MAX_COMMAND_BYTES} bytes**" in limits
    assert f"**{wire.MAX_FRAME_BYTES} bytes**" in limits
    assert f"at most **{wire.MAX_DEPTH} levels** of maps and lists" in limits
    assert f"setVelocity `ttl` {wire.DEFAULT_TTL_S} s by default, at most {wire.MAX_TTL_S} s" in limits
    assert f"at most {wire.MAX_FAULT_REASON_BYTES} bytes" in _section("### State")
    assert f"At most {wire.MAX_COMMAND_BYTES} bytes" in _section("### Event (")


def test_sim_message_tables_match_the_codecs():
    rows = {row[0].split(" (")[0]: row[1] for row in _table_rows(_section("## The simulated field"))}
    documented = {name: tuple(re.findall(r"`([a-z_]+)`", text)) for name, text in rows.items()}
    assert documented == {"Torque": wire.Torque.FIELDS[:-1], "Encoder": wire.Encoder.FIELDS[:-1],
                          "Torques": ("robots", *wire.Torques.ENTRY_FIELDS),
                          "Encoders": ("t", "robots", *wire.Encoders.ENTRY_FIELDS),
                          "Truth": wire.Truth.FIELDS[:-1], "Disturb": wire.Disturb.FIELDS,
                          "BallTruth": wire.BallTruth.FIELDS[:-1], "PlaceBall": wire.PlaceBall.FIELDS}
    assert all(cls.FIELDS[-1] == "ver" for cls in (wire.Torque, wire.Encoder, wire.Truth, wire.BallTruth))


def test_vision_frame_fields_are_documented():
    section = _section("### VisionFrame")
    rows = {row[0].strip("`"): row for row in _table_rows(section)}
    assert tuple(rows) == wire.VisionFrame.FIELDS
    assert tuple(re.findall(r"`([a-z_]+)`", rows["robots"][2])) == wire.VisionFrame.DETECTION_FIELDS
    assert tuple(re.findall(r"`([a-z_]+)`", rows["balls"][2])) == wire.VisionFrame.BALL_FIELDS


def test_the_referee_section_is_the_codes():
    section = DOC[DOC.index("## The referee"):DOC.index("## Worked examples")]
    rows = {row[0].strip("`"): row for row in _table_rows(_section("### GameState"))[:len(wire.GameState.FIELDS)]}
    assert tuple(rows) == wire.GameState.FIELDS
    assert tuple(re.findall(r"[A-Z_]{4,}", rows["command"][2])) == wire.REFEREE_COMMANDS
    assert tuple(re.findall(r"[A-Z_]{4,}", rows["stage"][2])) == wire.STAGES
    assert f"At most {wire.MAX_COMMAND_BYTES} bytes" in section
    # The rule table: every rule the robot reports, and the numbers it obeys.
    rule_table = section[section.index("**Robots obey it themselves**"):section.index("### Referee commands")]
    rules = [row[1] for row in _table_rows(rule_table)]
    assert sorted(rules) == sorted(wire.GAME_RULES)
    assert f"**{wire.STOP_SPEED_MPS} m/s**" in section and f"**{wire.REFEREE_SILENT_S} s**" in section
    for rule in wire.GAME_RULES:
        assert rule in _section("### State")
    # The query and its reply, as the codec builds them.
    assert msgpack.unpackb(wire.encode_referee_command("BALL_PLACEMENT_BLUE", (1.0, 2.0))) == \
        {"command": "BALL_PLACEMENT_BLUE", "placement": [1.0, 2.0]}
    state = wire.GameState(1.0, "NORMAL_FIRST_HALF", "STOP", 3, 0.5, (0, 0), 10.0)
    assert set(msgpack.unpackb(wire.encode_referee_reply(True, "", state))) == {"ok", "reason", "counter", "command"}
    assert '`{"ok": bool, "reason": string,\n"counter": integer, "command": string}`' in section


def _hex_blocks() -> list[bytes]:
    section = _section("## Worked examples")
    return [bytes.fromhex(block) for block in re.findall(r"```\n([0-9a-f ]+)\n```", section)]


def test_worked_examples_decode_to_what_they_say():
    pos, vel, halt, event = _hex_blocks()
    assert wire.decode_command("setPosition", pos) == SetPosition(1.0, -0.5, 1.5, seq=7)
    assert wire.decode_command("setVelocity", vel) == SetVelocity(0.3, 1.3, seq=8, ttl_s=0.5)
    assert wire.decode_command("halt", halt) == Halt(seq=9)
    ev = wire.Event.decode(event)
    assert (ev.kind, ev.seq, ev.reason, ev.command) == ("rejected", 7, "setPosition: missing field 'y'", "setPosition")
    # And the encoder produces exactly those bytes (golden vectors).
    assert wire.encode_set_position(1.0, -0.5, 1.5, seq=7) == pos
    assert wire.encode_set_velocity(0.3, 1.3, seq=8, ttl=0.5) == vel
    assert wire.encode_halt(seq=9) == halt


finite = st.floats(-10, 10, allow_nan=False)


@given(finite, finite, st.one_of(st.none(), st.floats(-3.1, 3.1)), st.one_of(st.none(), st.integers(0, 2**31)))
def test_set_position_round_trips(x, y, h, seq):
    assert wire.decode_command("setPosition", wire.encode_set_position(x, y, h, seq)) == SetPosition(x, y, h, seq=seq)


@given(finite, finite, st.floats(0.01, 5.0))
def test_set_velocity_round_trips(v, angle, ttl):
    assert wire.decode_command("setVelocity", wire.encode_set_velocity(v, angle, 3, ttl)) == \
        SetVelocity(v, angle, seq=3, ttl_s=ttl)


def test_set_velocity_ttl_defaults():
    assert wire.decode_command("setVelocity", wire.encode_set_velocity(0.3, 0.0)).ttl_s == wire.DEFAULT_TTL_S


@given(st.lists(st.tuples(st.sampled_from(wire.TEAMS), st.integers(0, 15), finite, finite, finite), max_size=32))
def test_vision_frames_round_trip(robots):
    frame = wire.VisionFrame(12, 1, 1797000000.5, 1797000000.54,
                             tuple(wire.Detection(t, i, x, y, h, 0.9) for t, i, x, y, h in robots))
    assert wire.VisionFrame.decode(frame.encode()) == frame


def test_state_event_torque_encoder_truth_disturb_round_trip():
    state = wire.State(1.0, "blue", 2, "position", (1.0, 2.0, 0.5), (0.1, 0.2), (0.0, 0.0, 1.0),
                       gating={"applied": 3}, loop={"lateness_p99": 0.001})
    assert wire.State.decode(state.encode()) == state
    fault = wire.State(1.0, "blue", 2, "fault", (1.0, 2.0, 0.5), (0.0, 0.0), None,
                       fault_reason="encoder jump of 2.130 m in one tick")
    assert wire.State.decode(fault.encode()) == fault
    event = wire.Event(2.0, "arrived", 5, "within tolerance", None)
    assert wire.Event.decode(event.encode()) == event
    assert wire.Torque.decode(wire.Torque(1.0, 0.1, -0.2).encode()) == wire.Torque(1.0, 0.1, -0.2)
    assert wire.Torque.decode(wire.Torque(1.0, 0.0, 0.0, brake=True).encode()).brake is True
    assert wire.Encoder.decode(wire.Encoder(1.0, 12, -40).encode()) == wire.Encoder(1.0, 12, -40)
    truth = wire.Truth(1.0, "yellow", 1, (0.5, 0.5, 3.0), (0.0, 1.0))
    assert wire.Truth.decode(truth.encode()) == truth
    d = wire.Disturb("drag", "blue", 1, force=1.5, anchor=(-3.0, 2.0), duration=4.0)
    assert wire.Disturb.decode(d.encode()) == d


def test_a_teams_torques_and_encoders_bundles_round_trip_entry_by_entry():
    torques = wire.Torques(((0, wire.Torque(1.0, 0.1, -0.2, hold=0.02)),
                            (3, wire.Torque(1.0, 0.0, 0.0, brake=True, kick=(7, 4.5), dribble=True))))
    assert wire.Torques.decode(torques.encode()) == torques
    encoders = wire.Encoders(2.5, ((0, wire.Encoder(2.5, 12, -40)), (5, wire.Encoder(2.5, 1, 2, kicked=7, torque_t=2.49))))
    assert wire.Encoders.decode(encoders.encode()) == encoders
    eleven = wire.Torques(tuple((i, wire.Torque(1797000000.123, -2.5, 2.5, hold=0.02, kick=(2**40, 6.5), dribble=True))
                                for i in range(16)))
    assert wire.Torques.decode(eleven.encode()) == eleven  # a whole team fits the bundle's limit


@pytest.mark.parametrize("robots, fragment", [
    ([], "list of 1-16 maps"),
    ([{"t": 1.0, "tau": [0.0, 0.0]}], "with an 'id'"),
    ([{"id": 16, "t": 1.0, "tau": [0.0, 0.0]}], "'id' in 0-15"),
    ([{"id": 1, "t": 1.0, "tau": [0.0, 0.0]}, {"id": 1, "t": 1.0, "tau": [0.0, 0.0]}], "robot id 1 appears twice"),
    ([{"id": 2, "t": 1.0, "tau": [0.0, math.nan]}], "torques: robot 2: field 'tau'"),
    ([{"id": 2, "t": 1.0, "tau": [0.0, 0.0], "kick": [1, 9.0]}], "torques: robot 2: kick must be"),
    ([{"id": 2, "t": 1.0, "tau": [0.0, 0.0], "speed": 1}], "torques: robot 2: unknown field 'speed'"),
])
def test_a_bad_entry_rejects_the_whole_torques_with_the_robot_named(robots, fragment):
    with pytest.raises(wire.DecodeError, match=re.escape(fragment)):
        wire.Torques.decode(wire.pack({"robots": robots}))


# (payload, a fragment of the reason that protocol.md's rejection table shows, the seq the rejection carries)
BAD = [
    (b"\xc1\x00", "not valid MessagePack", None),
    (msgpack.packb([1, 2]), "must be a MessagePack map", None),
    (msgpack.packb({"x": 1.0, "seq": 4}), "missing field 'y'", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "z": 0.0, "seq": 4}), "unknown field 'z'", 4),
    (msgpack.packb({"x": "one", "y": 1.0, "seq": 4}), "must be a number", 4),
    (msgpack.packb({"x": math.nan, "y": 1.0, "seq": 4}), "must be finite", 4),
    (msgpack.packb({"x": math.inf, "y": 1.0, "seq": 4}), "must be finite", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "ver": 2, "seq": 4}), "unsupported protocol version 2", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "seq": 4, "pad": "a" * 2000}), "exceeds the 1024-byte limit", None),
    (msgpack.packb({"x": 1.0, "y": 1.0, "ver": 1.0, "seq": 4}), "field 'ver' must be an integer, got ", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "ver": True, "seq": 4}), "field 'ver' must be an integer, got ", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "ver": "1", "seq": 4}), "field 'ver' must be an integer, got ", 4),
    (msgpack.packb({"x": 1.0, "y": 1.0, "seq": 2**64 - 1}), "must be a signed 64-bit integer", None),
    (b"\x83\xa1x\x01\xa1x\x02\xa3seq\x04", "duplicate field 'x'", None),
    (b"\x81\xa3seq" + b"\x91" * 1000 + b"\xc0", "payload nests deeper than 8 levels", None),
    (b"\x82\xa3seq\x04\xa1y" + b"\x91" * 1000 + b"\xc0", "payload nests deeper than 8 levels", 4),
    (b"\x82\xa3seq\x04\x01\x02", "field names must be strings", None),
    (msgpack.packb({"x": 1.0, "y": 1.0, "seq": 4, "z": b"abcd"}, use_bin_type=True), "got bin of 4 bytes", 4),
]


@pytest.mark.parametrize("payload, fragment, seq", BAD)
def test_bad_commands_raise_a_readable_reason_with_the_seq(payload, fragment, seq):
    with pytest.raises(wire.DecodeError) as info:
        wire.decode_command("setPosition", payload)
    assert fragment in info.value.reason
    assert info.value.seq == seq


def test_every_documented_rejection_reason_matches_the_code():
    table = _section("## Rejections")
    for _, fragment, _ in BAD:
        assert fragment in table, fragment


# Each wire-level row of protocol.md's rejection table: the command and payload that produce its example.
WIRE_ROWS = {
    "larger than the size limit (not decoded)": ("setPosition", msgpack.packb({"pad": "a" * 1992})),
    "not MessagePack": ("setPosition", b"\xc1"),
    "not a map": ("setPosition", msgpack.packb([1, 2])),
    "missing field": ("setPosition", msgpack.packb({"x": 1.0})),
    "unknown field": ("setPosition", msgpack.packb({"x": 1.0, "y": 1.0, "z": 0.0})),
    "wrong type": ("setVelocity", msgpack.packb({"v": "fast", "angle": 0.0})),
    "NaN or infinite": ("setPosition", msgpack.packb({"x": math.nan, "y": 1.0})),
    "unsupported version": ("setPosition", msgpack.packb({"x": 1.0, "y": 1.0, "ver": 2})),
    "version not an integer": ("setPosition", msgpack.packb({"x": 1.0, "y": 1.0, "ver": 1.0})),
    "seq outside 64 bits": ("halt", msgpack.packb({"seq": 2**64 - 1})),
    "nested too deep": ("halt", b"\x81\xa3seq" + b"\x91" * 1000 + b"\xc0"),
    "duplicate field": ("setPosition", b"\x82\xa1x\x01\xa1x\x02"),
    "field name not a string": ("halt", b"\x81\x01\x02"),
    "bin or ext value": ("halt", msgpack.packb({"seq": b"abcd"}, use_bin_type=True)),
    "unknown command": ("jump", msgpack.packb({})),
    "kick too fast": ("kick", msgpack.packb({"speed": 8.0})),
    "ttl out of range": ("setVelocity", msgpack.packb({"v": 0.3, "angle": 0.0, "ttl": 9.0})),
    "v_max not positive": ("setPosition", msgpack.packb({"x": 1.0, "y": 1.0, "v_max": -1.0})),
}
# The rows the controller answers (the payload decoded; the command cannot be honoured now).
CONTROLLER_ROWS = {"target outside the field", "too fast", "no pose yet", "wrong mode",
                   "kick or dribble while stopped"}


def test_every_wire_level_rejection_row_is_exactly_what_the_decoder_says():
    rows = {row[0]: row[1].strip("`") for row in _table_rows(_section("## Rejections"))}
    assert set(rows) == set(WIRE_ROWS) | CONTROLLER_ROWS
    for cause, (name, payload) in WIRE_ROWS.items():
        with pytest.raises(wire.DecodeError) as info:
            wire.decode_command(name, payload)
        assert info.value.reason == rows[cause], cause


@given(st.binary(max_size=64))
def test_random_bytes_never_crash_the_decoder(data):
    for name in wire.COMMANDS:
        try:
            wire.decode_command(name, data)
        except wire.DecodeError:
            pass
