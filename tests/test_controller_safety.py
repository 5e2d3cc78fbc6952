"""The controller keeps its safety promises whatever the reference, the estimate or the clock do.

Every test drives the controller against the simulated body on a one-robot
``sim.field.FieldSim`` (the one stepping loop) and judges it in ground truth.
The rig below is ``sim.lockstep`` plus what a robot process adds around the core: a motor driver that holds the wheels
when told to (``TickResult.brake``) or when torques stop coming (a
watchdog), a loop that can freeze, encoder counts that can jump, and the
node's calls to ``Controller.fault`` / ``recover``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pytest

from racbot.wire.commands import STOP_SPEED_MPS, Command, Halt, SetPosition, SetVelocity
from racbot.server.config import (ConfigError, ControllerConfig, SafetyParams, config_from_mapping,
                                  default_config, flatten, with_changes)
from racbot.server.controller import _SPEED_WINDOW, Controller, ControllerEvent, Mode, Snapshot
from racbot.server.geometry import Pose, VisionPose
from racbot.server.kinematic import OutputLimiter
from racbot.server.planner import Planner
from racbot.sim.camera import CameraParams
from racbot.sim.disturbances import BlockedWheel, Disturbance, Push, Script
from racbot.sim.field import FieldSim

CFG = default_config()
LIM = CFG.limits
DT = 1.0 / CFG.control_rate_hz
PHYSICS_HZ = 1000.0
WATCHDOG_S = 0.25  # the field's motor drivers brake after this long without torques
KEY = ("blue", 0)
X_EDGE = CFG.field.length_m / 2 + CFG.field.boundary_m  # 4.80 m: the field's outer edge
Y_EDGE = CFG.field.width_m / 2 + CFG.field.boundary_m   # 3.30 m
MARGIN = CFG.safety.boundary_margin_m


@dataclass
class Rig:
    """One controller, one body, one camera on simulated time (1 kHz physics, 500 Hz control)."""

    start: Pose
    config: ControllerConfig = CFG
    disturbances: tuple[Disturbance, ...] = ()
    seed: int = 0
    believed_start: Pose | None = None  # the controller's initial pose (default: the true one)
    watchdog_s: float | None = WATCHDOG_S  # None: the drivers keep the last torques for ever
    hold_s: float | None = None  # each torque drives this long, then the wheels coast (None: until the next)
    sim: FieldSim = field(init=False)
    ctrl: Controller = field(init=False)
    # Recorded at every physics step: t, x, y, h, v, w of the body.
    truth: list[tuple[float, ...]] = field(default_factory=list)
    ticks: list[Snapshot] = field(default_factory=list)
    events: list[ControllerEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        # The robot on a one-robot field: the same physics and camera stepping as everywhere else.
        self.sim = FieldSim([KEY], {KEY: self.start}, robot_params=self.config.robot, camera_params=CameraParams(),
                            scripts={KEY: Script(self.disturbances)}, seed=self.seed, physics_rate_hz=PHYSICS_HZ,
                            max_catch_up_s=1.0, field=self.config.field)
        self.body = self.sim.bodies[KEY]
        self.ctrl = Controller(self.config, initial_pose=self.believed_start or self.start)
        self.step = 0
        self.driving = True  # False: the drivers hold the wheels (a brake, or the watchdog)
        self.coasting = False  # True: the last torque's hold ran out
        self.last_tick_s = 0.0
        self.encoder_offset = (0, 0)
        self.commands: list[tuple[float, Command]] = []
        self.actions: list[tuple[float, Callable[["Rig", float], None]]] = []
        self.frozen: list[tuple[float, float]] = []

    def at(self, t_s: float, *commands: Command) -> "Rig":
        self.commands += [(t_s, c) for c in commands]
        self.commands.sort(key=lambda item: item[0])
        return self

    def call(self, t_s: float, action: Callable[["Rig", float], None]) -> "Rig":
        """Run ``action(rig, t)`` just before the first tick at or after ``t_s`` (as the node would)."""
        self.actions.append((t_s, action))
        self.actions.sort(key=lambda item: item[0])
        return self

    def freeze(self, t_start_s: float, t_end_s: float) -> "Rig":
        """No ticks in [t_start_s, t_end_s): the process is stopped; the body goes on."""
        self.frozen.append((t_start_s, t_end_s))
        return self

    @property
    def now_s(self) -> float:
        return self.step / PHYSICS_HZ

    def run(self, until_s: float) -> "Rig":
        steps_per_tick, sim, truth = round(PHYSICS_HZ * DT), self.sim, self.truth
        end = round(until_s * PHYSICS_HZ)
        while self.step < end:
            t = self.step / PHYSICS_HZ
            sim.advance(t)  # the body at t, the camera's capture at t taken
            if self.step % steps_per_tick == 0 and not any(a <= t < b for a, b in self.frozen):
                self.tick(t)
            watchdog, hold = self.watchdog_s, self.hold_s
            if self.driving and hold is not None and not self.coasting and t - self.last_tick_s >= hold:
                sim.set_torque(KEY, 0.0, 0.0)  # the drivers' torque hold ran out: the wheels coast
                self.coasting = True
            if self.driving and watchdog is not None and t - self.last_tick_s >= watchdog:
                sim.brake(KEY)  # the motor drivers' watchdog
                self.driving = False
            self.step += 1
            sim.advance(self.step / PHYSICS_HZ)
            s = self.body.state
            truth.append((self.step / PHYSICS_HZ, s.x, s.y, s.h, s.v, s.w))
        return self

    def tick(self, t: float):
        while self.actions and self.actions[0][0] <= t + 1e-12:
            self.actions.pop(0)[1](self, t)
        vision = [f.pose_of(KEY) for f in self.sim.arrived_frames(t)]
        due = []
        while self.commands and self.commands[0][0] <= t + 1e-12:
            due.append(self.commands.pop(0)[1])
        left, right = self.sim.encoder(KEY)
        counts = (left + self.encoder_offset[0], right + self.encoder_offset[1])
        out = self.ctrl.tick(t, counts, [v for v in vision if v is not None], due)
        if out.brake:
            self.sim.brake(KEY)
        else:
            self.sim.set_torque(KEY, out.torque_left_nm, out.torque_right_nm)
        self.driving = not out.brake
        self.coasting = False
        self.last_tick_s = t
        self.ticks.append(out.snapshot)
        self.events.extend(out.events)
        return out

    # -- ground truth -------------------------------------------------------------------

    def table(self) -> np.ndarray:
        """Columns t, x, y, h, v, w at every physics step."""
        return np.array(self.truth)

    def after(self, t_s: float) -> np.ndarray:
        tab = self.table()
        return tab[tab[:, 0] >= t_s]

    def state_at(self, t_s: float) -> np.ndarray:
        tab = self.table()
        return tab[np.searchsorted(tab[:, 0], t_s)]

    def event(self, kind: str) -> ControllerEvent:
        found = [e for e in self.events if e.kind == kind]
        assert found, f"no {kind!r} event in {[(e.kind, e.seq, e.reason) for e in self.events]}"
        return found[0]


def _stop_distance(v_mps: float) -> float:
    """Braking from v at d_max: v² / (2 d_max)."""
    return v_mps * v_mps / (2 * LIM.d_max_mps2)


def _both_blocked(t_start_s: float, t_end_s: float) -> tuple[Disturbance, ...]:
    return BlockedWheel("left", t_start_s, t_end_s), BlockedWheel("right", t_start_s, t_end_s)


# --- 1. every halt brakes from where the robot is -------------------------------------------

HALT_CASES = {
    # Both wheels held 1.5 s during a setPosition, then halt: the reference is far ahead.
    "halt after blocked wheels": (Pose(-2.0, 0.0, 0.0), _both_blocked(0.3, 1.8),
                                  [(0.1, SetPosition(3.0, 0.0, seq=1)), (1.8, Halt(seq=2))], "accepted", 2),
    # A setVelocity times out while the wheels are held; they are let go 0.7 s later.
    "ttl timeout while blocked": (Pose(-2.0, 0.0, 0.0), _both_blocked(0.3, 1.8),
                                  [(0.1, SetVelocity(1.5, 0.0, seq=1, ttl_s=1.0))], "timeout", 1),
    # Nothing in the way: a halt at 2 m/s stops in v²/(2 d_max) = 0.5 m.
    "halt at full speed": (Pose(-3.0, 0.0, 0.0), (),
                           [(0.1, SetVelocity(2.0, 0.0, seq=1)), (1.5, Halt(seq=2))], "accepted", 2),
}


@pytest.mark.parametrize("case", HALT_CASES)
def test_every_halt_brakes_from_the_robots_pose_and_holds_there(case):
    start, blocks, commands, trigger_kind, seq = HALT_CASES[case]
    rig = Rig(start, disturbances=blocks)
    for t, command in commands:
        rig.at(t, command)
    rig.run(4.0)
    trigger = [e for e in rig.events if e.kind == trigger_kind and e.seq == seq][0]
    _, x0, y0, _, v0, _ = rig.state_at(trigger.t_s)
    after = rig.after(trigger.t_s)
    travel = np.hypot(after[:, 1] - x0, after[:, 2] - y0)
    # Braking from the speed the robot really has at d_max: it covers v²/(2 d_max), plus 2 cm.
    assert travel.max() < _stop_distance(v0) + 0.02, (case, v0, travel.max())
    assert np.abs(rig.table()[:, 4]).max() <= LIM.v_max_mps * 1.03
    halted = [e for e in rig.events if e.kind == "halted"]
    assert halted and halted[0].seq == seq and halted[0].t_s >= trigger.t_s
    # Once halted it holds: nothing moves by more than a few millimetres.
    held = rig.after(halted[0].t_s + 0.5)
    assert np.ptp(held[:, 1]) < 0.005 and np.ptp(held[:, 2]) < 0.005
    assert rig.ticks[-1].mode is Mode.HALTED


@pytest.mark.parametrize("v, w", [(2.0, 0.0), (-1.2, 0.0), (0.0, 4.0), (1.0, -3.0)])
def test_a_halt_from_the_robots_state_stops_where_braking_from_it_ends(v, w):
    # Braking at d_max and alpha_max from (v, ω): the speed is gone after |v|/d_max, the turn
    # after |ω|/alpha_max.  In a straight line the stop is v²/(2 d_max) along the heading;
    # on the spot the heading turns by ω²/(2 alpha_max).  The reference's own state is ignored.
    p = Planner(LIM)
    p.hold(0.0, Pose(5.0, 5.0, 0.0))
    start = Pose(1.0, -0.5, 0.3)
    p.halt(2.0, start, v, w)
    stop_s = 2.0 + max(abs(v) / LIM.d_max_mps2, abs(w) / LIM.alpha_max_radps2)
    first, stop = p.sample(2.0), p.sample(stop_s)
    assert (first.x, first.y, first.h, first.v, first.w) == pytest.approx((*start, v, w))
    assert p.finished(stop_s + 1e-9) and (stop.v, stop.w) == (0.0, 0.0) and p.sample(stop_s + 5.0) == stop
    if w == 0.0:
        assert math.hypot(stop.x - start.x, stop.y - start.y) == pytest.approx(_stop_distance(v), abs=1e-9)
        travel = math.atan2(stop.y - start.y, stop.x - start.x)
        assert travel == pytest.approx(start.h if v > 0 else start.h - math.pi)
    if v == 0.0:
        turned = w * w / (2 * LIM.alpha_max_radps2)
        assert (stop.x, stop.y) == (start.x, start.y)
        assert stop.h == pytest.approx(start.h + math.copysign(turned, w))


def test_a_replan_brakes_the_robots_motion_then_plans_the_same_target_from_there():
    p = Planner(LIM)
    p.hold(0.0, Pose(0.0, 0.0, 0.0))
    p.set_position(0.0, Pose(0.0, 0.0, 0.0), 2.0, 0.0, None)
    # The robot is really at (-0.3, 0.1), moving at 0.8 m/s: it brakes over 0.8²/(2·4) = 8 cm first.
    assert p.replan(1.0, Pose(-0.3, 0.1, 0.0), 0.8, 0.0)
    assert p.sample(1.0).pose() == pytest.approx(Pose(-0.3, 0.1, 0.0))
    braked = p.sample(1.0 + 0.8 / LIM.d_max_mps2)
    assert (braked.x, braked.v) == pytest.approx((-0.3 + _stop_distance(0.8), 0.0), abs=1e-9)
    assert p.target == Pose(2.0, 0.0, p.target.h) and p.sample(60.0).pose()[:2] == pytest.approx((2.0, 0.0))
    p.set_velocity(2.0, Pose(0.0, 0.0, 0.0), 0.5, 0.0)
    assert not p.replan(2.0, Pose(0.0, 0.0, 0.0))  # only a running set_position is re-planned


def test_a_replan_of_a_spun_robot_keeps_w_max_on_the_output():
    # Spun by an outside force to three times w_max while it drives a setPosition, the robot falls behind its
    # path and is planned again from the estimate: the new reference starts at the limits, not at the spin, so
    # the output keeps w_max (before: the reference carried the measured 14.8 rad/s and the output followed it,
    # braking it only at alpha_max).
    w_max = LIM.w_max_radps
    rig = Rig(Pose(0.0, 0.0, 0.0)).at(0.1, SetPosition(1.5, 0.0, 0.0, seq=1))
    rig.call(0.6, lambda r, t: setattr(r.body.state, "w", 3 * w_max))
    rig.run(2.0)
    after = [s for s in rig.ticks if s.t_s > 0.6]
    assert after[-1].replans >= 1 or any(s.replans for s in after)  # it was planned again
    assert max(abs(s.w_desired_radps) for s in after) <= w_max + 1e-9
    assert max(abs(s.v_desired_mps) for s in after) <= LIM.v_max_mps + 1e-9


# --- 2. limits on the output, whatever the reference does -----------------------------------

# The velocity loop's own transient sets the tolerances.  From rest, a plain setPosition
# already accelerates ~15 % above a_max for some 20 ms (the MRAC's reference model,
# λ_v = 25/s, catching up the 4 ms motor lag and the 8 ms encoder window; ~19 % when it
# turns at the same time) and overshoots its cruise speed by ~1 %.  Accelerations are
# mean values over 10 ms windows of the true speed.
SPEED_TOLERANCE = 0.03
ACCEL_TOLERANCE = 0.25
ACCEL_WINDOW_S = 0.01


def _accelerations(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """Mean acceleration over each 10 ms window of the true speed, and whether it gained speed."""
    tab = rig.table()
    n = round(ACCEL_WINDOW_S * PHYSICS_HZ)
    v0, v1 = tab[:-n, 4], tab[n:, 4]
    return (v1 - v0) / ACCEL_WINDOW_S, np.abs(v1) > np.abs(v0)


def test_the_output_obeys_the_limits_whatever_the_reference_does():
    # Re-planning is switched off, so the reference stays out of reach and is chased:
    # the estimate starts 0.3 m ahead of the robot and 0.5 rad off; the first vision frames
    # pull it back, leaving the reference 0.3 m ahead of the robot and turned.
    cfg = CFG.replace(safety={"replan_lag_m": 50.0, "replan_lag_rad": 50.0})
    v_max = 1.0
    rig = Rig(Pose(-2.0, 0.0, 0.0), config=cfg, believed_start=Pose(-1.7, 0.0, 0.5))
    rig.at(0.0, SetPosition(1.0, 0.0, v_max_mps=v_max, seq=1)).run(4.0)
    # The output: |v_d| <= the setPosition's v_max, |ω_d| <= w_max, speed gained at most at
    # a_max and lost at most at d_max per tick, ω_d changed at most at alpha_max.
    v_d = np.array([s.v_desired_mps for s in rig.ticks])
    w_d = np.array([s.w_desired_radps for s in rig.ticks])
    assert np.abs(v_d).max() <= v_max + 1e-12 and np.abs(w_d).max() <= LIM.w_max_radps + 1e-12
    gain = np.diff(np.abs(v_d))
    same_sign = v_d[1:] * v_d[:-1] >= 0.0
    assert gain[same_sign].max() <= LIM.a_max_mps2 * DT + 1e-12
    assert gain[same_sign].min() >= -LIM.d_max_mps2 * DT - 1e-12
    assert np.abs(np.diff(w_d)).max() <= LIM.alpha_max_radps2 * DT + 1e-12
    # The body, in ground truth.
    tab = rig.table()
    assert np.abs(tab[:, 4]).max() <= v_max * (1 + SPEED_TOLERANCE)
    assert np.abs(tab[:, 5]).max() <= LIM.w_max_radps * (1 + SPEED_TOLERANCE)
    accel, gaining = _accelerations(rig)
    assert accel[gaining].max() <= LIM.a_max_mps2 * (1 + ACCEL_TOLERANCE)
    assert math.hypot(tab[-1, 1] - 1.0, tab[-1, 2]) < 0.01  # and it still gets there


def test_a_sideways_shove_is_closed_within_the_limits_and_without_oscillation():
    # 6 N·s sideways at 1 m/s: a 2.4 m/s skid, 12 cm off the line.  With ω_d rate-limited at
    # alpha_max the lateral loop must not be lagged into a growing swing (kinematic.kanayama
    # bounds its lateral term); it closes the gap at a bounded approach angle instead.
    rig = Rig(Pose(-3.0, 0.0, 0.0), disturbances=(Push(1.0005, 0.0, 6.0),))
    rig.at(0.1, SetVelocity(1.0, 0.0, seq=1)).run(4.0)
    tab = rig.table()
    assert np.abs(tab[:, 2]).max() > 0.1  # it was shoved
    assert np.abs(tab[:, 5]).max() <= LIM.w_max_radps * (1 + SPEED_TOLERANCE)
    assert np.abs(tab[:, 4]).max() <= LIM.v_max_mps
    assert np.abs(rig.after(3.0)[:, 2]).max() < 0.003  # back on the line, and staying there


def test_the_boundary_speed_is_the_one_that_stops_at_the_margin():
    # Driving at v towards an edge D away (after the margin): τ of lag, then braking at d,
    # covers v τ + v²/(2 d).  The cap is the v for which that is exactly D.
    lim = OutputLimiter(LIM, CFG.field, CFG.safety)
    d, tau = LIM.d_max_mps2, CFG.safety.boundary_lag_s
    for gap in (0.0, 0.01, 0.3, 1.5):
        x = X_EDGE - MARGIN - gap
        for pose, sign in ((Pose(x, 0.0, 0.0), 1.0), (Pose(-x, 0.0, 0.0), -1.0), (Pose(-x, 0.0, math.pi), 1.0)):
            v = lim.boundary_speed(pose, sign)
            assert v * tau + v * v / (2 * d) == pytest.approx(gap, abs=1e-12)
    # At 60° to the edge the distance along the travel is D / cos 60° = 2 D.
    v = lim.boundary_speed(Pose(X_EDGE - MARGIN - 0.2, 0.0, math.pi / 3), 1.0)
    assert v * tau + v * v / (2 * d) == pytest.approx(0.4)
    # Along an edge 1 cm away, and away from an edge 1 cm behind: only the far edge counts.
    x_far = X_EDGE - MARGIN
    for pose, sign, distance in ((Pose(0.0, Y_EDGE - MARGIN - 0.01, 0.0), 1.0, x_far),
                                 (Pose(-(x_far - 0.01), 0.0, math.pi), -1.0, 2 * x_far - 0.01)):
        v = lim.boundary_speed(pose, sign)
        assert v * tau + v * v / (2 * d) == pytest.approx(distance)


# --- 3. a reference that cannot be followed is re-planned from the estimate ---------------

REPLAN_TARGET = (1.0, 0.5, 0.0)
# (Rig arguments, when the disturbance is over).  setPosition at t = 0 from (-1, 0, 0).
REPLAN_CASES = {
    # Both wheels held for 1 s a little after the start.
    "blocked wheels": (dict(disturbances=_both_blocked(0.4, 1.4)), 1.4),
    # Shoved back and sideways near full speed: 1.9 -> 0.2 m/s, and a 0.6 m/s skid.
    "push": (dict(disturbances=(Push(0.9005, -4.0, -1.5),)), 1.2),
    # The estimate starts 0.3 m behind the robot; the first vision frame (t = 40 ms) moves it.
    "stale estimate": (dict(believed_start=Pose(-1.3, 0.0, 0.0)), 0.0),
}


@pytest.mark.parametrize("case", REPLAN_CASES)
def test_a_reference_the_robot_cannot_follow_is_replanned_from_the_estimate(case):
    rig_args, settled_s = REPLAN_CASES[case]
    rig = Rig(Pose(-1.0, 0.0, 0.0), **rig_args)
    rig.at(0.0, SetPosition(*REPLAN_TARGET, seq=1)).run(5.0)
    assert rig.ticks[-1].replans >= 1
    # The reference is never more than the re-plan threshold from the estimate, give or
    # take one tick of travel at v_max (it is re-planned on the tick it exceeds it).
    lag = [s.pose.distance_to(s.reference.pose()) for s in rig.ticks if s.mode is Mode.POSITION]
    assert max(lag) <= CFG.safety.replan_lag_m + LIM.v_max_mps * DT
    # Ground truth: no chase -- neither reversing towards a reference left behind nor
    # speeding to catch one up -- and it arrives all the same.
    tab = rig.table()
    assert rig.after(settled_s)[:, 4].min() > -0.05
    assert np.abs(tab[:, 4]).max() <= LIM.v_max_mps * (1 + SPEED_TOLERANCE)
    assert rig.event("arrived").seq == 1
    assert math.hypot(tab[-1, 1] - REPLAN_TARGET[0], tab[-1, 2] - REPLAN_TARGET[1]) < 0.005


# --- 4. time: dt clamped, a stalled loop drops its command --------------------------------

STALL_COMMANDS = {"setVelocity": SetVelocity(1.0, 0.0, seq=1), "setPosition": SetPosition(3.0, 0.0, seq=1)}


@pytest.mark.parametrize("watchdog_s", [WATCHDOG_S, None], ids=["wheels braked by the watchdog", "wheels left driving"])
@pytest.mark.parametrize("name", STALL_COMMANDS)
def test_a_stalled_loop_drops_its_command_and_brakes_from_where_the_robot_is(name, watchdog_s):
    # The process is stopped for 2 s mid-drive (SIGSTOP, starved); the body goes on, braked
    # by the motor drivers' watchdog after 0.25 s, or not.  A command sent meanwhile waits.
    t_freeze, t_resume = 1.0, 3.0
    rig = Rig(Pose(-3.5, 0.0, 0.0), watchdog_s=watchdog_s).at(0.1, STALL_COMMANDS[name])
    rig.at(2.0, SetVelocity(0.5, 1.0, seq=2)).freeze(t_freeze, t_resume).run(5.0)
    # The first tick after the gap drops the command; the robot brakes and says why.
    after = [s for s in rig.ticks if s.t_s >= t_resume]
    assert after[0].mode is Mode.HALTING and {s.mode for s in after} == {Mode.HALTING, Mode.HALTED}
    halted = rig.event("halted")
    assert halted.seq == 1 and halted.t_s >= t_resume
    assert "stalled for 2.0" in halted.reason and f"{name} (seq 1) was dropped" in halted.reason
    stale = [e for e in rig.events if e.seq == 2]
    assert [e.kind for e in stale] == ["rejected"] and "halting" in stale[0].reason
    # Ground truth: from the speed it really has at the resume it stops within v²/(2 d_max)
    # + 2 cm, without reversing, never faster than then (or v_max), and stays there.
    _, x0, y0, _, v0, _ = rig.state_at(t_resume)
    tail = rig.after(t_resume)
    assert np.hypot(tail[:, 1] - x0, tail[:, 2] - y0).max() < _stop_distance(v0) + 0.02
    assert tail[:, 4].min() > -0.05 and np.abs(tail[:, 4]).max() <= max(LIM.v_max_mps, abs(v0))
    held = rig.after(t_resume + 1.0)
    assert np.ptp(held[:, 1]) < 0.005 and np.ptp(held[:, 2]) < 0.005
    assert rig.ticks[-1].mode is Mode.HALTED


def test_dt_is_clamped_after_a_late_tick():
    # A 0.2 s gap (under the stall threshold: the command goes on), the wheels driving on.
    # The adaptation law θ₃' = −ε₃ e integrates over the clamped dt, at most two periods:
    # |Δθ₃| <= ε₃ |e| 2/rate.  (Unclamped, it took the whole 0.2 s: 50 times that.)
    rig = Rig(Pose(-2.0, 0.0, 0.0), watchdog_s=None).at(0.1, SetVelocity(1.0, 0.0, seq=1))
    rig.freeze(1.0, 1.2).run(2.0)
    k = next(i for i, s in enumerate(rig.ticks) if s.t_s >= 1.2)
    before, late = rig.ticks[k - 1], rig.ticks[k]
    assert late.saturation == 1.0  # the adaptation ran on this tick
    e = late.v_mps - late.v_desired_mps
    dt_max = CFG.safety.dt_max_periods / CFG.control_rate_hz
    assert abs(late.theta_v[2] - before.theta_v[2]) <= CFG.adaptive.eps_bias_v * abs(e) * dt_max * (1 + 1e-9)
    assert late.mode is Mode.VELOCITY and not [e for e in rig.events if e.kind in ("halted", "fault")]
    tab = rig.after(1.2)
    assert np.abs(tab[:, 4]).max() <= LIM.v_max_mps and np.abs(tab[:, 5]).max() <= LIM.w_max_radps


# --- 5. encoder jumps are dropped in every mode ---------------------------------------------

def _offset(left: int, right: int) -> Callable[[Rig, float], None]:
    def shift(rig: Rig, t: float) -> None:
        rig.encoder_offset = (rig.encoder_offset[0] + left, rig.encoder_offset[1] + right)
    return shift


def test_an_encoder_jump_is_dropped_in_every_mode_and_the_estimate_stays_intact():
    # 50,000 counts is 0.53 m of wheel travel in one tick: a jump, so a fault.  The wheels are
    # then held; two more jumps come while in fault (2.7 m on the left, -1.1 m on both).
    rig = Rig(Pose(-2.0, 0.0, 0.0)).at(0.1, SetVelocity(1.0, 0.0, seq=1))
    rig.call(1.0, _offset(50_000, 0)).call(1.5, _offset(250_000, 0)).call(2.0, _offset(-100_000, -100_000))
    rig.run(3.0)
    faults = [e for e in rig.events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].t_s == pytest.approx(1.0) and "encoder jump" in faults[0].reason
    in_fault = [s for s in rig.ticks if s.t_s >= 1.0]
    assert all(s.mode is Mode.FAULT and s.fault_reason == faults[0].reason for s in in_fault)
    # Speeds stay what the body does (no jump inside the speed window), the estimate where it is.
    tab = rig.table()
    assert max(abs(s.v_mps) for s in rig.ticks) <= np.abs(tab[:, 4]).max() * 1.05
    assert max(abs(s.w_radps) for s in rig.ticks) <= max(np.abs(tab[:, 5]).max() * 1.05, 0.05)
    truth = tab[np.searchsorted(tab[:, 0], [s.t_s for s in rig.ticks])]
    estimate = np.array([(s.pose.x, s.pose.y) for s in rig.ticks])
    assert np.hypot(*(estimate - truth[:, 1:3]).T).max() < 0.01


# --- 6. faults hold the wheels and say why; recover and halt leave them -----------------------

def test_a_fault_holds_the_wheels_says_why_and_recovery_holds_still_where_the_robot_is():
    answers: list[ControllerEvent | None] = []

    def fault(reason: str) -> Callable[[Rig, float], None]:
        return lambda rig, t: answers.append(rig.ctrl.fault(t, reason))

    def recover(rig: Rig, t: float) -> None:
        rig.encoder_offset = (-1_000_000, -1_000_000)  # the drive came back with its counts reset
        answers.append(rig.ctrl.recover(t, "drive answers again"))

    rig = Rig(Pose(-2.0, 0.0, 0.0)).at(0.1, SetVelocity(1.5, 0.0, seq=1)).at(1.2, SetVelocity(1.0, 0.0, seq=2))
    rig.call(1.0, fault("drive went quiet")).call(1.1, fault("drive still quiet")).call(1.6, recover)
    rig.run(3.0)
    first, again, recovered = answers
    assert (first.kind, first.reason) == ("fault", "drive went quiet") and again is None
    assert (recovered.kind, recovered.seq, recovered.reason) == ("halted", None, "drive answers again")
    assert rig.ctrl.recover(3.0, "nothing to recover from") is None
    # In fault: brake, no torque, the first reason kept, commands refused.
    in_fault = [s for s in rig.ticks if 1.0 <= s.t_s < 1.6]
    assert all(s.mode is Mode.FAULT and s.fault_reason == "drive went quiet" for s in in_fault)
    assert all(s.torque_left_nm == 0.0 == s.torque_right_nm for s in in_fault)
    assert [e.kind for e in rig.events if e.seq == 2] == ["rejected"]
    # The held wheels stop the robot: 1.5 m/s at the motor drivers' torque limit (8 m/s²).
    assert abs(rig.state_at(1.5)[4]) < 0.01
    # Recovered: halted, holding the estimate without moving, the reset counts not a jump.
    after = [s for s in rig.ticks if s.t_s >= 1.6]
    assert all(s.mode is Mode.HALTED and s.fault_reason is None for s in after)
    assert not [e for e in rig.events if e.kind == "fault"]  # fault() answered, not published by tick
    held = rig.after(1.6)
    assert np.ptp(held[:, 1]) < 0.002 and np.ptp(held[:, 2]) < 0.002
    assert max(abs(s.v_mps) for s in after) < 0.05
    assert after[-1].pose.distance_to(Pose(*rig.table()[-1, 1:4])) < 0.005


def test_halt_rearms_a_fault_braking_from_where_the_robot_is():
    # A fault at 1.5 m/s (the wheels held), then a halt: halting, then halted, in place.
    rig = Rig(Pose(-2.0, 0.0, 0.0)).at(0.1, SetVelocity(1.5, 0.0, seq=1)).at(1.2, Halt(seq=2))
    rig.call(1.0, lambda r, t: r.ctrl.fault(t, "a tick raised"))
    rig.run(2.5)
    assert [(e.kind, e.seq) for e in rig.events if e.seq == 2] == [("accepted", 2), ("halted", 2)]
    assert rig.ticks[-1].mode is Mode.HALTED and rig.ticks[-1].fault_reason is None
    _, x0, y0, _, v0, _ = rig.state_at(1.2)
    tail = rig.after(1.2)
    assert np.hypot(tail[:, 1] - x0, tail[:, 2] - y0).max() < _stop_distance(v0) + 0.005


# --- 7. the field boundary holds in every mode ---------------------------------------------

BOUNDARY_CASES = {
    "towards +x": (Pose(2.5, 0.0, 0.0), SetVelocity(1.5, 0.0, seq=1, ttl_s=5.0)),
    "towards a corner": (Pose(2.5, 1.0, 0.75), SetVelocity(1.5, 0.75, seq=1, ttl_s=5.0)),
    "backwards": (Pose(2.5, 0.0, math.pi), SetVelocity(-1.5, 0.0, seq=1, ttl_s=5.0)),
}


@pytest.mark.parametrize("case", BOUNDARY_CASES)
def test_a_setvelocity_stops_inside_the_field(case):
    # The strategy is gone: the command runs out its 5 s ttl towards the edge at 1.5 m/s.
    start, command = BOUNDARY_CASES[case]
    rig = Rig(start).at(0.1, command).run(4.0)
    tab = rig.table()
    assert np.abs(tab[:, 4]).max() > 1.45  # it did get up to speed
    # Its centre stops inside the outer edge minus the margin (3 mm for the estimate's noise).
    assert np.abs(tab[:, 1]).max() <= X_EDGE - MARGIN + 0.003
    assert np.abs(tab[:, 2]).max() <= Y_EDGE - MARGIN + 0.003
    assert abs(tab[-1, 4]) < 0.01 and max(np.abs(tab[:, 1]).max() - (X_EDGE - MARGIN),
                                          np.abs(tab[:, 2]).max() - (Y_EDGE - MARGIN)) > -0.05


# A starved loop: frozen for ``gap`` s out of every ``period`` s; each torque holds 20 ms, then the wheels coast.
STARVED = {"frozen 30 ms in 50 ms": (0.03, 0.05), "frozen 60 ms in 100 ms": (0.06, 0.1),
           "frozen 100 ms in 200 ms": (0.1, 0.2), "frozen 200 ms in 400 ms": (0.2, 0.4)}


@pytest.mark.parametrize("starved", STARVED)
@pytest.mark.parametrize("case", BOUNDARY_CASES)
def test_a_setvelocity_stops_inside_the_field_on_a_starved_loop(case, starved):
    # Before the fix the first two ran 0.29 m and 0.22 m past the edge towards +x: the brake lost speed only
    # in tick time, and the boundary planned for 50 ms of lag whatever the ticks did.
    start, command = BOUNDARY_CASES[case]
    gap, period = STARVED[starved]
    rig = Rig(start, hold_s=CFG.safety.torque_hold_s).at(0.1, command)
    t = 0.3
    while t < 4.0:
        rig.freeze(t, t + gap)
        t += period
    tab = rig.run(4.0).table()
    assert np.abs(tab[:, 4]).max() > 1.0  # it did get going
    assert np.abs(tab[:, 1]).max() <= X_EDGE - MARGIN + 0.015, np.abs(tab[:, 1]).max()
    assert np.abs(tab[:, 2]).max() <= Y_EDGE - MARGIN + 0.015, np.abs(tab[:, 2]).max()


# Ticks in bursts between gaps, as a robot process gets them on a CPU-starved machine (the suite beside a
# running demo on 2 cores: half the ticks over a period late, p99 lateness 35 ms).
BURSTY = {"frozen 20 ms in 30 ms": (0.02, 0.03), "frozen 30 ms in 40 ms": (0.03, 0.04),
          "frozen 60 ms in 100 ms": (0.06, 0.1)}


@pytest.mark.parametrize("starved", BURSTY)
def test_a_starved_loop_keeps_up_with_its_path_and_arrives(starved):
    # 1.6 m and a quarter turn, 2.0 s on time.  Before the fix the output's rate limits counted the clamped
    # dt (4 ms) whatever time had passed: the desired speed grew at a fifth of a_max, the robot fell 0.1 m
    # behind its path and was planned again 12-22 times; it arrived after 9.9 s, or not within 12 s.
    gap, period = BURSTY[starved]
    target = Pose(1.0, 0.5, 1.5)
    rig = Rig(Pose(-0.5, 0.0, 0.0), hold_s=CFG.safety.torque_hold_s).at(0.1, SetPosition(*target, seq=1))
    t = 0.3
    while t < 9.0:
        rig.freeze(t, t + gap)
        t += period
    rig.run(9.0)
    assert rig.event("arrived").t_s < 8.0
    assert rig.ticks[-1].replans <= 1
    x, y, h = rig.table()[-1, 1:4]
    assert math.hypot(x - target.x, y - target.y) < 0.006 and abs(h - target.h) < 0.02


@pytest.mark.parametrize("start, angle", [(Pose(-2.0, Y_EDGE - 0.15, 0.0), 0.0),   # along the edge
                                          (Pose(X_EDGE - 0.15, 0.0, math.pi), math.pi)],  # away from it
                         ids=["along an edge", "away from an edge"])
def test_driving_along_or_away_from_an_edge_is_not_slowed(start, angle):
    rig = Rig(start).at(0.1, SetVelocity(1.5, angle, seq=1)).run(1.5)
    # From rest at a_max to 1.5 m/s takes 0.5 s; by then it cruises at the commanded speed.
    assert abs(rig.state_at(1.2)[4]) == pytest.approx(1.5, abs=0.02)


# --- 8. a flood of commands in one tick is answered in order and planned once ---------------

def _counting_planner(ctrl: Controller) -> dict[str, int]:
    """Count the planner's path plans (set_position) and brakes (halt) on ``ctrl``."""
    calls = {"set_position": 0, "halt": 0}
    for name in calls:
        original = getattr(ctrl.planner, name)

        def counted(*args, _original=original, _name=name, **kwargs):
            calls[_name] += 1
            return _original(*args, **kwargs)
        setattr(ctrl.planner, name, counted)
    return calls


