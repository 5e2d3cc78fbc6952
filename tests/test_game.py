"""The referee's rules (racbot.client.game), sans I/O: the game's course for a ball put where a test says."""

from __future__ import annotations

import math

import pytest

from racbot.client.game import (GOAL_PAUSE_S, KICKOFF_MAX_S, PLACEMENT_PAUSE_S, START_PAUSE_S, Action, Game,
                                kickoff_places)
from racbot.client.values import RobotRef
from racbot.server.config import FieldParams
from racbot.wire.commands import game_rule

FIELD = FieldParams()  # SSL division B: 9 x 6 m, goals 1 m wide
CENTRE = (0.0, 0.0)


def _played(game: Game, t: float, ball=CENTRE, in_place=False, step=0.025) -> list[Action]:
    """Update the game every ``step`` (the referee's 40 Hz) until ``t``; every action it asked for."""
    actions = []
    now = game.last_s
    while now < t - 1e-9:
        now = min(t, now + step)
        actions += game.update(now, ball, in_place)
    return actions


def _kicked_off(game: Game) -> float:
    """Start a game and play its first kickoff with every robot in place; the time play began."""
    game.start(0.0)
    _played(game, START_PAUSE_S + 0.5, in_place=True)
    assert game.command == "NORMAL_START"
    return game.last_s


def test_a_game_starts_with_a_stop_then_blues_kickoff_prepared_then_started_once_robots_are_in_place():
    game = Game(FIELD, 60.0, 0.0)
    assert (game.stage, game.command, game.counter) == ("NORMAL_FIRST_HALF_PRE", "HALT", 0)
    game.start(0.0)
    assert (game.stage, game.command, game.counter) == ("NORMAL_FIRST_HALF", "STOP", 1)
    assert game.next_command == "PREPARE_KICKOFF_BLUE"
    actions = _played(game, START_PAUSE_S + 0.1)
    assert game.command == "PREPARE_KICKOFF_BLUE" and game.counter == 2 and game.next_command == "NORMAL_START"
    assert Action("place_ball", at=CENTRE) in actions and Action("kickoff", team="blue") in actions
    _played(game, 5.0)  # robots not in place yet: it waits
    assert game.command == "PREPARE_KICKOFF_BLUE"
    _played(game, 5.1, in_place=True)
    assert game.command == "NORMAL_START" and game.counter == 3
    assert (game.kickoffs, game.kickoffs_reached) == (1, 1)


def test_a_kickoff_whose_robots_never_get_in_place_starts_anyway_and_is_counted_as_not_reached():
    game = Game(FIELD, 60.0, 0.0)
    game.start(0.0)
    _played(game, START_PAUSE_S + KICKOFF_MAX_S + 0.1)
    assert game.command == "NORMAL_START" and (game.kickoffs, game.kickoffs_reached) == (1, 0)
    assert "not in place" in game.history[-1][2]


@pytest.mark.parametrize("blue_on_positive_half, x, scorer, conceder", [
    (False, 4.6, "blue", "yellow"),    # yellow defends +x: the ball in the +x goal is blue's goal
    (False, -4.6, "yellow", "blue"),
    (True, 4.6, "yellow", "blue"),
])
def test_a_goal_is_scored_once_then_stop_then_the_conceding_teams_kickoff(blue_on_positive_half, x, scorer, conceder):
    game = Game(FIELD, 60.0, 0.0, blue_on_positive_half=blue_on_positive_half)
    start = _kicked_off(game)
    _played(game, start + 3.0, ball=(x * 0.5, 0.1))
    _played(game, start + 3.5, ball=(x, 0.1))  # in the goal, and it stays there a while
    assert game.score == {scorer: 1, conceder: 0}
    assert game.command == "STOP" and game.next_command == f"PREPARE_KICKOFF_{conceder.upper()}"
    assert len(game.goals) == 1 and game.goals[0].team == scorer
    assert game.goals[0].game_s == pytest.approx(start + 3.0, abs=0.05)
    actions = _played(game, start + 3.5 + GOAL_PAUSE_S, ball=(x, 0.1))
    assert game.command == f"PREPARE_KICKOFF_{conceder.upper()}"
    assert actions == [Action("place_ball", at=CENTRE), Action("kickoff", team=conceder)]
    assert game.score[scorer] == 1  # the ball still in the goal is not a second goal


@pytest.mark.parametrize("ball, placed", [
    ((1.0, 3.05), (1.0, 2.8)),      # over the touch line
    ((4.6, 1.0), (4.3, 1.0)),       # over the goal line, beside the goal
    ((-4.7, -3.2), (-4.3, -2.8)),   # over the corner
])
def test_a_ball_out_of_the_field_is_placed_inside_then_play_resumes(ball, placed):
    game = Game(FIELD, 60.0, 0.0)
    start = _kicked_off(game)
    actions = _played(game, start + 1.0, ball=ball)
    assert game.command.startswith("BALL_PLACEMENT_") and game.placement == pytest.approx(placed)
    assert [a.kind for a in actions] == ["place_ball"] and actions[0].at == pytest.approx(placed)
    assert game.score == {"blue": 0, "yellow": 0}
    assert game_rule(game.command, silent=False) == "stop"  # robots keep to the STOP speed meanwhile
    _played(game, start + 1.0 + PLACEMENT_PAUSE_S, ball=placed)
    assert game.command == "FORCE_START"


