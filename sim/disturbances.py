"""Scripted disturbances: what the world does to a robot, and when.

Each disturbance is a frozen value with a time window in simulated seconds;
a :class:`Script` holds any number of them and answers, for a physics step
``(t, t + dt]``, the :class:`~racbot.sim.body.Effects` on the body.

- :class:`BlockedWheel`: a hand or an obstacle holds one wheel (Fig. 3B).
- :class:`CableDrag`: a constant force pulling towards an anchor point, like
  the power cable of the paper's test rig (Fig. 3A).
- :class:`Push`: an impulse (N·s) in the field frame at one instant.
- :class:`WheelSlip`: a wheel spins on a slippery patch, ``ratio`` in [0, 1).

Units: seconds, newtons, newton-seconds, metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Literal

from racbot.server.geometry import Pose
from racbot.sim.body import NO_EFFECTS, Effects

Side = Literal["left", "right"]


def _check_window(name: str, t_start_s: float, t_end_s: float) -> None:
    if not (math.isfinite(t_start_s) and math.isfinite(t_end_s)) or t_end_s < t_start_s:
        raise ValueError(f"{name}: need finite t_start_s <= t_end_s, got {t_start_s!r}, {t_end_s!r}")


def _check_side(name: str, side: str) -> None:
    if side not in ("left", "right"):
        raise ValueError(f"{name}: side must be 'left' or 'right', got {side!r}")


@dataclass(frozen=True, slots=True)
class BlockedWheel:
    side: Side
    t_start_s: float
    t_end_s: float

    def __post_init__(self) -> None:
        _check_side("BlockedWheel", self.side)
        _check_window("BlockedWheel", self.t_start_s, self.t_end_s)


@dataclass(frozen=True, slots=True)
class CableDrag:
    force_n: float
    anchor_x_m: float
    anchor_y_m: float
    t_start_s: float = 0.0
    t_end_s: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.force_n) and self.force_n >= 0):
            raise ValueError(f"CableDrag: force_n must be finite and >= 0, got {self.force_n!r}")
        if not (math.isfinite(self.t_start_s) and self.t_end_s >= self.t_start_s):
            raise ValueError("CableDrag: need finite t_start_s <= t_end_s")


@dataclass(frozen=True, slots=True)
class Push:
    t_s: float
    impulse_x_ns: float
    impulse_y_ns: float
    angular_impulse_nms: float = 0.0

    def __post_init__(self) -> None:
        values = (self.t_s, self.impulse_x_ns, self.impulse_y_ns, self.angular_impulse_nms)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("Push: every value must be finite")


@dataclass(frozen=True, slots=True)
class WheelSlip:
    side: Side
    ratio: float
    t_start_s: float
    t_end_s: float

    def __post_init__(self) -> None:
        _check_side("WheelSlip", self.side)
        _check_window("WheelSlip", self.t_start_s, self.t_end_s)
        if not 0.0 <= self.ratio < 1.0:
            raise ValueError(f"WheelSlip: ratio must be in [0, 1), got {self.ratio!r}")


Disturbance = BlockedWheel | CableDrag | Push | WheelSlip


class Script:
    """A time-ordered set of disturbances for one robot."""

    def __init__(self, disturbances: Iterable[Disturbance] = ()) -> None:
        self.items: list[Disturbance] = list(disturbances)

    def add(self, disturbance: Disturbance) -> None:
        self.items.append(disturbance)

    def effects(self, t_s: float, dt_s: float, pose: Pose) -> Effects:
        """The effects during the step (t_s, t_s + dt_s] on a robot at ``pose``."""
        if not self.items:
            return NO_EFFECTS
        out = Effects()
        end = t_s + dt_s
        fx = fy = 0.0
        ix = iy = 0.0
        for d in self.items:
            if isinstance(d, Push):
                if t_s < d.t_s <= end:
                    ix += d.impulse_x_ns
                    iy += d.impulse_y_ns
                    out.angular_impulse_nms += d.angular_impulse_nms
            elif d.t_start_s < end and t_s < d.t_end_s:
                if isinstance(d, BlockedWheel):
                    if d.side == "left":
                        out.blocked_left = True
                    else:
                        out.blocked_right = True
                elif isinstance(d, WheelSlip):
                    if d.side == "left":
                        out.slip_left = max(out.slip_left, d.ratio)
                    else:
                        out.slip_right = max(out.slip_right, d.ratio)
                elif isinstance(d, CableDrag):
                    dx, dy = d.anchor_x_m - pose.x, d.anchor_y_m - pose.y
                    dist = math.hypot(dx, dy)
                    if dist > 1e-9:
                        fx += d.force_n * dx / dist
                        fy += d.force_n * dy / dist
        out.force_world_n = (fx, fy)
        out.impulse_world_ns = (ix, iy)
        return out

