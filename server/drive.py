"""The drive: what the control loop talks to for encoders and torques.

A real motor board implements :class:`Drive` later; today there are two:

- :class:`FieldDrive` (this module): the robot's wheels live in a ``racbot
  field`` process; torques go out on ``sim/<team>/<id>/torque`` and encoder
  counts come back on ``sim/<team>/<id>/encoder`` over Zenoh;
- ``racbot.sim.drive.SimDrive``: a body and camera inside the robot process.

A drive may also see the robot (``vision``): the in-process simulation has
its own camera; a field drive returns nothing, vision comes from the network.
"""

from __future__ import annotations

import threading
from typing import NamedTuple, Protocol

import zenoh

from racbot.client import wire
from racbot.client.net import stream_publisher
from racbot.server.commands import VisionPose


class EncoderReading(NamedTuple):
    t_s: float  # when the counts were sampled (the caller's clock)
    left: int
    right: int


class Drive(Protocol):
    def read(self, now_s: float) -> EncoderReading | None:
        """The newest encoder counts, or None before the first."""

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float) -> None:
        """Apply these wheel torques from now on."""

    def vision(self, now_s: float) -> list[VisionPose]:
        """Vision poses of this robot the drive itself observed (usually none)."""

    def close(self) -> None: ...


class FieldDrive:
    """Wheels simulated by a ``racbot field`` process on the network."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys, team: str, robot_id: int) -> None:
        self._latest: bytes | None = None  # newest raw payload: the callback only stores it
        self._reading: EncoderReading | None = None
        self.bad_payloads = 0
        self.received = threading.Event()
        self._pub = stream_publisher(session, keys.sim_torque(team, robot_id), realtime=True)
        self._sub = session.declare_subscriber(keys.sim_encoder(team, robot_id), self._on_encoder)

    def _on_encoder(self, sample: zenoh.Sample) -> None:
        # Holding the GIL as briefly as possible keeps the control loop's wake-ups on time;
        # decoding happens in the loop, once a tick, for the newest sample only.
        self._latest = sample.payload.to_bytes()
        self.received.set()

    def read(self, now_s: float) -> EncoderReading | None:
        raw, self._latest = self._latest, None
        if raw is not None:
            try:
                enc = wire.Encoder.decode(raw)
                self._reading = EncoderReading(enc.t, enc.left, enc.right)
            except wire.DecodeError:
                self.bad_payloads += 1
        return self._reading

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float) -> None:
        self._pub.put(wire.Torque(now_s, torque_left_nm, torque_right_nm).encode())

    def vision(self, now_s: float) -> list[VisionPose]:
        return []

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
