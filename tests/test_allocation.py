"""Torque allocation: eqs. 1-2 and saturation that keeps the curvature."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from racbot.server.allocation import body_wrench, wheel_torques
from racbot.server.config import RobotParams

robot = RobotParams()
wrench = st.tuples(st.floats(-100, 100), st.floats(-10, 10))


def test_pure_push_and_pure_turn():
    # F = 4 N straight: each wheel takes half, τ = R F / 2 = 0.025 · 4 / 2 = 0.05 N·m.
    a = wheel_torques(4.0, 0.0, robot)
    assert a.torque_left_nm == pytest.approx(0.05) and a.torque_right_nm == pytest.approx(0.05)
    # M = 0.3 N·m: τ_r = −τ_l = R M / (2 L) = 0.025 · 0.3 / 0.15 = 0.05 N·m; right wheel forward turns CCW.
    a = wheel_torques(0.0, 0.3, robot)
    assert a.torque_right_nm == pytest.approx(0.05) and a.torque_left_nm == pytest.approx(-0.05)


@given(wrench)
def test_unsaturated_allocation_inverts_the_dynamic_model(fm):
    force, moment = fm
    a = wheel_torques(force, moment, robot)
    if not a.saturated:
        f2, m2 = body_wrench(a.torque_left_nm, a.torque_right_nm, robot)
        assert f2 == pytest.approx(force, abs=1e-9) and m2 == pytest.approx(moment, abs=1e-9)


@given(wrench)
def test_saturation_respects_the_limit_and_keeps_the_curvature(fm):
    force, moment = fm
    a = wheel_torques(force, moment, robot)
    lim = robot.torque_max_nm
    assert max(abs(a.torque_left_nm), abs(a.torque_right_nm)) <= lim + 1e-12
    f2, m2 = body_wrench(a.torque_left_nm, a.torque_right_nm, robot)
    turn = robot.wheel_radius_m * moment / (2 * robot.half_base_m)
    turn_out = (a.torque_right_nm - a.torque_left_nm) / 2
    if abs(turn) * a.scale >= min(abs(turn), lim / 2):
        # Both scaled by one factor: the ratio M/F (the curvature) is unchanged.
        assert f2 == pytest.approx(a.scale * force, abs=1e-9) and m2 == pytest.approx(a.scale * moment, abs=1e-9)
    else:
        # A large push would have starved the rotation: it keeps min(|turn|, limit/2).
        assert abs(turn_out) == pytest.approx(min(abs(turn), lim / 2))
        assert max(abs(a.torque_left_nm), abs(a.torque_right_nm)) == pytest.approx(lim)
    if moment != 0 and turn_out != 0:
        assert math.copysign(1, m2) == math.copysign(1, moment)


@given(wrench, st.floats(-1e-3, 1e-3), st.floats(-1e-4, 1e-4))
def test_allocation_is_continuous(fm, df, dm):
    # No switching between branches: a tiny change of demand is a tiny change of torque
    # (a jump here made the wheels chatter while one was blocked).
    a = wheel_torques(*fm, robot)
    b = wheel_torques(fm[0] + df, fm[1] + dm, robot)
    bound = 2 * robot.wheel_radius_m * (abs(df) + abs(dm) / robot.half_base_m) + 1e-9
    assert abs(a.torque_left_nm - b.torque_left_nm) <= bound
    assert abs(a.torque_right_nm - b.torque_right_nm) <= bound


def test_clipping_each_wheel_would_have_lost_the_turn():
    # A straight push far beyond the limit with a small turn: clipping each
    # wheel would give equal torques and lose the turn entirely.  Here the
    # turn keeps its full share (below half the limit) and the push the rest.
    a = wheel_torques(100.0, 0.05, robot)
    turn = robot.wheel_radius_m * 0.05 / (2 * robot.half_base_m)
    assert (a.torque_right_nm - a.torque_left_nm) / 2 == pytest.approx(turn)
    assert a.torque_right_nm == pytest.approx(robot.torque_max_nm)
