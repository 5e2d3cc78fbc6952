"""Real processes on 127.0.0.1: `racbot field` and three `racbot robot`, driven two ways.

- through the client library (``racbot.client.Field``), and
- through raw Zenoh + msgpack written from protocol.md alone (no import of
  ``racbot.wire.codec``): keys and payloads spelled out as the document does.

Positions are checked in the field's ground truth (``sim/<team>/<id>/truth``).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest

from harness import Network, Process, Watch
from racbot.client import Field
from racbot.server.loop import CONTROL_NICENESS
from racbot.wire.net import free_port

ROBOTS = [("blue", 0), ("blue", 1), ("yellow", 0)]


@pytest.fixture(scope="module")
def net():
    network = Network(ROBOTS)
    try:
        yield network
    finally:
        network.close()


@pytest.fixture(scope="module")
def watch(net):
    w = Watch(net.endpoint)
    names = [f"{t}/{i}" for t, i in ROBOTS]
    w.wait(lambda: all(w.states.get(n, {}).get("localized") for n in names) and len(w.truth) == len(names),
           what="every robot localized and every truth seen")
    yield w
    w.close()


def _still(watch: Watch, robot: str) -> None:
    """Halt one robot (raw) and wait until it reports halted."""
    seq = 9000 + int(time.time() * 1000) % 1000
    start = len(watch.events)
    watch.put(f"racbot/robot/{robot}/cmd/halt", msgpack.packb({"seq": seq}))
    watch.event(robot, "accepted", seq, since=start)
    watch.wait(lambda: watch.states[robot]["mode"] == "halted", what=f"{robot} halted")


def _niceness_of_every_thread(pid: int) -> set[int]:
    """The niceness of each thread of ``pid`` (field 19 of /proc/PID/task/TID/stat)."""
    nices = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                nices.add(int(f.read().rsplit(")", 1)[1].split()[16]))
        except (FileNotFoundError, ProcessLookupError):  # a thread that ended meanwhile
            pass
    return nices


def test_field_and_robots_run_ahead_of_ordinary_work_network_threads_included(net):
    """A loaded machine's browser or build waits for the control loop, not the loop for them."""
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    allowed = os.geteuid() == 0
    for proc in [net.field, *net.robots.values()]:
        threads = _niceness_of_every_thread(proc.proc.pid)
        started = next(line for line in proc.lines if "prefix" in line)
        if allowed:
            assert threads == {CONTROL_NICENESS}, (proc.args[0], threads)
            assert f"niceness {CONTROL_NICENESS}" in started
        else:  # not permitted: it keeps the niceness it was started with and says why
            assert threads == {ours}, (proc.args[0], threads)
            assert "not permitted" in started


def test_nice_0_keeps_the_ordinary_priority():
    field = Process(["field", "--robots", "blue:0", "--listen", f"tcp/127.0.0.1:{free_port()}", "--nice", "0"],
                    ready="listening on")
    try:
        field.wait_ready()
        assert _niceness_of_every_thread(field.proc.pid) == {os.getpriority(os.PRIO_PROCESS, 0)}
    finally:
        field.stop()


def test_every_robot_is_alive_and_listed(net, watch):
    with Field(connect=net.endpoint) as field:
        listed = {str(r) for r in field.robots(timeout=2.0)}
    assert listed == {f"{t}/{i}" for t, i in ROBOTS}


def test_client_set_position_arrives_within_1cm_in_ground_truth(net, watch):
    with Field(connect=net.endpoint) as field:
        outcome = field.robot("blue", 0).set_position(-0.6, 0.8, h=1.0, wait=True, timeout=15.0)
    assert outcome.accepted and outcome.arrived, outcome
    watch.wait(lambda: watch.speed("blue/0") < 0.01, what="blue/0 at rest")
    x, y, h = watch.truth["blue/0"]["pose"]
    assert math.hypot(x + 0.6, y - 0.8) < 0.01
    assert abs(math.remainder(h - 1.0, 2 * math.pi)) < math.radians(2)


