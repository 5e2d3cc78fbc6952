"""The referee on a live field: robots obey HALT, STOP and a referee gone silent; a person's commands.

Real processes on 127.0.0.1 (``racbot field``, one ``racbot robot`` a team,
``racbot referee``); judged in the field's ground truth and the robots'
states, watched from protocol.md alone (raw Zenoh + msgpack).
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import time

import msgpack
import pytest

from harness import TIMEOUT_S, Network, Process, Watch
from racbot.client.api import Field

ROBOTS = [("blue", 0), ("yellow", 0)]
STOP_SPEED = 1.5


@contextlib.contextmanager
def _field_with_referee(args: list[str], ready: str):
    """The robots' field, a watch on it, ``racbot referee ARGS`` and a client; every one ended after."""
    net = Network(ROBOTS, per_team=True)
    watch = Watch(net.endpoint)
    referee = Process(["referee", *args, "--connect", net.endpoint], ready)
    field = None
    try:
        referee.wait_ready()
        field = Field(connect=net.endpoint)
        yield net, watch, referee, field
    finally:
        if field is not None:
            field.close()
        referee.stop()
        watch.close()
        net.close()


@pytest.fixture
def game():
    with _field_with_referee(["--manual"], "referee: waiting for a command") as parts:
        yield parts


def _rule(watch: Watch, robot: str) -> str | None:
    return watch.states.get(robot, {}).get("game")


def _all_rule(watch: Watch, rule: str, timeout: float = TIMEOUT_S) -> None:
    watch.wait(lambda: all(_rule(watch, f"{t}/{i}") == rule for t, i in ROBOTS), timeout,
               f"every robot's state to say game {rule!r}")


def test_robots_obey_the_referees_halt_and_stop_and_treat_a_silent_referee_as_stop(game):
    net, watch, referee, field = game
    # --manual: the game waits in HALT, and every robot refuses to move.
    _all_rule(watch, "halt")
    watch.wait(lambda: all(f"{t}/{i}" in watch.truth and watch.states.get(f"{t}/{i}", {}).get("localized")
                           for t, i in ROBOTS), what="every robot localized")
    watch.put("racbot/robot/blue/0/cmd/setPosition", msgpack.packb({"x": 1.0, "y": 0.0, "seq": 11}))
    rejected = watch.event("blue/0", "rejected", seq=11)
    assert "HALT is in force" in rejected["reason"]

    # STOP: a move across the field (at 2 m/s otherwise) is planned and driven at the STOP speed.
    assert field.referee("STOP").accepted
    _all_rule(watch, "stop")
    x0, y0, _ = watch.truth["blue/0"]["pose"]
    target = -x0 if abs(x0) > 2.0 else (3.5 if x0 < 0 else -3.5)
    since = time.monotonic()
    watch.put("racbot/robot/blue/0/cmd/setPosition", msgpack.packb({"x": target, "y": y0, "seq": 12}))
    accepted = watch.event("blue/0", "accepted", seq=12)
    assert "at most 1.50 m/s (driven at 1.40): the referee's STOP" in accepted["reason"]
    watch.event("blue/0", "arrived", seq=12, timeout=2 * TIMEOUT_S)
    fastest = max(abs(m["vel"][0]) for m in watch.truth_since("blue/0", since))
    assert 1.0 < fastest <= STOP_SPEED * 1.03, fastest

    # Play on: back across the field; HALT once it is under way.
    assert field.referee("FORCE_START").accepted
    _all_rule(watch, "run")
    watch.put("racbot/robot/blue/0/cmd/setPosition", msgpack.packb({"x": x0, "y": y0, "seq": 13}))
    watch.event("blue/0", "accepted", seq=13)
    watch.wait(lambda: watch.speed("blue/0") > 0.8, what="blue/0 under way")
    # HALT: every robot still within 2 s (the SSL's promise), and it stays still.
    given = time.monotonic()
    assert field.referee("HALT").accepted
    watch.wait(lambda: all(watch.speed(f"{t}/{i}") < 0.01 for t, i in ROBOTS), 2.0 + TIMEOUT_S,
               "every robot still after the HALT")
    still_after = time.monotonic() - given
    halted = watch.event("blue/0", "halted")
    assert "referee called HALT" in halted["reason"]
    assert watch.states["blue/0"]["game"] == "halt"
    print(f"HALT to every robot still: {still_after:.2f} s")

    # Play resumes, then the referee dies: after 1 s of silence every robot obeys it as a STOP.
    assert field.referee("FORCE_START").accepted
    _all_rule(watch, "run")
    referee.proc.send_signal(signal.SIGKILL)
    _all_rule(watch, "silent")
    watch.put("racbot/robot/yellow/0/cmd/setVelocity", msgpack.packb({"v": 2.0, "angle": 0.0, "ttl": 0.5, "seq": 14}))
    accepted = watch.event("yellow/0", "accepted", seq=14)
    assert "capped at 1.50 m/s" in accepted["reason"] and "silent" in accepted["reason"]


