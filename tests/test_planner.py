"""The 2D path planner: limits, kinematic consistency, exact arrival, velocity mode, halt.

Every trajectory is checked the way a tracking controller sees it: sampled
every 2 ms, derivatives taken by finite differences of the samples.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racbot.server.config import Limits
from racbot.server.geometry import Pose, wrap_angle
from racbot.server.planner import Planner, Reference

LIM = Limits()          # v 2 m/s, a 3, d 4 m/s², w 6 rad/s, alpha 30 rad/s², a_lat 3 m/s²
DT = 0.002              # the control tick
SWEEP = settings(max_examples=60, deadline=None, derandomize=True, database=None)
REL = 1e-6              # relative slack on a limit reached exactly (rounding)


def rollout(p: Planner, t0: float, t1: float, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Sample the planner on a grid; columns x, y, h, v, w, a, alpha."""
    ts = t0 + dt * np.arange(int(round((t1 - t0) / dt)) + 1)
    refs = [p.sample(float(t)) for t in ts]
    return ts, np.array([[r.x, r.y, r.h, r.v, r.w, r.a, r.alpha] for r in refs])


def check_limits(X: np.ndarray, dt: float = DT, v_cap: float = LIM.v_max_mps) -> None:
    x, y, h, v, w, a, alpha = X.T
    assert np.all(np.abs(v) <= v_cap * (1 + REL))
    assert np.all(np.abs(w) <= LIM.w_max_radps * (1 + REL))
    assert np.all(np.abs(v * w) <= LIM.a_lat_max_mps2 * (1 + REL))
    speed_rate = np.diff(np.abs(v)) / dt           # gaining speed <= a_max, losing it <= d_max
    assert speed_rate.max(initial=0) <= LIM.a_max_mps2 * (1 + REL)
    assert speed_rate.min(initial=0) >= -LIM.d_max_mps2 * (1 + REL)
    assert np.abs(np.diff(w) / dt).max(initial=0) <= LIM.alpha_max_radps2 * (1 + REL)
    # The reported derivatives obey the same limits.
    assert np.all(np.abs(a) <= max(LIM.a_max_mps2, LIM.d_max_mps2) * (1 + REL))
    assert np.all(np.abs(alpha) <= LIM.alpha_max_radps2 * (1 + REL))
    assert np.all((h > -math.pi) & (h <= math.pi))


def check_kinematics(X: np.ndarray, dt: float = DT, tol: float = 1e-4) -> None:
    """Integrate x' = v cos h, y' = v sin h, h' = w (trapezoid) and compare with the samples."""
    x, y, h, v, w = X[:, :5].T

    def integral(f: np.ndarray) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * dt)])

    hu = np.unwrap(h)
    assert np.abs(integral(v * np.cos(h)) - (x - x[0])).max() < tol
    assert np.abs(integral(v * np.sin(h)) - (y - y[0])).max() < tol
    assert np.abs(integral(w) - (hu - hu[0])).max() < tol
    # Pointwise too: the chord between two ticks follows the mean of v·(cos h, sin h).
    vx, vy = v * np.cos(h), v * np.sin(h)
    assert np.abs(np.diff(x) / dt - 0.5 * (vx[1:] + vx[:-1])).max() < 0.02
    assert np.abs(np.diff(y) / dt - 0.5 * (vy[1:] + vy[:-1])).max() < 0.02


def planned(start: Pose, tx: float, ty: float, th: float | None, v_max: float | None = None) -> Planner:
    p = Planner(LIM)
    p.hold(0.0, start)
    p.set_position(0.0, start, tx, ty, th, v_max)
    return p


def end_time(p: Planner) -> float:
    """Bisect the first tick-free instant at which the path is finished."""
    lo, hi = 0.0, 1.0
    while not p.finished(hi):
        hi *= 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if p.finished(mid) else (mid, hi)
    return hi


def assert_arrived(p: Planner, t: float, tx: float, ty: float, th: float) -> None:
    for tt in (t, t + 1.0):
        r = p.sample(tt)
        assert abs(r.x - tx) <= 1e-9 and abs(r.y - ty) <= 1e-9
        assert abs(wrap_angle(r.h - th)) <= 1e-9
        assert r.v == 0.0 and r.w == 0.0
        assert p.finished(tt)


# ---------------------------------------------------------------- position mode

angles = st.floats(-math.pi, math.pi)
distances = st.one_of(st.just(0.0), st.floats(1e-3, 5e-3), st.floats(0.01, 3.0))