def test_raw_set_velocity_moves_then_times_out_and_stops(watch):
    robot = "blue/1"
    _still(watch, robot)
    start = len(watch.events)
    x0 = watch.truth[robot]["pose"][0]
    watch.put(f"racbot/robot/{robot}/cmd/setVelocity", msgpack.packb({"v": 0.5, "angle": 0.0, "seq": 21, "ttl": 0.6}))
    watch.event(robot, "accepted", 21, since=start)
    watch.wait(lambda: watch.speed(robot) > 0.3, what=f"{robot} moving")
    timeout = watch.event(robot, "timeout", 21, since=start)
    watch.event(robot, "halted", since=start)
    watch.wait(lambda: watch.speed(robot) < 0.01, what=f"{robot} stopped")
    assert watch.truth[robot]["pose"][0] > x0 + 0.1  # it did drive along +x
    assert timeout["reason"]


@pytest.mark.parametrize("scope", ["robot", "team", "all"])
def test_halts_of_each_scope_stop_their_robots(watch, scope):
    movers = ["blue/0", "blue/1", "yellow/0"]
    for r in movers:
        _still(watch, r)
    start = len(watch.events)
    for i, r in enumerate(movers):
        angle = math.pi if r.startswith("yellow") else 0.0
        watch.put(f"racbot/robot/{r}/cmd/setVelocity", msgpack.packb({"v": 0.6, "angle": angle, "seq": 30 + i,
                                                                       "ttl": 5.0}))
    watch.wait(lambda: all(watch.speed(r) > 0.3 for r in movers), what="all moving")
    key = {"robot": "racbot/robot/blue/0/cmd/halt", "team": "racbot/team/blue/cmd/halt",
           "all": "racbot/cmd/halt"}[scope]
    targets = {"robot": ["blue/0"], "team": ["blue/0", "blue/1"], "all": movers}[scope]
    t_halt = time.monotonic()
    watch.put(key, msgpack.packb({"seq": 40}))
    for r in targets:
        watch.event(r, "halted", since=start)
    watch.wait(lambda: all(watch.speed(r) < 0.01 for r in targets), what="halted robots still")
    assert time.monotonic() - t_halt < 2.0  # SSL HALT: still within 2 s
    for r in set(movers) - set(targets):
        assert watch.states[r]["mode"] == "velocity" and watch.speed(r) > 0.3
    for r in movers:
        _still(watch, r)


BAD = [
    ("setPosition", b"\xc1\xc1 not msgpack", None, "not valid MessagePack"),
    ("setPosition", msgpack.packb([1.0, 2.0]), None, "must be a MessagePack map"),
    ("setPosition", msgpack.packb({"x": 0.5, "seq": 51}), 51, "missing field 'y'"),
    ("setPosition", msgpack.packb({"x": 0.5, "y": "up", "seq": 52}), 52, "must be a number"),
    ("setPosition", msgpack.packb({"x": float("nan"), "y": 0.0, "seq": 53}), 53, "must be finite"),
    ("setVelocity", msgpack.packb({"v": float("inf"), "angle": 0.0, "seq": 54}), 54, "must be finite"),
    ("setPosition", msgpack.packb({"x": 12.0, "y": 0.0, "seq": 55}), 55, "outside the field"),
    ("setVelocity", msgpack.packb({"v": 9.0, "angle": 0.0, "seq": 56}), 56, "exceeds the robot's limit"),
    ("setPosition", msgpack.packb({"x": 0.1, "y": 0.0, "ver": 7, "seq": 57}), 57, "unsupported protocol version"),
    ("setPosition", msgpack.packb({"x": 0.1, "y": 0.0, "seq": 58, "pad": "z" * 4000}), None, "exceeds the 1024-byte"),
    ("dance", msgpack.packb({"seq": 59}), 59, "unknown command"),
]


