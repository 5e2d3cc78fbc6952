"""The simulated body and its disturbances, against hand-derived motion."""

import math

import pytest

from racbot.server.config import RobotParams
from racbot.server.geometry import Pose
from racbot.sim.disturbances import BlockedWheel, CableDrag, Push, Script, WheelSlip
from racbot.sim.body import RobotBody

FRICTIONLESS = RobotParams(viscous_linear_nspm=0.0, viscous_angular_nmsprad=0.0, coulomb_force_n=0.0,
                           coulomb_moment_nm=0.0, motor_time_constant_s=0.0)


def _run(body: RobotBody, torques, seconds: float, script: Script | None = None, dt: float = 0.001):
    script = script or Script()
    for k in range(int(round(seconds / dt))):
        body.step(dt, torques, script.effects(k * dt, dt, body.pose))


def test_equal_torques_accelerate_straight():
    # τ = 0.05 N·m a wheel: F = 2τ/R = 4 N, a = F/m = 1.6 m/s²; after 1 s v = 1.6, x = 0.8.
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.05, 0.05), 1.0)
    assert body.state.v == pytest.approx(1.6, rel=1e-3)
    assert body.pose.x == pytest.approx(0.8, rel=1e-2)
    assert body.pose.y == pytest.approx(0.0, abs=1e-12) and body.pose.h == 0.0


def test_opposite_torques_turn_in_place():
    # τ_r = −τ_l = 0.01: M = 2 L τ / R = 2·0.075·0.01/0.025 = 0.06 N·m, ω̇ = M/I.
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (-0.01, 0.01), 0.5)
    assert body.state.w == pytest.approx(0.06 / FRICTIONLESS.inertia_kgm2 * 0.5, rel=1e-3)
    assert math.hypot(body.pose.x, body.pose.y) < 1e-12
    # Encoders: pure rotation, the wheels roll equal and opposite distances, Δh = (d_r − d_l)/b.
    left, right = body.encoder_counts
    mpc = FRICTIONLESS.metres_per_count
    dh = (right - left) * mpc / FRICTIONLESS.wheel_base_m
    turned = body.state.w * 0.5 / 2  # uniform acceleration from rest
    # Semi-implicit Euler leads by one step in 500: 0.2 %, plus one count of quantisation.
    assert dh == pytest.approx(turned, rel=4e-3)


def test_encoders_count_whole_ticks():
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.05, 0.05), 0.3)
    left, right = body.encoder_counts
    assert isinstance(left, int) and left == right
    travelled = body.state.wheel_left_rad * FRICTIONLESS.wheel_radius_m
    assert abs(left * FRICTIONLESS.metres_per_count - travelled) < FRICTIONLESS.metres_per_count


def test_coulomb_friction_holds_a_robot_under_a_small_push():
    body = RobotBody.at(RobotParams(), Pose(0, 0, 0))
    small = RobotParams().coulomb_force_n * RobotParams().wheel_radius_m / 2 * 0.5  # half the breakaway force
    _run(body, (small, small), 1.0)
    assert body.state.v == 0.0 and body.pose.x == 0.0


def test_blocked_left_wheel_pivots_about_it():
    # Left wheel held: its contact point (0, +L) stays put while the right wheel drives.
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    script = Script([BlockedWheel("left", 0.0, 10.0)])
    _run(body, (0.0, 0.02), 0.5, script)
    L = FRICTIONLESS.half_base_m
    p = body.pose
    left_contact = (p.x - L * math.sin(p.h), p.y + L * math.cos(p.h))
    assert body.state.w > 0
    assert left_contact[0] == pytest.approx(0.0, abs=1e-6) and left_contact[1] == pytest.approx(L, abs=1e-6)
    assert body.encoder_counts[0] == 0


def test_cable_drag_pulls_towards_its_anchor():
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.0, 0.0), 1.0, Script([CableDrag(1.0, anchor_x_m=-5.0, anchor_y_m=0.0)]))
    # a = F/m = 0.4 m/s² backwards: x = −½ a t² = −0.2 m.
    assert body.pose.x == pytest.approx(-0.2, rel=1e-2)


def test_push_changes_speed_by_impulse_over_mass_and_skids_sideways():
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.0, 0.0), 0.2, Script([Push(0.1, impulse_x_ns=0.5, impulse_y_ns=0.25)]))
    assert body.state.v == pytest.approx(0.5 / FRICTIONLESS.mass_kg)
    assert body.pose.y > 0.001  # skidded sideways, then the tyres caught it
    assert body.state.u < 0.25 / FRICTIONLESS.mass_kg * 0.2


def test_slip_makes_the_encoders_overcount_and_weakens_the_push():
    # Both wheels at slip ratio 0.5: half the force reaches the ground
    # (a = 0.5·4/2.5 = 0.8 m/s², x = 0.4 m after 1 s) and each wheel spins
    # twice as far as the ground moves.
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.05, 0.05), 1.0, Script([WheelSlip("left", 0.5, 0.0, 10.0), WheelSlip("right", 0.5, 0.0, 10.0)]))
    assert body.pose.x == pytest.approx(0.4, rel=1e-2)
    left, right = body.encoder_counts
    assert left * FRICTIONLESS.metres_per_count == pytest.approx(2 * body.pose.x, rel=1e-3)


def test_one_slipping_wheel_turns_the_robot():
    body = RobotBody.at(FRICTIONLESS, Pose(0, 0, 0))
    _run(body, (0.02, 0.02), 0.5, Script([WheelSlip("left", 0.5, 0.0, 10.0)]))
    # The weaker left wheel lets the right one turn the robot counter-clockwise.
    assert body.state.w > 0
