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


robots = st.builds(RobotParams, wheel_radius_m=st.floats(0.01, 0.1), wheel_base_m=st.floats(0.06, 0.18),
                   torque_max_nm=st.floats(0.05, 2.0))
demand = st.tuples(st.floats(-1000, 1000), st.floats(-100, 100))


@given(demand, robots)
def test_saturation_keeps_every_stated_guarantee(fm, params):
    force, moment = fm
    a = wheel_torques(force, moment, params)
    lim, eps = params.torque_max_nm, 1e-9
    push = params.wheel_radius_m * force / 2
    turn = params.wheel_radius_m * moment / (2 * params.half_base_m)
    push_out = (a.torque_left_nm + a.torque_right_nm) / 2
    turn_out = (a.torque_right_nm - a.torque_left_nm) / 2
    assert max(abs(a.torque_left_nm), abs(a.torque_right_nm)) <= lim + eps
    if abs(push) + abs(turn) <= lim:
        assert push_out == pytest.approx(push, abs=eps) and turn_out == pytest.approx(turn, abs=eps)
        assert a.scale == 1.0
        return
    assert max(abs(a.torque_left_nm), abs(a.torque_right_nm)) == pytest.approx(lim)  # the whole limit used
    for asked, got in ((push, push_out), (turn, turn_out)):
        assert abs(got) <= abs(asked) + eps and asked * got >= 0  # never more than asked, never reversed
    floor = min(abs(turn), lim / 2)
    assert abs(turn_out) >= floor - eps  # rotation keeps its floor
    # Shares of demands too small to survive the wheels' sum and difference in floating point are not judged.
    shares = [abs(got) / abs(asked) for asked, got in ((push, push_out), (turn, turn_out)) if abs(asked) > 1e-6 * lim]
    kept = abs(push_out * turn - turn_out * push) <= 1e-9 * max(1.0, abs(push * turn))
    # The curvature is kept (one factor for both) unless the turn is exactly at its floor.
    assert kept or turn_out == pytest.approx(math.copysign(floor, turn), abs=eps)
    assert a.saturated and (not shares or a.scale == pytest.approx(min(shares), rel=1e-6))


def test_a_big_push_with_a_small_turn_keeps_the_turn_and_reports_the_push_share():
    a = wheel_torques(1000.0, 0.05, robot)
    turn = robot.wheel_radius_m * 0.05 / (2 * robot.half_base_m)
    push = robot.wheel_radius_m * 1000.0 / 2
    assert (a.torque_right_nm - a.torque_left_nm) / 2 == pytest.approx(turn)  # the whole turn
    assert a.scale == pytest.approx((robot.torque_max_nm - turn) / push)      # the push's share, not |t|+|p|'s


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