def test_a_flood_of_setpositions_is_answered_in_order_and_planned_once():
    # 20 setPositions in one tick, two of them out of range: every one is answered in
    # order, as if they had come one by one, but only the last accepted one is planned.
    ctrl = Controller(CFG, initial_pose=Pose(0.0, 0.0, 0.0))
    calls = _counting_planner(ctrl)
    flood = [SetPosition(0.1 * k, -0.05 * k, 0.1 * k, seq=k) for k in range(20)]
    flood[7] = SetPosition(9.0, 0.0, seq=7)                    # outside the field
    flood[13] = SetPosition(1.0, 1.0, v_max_mps=5.0, seq=13)   # faster than the robot
    out = ctrl.tick(0.0, (0, 0), commands=flood)
    expected = [("accepted", k, f"setPosition to ({0.1 * k:.3f}, {-0.05 * k:.3f})") for k in range(20)]
    expected[7] = ("rejected", 7, "target (9.000, 0.000) m is outside the field (|x| <= 4.80, |y| <= 3.30)")
    expected[13] = ("rejected", 13, "v_max 5.000 m/s exceeds the robot's limit 2.000 m/s")
    assert [(e.kind, e.seq, e.reason) for e in out.events] == expected
    assert calls["set_position"] == 1 and out.snapshot.mode is Mode.POSITION
    # The result is the last command's alone.
    alone = Controller(CFG, initial_pose=Pose(0.0, 0.0, 0.0))
    alone.tick(0.0, (0, 0), commands=[flood[-1]])
    assert ctrl.planner.target == alone.planner.target
    for t in (0.0, 0.3, 0.9, 5.0):
        assert ctrl.planner.sample(t) == alone.planner.sample(t)