def test_racbot_send_referee_gives_a_command_and_prints_the_game_state(game):
    net, watch, referee, field = game
    ep = ["--connect", net.endpoint]
    run = lambda *a: subprocess.run([sys.executable, "-m", "racbot.client.cli", "send", "referee", *a, *ep],  # noqa: E731
                                    capture_output=True, text=True, timeout=2 * TIMEOUT_S)
    out = run("STOP")
    assert out.returncode == 0 and out.stdout.startswith("accepted: STOP given"), (out.stdout, out.stderr)
    _all_rule(watch, "stop")
    out = run("BALL_PLACEMENT_BLUE")  # a placement needs --at
    assert out.returncode == 1 and "placement" in out.stdout, (out.stdout, out.stderr)
    out = run("state")
    assert out.returncode == 0, out.stderr
    state = __import__("json").loads(out.stdout)
    assert state["command"] == "STOP" and state["stage"] == "NORMAL_FIRST_HALF_PRE" and state["score"] == {"blue": 0, "yellow": 0}
    referee.stop()  # a clean end: the robots obey no referee again
    _all_rule(watch, "none")
    out = run("HALT")
    assert out.returncode == 1 and "no referee answered" in out.stdout


def test_a_strategy_sees_the_game_state_and_no_game_once_the_referee_ended(game):
    net, watch, referee, field = game
    assert field.referee("STOP").accepted
    deadline = time.monotonic() + TIMEOUT_S
    while (state := field.game()) is None or state.command != "STOP":
        assert time.monotonic() < deadline, state
        time.sleep(0.02)  # polling the client's latest value: the call a strategy makes each frame
    assert state.score == (0, 0) and state.stage == "NORMAL_FIRST_HALF_PRE"
    seen = field.world().game  # the same command in the world view (a newer copy of it: 40 a second)
    assert seen is not None and (seen.command, seen.counter) == (state.command, state.counter) and seen.t >= state.t
    referee.stop()
    while field.game() is not None:
        assert time.monotonic() < deadline + TIMEOUT_S, field.game()
        time.sleep(0.02)


def test_a_kickoff_waits_for_a_robot_sent_elsewhere_and_the_referee_sends_it_back(game):
    net, watch, referee, field = game
    watch.wait(lambda: all(watch.states.get(f"{t}/{i}", {}).get("localized") for t, i in ROBOTS),
               what="every robot localized")
    assert field.referee("PREPARE_KICKOFF_BLUE").accepted
    # The referee sends every robot to its kickoff place; blue/0 takes the kick, just behind the centre spot.
    watch.wait(lambda: all(watch.states[f"{t}/{i}"]["target"] is not None for t, i in ROBOTS), 2 * TIMEOUT_S,
               "every robot sent to its kickoff place")
    place = tuple(watch.states["blue/0"]["target"])
    assert math.hypot(place[0], place[1]) < 0.5, place
    # A strategy (or a lost send) takes blue/0 elsewhere: the kickoff waits, and the referee sends it back.
    watch.put("racbot/robot/blue/0/cmd/setPosition", msgpack.packb({"x": -1.5, "y": 1.0, "seq": 21}))
    watch.event("blue/0", "accepted", seq=21)
    watch.wait(lambda: tuple(watch.states["blue/0"]["target"] or ()) == place, 2 * TIMEOUT_S,
               "blue/0 sent back to its kickoff place")
    deadline = time.monotonic() + 2 * TIMEOUT_S
    while (state := field.game()) is None or state.command != "NORMAL_START":
        assert time.monotonic() < deadline, state
        time.sleep(0.02)
    x, y, _ = watch.truth["blue/0"]["pose"]
    assert math.hypot(x - place[0], y - place[1]) < 0.12, (x, y, place)  # started with every robot in place


def test_a_referee_holding_the_end_keeps_the_final_halt_until_stopped_and_its_robots_refuse_motion():
    # racbot scrimmage runs the referee so: a referee that ends frees the robots (they obey no referee
    # again), and a strategy still running would then drive them after the final HALT (seen: 1.1 m/s).
    with _field_with_referee(["--duration", "1", "--kickoff-wait", "1", "--hold-at-end"],
                             "referee: the game starts") as (net, watch, referee, field):
        deadline = time.monotonic() + 4 * TIMEOUT_S
        while (state := field.game()) is None or (state.stage, state.command) != ("POST_GAME", "HALT"):
            assert time.monotonic() < deadline and referee.proc.poll() is None, (state, referee.lines[-5:])
            time.sleep(0.05)
        _all_rule(watch, "halt")
        counter = state.counter
        watch.put("racbot/robot/blue/0/cmd/setVelocity", msgpack.packb({"v": 1.0, "angle": 0.0, "seq": 21}))
        assert "HALT is in force" in watch.event("blue/0", "rejected", seq=21)["reason"]
        # Still there, still HALT, well after the game ended (a fresh state, the same command).
        while (fresh := field.game()) is not None and fresh.t < state.t + 1.5:
            assert referee.proc.poll() is None, referee.lines[-5:]
            time.sleep(0.05)
        assert fresh is not None and fresh.command == "HALT" and fresh.counter == counter
        assert referee.proc.poll() is None
        referee.proc.send_signal(signal.SIGINT)
        assert referee.proc.wait(TIMEOUT_S) == 0
        _all_rule(watch, "none")  # ended cleanly: the robots obey no referee again
