"""A team strategy for ``racbot scrimmage``, written only against racbot's public client library.

The lowest id keeps goal (when the team has two robots or more), between
the ball and the middle of its goal; the field robot nearest the ball attacks: it drives behind the ball on the line
to the other goal, switches the dribbler on, arms the kicker and pushes
through the ball; the others spread over lanes between the ball and their
own goal, away from every other robot.  It obeys the referee: nothing in
HALT or while the referee prepares a kickoff (it places the robots), at most
1.4 m/s and 0.6 m from the ball under STOP and ball placement.

    racbot strategy examples/strategy_team.py --team blue --connect tcp/127.0.0.1:7447

It decides in steps (``Strategy.step``, 20 a second), so it also plays a
match in simulated time: ``racbot scrimmage --lockstep``.
"""

from __future__ import annotations

import math
import threading

from racbot.client.api import Field, RobotRef, World
from racbot.client.strategy import run

RATE_HZ = 20.0              # decisions a second
BEHIND_M = 0.14             # the attacker's centre behind the ball, on the line to the goal
LINED_UP_M, LINED_UP_RAD = 0.05, 0.25
KICK_SPEED = 5.0            # m/s, under the SSL's 6.5
STOP_DISTANCE_M = 0.6       # from the ball under STOP (the rules say 0.5)
STOP_SPEED = 1.4            # m/s, under the STOP's 1.5
FAR_M = 0.35                # farther than this: steer by velocity; nearer: go to the point
RESEND_M = 0.03             # a point target is sent again only when it moved this much
AVOID_M = 0.45              # other robots nearer than this push the steering away


class _Geometry:
    """The field's size (m): SSL division B until a robot's config says otherwise (see :func:`_learn_field`)."""

    half_length, half_width, goal_half_width = 4.5, 3.0, 0.5


def _learn_field(field: Field, ref: RobotRef) -> _Geometry:
    """The field's size from one of our robots' config (field.length_m, width_m, goal_width_m)."""
    geometry = _Geometry()
    try:
        config = field.robot(ref.team, ref.id).get_config()
    except (TimeoutError, RuntimeError):
        return geometry  # keep division B's
    geometry.half_length = config.get("field.length_m", 2 * geometry.half_length) / 2
    geometry.half_width = config.get("field.width_m", 2 * geometry.half_width) / 2
    geometry.goal_half_width = config.get("field.goal_width_m", 2 * geometry.goal_half_width) / 2
    return geometry


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class _Player:
    """One robot's last commands, so a point target is not re-sent (each new one re-plans the path)."""

    def __init__(self, robot, geometry: _Geometry) -> None:
        self.robot = robot
        self.geometry = geometry
        self.sent: tuple[float, float] | None = None
        self.kick_armed_at = -math.inf
        self.dribbling = False

    def go(self, world: World, x: float, y: float, h: float | None, v_max: float) -> None:
        state = world.robots.get(self.robot.ref)
        if state is None:
            return
        half_l, half_w = self.geometry.half_length, self.geometry.half_width
        x, y = _clamp(x, -half_l + 0.1, half_l - 0.1), _clamp(y, -half_w + 0.1, half_w - 0.1)
        px, py = state.pose[0], state.pose[1]
        dx, dy = x - px, y - py
        d = math.hypot(dx, dy)
        if d > FAR_M:
            # Steer along the way, pushed off the robots in it; slow down as the point nears.
            ux, uy = dx / d, dy / d
            for ref, other in world.robots.items():
                if ref == self.robot.ref:
                    continue
                ox, oy = px - other.pose[0], py - other.pose[1]
                gap = math.hypot(ox, oy)
                if 1e-6 < gap < AVOID_M:
                    push = (AVOID_M - gap) / AVOID_M
                    ux, uy = ux + 1.5 * push * ox / gap, uy + 1.5 * push * oy / gap
            speed = min(v_max, math.sqrt(2.0 * 1.5 * d))
            self.robot.send_velocity(speed, math.atan2(uy, ux), ttl=0.3)
            self.sent = None
        elif self.sent is None or math.hypot(x - self.sent[0], y - self.sent[1]) > RESEND_M:
            self.robot.send_position(x, y, h, v_max=v_max)
            self.sent = (x, y)


