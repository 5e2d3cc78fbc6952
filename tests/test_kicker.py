"""The kicker and the dribbler: the commands, the controller's arming, the contact physics, end to end.

Physics tests step :class:`~racbot.sim.contact.ContactPhysics` directly
(one robot, the SSL ball); controller tests tick a
:class:`~racbot.server.controller.Controller` with the drive's ``kicked``
report faked; the end-to-end test drives a controller against the MuJoCo
field in lockstep, whose robot is the contact model's, not the controller's.
"""

from __future__ import annotations

import math
import time

import msgpack
import pytest

from racbot.server.config import default_config
from racbot.server.controller import Controller, Mode
from racbot.server.geometry import Pose
from racbot.sim.contact import BallParams, ContactParams, ContactPhysics
from racbot.sim.lockstep import Lockstep
from racbot.wire import codec as wire
from racbot.wire.commands import KICK_MAX_MPS, CommandError, Dribble, Halt, Kick, SetPosition

CFG = default_config()
ROBOT = CFG.robot
BALL = BallParams()
CONTACT = ContactParams()
TOUCH = ROBOT.body_radius_m + BALL.radius_m  # robot centre to ball centre, touching the face
KEY = ("blue", 0)
DT = 0.001


def world(heading: float = 0.3, ahead: float = TOUCH + 0.002, side: float = 0.0) -> ContactPhysics:
    """One robot at the origin facing ``heading``, the ball ``ahead`` of it and ``side`` to its left."""
    c, s = math.cos(heading), math.sin(heading)
    return ContactPhysics([KEY], {KEY: Pose(0.0, 0.0, heading)}, ROBOT, CFG.field, CONTACT, dt_s=DT, ball=BALL,
                          ball_at=(ahead * c - side * s, ahead * s + side * c))


def ball_in_robot_frame(w: ContactPhysics) -> tuple[float, float]:
    pose = w.state(0)[0]
    bx, by, _, _ = w.ball()
    dx, dy = bx - pose.x, by - pose.y
    c, s = math.cos(pose.h), math.sin(pose.h)
    return dx * c + dy * s, dy * c - dx * s


def at_face(w: ContactPhysics) -> bool:
    ahead, side = ball_in_robot_frame(w)
    return ROBOT.body_radius_m <= ahead <= TOUCH + CONTACT.kicker_reach_m and abs(side) <= CONTACT.kicker_width_m / 2


# --- the command on the wire -------------------------------------------------------------

def test_a_kick_up_to_the_ssl_limit_decodes_and_above_it_is_rejected_with_the_reason():
    assert wire.decode_command("kick", wire.encode_kick(KICK_MAX_MPS, seq=3)) == Kick(KICK_MAX_MPS, 1.0, seq=3)
    with pytest.raises(wire.DecodeError) as info:
        wire.decode_command("kick", wire.encode_kick(6.6, seq=4))
    assert info.value.seq == 4
    assert info.value.reason == "kick: speed must be in (0, 6.5] m/s (the SSL limit), got 6.6"
    for bad in ({"speed": 0.0}, {"speed": -1.0}, {"speed": 3.0, "ttl": 0.0}, {"speed": 3.0, "ttl": 9.0},
                {"speed": True}, {"speed": 3.0, "power": 1.0}):
        with pytest.raises(wire.DecodeError):
            wire.decode_command("kick", msgpack.packb(bad))
    with pytest.raises(CommandError):
        Kick(7.0, 1.0)
    assert wire.decode_command("dribble", wire.encode_dribble(False, seq=5)) == Dribble(False, seq=5)
    with pytest.raises(wire.DecodeError):
        wire.decode_command("dribble", msgpack.packb({"on": 1}))


# --- the contact physics -------------------------------------------------------------------

def test_an_armed_kick_fires_once_when_the_ball_is_at_the_face_along_the_heading():
    w = world(heading=0.3)
    w.kicker(0, (1, 4.0), False)
    w.step([(0.0, 0.0)])
    _, _, vx, vy = w.ball()
    assert math.hypot(vx, vy) == pytest.approx(4.0, rel=0.02)
    assert math.atan2(vy, vx) == pytest.approx(0.3, abs=0.01)
    assert w.kicked == [1] and w.kicks == 1

    # The same kick id again, the ball back at the face: it does not fire twice.
    w.place_ball(TOUCH * math.cos(0.3), TOUCH * math.sin(0.3))
    w.kicker(0, (1, 4.0), False)
    for _ in range(50):
        w.step()
    assert math.hypot(*w.ball()[2:]) < 0.05 and w.kicks == 1
    # A new kick does.
    w.kicker(0, (2, 2.0), False)
    w.step()
    assert math.hypot(*w.ball()[2:]) == pytest.approx(2.0, rel=0.03)
    assert w.kicked == [2]


