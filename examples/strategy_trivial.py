"""The simplest strategy that scores: every robot runs for the ball and kicks it at the other goal.

Written only against racbot's public client library.  Each robot drives to
a point behind the ball on the line to the goal, then arms the kicker and
pushes through the ball.  It obeys the referee as the team strategy does.

    racbot strategy examples/strategy_trivial.py --team yellow --connect tcp/127.0.0.1:7447

It decides in steps (``Strategy.step``), so it also plays in simulated
time: ``racbot scrimmage --lockstep``.
"""

from __future__ import annotations

import math
import threading

from racbot.client.api import Field, World
from racbot.client.strategy import run

RATE_HZ = 20.0
HALF_LENGTH = 4.5  # SSL division B, m; a robot's config (field.length_m) says otherwise on another field
BEHIND_M = 0.14


class Strategy:
    """Every robot of the team after the ball, ``rate_hz`` decisions a second."""

    rate_hz = RATE_HZ

    def __init__(self, field: Field, team: str) -> None:
        self.field, self.team = field, team
        self.robots: dict = {}
        self.armed_at: dict = {}
        self.half: float | None = None
        self.t = 0.0

    def step(self, world: World) -> None:
        self.t += 1.0 / RATE_HZ
        team, field = self.team, self.field
        game = world.game
        command = game.command if game is not None else "FORCE_START"
        if command not in ("NORMAL_START", "FORCE_START") or world.ball is None:
            return  # HALT, STOP, kickoffs and placements: stand still and let the referee work
        if self.half is None and any(ref.team == team for ref in world.robots):
            ref = next(ref for ref in world.robots if ref.team == team)
            try:
                length = field.robot(ref.team, ref.id).get_config().get("field.length_m")
            except (TimeoutError, RuntimeError):
                length = None
            self.half = length / 2 if length else HALF_LENGTH
        half = self.half or HALF_LENGTH
        bx, by = world.ball
        defends_positive = (team == "blue") == bool(game is not None and game.blue_on_positive_half)
        goal_x = -half if defends_positive else half
        g = math.hypot(goal_x - bx, by) or 1.0
        ux, uy = (goal_x - bx) / g, -by / g
        for ref, state in world.robots.items():
            if ref.team != team:
                continue
            robot = self.robots.get(ref) or self.robots.setdefault(ref, field.robot(ref.team, ref.id))
            x, y = bx - BEHIND_M * ux, by - BEHIND_M * uy
            d = math.hypot(x - state.pose[0], y - state.pose[1])
            if d < 0.06:
                if self.t - self.armed_at.get(ref, -math.inf) > 1.0:
                    robot.send_kick(4.0, ttl=1.0)
                    self.armed_at[ref] = self.t
                robot.send_position(bx + 0.15 * ux, by + 0.15 * uy, math.atan2(uy, ux), v_max=1.0)
            else:
                robot.send_velocity(min(2.0, 1.5 * d + 0.2), math.atan2(y - state.pose[1], x - state.pose[0]),
                                    ttl=0.3)


def play(field: Field, team: str, stop: threading.Event) -> None:
    run(Strategy(field, team), field, stop)
