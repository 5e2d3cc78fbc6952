"""The scrimmage in simulated time (``racbot scrimmage --lockstep``, racbot.client.match)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from racbot.client.match import LockstepError, Match
from racbot.client.values import RobotRef
from racbot.client.strategy import load_strategy, stepper

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TEAM = stepper(load_strategy(str(EXAMPLES / "strategy_team.py")), "team")
TRIVIAL = stepper(load_strategy(str(EXAMPLES / "strategy_trivial.py")), "trivial")


def _truth(match: Match) -> list[tuple[float, ...]]:
    out = []
    for key in match.sim.keys:
        pose, v, w = match.sim.truth(key)
        out.append((pose.x, pose.y, pose.h, v, w))
    return out + [match.sim.ball()]


def _played(seed: int, duration_s: float = 4.0, workers: int = 0) -> tuple[dict, list[tuple[float, ...]]]:
    match = Match(2, 1, TEAM, TRIVIAL, duration_s=duration_s, seed=seed, workers=workers)
    summary = match.run()
    for key in ("wall_s", "speed_x_real_time"):
        summary.pop(key)
    return summary, _truth(match)


def test_a_lockstep_match_is_the_same_bit_for_bit_for_the_same_seed_and_not_for_another():
    first, truth = _played(3)
    again, truth_again = _played(3)
    assert first == again
    assert truth == truth_again  # every robot's and the ball's true state, exactly
    _, other = _played(4)
    assert other != truth


def test_a_match_with_a_worker_process_is_the_match_without_one():
    alone, truth = _played(5)
    shared, truth_shared = _played(5, workers=1)  # every robot's controller in the worker (three robots)
    assert shared == alone and truth_shared == truth
    assert shared["robots"]["blue/1"]["ticks"] > 0


def test_a_lockstep_match_has_the_scrimmage_summary_and_ends_on_the_final_halt_with_every_robot_still():
    match = Match(1, 1, TEAM, TRIVIAL, duration_s=5.0, seed=0)
    summary = match.run()
    assert summary["lockstep"] is True and summary["processes_died"] == 0
    assert match.game.stage == "POST_GAME" and match.game.command == "HALT"
    # The final HALT: every robot still in ground truth, within the SSL's 2 s.
    assert summary["halts"] >= 1 and summary["halt_still_max_s"] is not None and summary["halt_still_max_s"] < 2.0
    assert all(abs(match.sim.truth(key)[1]) < 0.01 for key in match.sim.keys)
    assert summary["kickoffs"] >= 1
    for name in ("blue/0", "yellow/0"):
        robot = summary["robots"][name]
        assert robot["ticks"] == robot["ticks_scheduled"] > 0 and robot["overruns"] == 0
    # 500 Hz control over the simulated time, every tick.
    assert summary["robots"]["blue/0"]["ticks"] == pytest.approx(500 * summary["simulated_s"], abs=2)
    assert summary["speed_x_real_time"] > 0


class _Waits:
    rate_hz = 10.0

    def __init__(self, field, team):
        self.field, self.team = field, team
        self.refused: str | None = None

    def step(self, world):
        if self.refused is None and world.robots:
            try:
                self.field.robot(self.team, 0).set_position(0.0, 0.0)
            except LockstepError as exc:
                self.refused = str(exc)
            self.field.robot(self.team, 0).send_kick(7.0)  # above the SSL's 6.5 m/s: rejected with a reason


class _Raises:
    rate_hz = 10.0

    def __init__(self, field, team):
        pass

    def step(self, world):
        raise ZeroDivisionError("a strategy bug")


def test_a_strategy_that_waits_is_told_why_and_a_bad_kick_is_rejected():
    match = Match(1, 1, _Waits, _Waits, duration_s=1.0, seed=0)
    summary = match.run()
    refused = match.strategies["blue"].refused
    assert refused is not None and "send_position" in refused
    assert summary["robots"]["blue/0"]["commands_rejected"] >= 1
    assert any("6.5" in reason for _, robot, reason in match.rejections if robot == "blue/0")


def test_a_strategy_that_raises_ends_the_match_as_a_dead_process_would():
    match = Match(1, 1, TRIVIAL, _Raises, duration_s=30.0, seed=0)
    summary = match.run()
    assert summary["died"] == ["strategy yellow"] and summary["processes_died"] == 1
    assert "ZeroDivisionError" in (match.failure or "")
    assert summary["simulated_s"] < 1.0


def _racbot(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "racbot.client.cli", *args], capture_output=True, text=True,
                          timeout=600)


def test_racbot_scrimmage_lockstep_prints_the_summary_as_json():
    out = _racbot("scrimmage", "--lockstep", "--blue", "1", "--yellow", "1", "--duration", "3", "--json",
                  "--strategy-yellow", str(EXAMPLES / "strategy_trivial.py"))
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    for key in ("score", "goals", "halt_still_max_s", "kickoffs", "kickoffs_reached", "processes_died", "robots",
                "speed_x_real_time"):
        assert key in summary
    assert summary["processes_died"] == 0 and set(summary["robots"]) == {"blue/0", "yellow/0"}
    assert "lockstep" in out.stderr


def test_racbot_scrimmage_lockstep_refuses_what_needs_a_network_and_a_strategy_without_steps(tmp_path):
    out = _racbot("scrimmage", "--lockstep", "--view")
    assert out.returncode == 2 and "--view" in out.stderr
    only_play = tmp_path / "only_play.py"
    only_play.write_text("def play(field, team, stop):\n    stop.wait()\n")
    out = _racbot("scrimmage", "--lockstep", "--strategy-blue", str(only_play))
    assert out.returncode == 2 and "class Strategy" in out.stderr


class _KillsTheWorker:
    rate_hz = 10.0

    def __init__(self, field, team):
        self.steps = 0

    def step(self, world):
        import multiprocessing
        import os
        import signal

        self.steps += 1
        if self.steps == 5:
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)


def test_a_match_whose_worker_dies_ends_with_a_summary_that_says_so():
    match = Match(2, 2, _KillsTheWorker, TRIVIAL, duration_s=30.0, seed=0, workers=1)
    summary = match.run()
    assert summary["died"] == ["lockstep worker"] and summary["processes_died"] == 1
    assert "worker" in (match.failure or "") and summary["simulated_s"] < 2.0


class _HaltsItsRobot:
    rate_hz = 10.0

    def __init__(self, field, team):
        self.field, self.team, self.steps = field, team, 0

    def step(self, world):
        self.steps += 1
        robot = self.field.robot(self.team, 0)
        if self.steps == 2:
            robot.send_velocity(1.0, 0.0, ttl=2.0)
        elif self.steps == 8:
            robot.send_halt()


def test_a_strategy_halts_its_robot_with_send_halt_in_a_lockstep_match():
    match = Match(1, 1, _HaltsItsRobot, TRIVIAL, duration_s=3.0, seed=0)
    modes = []
    match.run(progress=lambda t: modes.append((t, match.robots[RobotRef("blue", 0)].state)))
    # Sent at 0.7 s into a 1 m/s setVelocity of 2 s; at 1 s (before the referee's kickoff sends the robots to
    # their places) the robot has braked and holds.
    at_one = next(st for t, st in modes if t >= 1.0)
    assert at_one is not None and at_one.mode in ("halting", "halted"), modes
    assert "send_halt" in str(pytest.raises(LockstepError, match.field.robot("blue", 0).halt).value)