def test_a_halt_in_a_flood_still_preempts():
    # setPositions, a halt, more setPositions: the halt brakes (the robot is at rest: halted at
    # once), the later ones are refused as "halting", and no path is planned at all.
    ctrl = Controller(CFG, initial_pose=Pose(0.0, 0.0, 0.0))
    calls = _counting_planner(ctrl)
    flood = ([SetPosition(1.0, 0.1 * k, seq=k) for k in range(10)] + [Halt(seq=10)]
             + [SetPosition(1.0, 0.1 * k, seq=k) for k in range(11, 16)])
    out = ctrl.tick(0.0, (0, 0), commands=flood)
    kinds = [(e.kind, e.seq) for e in out.events]
    assert kinds == ([("accepted", k) for k in range(11)] + [("rejected", k) for k in range(11, 16)]
                     + [("halted", 10)])
    assert all(e.reason == "robot is halting; send commands once it reports halted" for e in out.events[11:16])
    assert calls == {"set_position": 0, "halt": 1} and out.snapshot.mode is Mode.HALTED


# --- the parameters ------------------------------------------------------------------------

def test_the_safety_parameters_load_validated_and_are_not_changed_at_run_time():
    assert CFG.safety == SafetyParams()  # the shipped robot documents every default
    assert config_from_mapping({"safety": {"stall_s": 2.0}}).safety.stall_s == 2.0
    with pytest.raises(ConfigError, match="replan_lag_m must be > 0"):
        config_from_mapping({"safety": {"replan_lag_m": 0.0}})
    with pytest.raises(ConfigError, match="boundary_margin_m must be >= 0"):
        config_from_mapping({"safety": {"boundary_margin_m": -0.01}})
    with pytest.raises(ConfigError, match="stall_s must exceed the largest dt"):
        config_from_mapping({"safety": {"stall_s": 0.003}})  # 2 periods at 500 Hz are 4 ms
    assert flatten(CFG)["safety.stall_s"] == CFG.safety.stall_s
    with pytest.raises(ConfigError, match="cannot change while the robot runs"):
        with_changes(CFG, {"safety.stall_s": 1.0})


