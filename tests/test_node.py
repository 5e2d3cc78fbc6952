"""The robot process's edge, in process: a RobotNode on a loopback Zenoh router, its body simulated.

What SAFETY.md promises of the edge itself: a tick that raises brakes and
faults the robot and the loop goes on; commands before the drive has
answered are answered at once; config changes are answered once applied;
a slow subscriber never holds up a tick; a wall-clock step changes no ttl;
nothing is dropped uncounted.  The node's loop runs on a thread, driven
through the client library; waits are on the library's answers.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from harness import TIMEOUT_S, free_port
from racbot.client import Field
from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, open_session
from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.server.node import RobotNode
from racbot.sim.field import SimDrive

CONFIG = default_config()


@pytest.fixture()
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(NetConfig(listen=(endpoint,), connect=(), mode="router"))
    yield endpoint
    session.close()


def _node(endpoint: str, drive=None, **kwargs) -> RobotNode:
    factory = (lambda s, k: drive) if drive is not None else (
        lambda s, k: SimDrive(CONFIG.robot, Pose(0.0, 0.0, 0.0), time.monotonic(), seed=3))
    return RobotNode(NetConfig(connect=(endpoint,)), "blue", 0, CONFIG, drive_factory=factory, **kwargs)


class Running:
    """A node's loop on a thread, ended and closed on exit."""

    def __init__(self, node: RobotNode) -> None:
        self.node = node
        self.thread = threading.Thread(target=node.run, daemon=True)

    def __enter__(self) -> RobotNode:
        self.thread.start()
        return self.node

    def __exit__(self, *_exc: object) -> None:
        self.node.stop.set()
        self.node.loop.wake.set()
        self.thread.join(TIMEOUT_S)
        self.node.close()


def _localized(robot) -> wire.State:
    end = time.monotonic() + TIMEOUT_S
    while time.monotonic() < end:
        state = robot.wait_state(timeout=TIMEOUT_S)
        if state.localized:
            return state
    raise AssertionError("never localized")


def test_a_tick_that_raises_brakes_faults_and_the_loop_keeps_serving(router):
    node = _node(router)
    real_tick = node.controller.tick
    fail = threading.Event()

    def tick(*args, **kwargs):
        if fail.is_set():
            fail.clear()
            raise ZeroDivisionError("injected")
        return real_tick(*args, **kwargs)

    node.controller.tick = tick  # type: ignore[method-assign]
    with Running(node), Field(connect=router) as field:
        robot = field.robot("blue", 0)
        _localized(robot)
        events: list[wire.Event] = []
        robot.on_event(events.append)
        assert robot.set_velocity(0.5, 0.0, ttl=2.0, renew=False).accepted
        fail.set()
        end = time.monotonic() + TIMEOUT_S
        while not any(e.kind == "fault" for e in events) and time.monotonic() < end:
            robot.wait_state()
        fault = next(e for e in events if e.kind == "fault")
        assert "internal error" in fault.reason and "ZeroDivisionError" in fault.reason
        state = robot.wait_state()
        assert state.mode == "fault" and "ZeroDivisionError" in (state.fault_reason or "")
        assert SimDrive.KEY in node.drive.field.braking  # the motor drivers hold the wheels
        assert robot.halt().accepted       # the loop still serves halts ...
        while robot.wait_state().mode != "halted" and time.monotonic() < end:
            pass
        assert robot.set_position(0.2, 0.0, wait=True, timeout=TIMEOUT_S).arrived  # ... and the robot works again


class SilentDrive:
    """A drive that never answers (a motor board not yet powered)."""

    last_data_s = None
    hold_s = None

    def read(self, now_s):
        return None

    def write(self, now_s, left, right, brake=False, kick=None, dribble=False):
        if not brake:  # braking (at shutdown) is allowed; driving is not
            raise AssertionError("no torque may be sent before the drive has answered")

    def vision(self, now_s):
        return []

    def close(self):
        pass


def test_commands_before_the_drive_answers_are_answered_at_once_and_never_pile_up(router):
    with Running(_node(router, SilentDrive())) as node, Field(connect=router) as field:
        robot = field.robot("blue", 0)
        for _ in range(5):
            outcome = robot.set_position(1.0, 0.0)
            assert not outcome.accepted and "drive has not answered" in outcome.reason
        assert robot.halt().accepted
        assert node._commands.try_recv() is None and not node._halts  # nothing waits
        assert node.commands_answered == node.commands_received == 6


def test_config_changes_are_answered_once_the_loop_has_applied_them(router):
    node = _node(router)
    try:
        with Field(connect=router) as field:
            robot = field.robot("blue", 0)
            answer: list = []
            asking = threading.Thread(target=lambda: answer.append(
                robot.set_config({"kinematic.k_x_ps": 4.5}, timeout=TIMEOUT_S)))
            asking.start()
            end = time.monotonic() + TIMEOUT_S
            while not node._config_queries and time.monotonic() < end:
                time.sleep(0.005)  # the query reaching the callback (bounded poll)
            assert node._config_queries, "config query never arrived"
            assert not answer, "answered before the loop applied it"
            node._tick(False)  # the loop applies it, then answers
            asking.join(TIMEOUT_S)
            assert answer and answer[0].accepted, answer
            assert node.controller.config.kinematic.k_x_ps == 4.5
    finally:
        node.close()