def test_bad_input_is_rejected_with_a_reason_and_the_robot_still_obeys(watch):
    robot = "yellow/0"
    _still(watch, robot)
    for name, payload, seq, fragment in BAD:
        start = len(watch.events)
        watch.put(f"racbot/robot/{robot}/cmd/{name}", payload)
        ev = watch.event(robot, "rejected", seq, since=start)
        assert fragment in ev["reason"], (fragment, ev)
        assert watch.states[robot]["mode"] == "halted"  # kept doing what it did
    start = len(watch.events)
    watch.put(f"racbot/robot/{robot}/cmd/setPosition", msgpack.packb({"x": 1.2, "y": -0.4, "seq": 60}))
    watch.event(robot, "accepted", 60, since=start)
    watch.event(robot, "arrived", 60, since=start)
    x, y, _ = watch.truth[robot]["pose"]
    assert math.hypot(x - 1.2, y + 0.4) < 0.01


STRATEGY = """
import sys, threading
from racbot.client import Field
field = Field(connect=sys.argv[1])
outcome = field.robot("blue", 1).set_velocity(0.5, -1.57, ttl=0.5)
print("renewing" if outcome.accepted else "rejected " + outcome.reason, flush=True)
threading.Event().wait()
"""


def test_killing_a_strategy_mid_set_velocity_stops_its_robot(net, watch):
    robot = "blue/1"
    _still(watch, robot)
    start = len(watch.events)
    strategy = subprocess.Popen([sys.executable, "-c", STRATEGY, net.endpoint], stdout=subprocess.PIPE, text=True)
    try:
        assert strategy.stdout.readline().strip() == "renewing"
        watch.wait(lambda: watch.speed(robot) > 0.3, what=f"{robot} driven by the strategy")
        # Renewed for longer than one ttl: still moving.
        watch.wait(lambda: len([e for r, e in watch.events[start:] if r == robot and e["kind"] == "accepted"]) >= 4,
                   what="renewals")
        assert watch.states[robot]["mode"] == "velocity"
    finally:
        strategy.send_signal(signal.SIGKILL)
        strategy.wait(10)
    t_kill = time.monotonic()
    watch.event(robot, "timeout", since=start)
    watch.wait(lambda: watch.speed(robot) < 0.01, what=f"{robot} stopped")
    # ttl 0.5 s + braking from 0.5 m/s at 4 m/s² (0.125 s) + margin
    assert time.monotonic() - t_kill < 1.5


