"""Torque allocation: body force and moment to wheel torques (errata eqs. 1-2).

Inputs: the body force ``F`` (N) and moment ``M`` (N·m) asked by the
adaptive controller.  Output: ``(τ_left, τ_right)`` in N·m and the scale
applied.  Parameters: wheel radius ``R``, half wheel base ``L``, torque limit.

From ``m v̇ = (τ_l + τ_r)/R`` and ``I ω̇ = L (τ_r − τ_l)/R``::

    τ_l = R (F − M/L) / 2        τ_r = R (F + M/L) / 2

Write the demand as a push ``p = R F / 2`` and a turn ``t = R M / (2 L)``
per wheel (``τ_l = p − t``, ``τ_r = p + t``).  What is guaranteed:

- no wheel exceeds the limit, and a demand within it is met exactly;
- saturated, the busier wheel is exactly at the limit, neither push nor turn
  is more than asked or of the other sign, and the turn keeps at least
  ``min(|t|, limit/2)``: a robot far behind its reference still turns onto
  its path;
- the curvature (``t / p``, the path's) is kept, both scaled by one factor,
  unless that would leave the turn below ``min(|t|, limit/2)``: then the turn
  gets exactly that and the push the rest.  Clipping each wheel alone would
  instead turn a saturated straight-line push into an unwanted turn;
- ``scale`` is the smallest share of push or turn delivered (1 unsaturated);
- the map is continuous (no switching, no torque chatter).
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
    # Rotation keeps its floor; the push gets the rest of the limit (a smaller share than the turn's).
    turn_out = math.copysign(turn_floor, turn)
    push_out = math.copysign(lim - turn_floor, push)
    return Allocation(push_out - turn_out, push_out + turn_out, (lim - turn_floor) / abs(push))


def body_wrench(torque_left_nm: float, torque_right_nm: float, robot: RobotParams) -> tuple[float, float]:
    """The inverse map: (F, M) that wheel torques produce."""
    R, L = robot.wheel_radius_m, robot.half_base_m
    return (torque_left_nm + torque_right_nm) / R, L * (torque_right_nm - torque_left_nm) / R
