"""Pose error, Kanayama tracking and the terminal regulator on an ideal unicycle."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racbot.server.config import KinematicGains
from racbot.server.geometry import Pose, pose_error, wrap_angle
from racbot.server.kinematic import TerminalRegulator, kanayama

angles = st.floats(-10.0, 10.0, allow_nan=False)


@given(angles)
def test_wrap_angle_stays_in_range_and_is_equivalent(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_at_the_seam():
    # Both ends of the seam map to +π: the interval is half-open at -π.
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.1) == 0.1


def test_pose_error_of_a_target_ahead_and_left():
    # Robot at (1, 1) facing +y (h = π/2).  A target at (1, 2) is 1 m straight
    # ahead: x_e = 1, y_e = 0.  A target at (0, 1) is 1 m to the robot's left.
    robot = Pose(1.0, 1.0, math.pi / 2)
    ahead = pose_error(robot, Pose(1.0, 2.0, math.pi / 2))
    assert ahead.x == pytest.approx(1.0) and ahead.y == pytest.approx(0.0) and ahead.h == 0.0
    left = pose_error(robot, Pose(0.0, 1.0, math.pi))
    assert left.x == pytest.approx(0.0, abs=1e-12) and left.y == pytest.approx(1.0)
    assert left.h == pytest.approx(math.pi / 2)


def test_pose_error_heading_wraps_across_pi():
    err = pose_error(Pose(0, 0, math.pi - 0.05), Pose(0, 0, -math.pi + 0.05))
    assert err.h == pytest.approx(0.1)


def test_kanayama_is_the_reference_velocity_on_the_reference():
    g = KinematicGains()
    assert kanayama(Pose(0, 0, 0), 0.7, -0.3, g) == pytest.approx((0.7, -0.3))


def test_kanayama_corrects_towards_the_reference():
    g = KinematicGains()
    v, _ = kanayama(Pose(0.1, 0, 0), 0.5, 0.0, g)  # reference ahead: speed up
    assert v > 0.5
    _, w = kanayama(Pose(0, 0.05, 0), 0.5, 0.0, g)  # reference to the left: turn left
    assert w > 0
    _, w = kanayama(Pose(0, 0.05, 0), -0.5, 0.0, g)  # driving backwards, reference on the left: turn right
    assert w < 0


def _drive(pose: Pose, v: float, w: float, dt: float) -> Pose:
    h_mid = pose.h + w * dt / 2
    return Pose(pose.x + v * dt * math.cos(h_mid), pose.y + v * dt * math.sin(h_mid), wrap_angle(pose.h + w * dt))


@pytest.mark.parametrize("v_r", [0.3, -0.3, 1.5])
def test_kanayama_converges_onto_a_straight_reference(v_r):
    # An ideal unicycle starting 5 cm to the side and 0.3 rad off a straight
    # reference converges onto it, forwards and backwards.
    g = KinematicGains()
    dt = 0.002
    robot = Pose(0.0, 0.05, 0.3)
    for k in range(int(4.0 / dt)):
        t = k * dt
        ref = Pose(v_r * t, 0.0, 0.0)
        v, w = kanayama(pose_error(robot, ref), v_r, 0.0, g)
        robot = _drive(robot, v, w, dt)
    err = pose_error(robot, Pose(v_r * 4.0, 0.0, 0.0))
    assert abs(err.y) < 1e-3 and abs(err.x) < 1e-3 and abs(err.h) < 1e-2


def _regulate(start: Pose, goal: Pose, heading_given: bool, seconds: float = 8.0) -> tuple[Pose, float, TerminalRegulator]:
    """The regulator alone on an ideal unicycle: (end pose, worst heading error on the way, regulator)."""
    g = KinematicGains()
    reg = TerminalRegulator(g)
    dt = 0.002
    robot, worst = start, abs(wrap_angle(goal.h - start.h))
    for _ in range(int(seconds / dt)):
        v, w = reg.command(robot, goal, heading_given)
        v = max(-0.5, min(0.5, v))
        w = max(-6.0, min(6.0, w))
        robot = _drive(robot, v, w, dt)
        worst = max(worst, abs(wrap_angle(goal.h - robot.h)))
    return robot, worst, reg


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
def test_terminal_regulator_with_a_heading_closes_along_and_heading_and_never_turns_away(x, y, h, goal_h):
    # With a goal heading the regulator closes the error along the goal's line and in heading,
    # never turning the robot further from the goal heading than it started; what is left beside
    # the line is the controller's to park (wants_approach), not a turn towards a goal mm away.
    goal = Pose(0.0, 0.0, goal_h)
    start = Pose(x, y, h)
    end, worst, reg = _regulate(start, goal, heading_given=True)
    g = KinematicGains()
    along, beside = TerminalRegulator.offsets(end, goal)
    assert abs(along) <= g.hold_position_m
    assert abs(wrap_angle(goal_h - end.h)) <= g.hold_heading_rad
    assert worst <= abs(wrap_angle(goal_h - h)) + 1e-9
    assert reg.wants_approach(end, goal) == (abs(beside) > g.approach_lateral_m)
    assert reg.holding == (abs(beside) <= g.approach_lateral_m)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-math.pi, math.pi))
def test_terminal_regulator_without_a_heading_reaches_the_position(x, y, h):
    goal = Pose(0.0, 0.0, 0.0)
    end, _, reg = _regulate(Pose(x, y, h), goal, heading_given=False)
    assert end.distance_to(goal) <= KinematicGains().resume_position_m
    assert reg.holding


def test_terminal_regulator_offsets_are_in_the_goal_frame():
    # A goal facing +y: a robot 1 cm to its left (-x) and 2 cm ahead (+y).
    along, beside = TerminalRegulator.offsets(Pose(-0.01, 0.02, 0.0), Pose(0.0, 0.0, math.pi / 2))
    assert along == pytest.approx(0.02) and beside == pytest.approx(0.01)


def test_terminal_regulator_holds_still_inside_the_deadband():
    # Inside the deadband, small measurement noise must not make the robot move.
    reg = TerminalRegulator(KinematicGains())
    goal = Pose(0, 0, 0)
    outputs = [reg.command(Pose(0.0005 * math.cos(k), 0.0005 * math.sin(k), 0.001 * math.sin(3 * k)), goal, True)
               for k in range(50)]
    assert max(abs(w) for _, w in outputs) < 0.05
    assert max(abs(v) for v, _ in outputs) < 0.01
    assert reg.holding