def test_examples_run_against_the_field(net, watch):
    for r in ("blue/0", "blue/1", "yellow/0"):
        _still(watch, r)
    for example in ("00_drive_one_robot.py", "01_velocity_and_halt.py", "02_team_halt.py"):
        out = subprocess.run([sys.executable, f"examples/{example}", "--connect", net.endpoint, "--robot", "blue/0"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, (example, out.stdout, out.stderr)
        watch.wait(lambda: watch.states["blue/0"]["mode"] in ("halted", "position"), what="blue/0 settled")
        if watch.states["blue/0"]["mode"] != "position":
            watch.wait(lambda: watch.states["blue/0"]["mode"] == "halted", what="blue/0 halted")


def test_cli_send_and_config(net, watch):
    _still(watch, "blue/0")
    run = lambda *a: subprocess.run([sys.executable, "-m", "racbot.client.cli", "send", *a, "--connect", net.endpoint],  # noqa: E731
                                    capture_output=True, text=True, timeout=60)
    out = run("blue/0", "set-position", "-0.9", "0.2", "0.0", "--wait")
    assert out.returncode == 0 and "arrived" in out.stdout, (out.stdout, out.stderr)
    out = run("blue/0", "set-velocity", "9", "0")
    assert out.returncode == 1 and "exceeds the robot's limit" in out.stdout + out.stderr
    out = run("blue/0", "config", "limits.v_max_mps=1.5")
    assert out.returncode == 0 and '"ok": true' in out.stdout
    out = run("blue/0", "config", "limits.v_max_mps=10")  # past the motors: refused, and says why
    assert out.returncode == 1 and "above 2: the robot's top speed" in out.stdout + out.stderr, (out.stdout, out.stderr)
    out = run("blue/0", "config", "robot.mass_kg=3")
    assert out.returncode == 1 and "cannot change while the robot runs" in out.stdout + out.stderr
    out = run("list")
    assert out.returncode == 0 and set(out.stdout.split()) >= {"blue/0", "blue/1", "yellow/0"}


def test_sigterm_brakes_publishes_a_last_state_and_withdraws_the_token(net, watch):
    robot = "yellow/0"
    _still(watch, robot)
    start = len(watch.events)
    watch.put(f"racbot/robot/{robot}/cmd/setVelocity", msgpack.packb({"v": 0.8, "angle": math.pi, "seq": 70,
                                                                       "ttl": 5.0}))
    watch.event(robot, "accepted", 70, since=start)
    watch.wait(lambda: watch.speed(robot) > 0.5, what=f"{robot} moving")
    rc = net.robots[("yellow", 0)].stop()
    assert rc == 0
    watch.wait(lambda: watch.alive.get(robot) is False, what="liveliness withdrawn")
    assert watch.states[robot]["mode"] == "halted"
    watch.wait(lambda: watch.speed(robot) < 0.01, what=f"{robot} still after shutdown")


def test_a_router_joins_field_robots_and_clients_across_processes():
    # Deployment across machines: `racbot router` is the hub; the field and the robots
    # connect to it instead of the field listening.
    from harness import Process, free_port
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = []
    try:
        router = Process(["router", "--listen", endpoint], "router: listening")
        procs.append(router)
        router.wait_ready()
        field = Process(["field", "--robots", "yellow:3", "--connect", endpoint], "field:")
        procs.append(field)
        robot = Process(["robot", "--team", "yellow", "--id", "3", "--connect", endpoint], "drive field")
        procs.append(robot)
        field.wait_ready()
        robot.wait_ready()
        w = Watch(endpoint)
        try:
            w.wait(lambda: w.states.get("yellow/3", {}).get("localized", False), what="yellow/3 localized via router")
            start = len(w.events)
            w.put("racbot/robot/yellow/3/cmd/setPosition", msgpack.packb({"x": 1.0, "y": 0.2, "seq": 80}))
            w.event("yellow/3", "arrived", 80, since=start)
        finally:
            w.close()
    finally:
        for p in reversed(procs):
            p.stop()


def test_a_killed_robot_process_is_braked_by_the_field():
    # SIGKILL: the robot cannot brake or say goodbye; its last torque would drive
    # on forever.  The field's motor-driver watchdog brakes the wheels instead.
    lone = Network([("blue", 5)])
    try:
        w = Watch(lone.endpoint)
        try:
            w.wait(lambda: w.states.get("blue/5", {}).get("localized", False), what="blue/5 localized")
            start = len(w.events)
            w.put("racbot/robot/blue/5/cmd/setVelocity", msgpack.packb({"v": 0.8, "angle": 0.0, "seq": 90,
                                                                         "ttl": 5.0}))
            w.event("blue/5", "accepted", 90, since=start)
            w.wait(lambda: w.speed("blue/5") > 0.6, what="blue/5 moving")
            robot = lone.robots[("blue", 5)].proc
            robot.send_signal(signal.SIGKILL)
            robot.wait(10)
            t_kill = time.monotonic()
            w.wait(lambda: w.speed("blue/5") < 0.01, what="blue/5 braked after its process died")
            # 0.25 s watchdog + braking from 0.8 m/s (~0.15 s) + truth at 50 Hz and margin
            assert time.monotonic() - t_kill < 1.0
        finally:
            w.close()
    finally:
        lone.close()
    assert any("blue/5 sent no torque" in line for line in lone.field.lines), lone.field.lines[-5:]
    # Torques "resume" only after a trip (a robot process starved past the watchdog on a loaded machine
    # trips it and resumes; held still before its first torque is no trip: test_field checks that).
    tripped = False
    for line in lone.field.lines:
        if "blue/5 sent no torque" in line:
            tripped = True
        elif "blue/5 torques resumed" in line:
            assert tripped, lone.field.lines
            tripped = False