class Strategy:
    """One team's decisions: :meth:`step`, ``rate_hz`` times a second."""

    rate_hz = RATE_HZ

    def __init__(self, field: Field, team: str) -> None:
        self.field, self.team = field, team
        self.players: dict[RobotRef, _Player] = {}
        self.geometry: _Geometry | None = None
        self.t = 0.0

    def step(self, world: World) -> None:
        self.t += 1.0 / RATE_HZ
        t, team, field, players = self.t, self.team, self.field, self.players
        game = world.game
        command = game.command if game is not None else "FORCE_START"  # no referee: play
        ours = sorted(ref for ref in world.robots if ref.team == team)
        if ours and self.geometry is None:
            self.geometry = _learn_field(field, ours[0])
        geometry = self.geometry or _Geometry()
        for ref in ours:
            if ref not in players:
                players[ref] = _Player(field.robot(ref.team, ref.id), geometry)
        if command == "HALT" or command.startswith("PREPARE_KICKOFF") or not ours or world.ball is None:
            for p in players.values():
                p.sent = None  # the referee moved them: send afresh afterwards
            return
        stopped = command == "STOP" or command.startswith("BALL_PLACEMENT")
        v_max = STOP_SPEED if stopped else 2.0
        defends_positive = (team == "blue") == bool(game is not None and game.blue_on_positive_half)
        own_x = geometry.half_length if defends_positive else -geometry.half_length
        goal_x = -own_x
        bx, by = world.ball

        # The goalkeeper (with two robots or more): on an arc in front of its goal, between the ball and
        # the goal's middle.
        field_players = ours[1:] if len(ours) > 1 else ours
        if len(ours) > 1:
            ang = math.atan2(by, bx - own_x)
            kx = own_x + 0.3 * math.cos(ang)
            ky = _clamp(0.3 * math.sin(ang), -geometry.goal_half_width + 0.1, geometry.goal_half_width - 0.1)
            players[ours[0]].go(world, kx, ky, math.atan2(by - ky, bx - kx), v_max)

        # The attacker: the field player nearest the ball.
        def dist(ref: RobotRef) -> float:
            s = world.robots[ref]
            return math.hypot(s.pose[0] - bx, s.pose[1] - by)

        attacker = min(field_players, key=dist)
        gx, gy = goal_x - bx, -by
        g = math.hypot(gx, gy) or 1.0
        ux, uy = gx / g, gy / g
        aim = math.atan2(uy, ux)
        p = players[attacker]
        s = world.robots[attacker]
        if stopped:
            away = math.atan2(s.pose[1] - by, s.pose[0] - bx)
            p.go(world, bx + STOP_DISTANCE_M * math.cos(away), by + STOP_DISTANCE_M * math.sin(away), None, v_max)
        else:
            behind = (bx - BEHIND_M * ux, by - BEHIND_M * uy)
            off = math.hypot(s.pose[0] - behind[0], s.pose[1] - behind[1])
            heading_off = abs(math.remainder(s.pose[2] - aim, math.tau))
            if off < LINED_UP_M and heading_off < LINED_UP_RAD:
                if not p.dribbling:
                    p.robot.send_dribble(True)
                    p.dribbling = True
                if t - p.kick_armed_at > 1.0:
                    p.robot.send_kick(KICK_SPEED, ttl=1.0)
                    p.kick_armed_at = t
                p.robot.send_position(bx + 0.15 * ux, by + 0.15 * uy, aim, v_max=1.0)
                p.sent = None
            else:
                p.go(world, *behind, aim, v_max)

        # The rest: lanes across the field, between the ball and their own goal, off the ball under STOP.
        rest = [r for r in field_players if r != attacker]
        for k, ref in enumerate(rest):
            lane = (k + 1) / (len(rest) + 1)
            x = (bx + own_x) / 2 + (0.3 if k % 2 else -0.3) * math.copysign(1.0, goal_x)
            y = -geometry.half_width + 0.4 + lane * (2 * geometry.half_width - 0.8)
            if math.hypot(x - bx, y - by) < STOP_DISTANCE_M + 0.2:
                y += math.copysign(STOP_DISTANCE_M + 0.2, y - by)
            players[ref].go(world, x, y, math.atan2(by - y, bx - x), v_max)
        for ref, player in players.items():
            if ref != attacker and player.dribbling:
                player.robot.send_dribble(False)
                player.dribbling = False


def play(field: Field, team: str, stop: threading.Event) -> None:
    run(Strategy(field, team), field, stop)
