"""Several robots in one process (``racbot robot --team blue --id 0-2``): to a client, exactly robots.

One process holds one Zenoh session and one real-time loop for all its
robots and decodes each vision frame once; each robot keeps its own keys,
state, events, liveliness token and config, as protocol.md says, and one
robot's failure stops no other.  Real processes on 127.0.0.1, judged in the
field's ground truth (a host whose one robot's ticks raise, in process, is
``test_team_host.py``: beside this module's network a starved test process
could not drive it).
"""

from __future__ import annotations


import pytest

from harness import TIMEOUT_S, Network, Process, Watch
from racbot.client import Field
from racbot.server.node import robot_ids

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


def test_a_team_process_drives_its_robots_with_one_torques_a_tick_and_a_lone_robot_on_its_own_key(net, watch):
    import threading

    from racbot.wire import codec as wire
    bundled: list[list[int]] = []
    lone = threading.Event()

    def on_bundle(sample) -> None:
        bundled.append([rid for rid, _ in wire.Torques.decode(sample.payload.to_bytes()).robots])

    def on_lone(sample) -> None:
        wire.Torque.decode(sample.payload.to_bytes())
        lone.set()
    subs = [watch.session.declare_subscriber("racbot/sim/blue/torques", on_bundle),
            watch.session.declare_subscriber("racbot/sim/yellow/0/torque", on_lone)]
    try:
        assert lone.wait(TIMEOUT_S), "yellow/0, alone in its process, sent no Torque on its own key"
        watch.wait(lambda: len(bundled) >= 10, what="blue's Torques bundles")
        assert all(ids == [0, 1, 2] for ids in bundled)  # blue's three robots in each message of its process
    finally:
        for sub in subs:
            sub.undeclare()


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