def test_after_a_stall_one_stray_frame_does_not_take_the_estimate_or_the_hold():
    # Seen on a loaded machine: the first frame after a 2 s freeze was one of the camera's
    # outliers (9 cm off); the filter, started afresh, took it, the hold anchored there, and
    # once vision re-seeded the estimate the robot drove 9 cm to the stray point.
    here = Pose(-1.9, -1.0, 0.0)
    ctrl = Controller(CFG, initial_pose=here)
    t = 0.0
    for k in range(50):  # at rest, seen where it is
        t = k * DT
        ctrl.tick(t, (0, 0), [VisionPose(t - 0.01, here.x, here.y, here.h)] if k % 8 == 0 else [])
    ctrl.tick(t + DT, (0, 0), commands=[SetPosition(1.5, -1.0, seq=1)])
    t_resume = t + DT + 2.0  # the loop was frozen for 2 s
    out = ctrl.tick(t_resume, (0, 0))
    assert out.snapshot.mode in (Mode.HALTING, Mode.HALTED)  # the stalled setPosition was dropped
    stray = VisionPose(t_resume + 0.5 * DT, here.x + 0.09, here.y, here.h)  # the first frame after it
    for k in range(1, 120):  # then the camera sees the robot where it is, as before
        t = t_resume + k * DT
        frames = [stray] if k == 1 else [VisionPose(t - 0.01, here.x, here.y, here.h)] if k % 8 == 0 else []
        out = ctrl.tick(t, (0, 0), frames)
        snap = out.snapshot
        assert abs(snap.pose.x - here.x) < 0.01, f"estimate taken by the stray frame at tick {k}: {snap.pose}"
        assert abs(snap.reference.x - here.x) < 0.01, f"hold anchored away from the robot: {snap.reference}"
    assert snap.mode is Mode.HALTED and abs(snap.v_desired_mps) < 0.01