@SWEEP
@given(sx=st.floats(-4, 4), sy=st.floats(-3, 3), sh=angles, dist=distances, bearing=angles,
       th=st.one_of(st.none(), angles), v_max=st.one_of(st.none(), st.floats(0.2, 3.0)))
def test_position_paths_respect_limits_and_end_exactly(sx, sy, sh, dist, bearing, th, v_max):
    start = Pose(sx, sy, sh)
    tx, ty = sx + dist * math.cos(bearing), sy + dist * math.sin(bearing)
    p = planned(start, tx, ty, th, v_max)
    r0 = p.sample(0.0)
    assert (r0.x, r0.y) == (sx, sy) and abs(wrap_angle(r0.h - sh)) < 1e-12 and r0.v == r0.w == 0.0
    t_end = end_time(p)
    ts, X = rollout(p, 0.0, t_end + 0.02)
    check_limits(X, v_cap=LIM.v_max_mps if v_max is None else min(v_max, LIM.v_max_mps))
    check_kinematics(X)
    assert p.mode == "position" and p.target is not None
    final_h = p.target.h
    if th is not None:
        assert abs(wrap_angle(final_h - th)) <= 1e-12
    elif dist > 0:
        # No heading asked: arrive facing along (or, driving backwards, against) the travel.
        assert abs(math.sin(final_h - bearing)) < 1e-9
    assert_arrived(p, t_end, tx, ty, final_h)
    # Continuity into the final hold: just before the end the reference is already there.
    r = p.sample(t_end - 1e-7)
    assert math.hypot(r.x - tx, r.y - ty) < 1e-6 and abs(wrap_angle(r.h - final_h)) < 1e-5


def test_fine_kinematic_consistency_of_curves_and_lines():
    # A 0.2 ms grid makes the trapezoid integration error negligible, so any
    # mismatch between pose and (v, w) (e.g. the curve's arc-length table) shows.
    for tx, ty, th in [(1.0, 0.3, 0.2), (1.0, 1.0, math.pi / 2), (-1.5, 0.4, 0.3), (2.0, -1.0, None)]:
        p = planned(Pose(0.0, 0.0, 0.0), tx, ty, th)
        _, X = rollout(p, 0.0, end_time(p), dt=2e-4)
        check_kinematics(X, dt=2e-4, tol=2e-6)


def test_straight_line_time_is_the_triangular_profile():
    # 1 m from rest to rest: reaching 2 m/s would take 2²/6 + 2²/8 = 1.17 m > 1 m, so the
    # profile is a triangle with v_p² (1/2a + 1/2d) = 1  ->  v_p = sqrt(24/7) = 1.852 m/s,
    # T = v_p/a + v_p/d = 1.0801 s.
    p = planned(Pose(0.0, 0.0, 0.0), 1.0, 0.0, None)
    v_p = math.sqrt(24 / 7)
    assert end_time(p) == pytest.approx(v_p / 3 + v_p / 4, abs=1e-9)
    _, X = rollout(p, 0.0, 1.2)
    assert X[:, 3].max() == pytest.approx(v_p, abs=0.01)
    assert np.all(X[:, 1] == 0.0) and np.all(X[:, 2] == 0.0) and np.all(X[:, 4] == 0.0)


def test_rotation_in_place_is_the_trapezoidal_profile():
    # 90° on the spot: w_max²/alpha = 1.2 rad < π/2, so w cruises at 6 rad/s;
    # T = Δ/w_max + w_max/alpha = 0.2618 + 0.2 = 0.4618 s.
    p = planned(Pose(0.5, 0.5, 0.0), 0.5, 0.5, math.pi / 2)
    assert end_time(p) == pytest.approx(math.pi / 2 / 6 + 6 / 30, abs=1e-9)
    _, X = rollout(p, 0.0, 0.5)
    assert np.all(X[:, 0] == 0.5) and np.all(X[:, 1] == 0.5) and np.all(X[:, 3] == 0.0)
    assert X[:, 4].max() == pytest.approx(6.0)


def test_heading_wraps_the_short_way_across_pi():
    # From 3.1 to −3.1 is 2π − 6.2 = 0.0832 rad counter-clockwise, not 6.2 clockwise.
    p = planned(Pose(0.0, 0.0, 3.1), 0.0, 0.0, -3.1)
    short = 2 * math.pi - 6.2
    assert end_time(p) == pytest.approx(2 * math.sqrt(short / 30), abs=1e-9)   # triangular ω
    _, X = rollout(p, 0.0, 0.2)
    hu = np.unwrap(X[:, 2])
    assert hu.min() >= 3.1 - 1e-12 and hu.max() <= 3.1 + short + 1e-9
    assert np.all(X[:, 4] >= 0.0)
    assert_arrived(p, 0.2, 0.0, 0.0, -3.1)


