"""The robot's wheels in a ``racbot field`` process, reached over Zenoh.

Torques go out on ``sim/<team>/<id>/torque``; encoder counts come back on
``sim/<team>/<id>/encoder``, stamped with the field's clock and mapped onto
the robot's (:mod:`racbot.server.timebase`).  A process hosting several robots
of a team drives them all through one :class:`TeamDrive`: ``sim/<team>/torques``
out, ``sim/<team>/encoders`` in, one message a tick each way.  See :mod:`racbot.server.drive`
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


class TeamDrive:
    """The wheels of several robots of one team in a ``racbot field`` process, as one bus.

    The field sends every robot of the team in one Encoders a wake
    (``sim/<team>/encoders``); the robots' torques go out together in one Torques a
    tick (``sim/<team>/torques``), when the host calls :meth:`flush` after ticking
    them all.  :meth:`drive` gives each robot its own :class:`Drive`.  A message
    put costs tens of µs whatever its size: one a tick instead of one a robot.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys, team: str) -> None:
        self.team = team
        self._latest: tuple[bytes, float] | None = None
        self._clock = RemoteClock(_ENCODER_CLOCK_WINDOW_S)
        self._members: dict[int, _TeamMember] = {}
        self._pending: dict[int, wire.Torque] = {}
        self.bad_payloads = 0
        self._wall_minus_mono = time.time() - time.monotonic()
        self._pub = stream_publisher(session, keys.sim_torques(team), realtime=True)
        self._sub = session.declare_subscriber(keys.sim_encoders(team), self._on_encoders)

    def drive(self, robot_id: int, hold_s: float | None = None) -> "_TeamMember":
        """Robot ``robot_id``'s drive on this bus (one a robot)."""
        if robot_id in self._members:
            raise ValueError(f"robot {self.team}/{robot_id} already has a drive on this bus")
        member = self._members[robot_id] = _TeamMember(self, robot_id, hold_s)
        return member

    def _on_encoders(self, sample: zenoh.Sample) -> None:
        self._latest = (sample.payload.to_bytes(), time.monotonic())

    def _read(self) -> None:
        """Decode the newest bundle, once, into each member's reading."""
        latest, self._latest = self._latest, None
        if latest is None:
            return
        raw, received_s = latest
        try:
            bundle = wire.Encoders.decode(raw)
        except wire.DecodeError:
            self.bad_payloads += 1
            return
        self._clock.observe(bundle.t, received_s)
        local_t = self._clock.to_local(bundle.t)
        offset = self._wall_minus_mono
        for rid, enc in bundle.robots:
            member = self._members.get(rid)
            if member is not None:
                torque_t = None if enc.torque_t is None else enc.torque_t - offset
                member._reading = EncoderReading(local_t, enc.left, enc.right, enc.kicked, torque_t)
                member.last_data_s = received_s

    def _write(self, robot_id: int, torque: wire.Torque) -> None:
        self._pending[robot_id] = torque

    def flush(self) -> None:
        """Send the torques written since the last flush, in one Torques."""
        if not self._pending:
            return
        pending, self._pending = self._pending, {}
        self._wall_minus_mono = time.time() - time.monotonic()
        self._pub.put(wire.Torques(tuple(pending.items())).encode())

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


class _TeamMember:
    """One robot's :class:`Drive` on a :class:`TeamDrive`."""

    def __init__(self, bus: TeamDrive, robot_id: int, hold_s: float | None) -> None:
        self._bus, self.id, self.hold_s = bus, robot_id, hold_s
        self._reading: EncoderReading | None = None
        self.last_data_s: float | None = None

    def read(self, now_s: float) -> EncoderReading | None:
        self._bus._read()
        return self._reading

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False,
              kick: tuple[int, float] | None = None, dribble: bool = False) -> None:
        self._bus._write(self.id, wire.Torque(time.time(), torque_left_nm, torque_right_nm, brake=brake,
                                              hold=self.hold_s, kick=kick, dribble=dribble))

    def vision(self, now_s: float) -> list[VisionPose]:
        return []

    def close(self) -> None:
        self._bus._members.pop(self.id, None)