def test_after_a_stall_a_stray_frame_then_a_reseed_never_make_the_robot_drive():
    # Seen beside a running demo: after a 2 s freeze one of the camera's outliers, 6 cm off,
    # passed the gate (the stall grows the uncertainty to 2 cm) and the hold was fixed there;
    # the true frames after it failed the gate until the filter re-seeded on them, and the
    # robot then drove the 6 cm to the stray point.  While the estimate is being corrected
    # after a stall, each correction moves the hold with it: the robot stays where it is.
    here = Pose(-2.2, -1.0, 0.0)
    ctrl = Controller(CFG, initial_pose=here)
    t = 0.0
    for k in range(50):
        t = k * DT
        ctrl.tick(t, (0, 0), [VisionPose(t - 0.01, here.x, here.y, here.h)] if k % 8 == 0 else [])
    ctrl.tick(t + DT, (0, 0), commands=[SetPosition(1.5, -1.0, seq=1)])
    t_resume = t + DT + 2.0
    ctrl.tick(t_resume, (0, 0))
    stray = VisionPose(t_resume + 0.5 * DT, here.x + 0.06, here.y, here.h)
    worst = 0.0
    for k in range(1, 800):  # 1.6 s: 30 rejected frames (0.5 s at 60 Hz), the re-seed, then settling
        t = t_resume + k * DT
        frames = [stray] if k == 1 else [VisionPose(t - 0.01, here.x, here.y, here.h)] if k % 8 == 0 else []
        snap = ctrl.tick(t, (0, 0), frames).snapshot
        worst = max(worst, abs(snap.v_desired_mps))
    assert ctrl.estimator.stats.resets >= 1  # the scenario happened: the filter re-seeded on the true frames
    assert worst < 0.02, f"the robot was asked to drive {worst:.3f} m/s after the stall"
    assert snap.mode is Mode.HALTED and abs(snap.reference.x - here.x) < 0.005 and abs(snap.pose.x - here.x) < 0.005


