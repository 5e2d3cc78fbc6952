"""The game's rules, after the SSL's, sans I/O: no clock, no network (the referee's core).

:class:`Game` keeps the stage, the command in force and its counter, the
score and the clock of play; it judges the ball (a goal, the ball leaving
the field) and schedules what follows: a STOP, the ball placed, the kickoff
prepared (:func:`kickoff_places`), play resumed.  What it needs done outside
(the ball placed, robots sent to their places) it returns as
:class:`Action` values.  ``racbot.client.referee`` runs it on a network.
Units: metres, seconds (``now_s`` monotonic, from the caller).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from racbot.client.values import RobotRef
from racbot.server.config import FieldParams
from racbot.wire.commands import REFEREE_COMMANDS
from racbot.wire.keys import TEAMS, describe

START_PAUSE_S = 1.0       # STOP at the start before the first kickoff is prepared
GOAL_PAUSE_S = 2.0        # STOP after a goal before the ball goes back to the centre
PLACEMENT_PAUSE_S = 2.0   # the ball placed after leaving the field, then FORCE_START
END_PAUSE_S = 2.0         # STOP when the time is up, then HALT
KICKOFF_MAX_S = 15.0      # robots not in their kickoff places by then: NORMAL_START anyway
PLACEMENT_INSET_M = 0.2   # a ball that left the field is placed this far inside its lines
BALL_RADIUS_M = 0.0215    # a goal or an out is the whole ball past the line
KICKOFF_OFFSET_M = 0.2    # the kicker's centre behind the centre spot


def _defends_positive(team: str, blue_on_positive_half: bool) -> bool:
    return (team == "blue") == blue_on_positive_half


def kickoff_places(field: FieldParams, robots: list[RobotRef], kicking: str,
                   blue_on_positive_half: bool = False,
                   at: Mapping[RobotRef, tuple[float, float]] | None = None) -> dict[RobotRef, tuple[float, float, float]]:
    """Where each robot stands for a kickoff: every team in its own half, facing the other goal.

    Each team's lowest id keeps goal; the kicking team's next one (its only
    one, if alone) stands KICKOFF_OFFSET_M behind the centre spot; the rest
    stand in rows of three outside the centre circle.  Given where the robots
    are (``at``), a team's field players share its field places out so that
    no swap of two of them would shorten their squared distances (:func:`_closer`):
    two robots never drive head on through each other's place to their own,
    where each would block the other.
    """
    places: dict[RobotRef, tuple[float, float, float]] = {}
    half_l, half_w = field.length_m / 2, field.width_m / 2
    for team in TEAMS:
        ids = sorted(r.id for r in robots if r.team == team)
        if not ids:
            continue
        s = 1.0 if _defends_positive(team, blue_on_positive_half) else -1.0
        facing = math.pi if s > 0 else 0.0
        rest = list(ids)
        players, spots = [], []  # the field players and their places, in id order
        if team == kicking:
            players.append(rest.pop(1 if len(rest) > 1 else 0))
            spots.append((s * KICKOFF_OFFSET_M, 0.0, facing))
        if rest:
            places[RobotRef(team, rest.pop(0))] = (s * (half_l - 0.3), 0.0, facing)
        for k, rid in enumerate(rest):
            row, col = divmod(k, 3)
            players.append(rid)
            spots.append((s * min(1.0 + 0.8 * row, half_l - 0.6), (col - 1) * half_w / 2, facing))
        if at is not None and all(RobotRef(team, rid) in at for rid in players):
            spots = _closer([at[RobotRef(team, rid)] for rid in players], spots)
        places.update((RobotRef(team, rid), spot) for rid, spot in zip(players, spots))
    return places


def _closer(starts: list[tuple[float, float]], spots: list[tuple[float, float, float]]
            ) -> list[tuple[float, float, float]]:
    """``spots`` given out again to the robots at ``starts``: any two swapped while that shortens the sum of
    their squared distances (it strictly falls, so this ends).  Two robots driving head on to each other's
    side never remain: swapping their places shortens both."""
    spots = list(spots)

    def cost(i: int, spot: tuple[float, float, float]) -> float:
        return (starts[i][0] - spot[0]) ** 2 + (starts[i][1] - spot[1]) ** 2
    improved = True
    while improved:
        improved = False
        for i in range(len(spots)):
            for j in range(i + 1, len(spots)):
                if cost(i, spots[j]) + cost(j, spots[i]) < cost(i, spots[i]) + cost(j, spots[j]) - 1e-12:
                    spots[i], spots[j] = spots[j], spots[i]
                    improved = True
    return spots


@dataclass(frozen=True, slots=True)
class Goal:
    team: str          # who scored
    game_s: float      # when, in game seconds from the start of play


@dataclass(frozen=True, slots=True)
class Action:
    """What the referee's edge does for the game: ``place_ball`` at ``at``, or ``kickoff`` for ``team``."""

    kind: str
    at: tuple[float, float] | None = None
    team: str | None = None