@pytest.mark.parametrize("ahead, side", [(TOUCH + 0.03, 0.0), (TOUCH, 0.06), (-TOUCH, 0.0)],
                         ids=["too far ahead", "beside the face", "behind the robot"])
def test_a_kick_never_fires_without_the_ball_at_the_face(ahead, side):
    w = world(ahead=ahead, side=side)
    w.kicker(0, (1, 4.0), True)
    for _ in range(200):
        w.step([(0.0, 0.0)])
    assert w.kicked == [0] and math.hypot(*w.ball()[2:]) < 0.05


def test_the_dribbler_keeps_the_ball_at_the_face_while_the_robot_turns_and_backs_off():
    # Turn in place for 1 s, then drive backwards for 0.5 s: with the dribbler the ball comes along.
    def run(dribble: bool) -> tuple[ContactPhysics, float]:
        w = world(heading=0.0)
        w.kicker(0, None, dribble)
        for _ in range(1000):
            w.step([(-0.01, 0.01)])
        turned = w.state(0)[0].h
        for _ in range(500):
            w.step([(-0.05, -0.05)])
        return w, turned

    held, turned = run(True)
    assert abs(turned) > 1.5, f"the robot turned only {turned:.2f} rad"
    assert held.state(0)[1] < -0.2, "the robot did not back off"
    assert at_face(held), f"the dribbled ball left the face: {ball_in_robot_frame(held)}"
    loose, _ = run(False)
    assert not at_face(loose), "without the dribbler the ball still followed the robot"


# --- the controller ------------------------------------------------------------------------

class Rig:
    """A localized controller at rest at the origin, ticked at its rate with a faked ``kicked``."""

    def __init__(self) -> None:
        self.ctrl = Controller(CFG, initial_pose=Pose(0.0, 0.0, 0.0), now_s=0.0)
        self.t, self.kicked = 0.0, 0

    def tick(self, *commands, s: float = 0.0):
        period = 1.0 / CFG.control_rate_hz
        out = self.ctrl.tick(self.t, (0, 0), (), list(commands), kicked=self.kicked)
        events = list(out.events)
        end = self.t + s
        while self.t < end - 1e-9:
            self.t += period
            out = self.ctrl.tick(self.t, (0, 0), (), (), kicked=self.kicked)
            events += out.events
        self.t += period
        return out, [(e.kind, e.seq, e.reason) for e in events]


def test_kick_and_dribble_ride_along_the_motion_and_a_halt_stops_both():
    rig = Rig()
    out, events = rig.tick(SetPosition(1.0, 0.0, seq=1), Kick(3.0, 2.0, seq=2), Dribble(True, seq=3))
    assert [e[:2] for e in events] == [("accepted", 1), ("accepted", 2), ("accepted", 3)]
    assert out.snapshot.mode is Mode.POSITION and out.kick == (1, 3.0) and out.dribble
    assert "armed at 3.00 m/s" in events[1][2]
    out, events = rig.tick(Halt(seq=4))
    mode = out.snapshot.mode  # the robot was still at rest: its brake may end at once
    assert mode in (Mode.HALTING, Mode.HALTED) and out.kick is None and not out.dribble
    out, events = rig.tick(Kick(3.0, 2.0, seq=5), Dribble(True, seq=6))
    assert [e[0] for e in events] == ["rejected", "rejected"]
    assert events[0][2] == f"robot is {out.snapshot.mode.value}: the kicker and dribbler work only while it may move"
    assert out.kick is None and not out.dribble


def test_a_kick_reports_kicked_once_fired_or_timeout_once_its_ttl_ran_out():
    rig = Rig()
    out, events = rig.tick(Kick(2.0, 0.1, seq=7), s=0.2)
    assert ("timeout", 7) in [e[:2] for e in events] and out.kick is None
    out, _ = rig.tick(Kick(5.0, 1.0, seq=8))
    assert out.kick == (2, 5.0)  # a fresh id: the drive fires each id at most once
    rig.kicked = 2  # the drive reports it fired
    out, events = rig.tick()
    assert events == [("kicked", 8, "kicked at 5.00 m/s")] and out.kick is None
    out, events = rig.tick(s=2.0)
    assert events == []  # nothing more: neither a second kicked nor a timeout


