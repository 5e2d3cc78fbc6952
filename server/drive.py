"""The drive: what the control loop talks to for encoders and torques.

A real motor board implements :class:`Drive` later; today there are two:

- :class:`racbot.server.field_drive.FieldDrive`: the robot's wheels live in a
  ``racbot field`` process; torques go out on ``sim/<team>/<id>/torque`` and
  encoder counts come back on ``sim/<team>/<id>/encoder`` over Zenoh;
- :class:`racbot.sim.field.SimDrive`: the simulated field's physics and
  camera for this one robot, inside the robot process.

This module is the interface only: no Zenoh, no clock.

Every time a drive takes or returns is the caller's clock (the robot's
monotonic clock).  ``write(..., brake=True)`` asks the motor drivers to hold
the wheels still (a fault) instead of applying torques.  ``last_data_s`` is
when the drive last answered, so the loop can tell a drive that went quiet.
A drive may also see the robot (``vision``): the in-process simulation has
its own camera; a field drive returns nothing, vision comes from the network.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from racbot.server.geometry import VisionPose

class EncoderReading(NamedTuple):
    t_s: float  # when the counts were sampled (the caller's clock)
    left: int
    right: int
    kicked: int = 0  # the id of the last kick the kicker fired (0: none)
    torque_t_s: float | None = None  # when the torque driving the wheels at the sample was written (None: unknown)


class Drive(Protocol):
    last_data_s: float | None  # the caller's clock when the drive last answered; None before it ever did
    hold_s: float | None       # a written torque drives at most this long, then the wheels coast (None: until replaced)

    def read(self, now_s: float) -> EncoderReading | None:
        """The newest encoder counts, or None before the first."""

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False,
              kick: tuple[int, float] | None = None, dribble: bool = False) -> None:
        """Apply these wheel torques from now on; ``brake``: hold the wheels still instead.

        ``kick``: the armed kick ``(id, speed m/s)``, fired at most once per id when the
        ball is at the kicker face (None: disarmed); ``dribble``: the dribbler runs."""

    def vision(self, now_s: float) -> list[VisionPose]:
        """Vision poses of this robot the drive itself observed (usually none)."""

    def close(self) -> None: ...