@dataclass
class Game:
    """The game's state and rules; call :meth:`update` often (monotonic ``now_s``)."""

    field: FieldParams
    duration_s: float
    now_s: float
    blue_on_positive_half: bool = False
    kickoff_max_s: float = KICKOFF_MAX_S  # robots not in place by then: NORMAL_START anyway
    stage: str = "NORMAL_FIRST_HALF_PRE"
    command: str = "HALT"
    counter: int = 0
    placement: tuple[float, float] | None = None
    score: dict[str, int] = field(default_factory=lambda: {"blue": 0, "yellow": 0})
    goals: list[Goal] = field(default_factory=list)
    kickoffs: int = 0
    kickoffs_reached: int = 0
    history: list[tuple[float, str, str]] = field(default_factory=list)  # (game s, command, why)

    def __post_init__(self) -> None:
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration_s!r}")
        self.time_left = float(self.duration_s)
        self.command_s = self.now_s
        self._last_s = self.now_s
        self._due: tuple[float, str, tuple[Action, ...]] | None = None  # the next command it gives itself

    # -- what is published ----------------------------------------------------------

    @property
    def next_command(self) -> str | None:
        if self.command.startswith("PREPARE_KICKOFF"):
            return "NORMAL_START"
        return self._due[1] if self._due is not None else None

    @property
    def game_s(self) -> float:
        return self.duration_s - self.time_left

    @property
    def last_s(self) -> float:
        """The time of the last update."""
        return self._last_s

    # -- commands ---------------------------------------------------------------------

    def _give(self, now_s: float, command: str, why: str, placement: tuple[float, float] | None = None) -> None:
        self.command, self.placement = command, placement
        self.counter += 1
        self.command_s = now_s
        self.history.append((round(self.game_s, 3), command, why))
        if command.startswith("PREPARE_KICKOFF"):
            self.kickoffs += 1
        if command in ("NORMAL_START", "FORCE_START") and self.stage == "NORMAL_FIRST_HALF_PRE":
            self.stage = "NORMAL_FIRST_HALF"

    def _schedule(self, at_s: float, command: str, *actions: Action) -> None:
        self._due = (at_s, command, actions)

    def start(self, now_s: float) -> list[Action]:
        """Begin play: STOP, then the first kickoff (blue's) prepared START_PAUSE_S later."""
        if self.stage != "NORMAL_FIRST_HALF_PRE":
            return []
        self.stage = "NORMAL_FIRST_HALF"
        self._give(now_s, "STOP", "the game starts")
        self._schedule(now_s + START_PAUSE_S, "PREPARE_KICKOFF_BLUE",
                       Action("place_ball", at=(0.0, 0.0)), Action("kickoff", team="blue"))
        return []

    def order(self, now_s: float, command: str, placement: tuple[float, float] | None = None) -> list[Action]:
        """A person's command (the page, ``racbot send referee``): given at once.

        It replaces whatever the referee had scheduled: after a HALT, STOP or
        BALL_PLACEMENT the game waits for a person's next command; a
        PREPARE_KICKOFF places the robots and starts when they are in place;
        NORMAL_START and FORCE_START hand the game back to the referee.
        Raises ValueError (the reason) for one that cannot be given now.
        """
        if command not in REFEREE_COMMANDS:
            raise ValueError(f"unknown referee command {describe(command)}")
        if command.startswith("BALL_PLACEMENT") != (placement is not None):
            raise ValueError("a placement [x, y] goes with BALL_PLACEMENT_* and only with them")
        if self.stage == "POST_GAME" and command not in ("HALT", "STOP"):
            raise ValueError("the game is over: only HALT and STOP can be given")
        if placement is not None and not self.field.contains(*placement):
            raise ValueError(f"placement ({placement[0]:.2f}, {placement[1]:.2f}) m is outside the field")
        self._due = None
        self._give(now_s, command, "a person's command", placement)
        actions: list[Action] = []
        if placement is not None:
            actions.append(Action("place_ball", at=placement))
        if command.startswith("PREPARE_KICKOFF"):
            team = command.rsplit("_", 1)[1].lower()
            actions += [Action("place_ball", at=(0.0, 0.0)), Action("kickoff", team=team)]
        return actions

    # -- the referee's own judgement -------------------------------------------------------

    def update(self, now_s: float, ball: tuple[float, float] | None, in_place: bool = False) -> list[Action]:
        """Advance to ``now_s``: the clock, what was scheduled, the ball's goals and outs, the kickoff."""
        dt = max(0.0, now_s - self._last_s)
        self._last_s = now_s
        actions: list[Action] = []
        if self.stage == "NORMAL_FIRST_HALF" and self.command != "HALT":
            self.time_left = max(0.0, self.time_left - dt)
            if self.time_left == 0.0:
                self.stage = "POST_GAME"
                self._give(now_s, "STOP", "the time is up")
                self._schedule(now_s + END_PAUSE_S, "HALT")
        if self._due is not None and now_s >= self._due[0]:
            _, command, scheduled = self._due
            self._due = None
            placement = next((a.at for a in scheduled if a.kind == "place_ball"), None)
            self._give(now_s, command, "the referee goes on",
                       placement if command.startswith("BALL_PLACEMENT") else None)
            actions += scheduled
        if self.command in ("NORMAL_START", "FORCE_START") and ball is not None and self.stage == "NORMAL_FIRST_HALF":
            actions += self._judge(now_s, ball)
        elif self.command.startswith("PREPARE_KICKOFF") and self._due is None:
            if in_place or now_s - self.command_s >= self.kickoff_max_s:
                self.kickoffs_reached += bool(in_place)
                self._give(now_s, "NORMAL_START", "robots in their kickoff places" if in_place
                           else f"robots not in place after {self.kickoff_max_s:g} s")
        return actions

    def _judge(self, now_s: float, ball: tuple[float, float]) -> list[Action]:
        x, y = ball
        line, touch, post = self.field.length_m / 2, self.field.width_m / 2, self.field.goal_width_m / 2
        if abs(x) > line + BALL_RADIUS_M and abs(y) < post:
            defending = next(t for t in TEAMS if _defends_positive(t, self.blue_on_positive_half) == (x > 0))
            scorer = "yellow" if defending == "blue" else "blue"
            self.score[scorer] += 1
            self.goals.append(Goal(scorer, round(self.game_s, 3)))
            self._give(now_s, "STOP", f"goal for {scorer}")
            self._schedule(now_s + GOAL_PAUSE_S, f"PREPARE_KICKOFF_{defending.upper()}",
                           Action("place_ball", at=(0.0, 0.0)), Action("kickoff", team=defending))
            return []
        if abs(x) > line + BALL_RADIUS_M or abs(y) > touch + BALL_RADIUS_M:
            # The free kick goes to the team whose half the ball left by (who touched it last is not seen).
            team = next(t for t in TEAMS if _defends_positive(t, self.blue_on_positive_half) == (x > 0))
            at = (max(-line + PLACEMENT_INSET_M, min(line - PLACEMENT_INSET_M, x)),
                  max(-touch + PLACEMENT_INSET_M, min(touch - PLACEMENT_INSET_M, y)))
            self._give(now_s, f"BALL_PLACEMENT_{team.upper()}", "the ball left the field", at)
            self._schedule(now_s + PLACEMENT_PAUSE_S, "FORCE_START")
            return [Action("place_ball", at=at)]
        return []

    def summary(self) -> dict[str, object]:
        return {"score": dict(self.score), "goals": [{"team": g.team, "time": g.game_s} for g in self.goals],
                "kickoffs": self.kickoffs, "kickoffs_reached": self.kickoffs_reached, "stage": self.stage,
                "commands": len(self.history)}