def test_after_a_stall_the_wheels_are_held_until_the_encoders_have_caught_up():
    # Back from a freeze, the first ticks still see the encoder count from before it (the
    # newest sample is on its way), then the travel over the freeze at once: the hold must
    # not be chased from the stale count (the robot reversed at 0.3 m/s beside a demo).
    here = Pose(-2.2, -1.0, 0.0)
    ctrl = Controller(CFG, initial_pose=here)
    per_tick = round(0.5 * DT / CFG.robot.metres_per_count)  # 0.5 m/s
    counts = 0
    t = 0.0
    for k in range(300):
        t = k * DT
        counts += per_tick if k > 0 else 0
        ctrl.tick(t, (counts, counts), commands=[SetVelocity(0.5, 0.0, seq=1)] if k == 0 else ())
    t_frozen, t_resume = t, t + 2.0
    out = ctrl.tick(t_resume, (counts, counts), encoder_time_s=t_frozen)  # stale count: nothing measured yet
    assert out.brake and out.torque_left_nm == out.torque_right_nm == 0.0
    travel = round(0.1 / CFG.robot.metres_per_count)  # it coasted 10 cm while frozen, then stopped
    counts += travel
    out = ctrl.tick(t_resume + DT, (counts, counts))
    assert out.brake  # one fresh sample measures no speed yet
    for k in range(2, 200):
        out = ctrl.tick(t_resume + k * DT, (counts, counts))
        assert out.snapshot.mode is not Mode.FAULT
        assert not out.brake or k <= _SPEED_WINDOW + 2  # held while the window measures afresh
        assert out.snapshot.v_desired_mps > -0.01, f"reversing at tick {k}: {out.snapshot.v_desired_mps}"
    assert out.snapshot.mode is Mode.HALTED
    assert abs(out.snapshot.reference.x - out.snapshot.pose.x) < 0.005


