"""The fuzz campaign, shortened: 2,000 malformed and valid messages against real processes.

Runs ``bench/fuzz.py`` (the same campaign as the benchmark, seeded) once for the
module: it starts ``racbot field`` and three ``racbot robot`` on a free
``tcp/127.0.0.1`` port, sends 2,000 messages over every key a robot listens to
(commands, team and all halts, vision, config queries; every 10th one valid),
checks, ends every process it started and prints its results as one JSON
object.  Each test below asserts one of its outcomes.  Every wait inside the
campaign is on an event with a deadline of 15-30 s; nothing here is timed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).resolve().parents[1] / "bench" / "fuzz.py"
# --seconds is a deadline, not a target: on a quiet machine the 2,000 go in a few seconds; on a loaded one the
# robots' blocking command channels slowed the sender to 7-16 a second and 120 s cut the campaign at 1,924.
ARGS = ["--count", "2000", "--rate", "1000", "--seed", "1", "--settle", "20", "--answer-timeout", "15",
        "--arrive-timeout", "30", "--seconds", "600", "--json"]
HARD_LIMIT_S = 900.0  # the campaign ends by itself well before; this only bounds a hang


@pytest.fixture(scope="module")
def campaign() -> dict:
    proc = subprocess.Popen([sys.executable, str(FUZZ), *ARGS], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=FUZZ.parent)
    try:
        out, err = proc.communicate(timeout=HARD_LIMIT_S)
    except subprocess.TimeoutExpired:
        proc.terminate()  # the campaign ends its field and robots on SIGTERM
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"fuzz campaign still running after {HARD_LIMIT_S} s: {err[-2000:]}")
    assert proc.returncode in (0, 1), f"fuzz campaign did not complete (exit {proc.returncode}): {err[-3000:]}"
    result = json.loads(out)
    result["table"] = err
    return result


def _report(campaign: dict) -> str:
    return "\n" + campaign["table"][-4000:]


def test_campaign_sent_every_message(campaign):
    assert campaign["sent"] == campaign["count"] == 2000, _report(campaign)
    # every kind of key was hit
    cats = campaign["categories"]
    assert any(c.startswith("vision/") for c in cats) and any(c.startswith("config/") for c in cats)
    assert any(c.startswith("unknown_command/") for c in cats) and "deep" in cats
    sent = [r["sent"] for r in campaign["robots"].values()]
    assert all(s["direct"] and s["team"] and s["all"] for s in sent), sent


def test_every_robot_survives(campaign):
    dead = {r: (x["last_words"], x["token_lost_after_messages"]) for r, x in campaign["robots"].items()
            if not x["alive"]}
    assert not dead, f"robots dead or without their liveliness token: {dead}" + _report(campaign)


def test_every_robot_still_obeys_a_set_position_within_1cm(campaign):
    failed = {r: (x["obey_reason"], x["obey_error_m"]) for r, x in campaign["robots"].items()
              if not x["obey_obeyed"]}
    assert not failed, f"robots that did not obey: {failed}" + _report(campaign)


def test_every_command_is_answered_or_counted(campaign):
    bad = {r: {"sent": x["sent"]["total"], "answered": x["answered"]["total"],
               "dropped": x["counters"]["dropped_commands"], "unaccounted": x["unaccounted"],
               "over_answered": x["over_answered"]}
           for r, x in campaign["robots"].items() if x["unaccounted"] or x["over_answered"]}
    assert not bad, f"commands neither answered nor counted: {bad}" + _report(campaign)


def test_every_malformed_vision_frame_is_counted(campaign):
    bad = {r: x["vision"] for r, x in campaign["robots"].items() if x["vision"]["unaccounted"]}
    assert not bad, f"malformed frames neither counted bad nor dropped: {bad}" + _report(campaign)


def test_every_config_query_is_answered(campaign):
    bad = {r: x["config"] for r, x in campaign["robots"].items() if x["config"]["replied"] != x["config"]["sent"]}
    assert not bad, f"config queries without a reply: {bad}" + _report(campaign)


def test_bad_input_is_refused_and_changes_no_config(campaign):
    accepted = {r: (x["bad_accepted_categories"], x["config"]["bad_ok_categories"])
                for r, x in campaign["robots"].items() if x["bad_accepted"] or x["config"]["bad_ok"]}
    assert not accepted, f"malformed input accepted: {accepted}" + _report(campaign)
    changed = {r: x["config"]["changed"] for r, x in campaign["robots"].items() if x["config"]["changed"]}
    assert not changed, f"config changed by the campaign: {changed}" + _report(campaign)


def test_events_stay_within_their_size_limit(campaign):
    over = {r: x["events"] for r, x in campaign["robots"].items() if x["events"]["over_limit"]}
    assert not over, f"events over 1024 bytes: {over}" + _report(campaign)
