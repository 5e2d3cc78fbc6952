"""The robot's wheels in a ``racbot field`` process, reached over Zenoh.

Torques go out on ``sim/<team>/<id>/torque``; encoder counts come back on
``sim/<team>/<id>/encoder``, stamped with the field's clock and mapped onto
the robot's (:mod:`racbot.server.timebase`).  See :mod:`racbot.server.drive`
for the interface.
"""

from __future__ import annotations

import threading
import time

import zenoh

from racbot.server.drive import EncoderReading
from racbot.server.geometry import VisionPose
from racbot.server.timebase import RemoteClock
from racbot.wire import codec as wire
from racbot.wire.net import stream_publisher

# The field's encoder stamps are mapped onto our clock over this window (s).
_ENCODER_CLOCK_WINDOW_S = 2.0


class FieldDrive:
    """Wheels simulated by a ``racbot field`` process on the network.

    The encoder callback stores the newest raw payload and its arrival time
    (``time.monotonic()``, the robot's clock); decoding happens in the loop,
    once a tick, for the newest sample only.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys, team: str, robot_id: int,
                 hold_s: float | None = None) -> None:
        self.hold_s = hold_s  # each torque holds this long at the field's motor drivers, then they coast
        self._latest: tuple[bytes, float] | None = None
        self._reading: EncoderReading | None = None
        self._clock = RemoteClock(_ENCODER_CLOCK_WINDOW_S)
        self.bad_payloads = 0
        self._wall_minus_mono = time.time() - time.monotonic()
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
                # The echoed torque stamp is ours (time.time() at write): back to the monotonic clock.
                torque_t = None if enc.torque_t is None else enc.torque_t - self._wall_minus_mono
                self._reading = EncoderReading(self._clock.to_local(enc.t), enc.left, enc.right, enc.kicked, torque_t)
                self.last_data_s = received_s
        return self._reading

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False,
              kick: tuple[int, float] | None = None, dribble: bool = False) -> None:
        wall = time.time()
        self._wall_minus_mono = wall - time.monotonic()
        self._pub.put(wire.Torque(wall, torque_left_nm, torque_right_nm, brake=brake,
                                  hold=self.hold_s, kick=kick, dribble=dribble).encode())

    def vision(self, now_s: float) -> list[VisionPose]:
        return []

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