def test_target_behind_is_reached_driving_backwards():
    # Straight behind, no final heading: backwards needs no rotation at all.
    p = planned(Pose(1.0, 2.0, 0.3), 1.0 - math.cos(0.3), 2.0 - math.sin(0.3), None)
    _, X = rollout(p, 0.0, end_time(p))
    assert np.all(X[:, 3] <= 0.0) and X[:, 3].min() < -1.0
    assert np.allclose(X[:, 2], 0.3, atol=1e-12) and np.all(X[:, 4] == 0.0)
    # The robot moves opposite to its heading: the displacement is along −(cos h, sin h).
    dx, dy = np.diff(X[:, 0]), np.diff(X[:, 1])
    assert np.all(dx * math.cos(0.3) + dy * math.sin(0.3) <= 1e-15)
    assert p.target == pytest.approx(Pose(1.0 - math.cos(0.3), 2.0 - math.sin(0.3), 0.3))


def test_zero_distance_only_rotates():
    p = planned(Pose(0.2, -0.1, 1.0), 0.2, -0.1, -2.0)
    _, X = rollout(p, 0.0, end_time(p))
    assert np.all(X[:, 0] == 0.2) and np.all(X[:, 1] == -0.1) and np.all(X[:, 3] == 0.0)
    check_limits(X)
    assert_arrived(p, end_time(p), 0.2, -0.1, -2.0)


def test_tiny_sideways_move():
    # 3 mm to the left, same heading: turn 90°, creep 3 mm, turn back.
    p = planned(Pose(0.0, 0.0, 0.0), 0.0, 0.003, 0.0)
    t_end = end_time(p)
    _, X = rollout(p, 0.0, t_end)
    check_limits(X)
    check_kinematics(X)
    assert np.abs(X[:, 0]).max() < 1e-9                       # never leaves the y axis
    assert_arrived(p, t_end, 0.0, 0.003, 0.0)


def test_final_heading_near_the_line_uses_a_curve():
    # Heading 0 → 0.2 rad over a chord at 0.29 rad: a curve drives through without stopping.
    p = planned(Pose(0.0, 0.0, 0.0), 1.0, 0.3, 0.2)
    t_end = end_time(p)
    _, X = rollout(p, 0.0, t_end)
    assert np.all(X[1:-1, 3] > 0.0) and np.abs(X[:, 4]).max() > 0.1
    # Rotate-line-rotate would need two in-place turns on top of the 1.044 m line.
    line = math.sqrt(2 * math.hypot(1.0, 0.3) * 12 / 7)
    assert t_end < line / 3 + line / 4 + 2 * 2 * math.sqrt(0.29 / 30)


def test_v_max_caps_the_cruise_speed():
    p = planned(Pose(0.0, 0.0, 0.0), 3.0, 0.0, None, v_max=0.5)
    _, X = rollout(p, 0.0, end_time(p))
    assert X[:, 3].max() == pytest.approx(0.5)


def test_resending_the_target_keeps_the_plan():
    p = planned(Pose(0.0, 0.0, 0.0), 2.0, 1.0, None)
    t_end = end_time(p)
    before = p.sample(0.5)
    p.set_position(0.5, Pose(9.0, 9.0, 0.0), 2.0, 1.0, None)
    assert p.sample(0.5) == before and end_time(p) == pytest.approx(t_end)