# --- 11. the referee's rules: HALT holds every robot still, STOP caps the speed ---------------

def _obey(rule: str) -> Callable[[Rig, float], None]:
    return lambda rig, t: rig.ctrl.obey(rule)


def test_a_referee_halt_brakes_a_running_robot_within_two_seconds_and_refuses_motion_until_it_ends():
    # At 2 m/s (v_max) along +x, the referee calls HALT; new commands arrive during it and after.
    rig = Rig(Pose(-3.5, 0.0, 0.0))
    rig.at(0.1, SetVelocity(2.0, 0.0, seq=1, ttl_s=5.0)).call(1.5, _obey("halt"))
    rig.at(2.0, SetPosition(0.0, 1.0, seq=2), SetVelocity(1.0, 0.0, seq=3))
    rig.call(4.0, _obey("run")).at(4.5, SetPosition(1.0, 0.5, seq=4))
    rig.run(8.0)
    assert abs(rig.state_at(1.5)[4]) > 1.9  # it was at full speed
    halted = rig.event("halted")
    assert halted.seq is None and "referee called HALT" in halted.reason
    # Still within 2 s of the HALT (the SSL's promise), in ground truth, and still until the HALT ends.
    still = rig.after(3.5)
    still = still[still[:, 0] < 4.5]
    assert np.abs(still[:, 4]).max() < 0.01 and np.ptp(still[:, 1]) < 0.005
    rejected = {e.seq: e.reason for e in rig.events if e.kind == "rejected"}
    assert set(rejected) == {2, 3} and all("HALT is in force" in r for r in rejected.values())
    # After the HALT the robot stays halted until a new command, then obeys it.
    assert [e.seq for e in rig.events if e.kind == "accepted"] == [1, 4]
    arrived = [e for e in rig.events if e.kind == "arrived" and e.seq == 4]
    assert arrived, [(e.kind, e.seq, e.reason) for e in rig.events]
    _, x, y, *_ = rig.state_at(8.0)
    assert math.hypot(x - 1.0, y - 0.5) < 0.01


