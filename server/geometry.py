"""Planar geometry shared by every block: poses, the angle wrap, named indices, vision poses.

Frame: the field frame has its origin at the field centre, +x towards the
yellow goal, heading ``h`` counter-clockwise from +x, wrapped to (-π, π].
Units: metres and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to (-π, π].

    >>> wrap_angle(math.pi) == math.pi
    True
    >>> wrap_angle(-math.pi) == math.pi
    True
    """
    if -math.pi < angle_rad <= math.pi:
        return angle_rad
    wrapped = math.fmod(angle_rad + math.pi, TWO_PI)
    if wrapped <= 0.0:
        wrapped += TWO_PI
    return wrapped - math.pi


class StateIndex(IntEnum):
    """Index of each component in a pose vector ``[x, y, h]``."""

    X = 0
    Y = 1
    H = 2


class Pose(NamedTuple):
    """A pose in the field frame: metres, metres, radians."""

    x: float
    y: float
    h: float

    def distance_to(self, other: "Pose") -> float:
        return math.hypot(other.x - self.x, other.y - self.y)


def pose_error(robot: Pose, target: Pose) -> Pose:
    """The target expressed in the robot's frame (the paper's eq. 9, corrected).

    ``x_e = cos h (x_d − x) + sin h (y_d − y)``,
    ``y_e = −sin h (x_d − x) + cos h (y_d − y)``, ``h_e = wrap(h_d − h)``.
    ``x_e > 0`` means the target is ahead, ``y_e > 0`` that it is on the left.
    """
    dx = target.x - robot.x
    dy = target.y - robot.y
    c = math.cos(robot.h)
    s = math.sin(robot.h)
    return Pose(c * dx + s * dy, -s * dx + c * dy, wrap_angle(target.h - robot.h))


@dataclass(frozen=True, slots=True)
class VisionPose:
    """One vision detection of this robot: its pose at ``t_capture_s`` (the controller's clock)."""

    t_capture_s: float
    x: float
    y: float
    h: float

    def __post_init__(self) -> None:
        for name in ("t_capture_s", "x", "y", "h"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"VisionPose: {name} must be a finite number, got {value!r}")