@pytest.mark.parametrize("beside, via_x", [(0.012, -0.24), (-0.004, -0.06), (0.012, 0.24)])
def test_an_approach_parks_through_a_pose_on_the_targets_line(beside, via_x):
    # A robot at rest 12 mm (or 4 mm) beside its target's line, facing the target heading: the plan
    # goes to the via pose (backing up, or ahead), then along the line to the target, within every
    # limit, continuous, consistent, never turning far from the target heading.
    target = Pose(1.0, 0.5, 0.3)
    c, s = math.cos(target.h), math.sin(target.h)
    robot = Pose(target.x - s * beside, target.y + c * beside, target.h)
    p = planned(robot, target.x, target.y, target.h)
    t0 = end_time(p) + 0.1
    via = Pose(target.x + c * via_x, target.y + s * via_x, target.h)
    assert p.approach(t0, robot, via)
    t_end = end_time(p)
    ts, X = rollout(p, t0, t_end + 0.01)
    check_limits(X)
    check_kinematics(X)
    assert np.hypot(X[:, 0] - via.x, X[:, 1] - via.y).min() < 1e-6
    assert np.abs([wrap_angle(h - target.h) for h in X[:, 2]]).max() < math.radians(8.0)
    end = p.sample(t_end + 0.01)
    assert Pose(end.x, end.y, end.h).distance_to(target) < 1e-9 and abs(wrap_angle(end.h - target.h)) < 1e-9
    assert p.target == target
    p.set_position(t0 + 0.2, robot, target.x, target.y, target.h)  # the same command again keeps the manoeuvre
    assert end_time(p) == pytest.approx(t_end)


def test_an_approach_needs_a_set_position_with_a_heading():
    p = planned(Pose(0.0, 0.0, 0.0), 1.0, 0.0, None)
    assert not p.approach(10.0, Pose(1.0, 0.01, 0.0), Pose(0.8, 0.0, 0.0))
    p.hold(10.0, Pose(1.0, 0.0, 0.0))
    assert not p.approach(10.0, Pose(1.0, 0.01, 0.0), Pose(0.8, 0.0, 0.0))


def test_new_target_while_moving_brakes_then_replans():
    p = Planner(LIM)
    p.hold(0.0, Pose(0.0, 0.0, 0.0))
    p.set_velocity(0.0, Pose(0.0, 0.0, 0.0), 1.0, 0.0)
    _, X1 = rollout(p, 0.0, 1.0)
    moving = p.sample(1.0)
    p.set_position(1.0, Pose(5.0, 5.0, 0.0), -1.0, 1.0, math.pi)   # `start` is ignored while moving
    now = p.sample(1.0)
    assert (now.x, now.y, now.h, now.v, now.w) == (moving.x, moving.y, moving.h, moving.v, moving.w)
    t_end = end_time(p)
    _, X2 = rollout(p, 1.0, t_end)
    check_limits(np.vstack([X1, X2]))
    check_kinematics(np.vstack([X1, X2[1:]]))
    brake = X2[: np.argmax(X2[:, 3] <= 1e-12)]        # first it stops along +x, at d_max: 0.25 s
    assert len(brake) == 125 and np.diff(brake[:, 3]) == pytest.approx(-4.0 * DT)
    assert np.all(brake[:, 1] == 0.0) and np.all(brake[:, 2] == 0.0)
    assert_arrived(p, t_end, -1.0, 1.0, math.pi)


# ---------------------------------------------------------------- velocity mode

def driving(v: float, angle: float, start: Pose = Pose(0.0, 0.0, 0.0)) -> Planner:
    p = Planner(LIM)
    p.hold(0.0, start)
    p.set_velocity(0.0, start, v, angle)
    return p


@SWEEP
@given(v=st.floats(-2.0, 2.0), angle=angles, sh=angles)
def test_velocity_mode_converges_to_heading_speed_and_direction(v, angle, sh):
    p = driving(v, angle, Pose(0.3, -0.2, sh))
    assert p.sample(0.0).pose() == Pose(0.3, -0.2, wrap_angle(sh))
    _, X = rollout(p, 0.0, 3.0)
    check_limits(X)
    check_kinematics(X)
    r = p.sample(3.0)
    body = angle if v >= 0 else angle + math.pi
    assert abs(wrap_angle(r.h - body)) < 1e-9 and abs(r.v - v) < 1e-9 and abs(r.w) < 1e-9
    if abs(v) > 0.05:
        moved = np.diff(X[-250:, :2], axis=0).sum(axis=0)             # the last 0.5 s
        assert abs(wrap_angle(math.atan2(moved[1], moved[0]) - angle)) < 1e-9
        assert np.hypot(*moved) == pytest.approx(abs(v) * 0.498, rel=1e-9)
    assert p.mode == "velocity" and not p.finished(3.0) and p.target is None


def test_negative_speed_drives_backwards():
    p = driving(-0.5, 0.7)
    _, X = rollout(p, 0.0, 3.0)
    late = X[-200:]
    assert np.allclose(late[:, 2], wrap_angle(0.7 + math.pi)) and np.allclose(late[:, 3], -0.5)
    d = np.diff(late[:, :2], axis=0)
    heading = np.column_stack([np.cos(late[1:, 2]), np.sin(late[1:, 2])])
    along = (d * heading).sum(axis=1)
    assert np.allclose(along, -0.5 * DT, rtol=1e-9)                   # opposite to h
    assert np.allclose(np.arctan2(d[:, 1], d[:, 0]), 0.7)            # along `angle`