def test_a_restarted_robot_never_reuses_a_kick_id_its_drive_already_fired():
    rig = Rig()
    rig.kicked = 5  # the field fired kick 5 of this robot's previous process
    rig.tick()
    out, _ = rig.tick(Kick(3.0, 1.0, seq=1))
    assert out.kick == (6, 3.0)


def test_a_fault_disarms_the_kicker():
    rig = Rig()
    out, _ = rig.tick(SetPosition(1.0, 0.0, seq=1), Kick(3.0, 2.0, seq=2), Dribble(True, seq=3))
    assert out.kick is not None
    rig.ctrl.fault(rig.t, "test")
    out, _ = rig.tick()
    assert out.snapshot.mode is Mode.FAULT and out.kick is None and not out.dribble and out.brake


def test_the_referees_halt_disarms_the_kicker_of_a_robot_that_is_not_moving():
    rig = Rig()
    out, _ = rig.tick(Kick(3.0, 5.0, seq=1), Dribble(True, seq=2))  # idle: nothing to brake
    assert out.snapshot.mode is Mode.IDLE and out.kick is not None and out.dribble
    rig.ctrl.obey("halt")
    out, _ = rig.tick()
    assert out.snapshot.mode is Mode.IDLE and out.kick is None and not out.dribble
    out, events = rig.tick(Kick(3.0, 5.0, seq=3), Dribble(True, seq=4), Dribble(False, seq=5))
    assert [e[:2] for e in events] == [("rejected", 3), ("rejected", 4), ("accepted", 5)]  # switching off is fine
    assert "the referee's HALT is in force" in events[0][2] and out.kick is None


# --- end to end, in lockstep on the MuJoCo field --------------------------------------------

def test_a_robot_driving_onto_the_ball_with_its_kicker_armed_kicks_it_at_the_speed_asked():
    # The ball on the centre spot; the robot 0.5 m behind it, told to drive through where the ball is.
    ls = Lockstep(CFG, Pose(-0.5, 0.0, 0.0), physics="mujoco", ball=BALL, known_start=True)
    ls.schedule(0.05, Kick(3.0, 5.0, seq=1))
    ls.schedule(0.05, SetPosition(0.2, 0.0, 0.0, v_max_mps=0.5, seq=2))
    speeds: list[tuple[float, float]] = []
    trace = ls.run(2.5, on_tick=lambda snap: speeds.append((snap.v_mps, math.hypot(*ls.field.ball()[2:]))))
    kicked = trace.events_of("kicked")
    assert [e.seq for e in kicked] == [1], trace.events_of("timeout")
    top = max(b for _, b in speeds)
    at_kick = next(i for i, (_, b) in enumerate(speeds) if b > 1.0)
    robot_v = speeds[at_kick - 1][0]
    # The ball leaves at the kick speed plus the robot's own (the ball was at rest, touched just before).
    assert 3.0 - 0.05 <= top <= 3.0 + robot_v + 0.1, (top, robot_v)
    x, y, vx, vy = ls.field.ball()
    assert x > 1.0 and abs(y) < 0.1 and vx > 0, (x, y, vx, vy)


# --- on the network: racbot field (MuJoCo, a ball), racbot robot, the CLI ------------------------

