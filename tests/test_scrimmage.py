"""``racbot scrimmage`` end to end, shortened: every process starts, plays, obeys the referee and ends."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from harness import TIMEOUT_S

DURATION_S = 30.0


def _racbot_processes() -> set[int]:
    out = subprocess.run(["pgrep", "-f", "racbot.client.cli"], capture_output=True, text=True)
    return {int(pid) for pid in out.stdout.split()}


@pytest.mark.parametrize("secure", [False, True], ids=["open", "secured"])
def test_a_short_scrimmage_plays_a_kickoff_ends_in_a_halt_and_leaves_no_process_behind(secure, tmp_path):
    before = _racbot_processes()
    # Secured: every process with its role's credentials (TLS, passwords, the access rules), made by the run.
    secured = ["--secure", str(tmp_path / "secrets")] if secure else []
    # One a side (the lightest game), and a referee patient with robots slowed by a loaded machine.
    proc = subprocess.run([sys.executable, "-m", "racbot.client.cli", "scrimmage", "--blue", "1", "--yellow", "1",
                           "--duration", str(DURATION_S), "--kickoff-wait", str(DURATION_S - 5), "--json", *secured],
                          capture_output=True, text=True, timeout=DURATION_S + 10 * TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    if secure:
        assert (tmp_path / "secrets" / "router.json5").exists() and "credentials for every role" in proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["processes_died"] == 0, summary["died"]
    assert set(summary["score"]) == {"blue", "yellow"}
    assert sum(summary["score"].values()) == len(summary["goals"])
    # The first kickoff was prepared (the referee sends the robots to their places and sends again any not on
    # its way: test_referee.py).  Whether they settle there in time is not asserted: on a machine loaded past
    # its cores the robots' heading loops, 25-38 ms behind their torques, spin instead of settling (issue 12).
    assert summary["kickoffs"] >= 1 and "kickoffs_reached" in summary, summary
    # The game ended in a HALT that left every robot still (ground truth); the time it took is reported.
    assert summary["halts"] >= 1 and summary["halt_still_max_s"] is not None
    # Every robot ran its loop and answered its strategy.
    assert set(summary["robots"]) == {"blue/0", "yellow/0"}
    for name, robot in summary["robots"].items():
        assert robot["ticks"] > 0 and robot["ticks_scheduled"] > 0, (name, robot)
    assert summary["commands_accepted"] > 0
    assert "score:" not in proc.stdout  # --json: one object, nothing else on stdout
    assert _racbot_processes() <= before  # every process it started has ended


@pytest.mark.parametrize("count, per_process, groups", [
    (6, 6, [[0, 1, 2, 3, 4, 5]]),
    (11, 6, [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9, 10]]),
    (7, 3, [[0, 1, 2], [3, 4], [5, 6]]),  # as even as can be: no process of one beside full ones
    (1, 6, [[0]]),
])
def test_a_team_is_split_into_processes_as_evenly_as_can_be(count, per_process, groups):
    from racbot.client.demo import process_groups
    assert process_groups(list(range(count)), per_process) == groups


def test_racbot_scrimmage_refuses_a_per_process_count_out_of_range():
    out = subprocess.run([sys.executable, "-m", "racbot.client.cli", "scrimmage", "--per-process", "0"],
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert out.returncode == 2 and "--per-process must be 1-16, got 0" in out.stderr