def test_replacing_set_velocity_has_no_jump():
    # The paper's Fig. 3(C): 0.3 m/s at 0, then twice 0.3 m/s at 1.3 rad, then halt.
    p = driving(0.3, 0.0)
    chunks, t_prev = [], 0.0
    for t_cmd, v, angle in [(1.0, 0.3, 1.3), (1.1, 0.3, 1.3), (1.5, -0.8, -2.0)]:
        _, X = rollout(p, t_prev, t_cmd)
        before = p.sample(t_cmd)
        p.set_velocity(t_cmd, Pose(7.0, 7.0, 0.0), v, angle)       # `start` is ignored: continue
        after = p.sample(t_cmd)
        assert after.pose() == pytest.approx(before.pose(), abs=1e-12)
        assert (after.v, after.w) == pytest.approx((before.v, before.w), abs=1e-12)
        chunks.append(X[:-1])
        t_prev = t_cmd
    _, X = rollout(p, 1.5, 4.0)
    p.halt(4.0)
    _, Xh = rollout(p, 4.0, 5.0)
    trajectory = np.vstack(chunks + [X[:-1], Xh])
    check_limits(trajectory)
    check_kinematics(trajectory)


@pytest.mark.parametrize("v", [0.3, 2.0, -1.2])
def test_halt_stops_in_v_squared_over_two_d_then_holds(v):
    p = driving(v, 0.4)
    p.sample(2.5)
    moving = p.sample(3.0)
    assert moving.v == pytest.approx(v) and moving.w == 0.0
    p.halt(3.0)
    assert p.mode == "halt" and not p.finished(3.0)
    _, X = rollout(p, 3.0, 4.0)
    check_limits(X)
    stop = p.sample(4.0)
    assert math.hypot(stop.x - moving.x, stop.y - moving.y) == pytest.approx(v * v / (2 * 4.0), abs=1e-3)
    assert stop.h == moving.h and p.finished(3.0 + abs(v) / 4.0 + 1e-9)
    assert p.sample(9.0) == stop and stop.v == 0.0 and stop.w == 0.0


def test_halt_while_turning_respects_limits():
    p = driving(1.5, 2.5)
    _, X1 = rollout(p, 0.0, 0.3)
    assert abs(p.sample(0.3).w) > 1.0
    p.halt(0.3)
    _, X2 = rollout(p, 0.3, 1.0)
    check_limits(np.vstack([X1, X2[1:]]))
    check_kinematics(np.vstack([X1, X2[1:]]))
    assert p.finished(1.0)


def test_limit_lead_holds_the_reference_near_a_stuck_robot():
    # The paper's Fig. 3(B): a blocked wheel.  The robot sits 2 cm left of the line.
    robot = Pose(0.0, 0.02, 0.0)
    p = driving(0.3, 0.0)
    lead_max = 0.05
    for t in DT * np.arange(1, 1500):
        r = p.sample(float(t))
        assert r.x - robot.x <= lead_max + LIM.v_max_mps * DT
        p.limit_lead(robot, lead_max)
    r = p.sample(3.0)
    assert r.x == pytest.approx(lead_max + 0.3 * DT) and r.y == 0.0 and r.v == pytest.approx(0.3)
    # Released, the reference runs on at speed from where it was held.
    assert p.sample(4.0).x == pytest.approx(r.x + 0.3, abs=1e-9)


def test_limit_lead_pulls_back_along_the_travel_direction_driving_backwards():
    # Backwards toward 2.0 rad: the body turns to face 2.0 − π; the reference travels
    # along −(cos h, sin h) and is pulled back along that line only.
    robot, lead_max = Pose(1.0, 1.0, 0.0), 0.08
    p = driving(-0.4, 2.0, robot)
    pulled = 0
    for t in DT * np.arange(1, 1500):
        before = p.sample(float(t))
        p.limit_lead(robot, lead_max)
        after = p.sample(float(t))                    # the same instant, after the pull
        travel = -np.array([math.cos(before.h), math.sin(before.h)])
        side = np.array([-travel[1], travel[0]])
        offset_b = np.array([before.x - robot.x, before.y - robot.y])
        offset_a = np.array([after.x - robot.x, after.y - robot.y])
        assert offset_a @ side == pytest.approx(offset_b @ side, abs=1e-12)
        assert offset_a @ travel == pytest.approx(min(offset_b @ travel, lead_max), abs=1e-12)
        assert (after.h, after.v, after.w) == (before.h, before.v, before.w)
        pulled += offset_b @ travel > lead_max
    assert pulled > 1000
    late = p.sample(3.0)
    assert late.v == pytest.approx(-0.4) and late.h == pytest.approx(2.0 - math.pi)