def test_a_slow_event_subscriber_never_holds_up_a_tick(router):
    node = _node(router)
    gate = threading.Event()
    published: list[bytes] = []

    def blocked_put(payload: bytes) -> None:  # a reliable, blocking publisher whose subscriber stalls
        gate.wait(TIMEOUT_S)
        published.append(payload)

    real_pub = node._event_pub
    node._event_pub = SimpleNamespace(put=blocked_put, undeclare=real_pub.undeclare)
    try:
        for i in range(5):  # delivered to the robot's own command channel as they are put
            node.session.put(node.keys.command("blue", 0, "setPosition"), wire.encode_set_position(9.0, 0.0, seq=i))
        ticking = threading.Thread(target=lambda: [node._tick(False) for _ in range(50)])
        ticking.start()
        ticking.join(TIMEOUT_S)
        assert not ticking.is_alive(), "a tick waited on the event publisher"
        assert node.commands_answered == 5 and not published
    finally:
        gate.set()
        node.close()
    assert len(published) == 5  # and every answer went out once the subscriber caught up


@pytest.mark.parametrize("step_s", [10.0, -10.0])
def test_a_wall_clock_step_changes_no_ttl_and_no_reference(router, step_s):
    offset = [0.0]
    node = _node(router, wall_clock=lambda: time.time() + offset[0])
    with Running(node), Field(connect=router) as field:
        robot = field.robot("blue", 0)
        _localized(robot)
        events: list[tuple[float, wire.Event]] = []
        robot.on_event(lambda e: events.append((time.monotonic(), e)))
        sent = time.monotonic()
        assert robot.set_velocity(0.3, 0.0, ttl=1.0, renew=False).accepted
        robot.wait_state()
        offset[0] = step_s  # the robot's UNIX clock steps
        end = time.monotonic() + TIMEOUT_S
        while not any(e.kind == "timeout" for _, e in events) and time.monotonic() < end:
            state = robot.wait_state()
            # A reference jumped 10 s ahead would be chased at the robot's limit (2 m/s).
            assert abs(state.vel[0]) < 0.8, "the reference jumped"
        timed_out = next(t for t, e in events if e.kind == "timeout")
        # The ttl ran on the monotonic clock: neither cut short nor stretched by the step.
        assert 0.9 <= timed_out - sent < 1.0 + 3.0
        # What the robot publishes is stamped with its (stepped) UNIX clock.
        assert abs(robot.wait_state().t - (time.time() + step_s)) < 2.0


def test_vision_frames_pushed_out_of_a_full_queue_are_counted(router):
    node = _node(router)
    try:
        frame = wire.VisionFrame(1, 0, time.time() - 0.04, time.time(), ())
        sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=frame.encode))
        for _ in range(40):
            node._on_vision(sample)
        assert node.vision_dropped == 40 - 32
        assert node.counters()["vision_dropped"] == 8
    finally:
        node.close()


def test_a_halts_answer_goes_out_ahead_of_waiting_motion_answers():
    from racbot.server.node import Outbox

    outbox = Outbox("test-outbox")
    gate, sent = threading.Event(), []
    try:
        outbox.send(lambda: gate.wait(TIMEOUT_S))  # the publisher is busy
        for i in range(100):  # a flood's answers pile up behind it
            outbox.send(sent.append, f"motion {i}", droppable=True)
        outbox.send(sent.append, "halt accepted")
        outbox.send(sent.append, "halted")
        gate.set()
    finally:
        outbox.close(TIMEOUT_S)
    assert sent[:2] == ["halt accepted", "halted"]  # in their own order, before every motion answer
    assert sent[2:] == [f"motion {i}" for i in range(100)]  # and nothing lost


def test_a_ticks_oldest_commands_beyond_its_inbox_are_dropped_counted_and_answered_once(router):
    from racbot.server import node as node_module

    node = _node(router)
    answers: list[wire.Event] = []
    try:
        with Field(connect=router) as field:
            field.robot("blue", 0).on_event(answers.append)
            end = time.monotonic() + TIMEOUT_S
            while not node._event_pub.matching_status.matching and time.monotonic() < end:
                time.sleep(0.01)  # the client's event subscription reaching the robot (bounded poll)
            node._tick(False)  # the drive answers; the robot can take commands
            n = node_module._INBOX + 40
            key = node.keys.command("blue", 0, "setPosition")
            for i in range(n):  # all waiting at once for one tick
                node.session.put(key, wire.encode_set_position(0.5, 0.0, seq=i))
            node._tick(False)
            assert node.commands_received == n and node.dropped_commands == 40
            assert node.commands_answered == node_module._INBOX  # the newest, answered one by one
            end = time.monotonic() + TIMEOUT_S
            while len(answers) < node_module._INBOX + 1 and time.monotonic() < end:
                time.sleep(0.01)  # the answers reaching the client (bounded poll)
    finally:
        node.close()
    full = [e for e in answers if e.kind == "rejected" and "queue is full" in e.reason]
    assert len(full) == 1 and "40 older commands dropped unread" in full[0].reason
    assert full[0].command == "setPosition" and full[0].seq is None
    answered = sorted(e.seq for e in answers if e.seq is not None)
    assert answered == list(range(40, n))  # the newest were taken, the oldest dropped
