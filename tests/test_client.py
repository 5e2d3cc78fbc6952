"""The client library and ``racbot send`` against a fake robot over real Zenoh on 127.0.0.1.

The fake field is a router-mode session hosting two fake robots (blue/0 and
yellow/1): liveliness tokens, accepted/rejected events echoing ``seq``
(setVelocity faster than 2 m/s is rejected), ``arrived`` 50 ms after a
setPosition (never for x = NEVER_X), ``timeout`` when a setVelocity is not
renewed in its ttl, states at 50 Hz and a config queryable.  Every wait is on
a condition with a timeout, never a sleep.
"""

from __future__ import annotations

import argparse
import json
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest
import zenoh

from racbot.wire import codec as wire
from racbot.client.api import Field, RobotRef
from racbot.wire.net import NetConfig, event_publisher, open_session, stream_publisher
from racbot.client.send import add_send_args
from racbot.wire.commands import Halt, SetPosition, SetVelocity

V_LIMIT_MPS = 2.0
NEVER_X = 99.0  # a setPosition the fake accepts but never reaches
ARRIVE_AFTER_S = 0.05
HALTED_AFTER_S = 0.02
TICK_S = 0.02
WAIT_S = 3.0  # upper bound of every wait below; a passing test never reaches it
DEFAULT_CONFIG = {"robot.mass_kg": 2.5, "kinematic.k_x_ps": 3.0}
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class FakeRobot:
    """Answers commands like the protocol says, records what reached which key."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys, team: str, rid: int) -> None:
        self.keys, self.team, self.id = keys, team, rid
        self.cond = threading.Condition()
        self.received: list[tuple[str, str, Any, float]] = []  # (key, command name, decoded command, monotonic t)
        self.sent: list[tuple[wire.Event, float]] = []
        self.config = dict(DEFAULT_CONFIG)
        self._due: dict[str, tuple[float, int | None]] = {}  # event kind -> (monotonic due time, seq)
        self._events = event_publisher(session, keys.event(team, rid))
        self._states = stream_publisher(session, keys.state(team, rid))
        self._declared: list[Any] = [session.liveliness().declare_token(keys.alive(team, rid))]
        for name in wire.COMMANDS:
            self._listen(session, keys.command(team, rid, name), name)
        self._listen(session, keys.team_halt(team), "halt")
        self._listen(session, keys.all_halt(), "halt")
        self._declared.append(session.declare_queryable(keys.config(team, rid), self._on_config))

    def _listen(self, session: zenoh.Session, key: str, name: str) -> None:
        self._declared.append(session.declare_subscriber(key, lambda sample: self._on_command(key, name, sample)))

    def reset(self) -> None:
        with self.cond:
            self.received.clear()
            self.sent.clear()
            self._due.clear()
            self.config = dict(DEFAULT_CONFIG)

    def close(self) -> None:
        for entity in self._declared + [self._events, self._states]:
            entity.undeclare()

    def wait_for(self, predicate: Callable[[], bool], timeout: float = WAIT_S) -> None:
        with self.cond:
            assert self.cond.wait_for(predicate, timeout), f"{self.team}/{self.id}: condition not met in {timeout} s"

    def commands(self, name: str) -> list[Any]:
        return [cmd for _key, n, cmd, _t in self.received if n == name]

    def seqs_on(self, key: str) -> list[int | None]:
        return [cmd.seq for k, _n, cmd, _t in self.received if k == key]

    def emit(self, kind: str, seq: int | None, reason: str, command: str | None = None) -> None:
        event = wire.Event(time.time(), kind, seq, reason, command)
        with self.cond:
            self.sent.append((event, time.monotonic()))
            self.cond.notify_all()
        self._events.put(event.encode())

    def _on_command(self, key: str, name: str, sample: zenoh.Sample) -> None:
        try:
            cmd = wire.decode_command(name, sample.payload.to_bytes())
        except wire.DecodeError as exc:
            self.emit("rejected", exc.seq, exc.reason, name)
            return
        now = time.monotonic()
        with self.cond:
            self.received.append((key, name, cmd, now))
            self.cond.notify_all()
        if isinstance(cmd, SetVelocity) and abs(cmd.v) > V_LIMIT_MPS:
            self.emit("rejected", cmd.seq, f"v {cmd.v} m/s exceeds the {V_LIMIT_MPS} m/s limit", name)
            return
        with self.cond:
            self._due.clear()  # a new command replaces whatever was pending
            if isinstance(cmd, SetPosition) and cmd.x != NEVER_X:
                self._due["arrived"] = (now + ARRIVE_AFTER_S, None)
            elif isinstance(cmd, SetVelocity):
                self._due["timeout"] = (now + (cmd.ttl_s or wire.DEFAULT_TTL_S), cmd.seq)
            elif isinstance(cmd, Halt):
                self._due["halted"] = (now + HALTED_AFTER_S, cmd.seq)
        self.emit("accepted", cmd.seq, "", name)

    def _on_config(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            changes = wire.decode_config_set(payload)
        except wire.DecodeError as exc:
            query.reply(query.key_expr, wire.encode_config_reply(False, self.config, exc.reason))
            return
        with self.cond:
            unknown = sorted(k for k in changes if k not in self.config)
            if unknown:
                reply = wire.encode_config_reply(False, self.config, f"unknown config key {unknown[0]!r}")
            elif any(v <= 0 for v in changes.values()):
                reply = wire.encode_config_reply(False, self.config, "values must be > 0")
            else:
                self.config.update(changes)
                reply = wire.encode_config_reply(True, self.config, "")
        query.reply(query.key_expr, reply)

    def tick(self, now: float) -> None:
        with self.cond:
            fired = [(kind, seq) for kind, (due, seq) in self._due.items() if now >= due]
            for kind, _seq in fired:
                del self._due[kind]
        for kind, seq in fired:
            self.emit(kind, seq, f"fake {kind}")
        self._states.put(wire.State(time.time(), self.team, self.id, "idle", (0.0, 0.0, 0.0), (0.0, 0.0),
                                    None).encode())


class FakeField:
    """A router-mode session hosting fake robots, ticking them at 50 Hz."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.keys = wire.Keys()
        self.session = open_session(NetConfig(connect=(), listen=(endpoint,), mode="router"))
        self.blue = FakeRobot(self.session, self.keys, "blue", 0)
        self.yellow = FakeRobot(self.session, self.keys, "yellow", 1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-field", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(TICK_S):
            now = time.monotonic()
            for robot in (self.blue, self.yellow):
                robot.tick(now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.blue.close()
        self.yellow.close()
        self.session.close()


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeField]:
    fake = FakeField(_free_endpoint())
    yield fake
    fake.close()


@pytest.fixture(autouse=True)
def _clean(fake: FakeField) -> None:
    fake.blue.reset()
    fake.yellow.reset()


@pytest.fixture
def field(fake: FakeField) -> Iterator[Field]:
    with Field(NetConfig(connect=(fake.endpoint,)), answer_timeout=1.0) as field:
        yield field


def _next_matching(q: queue.SimpleQueue, predicate: Callable[[Any], bool], timeout: float = WAIT_S) -> Any:
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            item = q.get(timeout=remaining)
        except queue.Empty:
            break
        if predicate(item):
            return item
    raise AssertionError("no matching item in time")


# --- discovery ---------------------------------------------------------------------

def test_robots_lists_the_fakes(field: Field) -> None:
    assert field.robots() == [RobotRef("blue", 0), RobotRef("yellow", 1)]
    assert field.team("blue").robots() == [RobotRef("blue", 0)]
    assert str(RobotRef("blue", 0)) == "blue/0" and RobotRef.parse("yellow/1") == ("yellow", 1)
    with pytest.raises(ValueError):
        RobotRef.parse("green/1")


def test_on_robots_reports_appearing_and_vanishing(fake: FakeField, field: Field) -> None:
    seen: queue.SimpleQueue = queue.SimpleQueue()
    field.on_robots(lambda ref, alive: seen.put((ref, alive)))
    present = {_next_matching(seen, lambda item: item[1]) for _ in range(2)}
    assert present == {(RobotRef("blue", 0), True), (RobotRef("yellow", 1), True)}  # history
    token = fake.session.liveliness().declare_token(fake.keys.alive("blue", 5))
    _next_matching(seen, lambda item: item == (RobotRef("blue", 5), True))
    token.undeclare()
    _next_matching(seen, lambda item: item == (RobotRef("blue", 5), False))


# --- commands ----------------------------------------------------------------------

def test_set_position_is_accepted_with_its_seq(fake: FakeField, field: Field) -> None:
    outcome = field.robot("blue", 0).set_position(1.0, 0.5, 0.3, v_max=1.2)
    assert outcome.accepted and outcome.arrived is None
    assert outcome.event is not None and outcome.event.seq == outcome.seq
    (cmd,) = fake.blue.commands("setPosition")
    assert cmd == SetPosition(1.0, 0.5, 0.3, v_max_mps=1.2, seq=outcome.seq)
    assert str(outcome).startswith(f"accepted seq={outcome.seq}")


def test_seqs_increase_per_command(field: Field) -> None:
    robot = field.robot("blue", 0)
    first, second = robot.halt(), robot.halt()
    assert second.seq == (first.seq + 1) % 2 ** 31


def test_set_position_wait_returns_arrived(field: Field) -> None:
    outcome = field.robot("blue", 0).set_position(0.2, 0.0, wait=True, timeout=WAIT_S)
    assert outcome.accepted and outcome.arrived is True
    assert outcome.event is not None and outcome.event.kind == "arrived"


def test_waiting_set_position_is_superseded_by_a_halt(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    result: queue.SimpleQueue = queue.SimpleQueue()
    waiter = threading.Thread(target=lambda: result.put(robot.set_position(NEVER_X, 0.0, wait=True, timeout=WAIT_S)))
    waiter.start()
    fake.blue.wait_for(lambda: bool(fake.blue.commands("setPosition")))
    halt = robot.halt()
    waiter.join(WAIT_S)
    outcome = result.get_nowait()
    assert halt.accepted
    assert outcome.accepted and outcome.arrived is False
    assert outcome.reason == f"superseded by halt seq={halt.seq}"


def test_rejected_set_velocity_carries_the_reason(field: Field) -> None:
    robot = field.robot("blue", 0)
    outcome = robot.set_velocity(3.0, 0.0)
    assert not outcome.accepted and outcome.reason == "v 3.0 m/s exceeds the 2.0 m/s limit"
    assert str(outcome) == f"rejected seq={outcome.seq}: v 3.0 m/s exceeds the 2.0 m/s limit"
    assert not robot.renewing


def test_a_robot_that_is_not_there_gives_no_answer(fake: FakeField) -> None:
    with Field(NetConfig(connect=(fake.endpoint,)), answer_timeout=0.2) as field:
        outcome = field.robot("blue", 7).set_position(0.0, 0.0, wait=True)
    assert not outcome.accepted and outcome.arrived is False and outcome.event is None
    assert outcome.reason.startswith("no answer from blue/7 within 0.2 s")


def test_renewal_repeats_set_velocity_until_cancelled(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    ttl = 0.15
    outcome = robot.set_velocity(0.5, 1.0, ttl=ttl)
    assert outcome.accepted and robot.renewing
    fake.blue.wait_for(lambda: len(fake.blue.commands("setVelocity")) >= 5)
    robot.cancel_velocity()
    assert not robot.renewing
    # The fake times the command out ttl after the last renewal; nothing may arrive after that.
    fake.blue.wait_for(lambda: any(e.kind == "timeout" for e, _t in fake.blue.sent), timeout=ttl + WAIT_S)
    with fake.blue.cond:
        t_timeout = next(t for e, t in fake.blue.sent if e.kind == "timeout")
        sends = [(cmd, t) for _k, n, cmd, t in fake.blue.received if n == "setVelocity"]
    assert all(t < t_timeout for _cmd, t in sends)
    assert all(cmd.v == 0.5 and cmd.angle == 1.0 and cmd.ttl_s == ttl for cmd, _t in sends)
    seqs = [cmd.seq for cmd, _t in sends]
    assert seqs[0] == outcome.seq and len(set(seqs)) == len(seqs)


def test_a_new_vector_streamed_to_a_renewing_robot_replaces_it_in_place(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    ttl = 0.3
    assert robot.set_velocity(0.5, 0.0, ttl=ttl).accepted
    threads = [t for t in threading.enumerate() if t.name == "racbot-renew-blue/0"]
    assert len(threads) == 1
    for k in range(1, 6):  # a strategy streaming at its frame rate: each call answered, no thread started
        outcome = robot.set_velocity(0.5 + 0.1 * k, 0.2 * k, ttl=ttl)
        assert outcome.accepted and robot.renewing
    assert [t for t in threading.enumerate() if t.name == "racbot-renew-blue/0"] == threads
    last = outcome.seq
    # The renewals after the last call carry its vector, with fresh seqs.
    fake.blue.wait_for(lambda: any(cmd.seq not in (None, last) and cmd.v == 1.0 and cmd.seq > last
                                   for _k, n, cmd, _t in fake.blue.received if n == "setVelocity"))
    robot.cancel_velocity()
    assert not robot.renewing


def test_a_streamed_halt_and_dribble_reach_the_robot_without_waiting_and_the_halt_ends_the_renewal(
        fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    assert robot.set_velocity(0.5, 0.0, ttl=0.3).accepted and robot.renewing
    dribble, halt = robot.send_dribble(True), robot.send_halt()
    assert not robot.renewing  # a halt ends the velocity renewal at once, as halt() does
    fake.blue.wait_for(lambda: halt in [cmd.seq for cmd in fake.blue.commands("halt")]
                       and dribble in [cmd.seq for cmd in fake.blue.commands("dribble")])
    assert [cmd.on for cmd in fake.blue.commands("dribble") if cmd.seq == dribble] == [True]


def test_renewal_stops_when_another_sender_takes_over(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    took_over = threading.Event()
    robot.on_event(lambda e: took_over.set() if e.kind == "accepted" and e.command == "setPosition" else None)
    assert robot.set_velocity(0.5, 0.0, ttl=0.3).accepted and robot.renewing
    with Field(NetConfig(connect=(fake.endpoint,))) as other:
        assert other.robot("blue", 0).set_position(0.0, 0.0).accepted
    assert took_over.wait(WAIT_S)
    assert not robot.renewing


def test_halts_reach_their_keys(fake: FakeField, field: Field) -> None:
    keys = fake.keys
    robot = field.robot("blue", 0)
    outcome = robot.halt()
    assert outcome.accepted
    assert fake.blue.seqs_on(keys.command("blue", 0, "halt")) == [outcome.seq]

    assert robot.set_velocity(0.5, 0.0).accepted and robot.renewing
    blue_seq = field.team("blue").halt()
    assert not robot.renewing  # a group halt stops this Field's renewals first
    yellow_seq = field.team("yellow").halt()
    all_seq = field.halt_all()
    # Each key has its own subscription: wait for each (their arrival order is not the send order).
    fake.blue.wait_for(lambda: fake.blue.seqs_on(keys.all_halt()) == [all_seq])
    fake.yellow.wait_for(lambda: fake.yellow.seqs_on(keys.all_halt()) == [all_seq])
    fake.blue.wait_for(lambda: fake.blue.seqs_on(keys.team_halt("blue")) == [blue_seq])
    fake.yellow.wait_for(lambda: fake.yellow.seqs_on(keys.team_halt("yellow")) == [yellow_seq])
    assert blue_seq not in [cmd.seq for cmd in fake.yellow.commands("halt")]


def test_state_and_event_callbacks(field: Field, caplog: pytest.LogCaptureFixture) -> None:
    robot = field.robot("blue", 0)
    states: queue.SimpleQueue = queue.SimpleQueue()
    events: queue.SimpleQueue = queue.SimpleQueue()

    def broken(_message: object) -> None:
        raise ValueError("a strategy bug")

    robot.on_state(broken)
    robot.on_state(states.put)
    robot.on_event(broken)
    robot.on_event(events.put)
    state = robot.wait_state()
    assert (state.team, state.id) == ("blue", 0) and robot.state is not None
    assert _next_matching(states, lambda s: True).team == "blue"
    outcome = robot.halt()
    event = _next_matching(events, lambda e: e.seq == outcome.seq)
    assert event.kind == "accepted" and event.command == "halt"
    _next_matching(events, lambda e: e.kind == "halted")
    assert "callback" in caplog.text and "a strategy bug" in caplog.text


def test_states_and_events_come_typed_and_still_compare_as_their_wire_strings(field: Field) -> None:
    # A strategy compares a mode or an event kind with an enum member (a typo is an AttributeError,
    # not a comparison that is silently never true) and reads a pose by name; the wire's strings
    # and tuples still compare equal, so code written against protocol.md keeps working.
    from racbot.client import EventKind, FieldPose, RobotMode

    robot = field.robot("blue", 0)
    events: queue.SimpleQueue = queue.SimpleQueue()
    robot.on_event(events.put)
    state = robot.wait_state()
    assert state.mode is RobotMode.IDLE and state.mode == "idle" and f"{state.mode}" == "idle"
    assert isinstance(state.pose, FieldPose) and (state.pose.x, state.pose.y, state.pose.h) == state.pose == (0.0, 0.0, 0.0)
    outcome = robot.halt()
    event = _next_matching(events, lambda e: e.seq == outcome.seq)
    assert event.kind is EventKind.ACCEPTED and event.kind == "accepted"
    assert [kind.value for kind in EventKind] == list(wire.EVENT_KINDS)
    assert [mode.value for mode in RobotMode] == list(wire.MODES)


def test_blocking_inside_the_robots_own_event_callback_is_refused(field: Field) -> None:
    robot = field.robot("blue", 0)
    errors: queue.SimpleQueue = queue.SimpleQueue()

    def on_event(event: wire.Event) -> None:
        if event.kind == "halted":
            try:
                robot.halt()
            except RuntimeError as exc:
                errors.put(exc)

    robot.on_event(on_event)
    assert robot.halt().accepted
    assert "callback" in str(errors.get(timeout=WAIT_S))


def test_wait_state_times_out_for_a_silent_robot(field: Field) -> None:
    with pytest.raises(TimeoutError, match="no state from blue/7"):
        field.robot("blue", 7).wait_state(timeout=0.1)


def test_config_get_and_set(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    assert robot.get_config() == DEFAULT_CONFIG
    outcome = robot.set_config({"kinematic.k_x_ps": 5.0})
    assert outcome.accepted and outcome.seq is None
    assert robot.get_config()["kinematic.k_x_ps"] == 5.0
    refused = robot.set_config({"kinematic.nope": 1.0})
    assert not refused.accepted and refused.reason == "unknown config key 'kinematic.nope'"
    with pytest.raises(TimeoutError):
        field.robot("blue", 7).get_config(timeout=0.2)


def _library_threads() -> list[threading.Thread]:
    # The library's own threads, by name.  (threading.active_count() also counts the
    # placeholders Python makes for Zenoh's worker threads when they run a callback,
    # and Zenoh starts more of those on a loaded machine.)
    return [t for t in threading.enumerate() if t.name.startswith("racbot-")]


def test_field_context_manager_closes_everything(fake: FakeField) -> None:
    before = set(_library_threads())
    with Field(NetConfig(connect=(fake.endpoint,))) as field:
        robot = field.robot("blue", 0)
        field.on_robots(lambda ref, alive: None)
        assert robot.set_velocity(0.5, 0.0, ttl=0.3).accepted and robot.renewing
        assert set(_library_threads()) > before
    assert field.closed and not robot.renewing
    assert set(_library_threads()) == before
    with pytest.raises(RuntimeError, match="closed"):
        robot.halt()


def test_an_unreachable_field_is_a_connection_error() -> None:
    with pytest.raises(ConnectionError, match="cannot join"):
        Field(connect=_free_endpoint())


# --- racbot send --------------------------------------------------------------------

def _send(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="racbot")
    add_send_args(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["send", *argv])
    return args.func(args)


@pytest.fixture
def net(fake: FakeField) -> list[str]:
    return ["--connect", fake.endpoint]


def test_send_list(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "list"]) == 0
    assert capsys.readouterr().out.splitlines() == ["blue/0", "yellow/1"]


def test_send_set_position_waits_for_arrival(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "blue/0", "set-position", "1", "0.5", "0.2", "--v-max", "1", "--wait"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert line.startswith("accepted seq=") and ", arrived: " in line


def test_send_rejection_exits_1(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "blue/0", "set-velocity", "3", "0"]) == 1
    assert capsys.readouterr().out.startswith("rejected seq=")


def test_send_set_velocity_renews_then_times_out(fake: FakeField, net: list[str],
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "blue/0", "set-velocity", "0.5", "0", "--for", "0.2", "--ttl", "0.1"]) == 0
    accepted, timeout = capsys.readouterr().out.splitlines()
    assert accepted.startswith("accepted seq=") and timeout == "timeout: fake timeout"
    assert len(fake.blue.commands("setVelocity")) >= 3


def test_send_halts(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send(["blue/0", "halt", *net]) == 0  # network options may also follow the action
    assert capsys.readouterr().out.startswith("accepted seq=")
    assert _send([*net, "halt", "--team", "blue"]) == 0
    assert capsys.readouterr().out.startswith("blue/0 accepted seq=")
    assert _send([*net, "halt", "--all"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[:2] for line in lines] == [["blue/0", "accepted"], ["yellow/1", "accepted"]]


def test_send_state_prints_json(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "blue/0", "state"]) == 0
    state = json.loads(capsys.readouterr().out)
    assert state["team"] == "blue" and state["id"] == 0 and state["pose"] == [0.0, 0.0, 0.0]


def test_send_config(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "blue/0", "config"]) == 0
    out = capsys.readouterr().out
    assert json.loads(out) == DEFAULT_CONFIG
    keyed = [line.strip() for line in out.splitlines() if ":" in line]
    assert len(keyed) == len(DEFAULT_CONFIG)  # one key a line, a person can read and grep it
    assert all(any(line.startswith(json.dumps(key) + ":") for line in keyed) for key in DEFAULT_CONFIG)
    assert _send([*net, "blue/0", "config", "kinematic.k_x_ps=4.5"]) == 0
    reply = json.loads(capsys.readouterr().out)
    assert reply["ok"] and reply["config"]["kinematic.k_x_ps"] == 4.5
    assert _send([*net, "blue/0", "config", "kinematic.k_x_ps=-1"]) == 1
    assert json.loads(capsys.readouterr().out) == {"ok": False, "reason": "values must be > 0"}
    assert _send([*net, "blue/0", "config", "k_x_ps=fast"]) == 2


def test_send_no_answer_exits_1(net: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _send([*net, "--answer-timeout", "0.2", "blue/7", "halt"]) == 1
    assert capsys.readouterr().out.startswith("not accepted seq=")


@pytest.mark.parametrize("argv", [["green/0", "halt"], ["blue/0"], ["halt"], ["blue/0", "set-position", "1"],
                                  ["blue/0", "set-position", "nan", "0"]])
def test_send_usage_errors_exit_2(net: list[str], argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _send([*net, *argv])
    assert exc.value.code == 2


# --- examples -----------------------------------------------------------------------

@pytest.mark.parametrize("name", ["00_drive_one_robot.py", "01_velocity_and_halt.py", "02_team_halt.py"])
def test_example_runs_and_exits_0(fake: FakeField, name: str) -> None:
    done = subprocess.run([sys.executable, str(EXAMPLES / name), "--connect", fake.endpoint, "--robot", "blue/0"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_removed_callback_is_called_no_more(fake: FakeField, field: Field) -> None:
    robot = field.robot("blue", 0)
    kept: queue.SimpleQueue = queue.SimpleQueue()
    removed: list = []
    registration = robot.on_state(removed.append)
    robot.on_state(kept.put)
    _next_matching(kept, lambda s: True)
    registration.remove()
    registration.remove()  # idempotent
    assert not registration.active
    count = len(removed)
    for _ in range(3):  # three more states reach the callback still registered, none the removed one
        _next_matching(kept, lambda s: True)
    assert len(removed) == count
    events: list = []
    registration = robot.on_event(events.append)
    registration.remove()
    kept_events: queue.SimpleQueue = queue.SimpleQueue()
    robot.on_event(kept_events.put)  # the same dispatch: once it has the halt's answer, the removed one would have too
    outcome = robot.halt()
    _next_matching(kept_events, lambda e: e.seq == outcome.seq)
    assert events == []
    seen: queue.SimpleQueue = queue.SimpleQueue()
    registration = field.on_robots(lambda ref, alive: seen.put(ref))
    _next_matching(seen, lambda ref: ref == RobotRef("blue", 0))
    registration.remove()


def test_the_world_and_a_callback_a_vision_frame_see_the_ball_and_every_robot(fake: FakeField, field: Field) -> None:
    frames: queue.SimpleQueue = queue.SimpleQueue()
    registration = field.on_vision(frames.put)
    assert field.world().ball is None  # nothing seen yet
    pub = fake.session.declare_publisher(fake.keys.vision(2))
    try:
        def send(n: int) -> None:
            pub.put(wire.VisionFrame(n, 2, time.time() - 0.01, time.time(), (),
                                     (wire.BallDetection(1.0, -0.5, 0.3), wire.BallDetection(0.25, 0.5, 0.9))).encode())
        deadline = time.monotonic() + WAIT_S
        while frames.empty() and time.monotonic() < deadline:  # until the subscription matches
            send(1)
            time.sleep(0.02)
        frame = _next_matching(frames, lambda f: True)
        assert frame.camera == 2 and len(frame.balls) == 2
        world = field.world()
        assert world.ball == (0.25, 0.5)  # the likeliest of the frame's balls
        deadline = time.monotonic() + WAIT_S
        while {RobotRef("blue", 0), RobotRef("yellow", 1)} - set(field.world().robots) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert {RobotRef("blue", 0), RobotRef("yellow", 1)} <= set(field.world().robots)
        registration.remove()
        while not frames.empty():
            frames.get()
        later: queue.SimpleQueue = queue.SimpleQueue()
        field.on_vision(later.put)  # the same dispatch: once it has frame 2, the removed one would have too
        send(2)
        _next_matching(later, lambda f: f.frame == 2)
        assert frames.empty()
    finally:
        pub.undeclare()
