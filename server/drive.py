"""The drive: what the control loop talks to for encoders and torques.

A real motor board implements :class:`Drive` later; today there are two:

- :class:`FieldDrive` (this module): the robot's wheels live in a ``racbot
  field`` process; torques go out on ``sim/<team>/<id>/torque`` and encoder
  counts come back on ``sim/<team>/<id>/encoder`` over Zenoh;
- ``racbot.sim.drive.SimDrive``: a body and camera inside the robot process.

Every time a drive takes or returns is the caller's clock (the robot's
monotonic clock).  ``write(..., brake=True)`` asks the motor drivers to hold
the wheels still (a fault) instead of applying torques.  ``last_data_s`` is
when the drive last answered, so the loop can tell a drive that went quiet.
A drive may also see the robot (``vision``): the in-process simulation has
its own camera; a field drive returns nothing, vision comes from the network.
"""

from __future__ import annotations

import threading
import time
from typing import NamedTuple, Protocol

import zenoh

from racbot.client import wire
from racbot.client.net import stream_publisher
from racbot.server.commands import VisionPose
from racbot.server.timebase import RemoteClock

# The field's encoder stamps are mapped onto our clock over this window (s).
_ENCODER_CLOCK_WINDOW_S = 2.0


class EncoderReading(NamedTuple):
    t_s: float  # when the counts were sampled (the caller's clock)
    left: int
    right: int


class Drive(Protocol):
    last_data_s: float | None  # the caller's clock when the drive last answered; None before it ever did

    def read(self, now_s: float) -> EncoderReading | None:
        """The newest encoder counts, or None before the first."""

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False) -> None:
        """Apply these wheel torques from now on; ``brake``: hold the wheels still instead."""

    def vision(self, now_s: float) -> list[VisionPose]:
        """Vision poses of this robot the drive itself observed (usually none)."""

    def close(self) -> None: ...


class FieldDrive:
    """Wheels simulated by a ``racbot field`` process on the network.

    The encoder callback stores the newest raw payload and its arrival time
    (``time.monotonic()``, the robot's clock); decoding happens in the loop,
    once a tick, for the newest sample only.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys, team: str, robot_id: int) -> None:
        self._latest: tuple[bytes, float] | None = None
        self._reading: EncoderReading | None = None
        self._clock = RemoteClock(_ENCODER_CLOCK_WINDOW_S)
        self.bad_payloads = 0
        self.last_data_s: float | None = None
        self.received = threading.Event()
        self._pub = stream_publisher(session, keys.sim_torque(team, robot_id), realtime=True)
        self._sub = session.declare_subscriber(keys.sim_encoder(team, robot_id), self._on_encoder)

    def _on_encoder(self, sample: zenoh.Sample) -> None:
        # Holding the GIL as briefly as possible keeps the control loop's wake-ups on time.
        self._latest = (sample.payload.to_bytes(), time.monotonic())
        self.received.set()

    def read(self, now_s: float) -> EncoderReading | None:
        latest, self._latest = self._latest, None
        if latest is not None:
            raw, received_s = latest
            try:
                enc = wire.Encoder.decode(raw)
            except wire.DecodeError:
                self.bad_payloads += 1
            else:
                self._clock.observe(enc.t, received_s)
                self._reading = EncoderReading(self._clock.to_local(enc.t), enc.left, enc.right)
                self.last_data_s = received_s
        return self._reading

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False) -> None:
        self._pub.put(wire.Torque(time.time(), torque_left_nm, torque_right_nm, brake=brake).encode())

    def vision(self, now_s: float) -> list[VisionPose]:
        return []

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