def test_a_ball_on_the_line_is_still_in_play():
    game = Game(FIELD, 60.0, 0.0)
    start = _kicked_off(game)
    _played(game, start + 1.0, ball=(4.5, 0.2))     # on the goal line, inside the goal's width
    _played(game, start + 2.0, ball=(1.0, 3.0))     # on the touch line
    assert game.command == "NORMAL_START" and game.score == {"blue": 0, "yellow": 0}


def test_the_clock_runs_except_in_halt_and_the_game_ends_with_a_stop_then_halt():
    game = Game(FIELD, 10.0, 0.0)
    start = _kicked_off(game)
    left = game.time_left
    assert left == pytest.approx(10.0 - start, abs=0.03)
    game.order(start, "HALT")
    _played(game, start + 5.0)
    assert game.time_left == pytest.approx(left)
    game.order(start + 5.0, "FORCE_START")
    _played(game, start + 5.0 + left + 0.1)
    assert (game.stage, game.command, game.time_left) == ("POST_GAME", "STOP", 0.0)
    _played(game, start + 5.0 + left + 3.0)
    assert game.command == "HALT"
    with pytest.raises(ValueError, match="the game is over"):
        game.order(game.last_s, "NORMAL_START")


def test_a_persons_command_is_given_at_once_and_replaces_what_the_referee_had_scheduled():
    game = Game(FIELD, 60.0, 0.0)
    game.start(0.0)
    counter = game.counter
    game.order(0.1, "HALT")
    assert game.command == "HALT" and game.counter == counter + 1 and game.next_command is None
    _played(game, 5.0)
    assert game.command == "HALT"  # the scheduled kickoff was cancelled: the person decides
    actions = game.order(5.0, "BALL_PLACEMENT_YELLOW", (1.0, -1.0))
    assert actions == [Action("place_ball", at=(1.0, -1.0))] and game.placement == (1.0, -1.0)
    actions = game.order(6.0, "PREPARE_KICKOFF_YELLOW")
    assert Action("kickoff", team="yellow") in actions
    _played(game, 6.5, in_place=True)
    assert game.command == "NORMAL_START"


@pytest.mark.parametrize("command, placement, reason", [
    ("PENALTY", None, "unknown referee command 'PENALTY'"),
    ("BALL_PLACEMENT_BLUE", None, "placement"),
    ("STOP", (0.0, 0.0), "placement"),
    ("BALL_PLACEMENT_BLUE", (6.0, 0.0), "outside the field"),
])
def test_a_command_that_cannot_be_given_is_refused_with_the_reason_and_changes_nothing(command, placement, reason):
    game = Game(FIELD, 60.0, 0.0)
    game.start(0.0)
    before = (game.command, game.counter)
    with pytest.raises(ValueError, match=reason):
        game.order(0.5, command, placement)
    assert (game.command, game.counter) == before


@pytest.mark.parametrize("blue, yellow", [(1, 1), (2, 1), (6, 6), (11, 11)])
@pytest.mark.parametrize("kicking", ["blue", "yellow"])
def test_kickoff_places_put_each_team_in_its_own_half_apart_and_only_the_kicker_near_the_ball(blue, yellow, kicking):
    robots = [RobotRef("blue", i) for i in range(blue)] + [RobotRef("yellow", i) for i in range(yellow)]
    places = kickoff_places(FIELD, robots, kicking, blue_on_positive_half=False)
    assert set(places) == set(robots)
    for ref, (x, y, h) in places.items():
        own_half = x > 0 if ref.team == "yellow" else x < 0
        assert own_half and abs(x) < FIELD.length_m / 2 and abs(y) < FIELD.width_m / 2
        assert math.cos(h) == pytest.approx(1.0 if ref.team == "blue" else -1.0)  # facing the other goal
    near = [ref for ref, (x, y, _) in places.items() if math.hypot(x, y) < 0.5]  # the centre circle
    assert len(near) == 1 and near[0].team == kicking
    spots = list(places.values())
    gaps = [math.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(spots) for b in spots[i + 1:]]
    assert not gaps or min(gaps) > 0.4  # room for two 0.18 m robots and a pass between


