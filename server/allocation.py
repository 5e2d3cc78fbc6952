"""Torque allocation: body force and moment to wheel torques (errata eqs. 1-2).

Inputs: the body force ``F`` (N) and moment ``M`` (N·m) asked by the
adaptive controller.  Output: ``(τ_left, τ_right)`` in N·m and the scale
applied.  Parameters: wheel radius ``R``, half wheel base ``L``, torque limit.

From ``m v̇ = (τ_l + τ_r)/R`` and ``I ω̇ = L (τ_r − τ_l)/R``::

    τ_l = R (F − M/L) / 2        τ_r = R (F + M/L) / 2

Saturation keeps the curvature: when a wheel would exceed the limit, *both*
torques are scaled by the same factor, so the ratio of turning to pushing
(the path's curvature) is kept and only the acceleration along it drops.
Clipping each wheel alone would turn a saturated straight-line push into an
unwanted turn.  Rotation is preferred: when a large push would scale the
turning share below ``min(|turn|, limit/2)``, the turn keeps that share and
the push takes what is left, so a robot far behind its reference still turns
onto its path.  The map is continuous (no switching, no torque chatter).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from racbot.server.config import RobotParams


class Allocation(NamedTuple):
    torque_left_nm: float
    torque_right_nm: float
    scale: float

    @property
    def saturated(self) -> bool:
        return self.scale < 1.0


def wheel_torques(force_n: float, moment_nm: float, robot: RobotParams) -> Allocation:
    """Wheel torques for a body force and moment, saturated keeping the curvature."""
    R, L, lim = robot.wheel_radius_m, robot.half_base_m, robot.torque_max_nm
    push = R * force_n / 2
    turn = R * moment_nm / (2 * L)
    peak = abs(push) + abs(turn)
    if peak <= lim:
        return Allocation(push - turn, push + turn, 1.0)
    scale = lim / peak
    turn_floor = min(abs(turn), lim / 2)
    if abs(turn) * scale >= turn_floor:
        return Allocation((push - turn) * scale, (push + turn) * scale, scale)
    # Rotation keeps its floor; the push gets the rest of the limit.
    turn_out = math.copysign(turn_floor, turn)
    push_out = math.copysign(lim - turn_floor, push)
    return Allocation(push_out - turn_out, push_out + turn_out, scale)


def body_wrench(torque_left_nm: float, torque_right_nm: float, robot: RobotParams) -> tuple[float, float]:
    """The inverse map: (F, M) that wheel torques produce."""
    R, L = robot.wheel_radius_m, robot.half_base_m
    return (torque_left_nm + torque_right_nm) / R, L * (torque_right_nm - torque_left_nm) / R
