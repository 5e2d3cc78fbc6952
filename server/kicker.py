"""The kicker and the dribbler: armed and switched by commands, fired by the drive.

A ``kick`` arms the flat kicker at a speed for a ttl; the drive (the motor
board, or the simulated field) fires it the first time the ball is at the
kicker face and reports the id of the last kick it fired.  Each armed kick
has its own id, so a kick fires at most once, however long the ball stays
at the face.  A ``dribble`` switches the dribbler on or off.  Halting, a
halt and a fault disarm the kicker and stop the dribbler: a robot that was
told to stop moves nothing, the ball included.

Sans-I/O like the controller that owns it: times are passed in; outputs
are :attr:`Kicker.kick` (``(id, speed)`` or None) and :attr:`Kicker.dribble`.
"""

from __future__ import annotations

from dataclasses import dataclass

from racbot.wire.commands import Dribble, Kick

REFUSED_STOPPED = "robot is {mode}: the kicker and dribbler work only while it may move"


@dataclass(frozen=True, slots=True)
class _Armed:
    id: int
    speed_mps: float
    expires_s: float
    seq: int | None


class Kicker:
    """The armed kick and the dribbler of one robot; events come out as ``(kind, seq, reason)``."""

    def __init__(self) -> None:
        self._armed: _Armed | None = None
        self.dribble = False
        self._next_id = 1
        self._fired = 0  # the newest kick id the drive says it fired

    @property
    def kick(self) -> tuple[int, float] | None:
        armed = self._armed
        return None if armed is None else (armed.id, armed.speed_mps)

    @property
    def active(self) -> bool:
        return self._armed is not None or self.dribble

    def take(self, now_s: float, command: Kick | Dribble) -> str:
        """Carry out an accepted ``command``; the text of its ``accepted`` event."""
        if isinstance(command, Dribble):
            self.dribble = command.on
            return f"dribbler {'on' if command.on else 'off'}"
        kick_id = max(self._next_id, self._fired + 1)  # never one the drive already fired
        self._next_id = kick_id + 1
        self._armed = _Armed(kick_id, command.speed_mps, now_s + command.ttl_s, command.seq)
        return f"kicker armed at {command.speed_mps:.2f} m/s for {command.ttl_s:.2f} s"

    def stop(self) -> None:
        """Disarm and stop the dribbler (a halt, a fault)."""
        self._armed = None
        self.dribble = False

    def update(self, now_s: float, fired: int) -> list[tuple[str, int | None, str]]:
        """The drive reports ``fired``, the last kick id it fired: ``kicked`` or ``timeout`` events."""
        self._fired = fired
        armed = self._armed
        if armed is None:
            return []
        if fired == armed.id:
            self._armed = None
            return [("kicked", armed.seq, f"kicked at {armed.speed_mps:.2f} m/s")]
        if now_s >= armed.expires_s:
            self._armed = None
            return [("timeout", armed.seq, "kick not fired within its ttl (the ball never reached "
                                            "the kicker face): disarmed")]
        return []