def test_kickoff_places_go_to_the_nearer_robots_so_none_drive_head_on_into_each_other():
    """Seen in a real-time 6 v 6 (seed 0): blue/1, sent by id to the kicker's spot (-0.2, 0), stood at
    (-0.97, 0) behind blue/3, sent to (-1.0, 0) from (-0.8, 0): each blocked the other for the whole
    preparation.  Given where the robots are, the places are shared out so that no two swap through
    each other: the nearer robot takes the nearer place, and the same places are all taken."""
    robots = [RobotRef("blue", i) for i in range(6)] + [RobotRef("yellow", i) for i in range(6)]
    by_id = kickoff_places(FIELD, robots, "blue")
    assert by_id[RobotRef("blue", 1)][:2] == (-0.2, 0.0) and by_id[RobotRef("blue", 3)][:2] == (-1.0, 0.0)
    at = {ref: (x, y) for ref, (x, y, _h) in by_id.items()}
    at[RobotRef("blue", 1)], at[RobotRef("blue", 3)] = (-0.97, -0.02), (-0.8, 0.01)
    places = kickoff_places(FIELD, robots, "blue", at=at)
    assert places[RobotRef("blue", 3)][:2] == (-0.2, 0.0) and places[RobotRef("blue", 1)][:2] == (-1.0, 0.0)
    assert sorted(places.values()) == sorted(by_id.values())
    assert places[RobotRef("blue", 0)] == by_id[RobotRef("blue", 0)]  # the keeper keeps goal
    for team in ("blue", "yellow"):  # no pair whose swap would shorten their squared distances
        mine = [ref for ref in places if ref.team == team and ref.id != 0]
        for a in mine:
            for b in mine:
                pa, pb = places[a], places[b]
                d = (at[a][0] - at[b][0]) * (pa[0] - pb[0]) + (at[a][1] - at[b][1]) * (pa[1] - pb[1])
                assert d >= -1e-12, (a, b)


def test_on_division_a_the_goals_are_at_six_metres_and_eleven_a_side_fit_their_halves():
    from racbot.server.config import DIVISIONS

    a = DIVISIONS["A"]
    assert (a.length_m, a.width_m, a.goal_width_m) == (12.0, 9.0, 1.8)
    game = Game(a, 60.0, 0.0)
    start = _kicked_off(game)
    _played(game, start + 1.0, ball=(4.6, 0.1))    # a goal on division B's field, in play on A's
    assert game.score == {"blue": 0, "yellow": 0} and game.command == "NORMAL_START"
    _played(game, start + 2.0, ball=(6.05, 0.8))   # past A's goal line, inside its 1.8 m goal
    assert game.score == {"blue": 1, "yellow": 0}
    robots = [RobotRef(t, i) for t in ("blue", "yellow") for i in range(11)]
    for ref, (x, y, _) in kickoff_places(a, robots, "yellow").items():
        assert (x < 0 if ref.team == "blue" else x > 0) and abs(x) < 6.0 and abs(y) < 4.5


def test_the_placer_swaps_two_robots_that_passed_each_other_on_the_way_to_their_places():
    """In a lockstep 6 v 6 (seed 0) blue/1 overtook blue/2 on the line y = -1.5: each then stood between
    the other and its place for the rest of the preparation.  Sent again, the places are shared out
    from where the robots are now, and the two swap."""
    import threading
    from types import SimpleNamespace

    from racbot.client.referee import Placer

    poses = {RobotRef("blue", i): (-4.2 + i, 0.5 * i) for i in range(3)}
    sent: list[tuple[RobotRef, float, float]] = []

    class _Robot:
        def __init__(self, ref):
            self.ref = ref

        @property
        def state(self):
            return SimpleNamespace(pose=(*poses[self.ref], 0.0), vel=(0.0, 0.0), target=targets.get(self.ref))

        def send_position(self, x, y, h=None):
            targets[self.ref] = (x, y)
            sent.append((self.ref, x, y))
    targets: dict[RobotRef, tuple[float, float]] = {}
    field = SimpleNamespace(robots=lambda timeout=0.0: list(poses), robot=lambda team, rid: _Robot(RobotRef(team, rid)))
    game = SimpleNamespace(command="PREPARE_KICKOFF_YELLOW", counter=7, field=FIELD, blue_on_positive_half=False)
    placer = Placer(field, game, threading.Lock())
    placer.place_again()  # the first call places them for this command
    first = dict(placer.places)
    one, two = RobotRef("blue", 1), RobotRef("blue", 2)
    (x1, y1), (x2, y2) = first[one][:2], first[two][:2]
    # Each has passed the other: it stands just beyond the other's place, on the way to its own.
    poses[one], poses[two] = (x2 + 0.2 * (x2 - x1), y2 + 0.2 * (y2 - y1)), (x1 + 0.2 * (x1 - x2), y1 + 0.2 * (y1 - y2))
    sent.clear()
    placer.place_again()
    assert placer.places[one] == first[two] and placer.places[two] == first[one]
    assert {(ref, x, y) for ref, x, y in sent} == {(one, *first[two][:2]), (two, *first[one][:2])}
