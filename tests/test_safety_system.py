"""SAFETY.md's promises under faults, with real processes on 127.0.0.1.

Every robot here is a `racbot robot` process driving a `racbot field`; what a
robot does is judged in the field's ground truth (``sim/<team>/<id>/truth``)
and its own words (``event``, ``state``), read by the raw ``harness.Watch``.
Faults are injected the way they happen: SIGSTOP and SIGCONT of a process,
SIGKILL and restart of the field, a strategy frozen mid-setVelocity, a
flood of commands, a poisoned message.  The only fixed waits are the
faults' own durations (a 2 s freeze is a 2 s freeze); everything else waits
on a message, with deadlines generous enough for a loaded 2-core machine.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time

import msgpack
import pytest

from harness import TIMEOUT_S, Network, Process, Watch

V_MAX = 2.0          # the shipped robot's limits (server/robots/default.toml)
D_MAX = 4.0
EDGE_X = 4.5 + 0.3   # field length / 2 + boundary strip
TTL = 0.5


def _pause(seconds: float) -> None:
    """The duration of an injected fault (not a synchronisation: those wait on messages)."""
    threading.Event().wait(seconds)


def _seq() -> int:
    _seq.n += 1  # type: ignore[attr-defined]
    return _seq.n  # type: ignore[attr-defined]


_seq.n = 50_000  # type: ignore[attr-defined]


def _command(watch: Watch, robot: str, name: str, **fields) -> int:
    seq = _seq()
    watch.put(f"racbot/robot/{robot}/cmd/{name}", msgpack.packb({**fields, "seq": seq}))
    return seq


def _halted(watch: Watch, robot: str) -> None:
    start = len(watch.events)
    seq = _command(watch, robot, "halt")
    watch.event(robot, "accepted", seq, since=start)
    watch.wait(lambda: watch.states[robot]["mode"] == "halted" and watch.speed(robot) < 0.01,
               what=f"{robot} halted and still")


def _goto(watch: Watch, robot: str, x: float, y: float, h: float | None = None) -> None:
    start = len(watch.events)
    fields = {"x": x, "y": y} if h is None else {"x": x, "y": y, "h": h}
    seq = _command(watch, robot, "setPosition", **fields)
    watch.event(robot, "accepted", seq, since=start)
    watch.event(robot, "arrived", seq, since=start, timeout=30.0)


def _still_for(watch: Watch, robot: str, seconds: float) -> list[dict]:
    """Ground truth over the next ``seconds``."""
    t0 = time.monotonic()
    _pause(seconds)
    return watch.truth_since(robot, t0)


def _travel(samples: list[dict]) -> float:
    return sum(math.dist(a["pose"][:2], b["pose"][:2]) for a, b in zip(samples, samples[1:]))


@pytest.fixture(scope="module")
def net():
    network = Network([("blue", 0), ("blue", 1), ("yellow", 0)])
    try:
        yield network
    finally:
        network.close()


@pytest.fixture(scope="module")
def watch(net):
    w = Watch(net.endpoint)
    w.wait(lambda: all(w.states.get(r, {}).get("localized") for r in ("blue/0", "blue/1", "yellow/0")),
           what="every robot localized")
    yield w
    w.close()


# --- bad input -----------------------------------------------------------------------------------

def test_a_deeply_nested_halt_to_everyone_is_rejected_and_kills_nobody(net, watch):
    """Promise: bad input is answered and changes nothing (here: ~1 kB of nesting on racbot/cmd/halt)."""
    start = len(watch.events)
    poison = b"\x81\xa3seq" + b"\x91" * 1000 + b"\xc0"  # {"seq": [[[...]]]}, 1,006 bytes
    watch.put("racbot/cmd/halt", poison)
    for robot in ("blue/0", "blue/1", "yellow/0"):
        rejected = watch.event(robot, "rejected", since=start)
        assert len(rejected["reason"]) < 200
    for (team, rid), proc in net.robots.items():
        assert proc.proc.poll() is None, f"{team}/{rid} died: {proc.lines[-5:]}"
    _halted(watch, "blue/0")  # and it still obeys


def test_floods_of_commands_never_delay_or_lose_a_halt(net, watch):
    """Promise: a halt preempts; every halt is answered and obeyed, whatever else arrives."""
    robot = "blue/0"
    _halted(watch, robot)
    flood = subprocess.Popen([sys.executable, "-c", FLOOD, net.endpoint, robot, "120.0"],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert flood.stdout.readline().strip() == "flooding"
        keys = [f"racbot/robot/{robot}/cmd/halt", "racbot/team/blue/cmd/halt", "racbot/cmd/halt"]
        after = 0.0
        for key in keys * 2:
            # The flood's setPositions drive the robot (refused while it halts, accepted once halted).
            # Only a state newer than the last halted counts: that event overtakes states still waiting.
            watch.wait(lambda: watch.states[robot]["t"] > after and watch.states[robot]["mode"] == "position"
                       and watch.speed(robot) > 0.05, what=f"{robot} driven by the flood")
            start = len(watch.events)
            seq = _seq()
            watch.put(key, msgpack.packb({"seq": seq}))
            answer = watch.event(robot, "accepted", seq, since=start)
            assert answer["command"] == "halt"
            try:
                after = watch.event(robot, "halted", seq, since=start)["t"]  # obeyed: braked to a stop
            except AssertionError:
                said = [(e["kind"], e["seq"], e["reason"][:60]) for r, e in watch.events[start:]
                        if r == robot and e.get("command") != "setPosition"]
                raise AssertionError(f"halt {seq} accepted but never halted; {robot} said {said[:20]}, "
                                     f"state {watch.states[robot]['mode']}") from None
    finally:
        flood.kill()
        flood.wait(10)
    _halted(watch, robot)
    state = watch.states[robot]
    loop = state["loop"]
    # Every command was answered or counted (dropped): nothing vanished.
    answered_or_counted = loop["commands_answered"] + loop["dropped_commands"]
    assert loop["commands_received"] >= answered_or_counted >= loop["commands_received"] - 300


FLOOD = r"""
import sys, time, math, msgpack, zenoh
endpoint, robot, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("transport/shared_memory/enabled", "false")
conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
s = zenoh.open(conf)
pub = s.declare_publisher(f"racbot/robot/{robot}/cmd/setPosition")
end = time.monotonic() + 10
while not pub.matching_status.matching and time.monotonic() < end:
    time.sleep(0.005)
