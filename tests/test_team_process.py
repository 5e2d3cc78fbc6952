"""Several robots in one process (``racbot robot --team blue --id 0-2``): to a client, exactly robots.

One process holds one Zenoh session and one real-time loop for all its
robots and decodes each vision frame once; each robot keeps its own keys,
state, events, liveliness token and config, as protocol.md says, and one
robot's failure stops no other.  Real processes on 127.0.0.1, judged in the
field's ground truth; and in process, a host whose one robot's ticks raise.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from harness import TIMEOUT_S, Network, Process, Watch, free_port
from racbot.client import Field
from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.server.node import RobotHost, RobotNode, robot_ids
from racbot.sim.field import SimDrive
from racbot.wire.net import NetConfig, open_session

BLUE = [("blue", 0), ("blue", 1), ("blue", 2)]
TARGETS = {0: (-1.0, 1.0), 1: (0.0, -1.2), 2: (1.2, 1.0)}


@pytest.fixture(scope="module")
def net():
    network = Network([*BLUE, ("yellow", 0)], per_team=True)
    try:
        yield network
    finally:
        network.close()


@pytest.fixture(scope="module")
def watch(net):
    w = Watch(net.endpoint)
    try:
        w.wait(lambda: all((w.states.get(f"{t}/{i}") or {}).get("localized") for t, i in [*BLUE, ("yellow", 0)]),
               what="every robot localized")
        yield w
    finally:
        w.close()


def test_one_process_a_team_and_every_robot_its_own_keys_state_and_token(net, watch):
    assert len(set(net.robots.values())) == 2  # blue's three robots share a process
    for team, rid in [*BLUE, ("yellow", 0)]:
        state = watch.states[f"{team}/{rid}"]
        assert (state["team"], state["id"]) == (team, rid)
        assert watch.alive[f"{team}/{rid}"]


def test_each_robot_of_one_process_obeys_its_own_set_position(net, watch):
    with Field(connect=net.endpoint) as field:
        for rid, (x, y) in TARGETS.items():
            assert field.robot("blue", rid).set_position(x, y, 0.0).accepted
        for rid, (x, y) in TARGETS.items():
            watch.wait(lambda: watch.at_rest_at(f"blue/{rid}", x, y), 60.0, f"blue/{rid} at rest at ({x}, {y})")


def test_a_config_change_reaches_only_the_robot_it_was_sent_to(net):
    with Field(connect=net.endpoint) as field:
        before = field.robot("blue", 2).get_config()["limits.v_max_mps"]
        assert field.robot("blue", 1).set_config({"limits.v_max_mps": before - 0.5}).accepted
        assert field.robot("blue", 1).get_config()["limits.v_max_mps"] == pytest.approx(before - 0.5)
        assert field.robot("blue", 2).get_config()["limits.v_max_mps"] == before


def test_a_second_process_for_a_robot_of_a_team_process_refuses_to_start(net):
    proc = Process(["robot", "--team", "blue", "--id", "2", "--connect", net.endpoint])
    try:
        assert proc.proc.wait(TIMEOUT_S) == 3
    finally:
        proc.stop()
    assert any("blue/2 is already running" in line for line in proc.lines), proc.lines


def test_ending_a_team_process_ends_all_its_robots_and_only_them(watch):
    network = Network([("blue", 5), ("blue", 6)], per_team=True)
    try:
        w = Watch(network.endpoint)
        try:
            w.wait(lambda: w.alive.get("blue/5") and w.alive.get("blue/6"), what="blue/5 and blue/6 alive")
            proc = network.robots[("blue", 5)]
            assert proc.stop() == 0  # SIGTERM: both brake and leave cleanly
            w.wait(lambda: not w.alive["blue/5"] and not w.alive["blue/6"], what="both tokens gone")
            assert sum("stopped" in line for line in proc.lines) == 2, proc.lines
        finally:
            w.close()
    finally:
        network.close()


@pytest.mark.parametrize("spec, ids", [("3", [3]), ("0-2", [0, 1, 2]), ("0,2,4-5", [0, 2, 4, 5])])
def test_ids_take_one_a_range_or_a_list(spec, ids):
    assert robot_ids("blue", spec) == ids


@pytest.mark.parametrize("spec", ["", "0,,1", "x", "2-1", "16", "1,1"])
def test_bad_ids_are_refused_with_a_reason(spec):
    with pytest.raises(ValueError):
        robot_ids("blue", spec)


def test_one_robots_failing_ticks_stop_no_other_robot_of_its_process():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(NetConfig(listen=(endpoint,), connect=(), mode="router"))
    config = default_config()
    host = RobotHost(NetConfig(connect=(endpoint,)), config.control_rate_hz, name="test")
    runner = threading.Thread(target=host.run, daemon=True)
    try:
        nodes = [RobotNode(NetConfig(connect=(endpoint,)), "blue", rid, config, host=host,
                         drive_factory=lambda s, k: SimDrive(config.robot, Pose(0.0, 0.0, 0.0), time.monotonic(), seed=1))
                 for rid in (0, 1)]

        def broken(*args, **kwargs):
            raise ZeroDivisionError("injected")
        runner.start()
        with Field(connect=endpoint) as field:
            end = time.monotonic() + TIMEOUT_S
            for rid in (0, 1):
                while not field.robot("blue", rid).wait_state().localized:
                    assert time.monotonic() < end, f"blue/{rid} never localized"
            nodes[0].controller.tick = broken  # type: ignore[method-assign]  # every tick of blue/0 raises from now
            outcome = field.robot("blue", 1).set_position(0.4, 0.2, 0.0, wait=True, timeout=2 * TIMEOUT_S)
            assert outcome.arrived, outcome
            pose = nodes[1].drive.field.truth(SimDrive.KEY)[0]
            assert math.hypot(pose.x - 0.4, pose.y - 0.2) < 0.02, pose
            state = field.robot("blue", 0).wait_state()
            assert state.mode == "fault" and "ZeroDivisionError" in (state.fault_reason or "")
            assert SimDrive.KEY in nodes[0].drive.field.braking  # its wheels held
    finally:
        host.stop.set()
        host.loop.wake.set()
        runner.join(TIMEOUT_S)
        host.close()
        router.close()
    assert not runner.is_alive()