def test_the_softest_braking_a_config_may_ask_for_still_stops_a_robot_within_two_seconds_of_a_halt():
    # A client once set limits.d_max_mps2 to 0.25 and blue's own halt took 3.95 s and 1.99 m. The config's
    # bounds refuse a deceleration below the one that keeps the SSL's 2 s; at that lowest one, a HALT from
    # v_max along +x still leaves the robot still within 2 s, in ground truth.
    from racbot.server.config import HALT_BRAKE_S, bounds, with_changes

    softest = bounds(CFG)["limits.d_max_mps2"][0]
    assert softest == pytest.approx(LIM.v_max_mps / HALT_BRAKE_S)
    with pytest.raises(ConfigError, match="still within 2 s"):
        with_changes(CFG, {"limits.d_max_mps2": softest * 0.99})
    rig = Rig(Pose(-3.5, 0.0, 0.0), config=with_changes(CFG, {"limits.d_max_mps2": softest}))
    rig.at(0.1, SetVelocity(LIM.v_max_mps, 0.0, seq=1, ttl_s=5.0)).call(1.5, _obey("halt")).run(4.0)
    assert abs(rig.state_at(1.5)[4]) > 0.95 * LIM.v_max_mps  # at full speed when the HALT came
    still = rig.after(3.5)
    assert np.abs(still[:, 4]).max() < 0.01 and np.ptp(still[:, 1]) < 0.005


@pytest.mark.parametrize("rule", ["stop", "silent"])
def test_a_referee_stop_caps_a_running_move_and_new_commands_at_the_stop_speed(rule):
    # A setPosition across the field at v_max (2 m/s); STOP (or a referee gone silent) at 1.2 s.
    rig = Rig(Pose(-3.5, -1.0, 0.0))
    rig.at(0.1, SetPosition(3.5, -1.0, seq=1)).call(1.2, _obey(rule)).run(2.5)
    assert np.abs(rig.table()[:, 4]).max() > 1.9  # at full speed before
    # Braked to the cap at d_max (0.5 m/s at 3 m/s^2: 0.17 s, well inside the SSL's 2 s), then under it.
    assert np.abs(rig.after(2.2)[:, 4]).max() <= STOP_SPEED_MPS * 1.03
    rig.at(2.5, SetVelocity(2.0, math.pi / 2, seq=2, ttl_s=1.0)).run(4.0)
    accepted = [e for e in rig.events if e.kind == "accepted" and e.seq == 2][0]
    assert "capped at 1.50 m/s" in accepted.reason and ("silent" in accepted.reason) == (rule == "silent")
    assert np.abs(rig.after(2.2)[:, 4]).max() <= STOP_SPEED_MPS * 1.03
    assert np.abs(rig.after(3.0)[:, 4]).max() > STOP_SPEED_MPS * 0.9  # it drives, at the cap
    # Play resumes: the cap is lifted for the next command.
    rig.call(4.0, _obey("run")).at(4.1, SetVelocity(2.0, 0.0, seq=3, ttl_s=1.0)).run(5.2)
    assert np.abs(rig.after(4.8)[:, 4]).max() > 1.9