print("flooding", flush=True)
end, i = time.monotonic() + seconds, 0
while time.monotonic() < end:
    i += 1
    x = 1.5 if (i // 20000) % 2 else -1.5  # two targets, swapped every ~2 s: the robot keeps driving
    pub.put(msgpack.packb({"x": x, "y": 1.0, "seq": i}))
    if i % 10 == 0:
        time.sleep(0.001)  # about 10,000 a second
s.close()
"""


# --- frozen, killed and restarted processes -------------------------------------------------------

def test_a_robot_frozen_mid_drive_resumes_nothing_stale(net, watch):
    """Promise: after a freeze the robot never resumes an old command on a stale estimate."""
    robot = "blue/1"
    _goto(watch, robot, -2.5, -1.0, 0.0)
    start = len(watch.events)
    seq = _command(watch, robot, "setPosition", x=1.5, y=-1.0, v_max=1.0)
    watch.event(robot, "accepted", seq, since=start)
    watch.wait(lambda: watch.speed(robot) > 0.6, what=f"{robot} driving")
    proc = net.robots[("blue", 1)].proc
    proc.send_signal(signal.SIGSTOP)
    try:
        _pause(2.0)
    finally:
        proc.send_signal(signal.SIGCONT)
    resumed = time.monotonic()
    try:
        halted = watch.event(robot, "halted", seq, since=start)
    except AssertionError:
        raise AssertionError(f"no halted event after the freeze; {robot} said "
                             f"{[(e['kind'], e['seq'], e['reason']) for r, e in watch.events[start:] if r == robot]}, "
                             f"state {watch.states[robot]['mode']}") from None
    assert "stall" in halted["reason"]
    after = _still_for(watch, robot, 1.5)
    # The field's watchdog braked the frozen robot; back, it holds where it is: no reversal
    # towards a stale estimate, no speed beyond the limit, no stale command resumed.
    said = [(e["kind"], e["seq"], e["reason"][:80]) for r, e in watch.events[start:] if r == robot]
    speeds = [round(abs(s["vel"][0]), 2) for s in after]
    assert max(speeds) < 0.3, f"{robot} moved after the freeze: speeds {speeds}; said {said}"
    track = [(round(s["t"] - after[0]["t"], 3), [round(v, 4) for v in s["pose"]], [round(v, 3) for v in s["vel"]])
             for s in after[::5]]
    assert _travel(after) < 0.05, (f"{robot} travelled {_travel(after):.3f} m after the freeze; said {said}; "
                                   f"truth (t, pose, vel), every 5th: {track}; {watch.describe()}")
    assert watch.states[robot]["mode"] == "halted"
    assert time.monotonic() - resumed < TIMEOUT_S


def test_a_second_process_for_a_robot_refuses_to_start(net, watch):
    """Promise: one robot, one process."""
    second = Process(["robot", "--team", "yellow", "--id", "0", "--connect", net.endpoint])
    try:
        assert second.proc.wait(TIMEOUT_S) == 3
    finally:
        second.stop()
    assert any("already running" in line for line in second.lines), second.lines
    assert net.robots[("yellow", 0)].proc.poll() is None
    _halted(watch, "yellow/0")


def test_a_frozen_strategy_stops_its_robot_within_ttl_and_braking(net, watch):
    """Promise: a dead or cut-off strategy stops its robots within ttl + braking."""
    robot = "blue/0"
    _goto(watch, robot, 0.0, 1.5, 0.0)
    strategy = subprocess.Popen([sys.executable, "-c", STRATEGY, net.endpoint, "0.6", "0.0"],
                                stdout=subprocess.PIPE, text=True)
    try:
        assert strategy.stdout.readline().strip() == "renewing"
        watch.wait(lambda: watch.speed(robot) > 0.5, what=f"{robot} driven by the strategy")
        start = len(watch.events)
        strategy.send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        watch.event(robot, "timeout", since=start)
        watch.wait(lambda: watch.speed(robot) < 0.01, what=f"{robot} stopped")
        stopped_after = time.monotonic() - frozen
    finally:
        strategy.kill()
        strategy.wait(10)
    # ttl + braking from 0.6 m/s (0.15 s), plus the last renewal's age and a loaded machine's margin.
    assert stopped_after < TTL + 0.6 / D_MAX + 2.0


STRATEGY = r"""
import sys, threading
from racbot.client import Field
field = Field(connect=sys.argv[1])
outcome = field.robot("blue", 0).set_velocity(float(sys.argv[2]), float(sys.argv[3]), ttl=0.5)
print("renewing" if outcome.accepted else "rejected " + outcome.reason, flush=True)
threading.Event().wait()
"""


def test_set_velocity_never_leaves_the_field(net, watch):
    """Promise: the field boundary holds in every mode (a 5 s setVelocity towards the edge, never renewed)."""
    robot = "yellow/0"
    _goto(watch, robot, 3.0, 0.0, 0.0)
    start = len(watch.events)
    t0 = time.monotonic()
    seq = _command(watch, robot, "setVelocity", v=1.5, angle=0.0, ttl=5.0)
    watch.event(robot, "accepted", seq, since=start)
    watch.wait(lambda: watch.speed(robot) > 0.3, what=f"{robot} driving to the edge")
    watch.event(robot, "timeout", seq, since=start, timeout=15.0)
    watch.wait(lambda: watch.speed(robot) < 0.01, what=f"{robot} stopped")
    furthest = max(s["pose"][0] for s in watch.truth_since(robot, t0))
    assert furthest <= EDGE_X, f"robot centre reached x = {furthest:.3f} m, past the {EDGE_X} m edge"
    _goto(watch, robot, 2.0, 0.0)


def test_vision_hidden_3_s_the_state_says_dead_reckoned_and_how_uncertain(net, watch):
    robot = "blue/1"
    _halted(watch, robot)
    seen = watch.states[robot]
    assert seen["vision_age"] < 0.3
    cov_seen = seen["cov"][0] + seen["cov"][4]
    watch.put("racbot/sim/disturb", msgpack.packb({"kind": "hide", "team": "blue", "id": 1, "duration": 3.0}))
    watch.wait(lambda: (watch.states[robot]["vision_age"] or 0) > 2.0, what="vision age growing")
    hidden = watch.states[robot]
    assert hidden["localized"] and len(hidden["cov"]) == 9
    assert hidden["cov"][0] + hidden["cov"][4] >= cov_seen
    watch.wait(lambda: watch.states[robot]["vision_age"] < 0.3, what="vision back")