def test_limit_lead_only_acts_in_velocity_mode():
    p = planned(Pose(0.0, 0.0, 0.0), 2.0, 0.0, None)
    before = p.sample(0.5)
    p.limit_lead(Pose(0.0, 0.0, 0.0), 0.01)
    assert p.sample(0.5) == before


def test_limit_lead_right_after_set_velocity_uses_the_new_reference():
    # The old reference (held far ahead at x = 5) must not be what gets pulled back.
    p = Planner(LIM)
    p.hold(0.0, Pose(5.0, 0.0, 0.0))
    p.sample(0.0)
    p.set_velocity(0.0, Pose(0.0, 0.0, 0.0), 0.3, 0.0)
    p.limit_lead(Pose(0.0, 0.0, 0.0), 0.05)
    assert p.sample(0.0).pose() == Pose(0.0, 0.0, 0.0)



commands = st.lists(st.tuples(st.floats(0.01, 0.8), st.sampled_from(["velocity", "position", "halt"]),
                               st.floats(-2.5, 2.5), st.floats(-4.0, 4.0), st.one_of(st.none(), angles)),
                     min_size=1, max_size=5)


@SWEEP
@given(cmds=commands)
def test_any_command_sequence_is_continuous_and_feasible(cmds):
    # Commands at random instants, each starting from the reference's own pose:
    # no jump in (x, y, h, v, w) at any switch, every limit held throughout.
    p = Planner(LIM)
    p.hold(0.0, Pose(0.0, 0.0, 0.0))
    t, chunks = 0.0, []
    for wait, kind, u1, u2, th in cmds:
        _, X = rollout(p, t, t + round(wait / DT) * DT)
        t += round(wait / DT) * DT
        chunks.append(X[:-1])
        before = p.sample(t)
        here = before.pose()
        if kind == "velocity":
            p.set_velocity(t, here, u1, u2)
        elif kind == "position":
            p.set_position(t, here, u1, u2 / 2, th)
        else:
            p.halt(t)
        after = p.sample(t)
        # (A target within 1 nm counts as zero distance: the reference may step onto it.)
        assert (after.x, after.y, after.v, after.w) == pytest.approx((before.x, before.y, before.v, before.w),
                                                                     abs=2e-9)
        assert abs(wrap_angle(after.h - before.h)) < 1e-12
    _, X = rollout(p, t, t + 0.5)
    trajectory = np.vstack(chunks + [X])
    check_limits(trajectory)
    check_kinematics(trajectory)


# ---------------------------------------------------------------- modes and values

def test_modes_targets_and_finished():
    p = Planner(LIM)
    p.hold(0.0, Pose(1.0, 2.0, 0.5))
    assert p.mode == "hold" and p.finished(0.0) and p.target is None
    assert p.sample(0.0) == Reference(1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0)
    assert p.sample(0.0).pose() == Pose(1.0, 2.0, 0.5)
    p.set_position(0.1, Pose(1.0, 2.0, 0.5), 2.0, 2.0, None)
    assert p.mode == "position" and not p.finished(0.1) and p.target == Pose(2.0, 2.0, 0.0)
    p.set_velocity(0.2, Pose(1.0, 2.0, 0.5), 0.5, 0.0)
    assert p.mode == "velocity" and p.target is None
    p.halt(0.3)
    assert p.mode == "halt"
    p.halt(5.0)                                          # halting a stopped reference: stays put
    assert p.finished(5.0) and p.sample(5.0) == p.sample(4.0)


def test_rejects_non_finite_inputs():
    p = Planner(LIM)
    with pytest.raises(ValueError):
        p.set_position(0.0, Pose(0.0, 0.0, 0.0), math.nan, 0.0, None)
    with pytest.raises(ValueError):
        p.set_velocity(0.0, Pose(0.0, 0.0, 0.0), math.inf, 0.0)
    with pytest.raises(ValueError):
        p.set_position(0.0, Pose(0.0, 0.0, 0.0), 1.0, 0.0, None, v_max_mps=0.0)