def test_racbot_send_kick_arms_a_robot_that_kicks_the_ball_it_drives_onto():
    import subprocess
    import sys

    from harness import Network, Watch
    from racbot.client import Field

    net = Network([("blue", 0)], extra_field_args=["--physics", "mujoco", "--ball"])
    try:
        watch = Watch(net.endpoint)
        balls: list[dict] = []
        sub = watch.session.declare_subscriber("racbot/sim/ball/truth",
                                               lambda s: balls.append(msgpack.unpackb(s.payload.to_bytes())))
        try:
            watch.wait(lambda: watch.states.get("blue/0", {}).get("localized"), what="blue/0 localized")
            with Field(connect=net.endpoint) as field:
                blue = field.robot("blue", 0)
                assert blue.set_position(-1.5, 0.0, h=0.0, wait=True, timeout=30.0).arrived
                watch.put("racbot/sim/ball/place", wire.PlaceBall((-1.0, 0.0)).encode())
                watch.wait(lambda: balls and abs(balls[-1]["pos"][0] + 1.0) < 1e-6, what="the ball placed")

                def send(*args: str) -> subprocess.CompletedProcess:
                    return subprocess.run([sys.executable, "-m", "racbot.client.cli", "send", "--connect",
                                           net.endpoint, "blue/0", *args], capture_output=True, text=True,
                                          timeout=120)
                too_fast = send("kick", "8")
                assert too_fast.returncode == 1
                assert "kick: speed must be in (0, 6.5] m/s (the SSL limit), got 8.0" in too_fast.stdout
                armed = send("kick", "3", "--ttl", "5")
                assert armed.returncode == 0 and "kicker armed at 3.00 m/s" in armed.stdout, armed
                n = len(watch.events)
                assert blue.set_position(-0.6, 0.0, h=0.0, v_max=0.5).accepted  # through where the ball is
                # Armed again from here: on a loaded machine the CLI's own start and exit can outlast a ttl.
                assert blue.kick(3.0, ttl=5.0).accepted
                kicked = watch.event("blue/0", "kicked", since=n)
                assert kicked["reason"] == "kicked at 3.00 m/s"
                watch.wait(lambda: balls[-1]["pos"][0] > 0.0, what="the kicked ball rolling towards +x")
                top = max(math.hypot(*b["vel"]) for b in balls)
                assert 2.9 < top < 3.7, top  # 3 m/s off the kicker, plus the robot's own speed (<= 0.5)
                blue.halt()
        finally:
            sub.undeclare()
            watch.close()
    finally:
        net.close()


def test_the_field_disarms_a_kicker_whose_torques_went_stale():
    from harness import Process, Watch, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    field = Process(["field", "--robots", "blue:0", "--listen", endpoint, "--physics", "mujoco", "--ball"],
                    "listening on")
    try:
        field.wait_ready()
        watch = Watch(endpoint)
        balls: list[dict] = []
        kicked: list[int] = []
        subs = [watch.session.declare_subscriber("racbot/sim/ball/truth",
                                                 lambda s: balls.append(msgpack.unpackb(s.payload.to_bytes()))),
                watch.session.declare_subscriber(
                    "racbot/sim/blue/0/encoder",
                    lambda s: kicked.append(msgpack.unpackb(s.payload.to_bytes()).get("kicked", 0)))]
        try:
            watch.wait(lambda: "blue/0" in watch.truth and balls, what="the field's truth")
            x, y, h = watch.truth["blue/0"]["pose"]
            face = (x + (TOUCH + 0.002) * math.cos(h), y + (TOUCH + 0.002) * math.sin(h))

            def torque(kick: list | None) -> bytes:
                msg = {"t": 0.0, "tau": [0.0, 0.0]}
                if kick is not None:
                    msg["kick"] = kick
                return msgpack.packb(msg)

            # One Torque with an armed kick, then silence: the field's watchdog trips and disarms it.
            watch.put("racbot/sim/blue/0/torque", torque([1, 3.0]))
            deadline = time.monotonic() + 30.0
            while not any("sent no torque" in line for line in field.lines):
                assert time.monotonic() < deadline, field.lines[-5:]
                watch.wait(lambda n=len(balls): len(balls) > n, what="a ball truth")
            watch.put("racbot/sim/ball/place", msgpack.packb({"pos": list(face)}))
            watch.wait(lambda: math.dist(balls[-1]["pos"], face) < 0.01, what="the ball at blue/0's face")
            start = len(balls)
            watch.wait(lambda: len(balls) > start + 25, what="half a second of ball truth")
            assert max(math.hypot(*b["vel"]) for b in balls[start:]) < 0.3 and not any(kicked)

            # Fresh Torques with an armed kick: it fires.
            def fired() -> bool:
                watch.put("racbot/sim/blue/0/torque", torque([2, 3.0]))
                return bool(kicked) and kicked[-1] == 2
            deadline = time.monotonic() + 30.0
            while not fired():
                assert time.monotonic() < deadline, "the fresh kick never fired"
                watch.wait(lambda n=len(balls): len(balls) > n, what="a ball truth")
            watch.wait(lambda: math.hypot(*balls[-1]["vel"]) > 2.5, what="the kicked ball")
        finally:
            for sub in subs:
                sub.undeclare()
            watch.close()
    finally:
        field.stop()
