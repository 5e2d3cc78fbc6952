"""The pose EKF: odometry geometry, wrap, gating, latency compensation, accuracy.

Conventions: wheel travel per tick d_l, d_r (m), b = wheel base;
Δd = (d_l + d_r)/2, Δh = (d_r − d_l)/b.  A tick is 2 ms (500 Hz).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from racbot.server.geometry import Pose, VisionPose, wrap_angle
from racbot.server.config import EstimatorParams, RobotParams
from racbot.server.estimator import EstimatorStats, PoseEstimator, VisionOutcome

PARAMS = EstimatorParams()
ROBOT = RobotParams()
B = ROBOT.wheel_base_m
DT = 0.002
FAST = settings(max_examples=12, deadline=None, derandomize=True)


def exact_arc(pose: Pose, dd: float, dh: float) -> Pose:
    """The exact unicycle over a tick of constant (v, ω): an arc of length Δd turning Δh.

    The chord of an arc of radius ρ = Δd/Δh subtending Δh has length
    2ρ sin(Δh/2) = Δd·sinc(Δh/2) and points along h + Δh/2.
    """
    half = 0.5 * dh
    sinc = math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0
    chord = dd * sinc
    return Pose(pose.x + chord * math.cos(pose.h + half), pose.y + chord * math.sin(pose.h + half),
                wrap_angle(pose.h + dh))


class Unicycle:
    """A tiny exact simulator: wheel speeds constant within each tick, so each tick is an arc."""

    def __init__(self, pose: Pose, t_s: float = 0.0) -> None:
        self.t_s, self.pose = t_s, pose
        self._starts: list[float] = []
        self._segments: list[tuple[Pose, float, float, float]] = []  # (start pose, dt, Δd, Δh)

    def step(self, dt: float, v: float, w: float) -> tuple[float, float]:
        """Drive one tick at (v, ω); returns the true wheel travel (d_left, d_right)."""
        dd, dh = v * dt, w * dt
        self._starts.append(self.t_s)
        self._segments.append((self.pose, dt, dd, dh))
        self.pose = exact_arc(self.pose, dd, dh)
        self.t_s += dt
        return dd - 0.5 * B * dh, dd + 0.5 * B * dh

    def pose_at(self, t_s: float) -> Pose:
        k = bisect.bisect_right(self._starts, t_s) - 1
        start, dt, dd, dh = self._segments[k]
        share = (t_s - self._starts[k]) / dt
        return exact_arc(start, dd * share, dh * share)


def drive(est: PoseEstimator, sim: Unicycle, duration_s: float, v, w, *, latency_s=0.04, rate_hz=60.0,
          phase_s=0.0011, vision_sigma=(0.0, 0.0), slip=0.0, quantum_m=0.0, seed=0):
    """Run the estimator against the simulator; returns per-tick (t, truth, estimate), vision errors, outcomes."""
    rng = np.random.default_rng(seed)
    captures = iter(phase_s + k / rate_hz for k in range(10 ** 6))
    next_capture = next(captures)
    in_flight: list[tuple[float, VisionPose]] = []
    counts = np.zeros(2)  # encoder accumulators for quantisation
    ticks, vision_errors, outcomes = [], [], []
    while sim.t_s < duration_s - 1e-12:
        t = sim.t_s
        true_travel = np.array(sim.step(DT, v(t), w(t)))
        travel = true_travel * (1.0 + slip * rng.standard_normal(2))
        if quantum_m:
            before = np.floor(counts / quantum_m)
            counts += travel
            travel = (np.floor(counts / quantum_m) - before) * quantum_m
        est.predict(sim.t_s, *travel)
        while next_capture <= sim.t_s:
            truth = sim.pose_at(next_capture)
            noise = rng.standard_normal(3) * (vision_sigma[0], vision_sigma[0], vision_sigma[1])
            meas = VisionPose(next_capture, truth.x + noise[0], truth.y + noise[1], wrap_angle(truth.h + noise[2]))
            vision_errors.append(noise)
            in_flight.append((next_capture + latency_s, meas))
            next_capture = next(captures)
        while in_flight and in_flight[0][0] <= sim.t_s + 1e-12:
            outcomes.append(est.add_vision(sim.t_s, in_flight.pop(0)[1]))
        if est.initialized:
            ticks.append((sim.t_s, sim.pose, est.pose))
    return ticks, np.array(vision_errors), outcomes


def errors(ticks, after_s=0.0) -> np.ndarray:
    """Per-tick (position error m, heading error rad) after a settling time."""
    return np.array([(math.hypot(e.x - p.x, e.y - p.y), abs(wrap_angle(e.h - p.h)))
                     for t, p, e in ticks if t >= after_s])


# --- prediction geometry -----------------------------------------------------

def test_pure_rotation_changes_only_heading():
    # d_l = −d_r = −1 cm: Δd = 0 so x, y stay; Δh = (d_r − d_l)/b = 0.02/0.15 = 0.1333 rad.
    est = PoseEstimator(PARAMS, ROBOT, initial=Pose(0.3, -0.2, 0.5))
    est.predict(DT, -0.01, 0.01)
    assert est.pose.x == 0.3 and est.pose.y == -0.2
    assert est.pose.h == pytest.approx(0.5 + 0.02 / B, abs=1e-15)


@given(h0=st.floats(-math.pi, math.pi), d=st.floats(-0.5, 0.5))
def test_straight_drive_moves_along_heading(h0, d):
    # d_l = d_r = d: Δh = 0, θ = h, so the robot moves d along (cos h, sin h).
    est = PoseEstimator(PARAMS, ROBOT, initial=Pose(1.0, 2.0, h0))
    est.predict(DT, d, d)
    assert est.pose.x == pytest.approx(1.0 + d * math.cos(h0), abs=1e-15)
    assert est.pose.y == pytest.approx(2.0 + d * math.sin(h0), abs=1e-15)
    assert est.pose.h == wrap_angle(h0)


def test_one_arc_step_lies_on_the_exact_chord():
    # Exact arc: the chord points along h + Δh/2 with length Δd·sinc(Δh/2).  The midpoint
    # rule moves Δd along the same direction, so its only error is along the chord:
    # Δd(1 − sinc(Δh/2)) ≈ Δd Δh²/24, and the heading is exact.
    start = Pose(0.0, 0.0, 0.3)
    d_l, d_r = 0.05, 0.125  # Δd = 0.0875 m, Δh = 0.5 rad
    dd, dh = (d_l + d_r) / 2, (d_r - d_l) / B
    est = PoseEstimator(PARAMS, ROBOT, initial=start)
    est.predict(DT, d_l, d_r)
    truth = exact_arc(start, dd, dh)
    p = est.pose
    assert p.h == pytest.approx(truth.h, abs=1e-15)
    assert math.atan2(p.y, p.x) == pytest.approx(start.h + dh / 2, abs=1e-12)
    chord = math.hypot(truth.x, truth.y)
    assert math.hypot(p.x, p.y) - chord == pytest.approx(dd * (1 - chord / dd), abs=1e-15)
    assert math.hypot(p.x, p.y) - chord == pytest.approx(dd * dh ** 2 / 24, rel=0.01)


def test_arc_of_many_ticks_matches_the_exact_unicycle():
    # 1 s at v = 1 m/s, ω = 3 rad/s: Δd = 2 mm, Δh = 6 mrad a tick.  The heading is exact, so
    # each tick's chord error Δd Δh²/24 = 3e-9 m is carried along rigidly: after N ticks the
    # position error is at most N Δd Δh²/24 = 1.5e-6 m.
    sim = Unicycle(Pose(0.1, 0.2, -1.0))
    est = PoseEstimator(PARAMS, ROBOT, initial=sim.pose)
    for _ in range(500):
        est.predict(sim.t_s + DT, *sim.step(DT, 1.0, 3.0))
    bound = 500 * 0.002 * 0.006 ** 2 / 24
    assert est.pose.distance_to(sim.pose) <= bound
    assert est.pose.h == pytest.approx(sim.pose.h, abs=1e-12)


def test_heading_wraps_across_pi_in_predict():
    # π − 0.01 turned by +0.02 is π + 0.01, i.e. −π + 0.01.
    est = PoseEstimator(PARAMS, ROBOT, initial=Pose(0.0, 0.0, math.pi - 0.01))
    est.predict(DT, -0.01 * B, 0.01 * B)  # Δh = 0.02 b / b
    assert est.pose.h == pytest.approx(-math.pi + 0.01, abs=1e-12)


@given(steps=st.lists(st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)), min_size=1, max_size=40))
@FAST
def test_heading_stays_wrapped_and_covariance_positive(steps):
    est = PoseEstimator(PARAMS, ROBOT, initial=Pose(0.0, 0.0, 3.0))
    for k, (d_l, d_r) in enumerate(steps):
        est.predict((k + 1) * DT, d_l, d_r)
        assert -math.pi < est.pose.h <= math.pi
    p = est.covariance
    np.testing.assert_allclose(p, p.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(p) > 0)


# --- vision update -----------------------------------------------------------

def test_update_residual_wraps_heading():
    # Estimate −π + 0.01 with P_hh = σ², measurement π − 0.01 with R_hh = σ²: K_hh = 1/2.
    # The wrapped innovation is −0.02, so h → −π + 0.01 − 0.01 = −π ≡ π.  An unwrapped
    # innovation (2π − 0.02) would drag the estimate through 0 instead.
    est = PoseEstimator(PARAMS, ROBOT)
    assert est.add_vision(0.0, VisionPose(0.0, 0.0, 0.0, -math.pi + 0.01)) is VisionOutcome.INITIALIZED
    assert est.add_vision(0.0, VisionPose(0.0, 0.0, 0.0, math.pi - 0.01)) is VisionOutcome.APPLIED
    assert abs(wrap_angle(est.pose.h - math.pi)) < 1e-12
    assert est.covariance[2, 2] == pytest.approx(PARAMS.vision_sigma_rad ** 2 / 2)


def test_first_frame_initialises_with_vision_covariance_and_earlier_ticks_are_not_a_pose():
    est = PoseEstimator(PARAMS, ROBOT)
    for k in range(10):
        est.predict((k + 1) * DT, 0.0, 0.0)
    assert not est.initialized
    with pytest.raises(RuntimeError):
        _ = est.pose
    assert est.add_vision(10 * DT, VisionPose(10 * DT, 1.0, -0.5, 0.25)) is VisionOutcome.INITIALIZED
    assert est.initialized and est.pose == Pose(1.0, -0.5, 0.25)
    np.testing.assert_array_equal(est.covariance, np.diag([0.002 ** 2, 0.002 ** 2, 0.01 ** 2]))


def test_a_late_first_frame_is_carried_forward_by_the_odometry_recorded_before_it():
    # The robot drives at 1 m/s along +x from x = 0; a frame captured at 20 ms (x = 0.02)
    # arrives at 60 ms, when the robot is at x = 0.06.
    est = PoseEstimator(PARAMS, ROBOT)
    for k in range(30):
        est.predict((k + 1) * DT, 0.002, 0.002)
    est.add_vision(0.06, VisionPose(0.02, 0.02, 0.0, 0.0))
    assert est.pose.x == pytest.approx(0.06, abs=1e-12)


def test_gate_rejects_a_jump_then_recovers_from_a_kidnapping():
    est = PoseEstimator(PARAMS, ROBOT)
    t = 0.0
    def frame(x: float):
        nonlocal t
        t += 1 / 60
        return est.add_vision(t, VisionPose(t, x, 0.0, 0.0))
    assert frame(0.0) is VisionOutcome.INITIALIZED
    assert frame(0.0) is VisionOutcome.APPLIED
    before, p_before = est.pose, est.covariance
    # A 0.3 m jump: d² ≈ 0.09 / (2 · 4e-6 · ~0.75) ≫ 16.27.
    assert frame(0.3) is VisionOutcome.OUTLIER
    assert est.pose == before and np.array_equal(est.covariance, p_before)
    assert est.stats.outliers_rejected == 1
    assert frame(0.0) is VisionOutcome.APPLIED  # the streak is broken
    # Kidnapped to x = 0.3 (farther than a body radius): every frame is rejected until the frames
    # at 0.3 (the lone jump's included: accepted frames between leave a chain alone) have agreed
    # for reseed_after_s; the frame that completes that chain re-seeds the filter.
    jump_s = t - 1 / 60
    outcomes = [frame(0.3) for _ in range(120)]
    reset = outcomes.index(VisionOutcome.RESET)
    assert set(outcomes[:reset]) == {VisionOutcome.OUTLIER}
    assert PARAMS.reseed_after_s <= t - (120 - reset - 1) / 60 - jump_s < PARAMS.reseed_after_s + 1.5 / 60
    assert outcomes.count(VisionOutcome.RESET) == 1 and set(outcomes[reset + 1:]) == {VisionOutcome.APPLIED}
    assert est.pose.x == pytest.approx(0.3)
    s = est.stats
    assert (s.outliers_rejected, s.resets) == (1 + reset, 1)


def _frames(est: PoseEstimator, poses, t0: float = 0.0, rate_hz: float = 60.0) -> list[VisionOutcome]:
    """Each pose as a vision frame of a robot at rest, ``1 / rate_hz`` apart."""
    out = []
    for k, (x, y, h) in enumerate(poses):
        t = t0 + (k + 1) / rate_hz
        out.append(est.add_vision(t, VisionPose(t, x, y, h)))
    return out


def test_another_robot_read_as_this_one_never_takes_the_estimate():
    # Issue 12's identity swap: a robot 0.3 m away reported as ours for 1.0 s, our own frames
    # missing meanwhile. Every one of its frames is rejected, the estimate stays, our frames
    # apply again when the swap ends.
    rng = np.random.default_rng(1)
    est = PoseEstimator(PARAMS, ROBOT)
    sigma = PARAMS.vision_sigma_m
    own = [(sigma * a, sigma * b, 0.01 * c) for a, b, c in rng.standard_normal((60, 3))]
    assert set(_frames(est, own)[1:]) == {VisionOutcome.APPLIED}
    before = est.pose
    other = [(0.3 + sigma * a, -0.05 + sigma * b, 1.0 + 0.01 * c) for a, b, c in rng.standard_normal((60, 3))]
    assert set(_frames(est, other, t0=1.0)) == {VisionOutcome.OUTLIER}
    assert est.pose == before and est.stats.resets == 0
    assert set(_frames(est, own, t0=2.0)) == {VisionOutcome.APPLIED}


def test_a_consistent_run_of_frames_near_the_estimate_relocalises_it_at_once():
    # The estimate drifted 3 cm (slip): frames agreeing with each other, within a body radius of
    # the estimate, re-localise it at the relocalize_frames-th, on their mean.
    est = PoseEstimator(PARAMS, ROBOT)
    _frames(est, [(0.0, 0.0, 0.0)] * 10)
    k = PARAMS.relocalize_frames
    offsets = [0.03 + 0.001 * math.sin(j) for j in range(k)]
    outcomes = _frames(est, [(x, 0.0, 0.02) for x in offsets], t0=1.0)
    assert outcomes == [VisionOutcome.OUTLIER] * (k - 1) + [VisionOutcome.RESET]
    assert est.pose.x == pytest.approx(sum(offsets) / k, abs=1e-9) and est.pose.h == pytest.approx(0.02)


def test_frames_rejected_for_noise_alone_never_relocalise():
    # A camera noisier than the filter's R (2x) rejects a few per cent of frames at rest; they
    # chain (all near the truth) but their mean is the truth: no re-seed in a minute of frames.
    rng = np.random.default_rng(2)
    est = PoseEstimator(PARAMS, ROBOT)
    noise = 2.0 * np.array([PARAMS.vision_sigma_m, PARAMS.vision_sigma_m, PARAMS.vision_sigma_rad])
    outcomes = _frames(est, (noise * rng.standard_normal((3600, 3))).tolist())
    assert outcomes.count(VisionOutcome.OUTLIER) > 50  # the gate does refuse some
    assert est.stats.resets == 0
    assert est.pose.distance_to(Pose(0.0, 0.0, 0.0)) < 0.002


def test_random_outliers_never_chain_into_a_relocalisation():
    # Every third frame a wild one, 5-30 cm away in a random direction: never a re-seed.
    rng = np.random.default_rng(3)
    est = PoseEstimator(PARAMS, ROBOT)
    poses = []
    for k in range(600):
        if k % 3 == 2:
            r, a = rng.uniform(0.05, 0.3), rng.uniform(-math.pi, math.pi)
            poses.append((r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi, math.pi)))
        else:
            poses.append(tuple(rng.standard_normal(3) * [PARAMS.vision_sigma_m] * 2 + [0.0]))
    outcomes = _frames(est, poses)
    assert outcomes.count(VisionOutcome.OUTLIER) >= 200 and est.stats.resets == 0


@given(t_a=st.floats(0.2, 0.3), gap=st.floats(0.001, 0.1), delay=st.floats(0.005, 0.05),
       second_after=st.integers(0, 5))
@FAST
def test_out_of_order_frames_give_the_in_order_result(t_a, gap, delay, second_after):
    # Two frames captured at t_a < t_b; delivering b before a must end at the same estimate.
    t_b = t_a + gap
    first_at = t_b + delay
    def run(order):
        sim = Unicycle(Pose(0.0, 0.0, 0.0))
        est = PoseEstimator(PARAMS, ROBOT, initial=sim.pose)
        frames = {name: None for name in order}
        arrivals = {order[0]: first_at, order[1]: first_at + second_after * DT}
        while sim.t_s < 0.5:
            t = sim.t_s
            est.predict(t + DT, *sim.step(DT, 1.0, 2.0 * math.sin(3 * t)))
            for name, t_c in (("a", t_a), ("b", t_b)):
                if frames[name] is None and sim.t_s >= t_c:
                    truth = sim.pose_at(t_c)
                    frames[name] = VisionPose(t_c, truth.x + 0.003, truth.y - 0.002, truth.h + 0.01)
            for name in order:
                if abs(sim.t_s - arrivals[name]) < DT / 2:
                    assert est.add_vision(sim.t_s, frames[name]) is VisionOutcome.APPLIED
        return est
    in_order, swapped = run("ab"), run("ba")
    np.testing.assert_allclose(np.array(swapped.pose), np.array(in_order.pose), atol=1e-9)
    np.testing.assert_allclose(swapped.covariance, in_order.covariance, atol=1e-12)
    assert swapped.stats.out_of_order == 1 and in_order.stats.out_of_order == 0
    assert swapped.stats.last_vision_capture_s == in_order.stats.last_vision_capture_s


def test_too_late_frames_are_counted_and_change_nothing():
    est = PoseEstimator(PARAMS, ROBOT, initial=Pose(0.0, 0.0, 0.0), now_s=1.0)
    assert est.add_vision(1.0, VisionPose(0.99, 0.0, 0.0, 0.0)) is VisionOutcome.TOO_LATE  # before the initial pose
    for k in range(400):
        est.predict(1.0 + (k + 1) * DT, 0.001, 0.001)
    pose, cov = est.pose, est.covariance
    now = 1.8
    assert est.add_vision(now, VisionPose(now - PARAMS.history_s - 0.01, 0.4, 0.0, 0.0)) is VisionOutcome.TOO_LATE
    assert est.pose == pose and np.array_equal(est.covariance, cov)
    assert est.stats.too_late == 2
    # Inside the history: at 1.31 s the robot (0.5 m/s since 1.0 s) was at x = 0.155.
    assert est.add_vision(now, VisionPose(now - PARAMS.history_s + 0.01, 0.155, 0.0, 0.0)) is VisionOutcome.APPLIED


def test_a_frame_from_the_future_is_applied_now():
    ests = [PoseEstimator(PARAMS, ROBOT, initial=Pose(0.0, 0.0, 0.0)) for _ in range(2)]
    for est, t_c in zip(ests, (0.5, 0.1)):  # now = 0.1; one camera clock runs 0.4 s ahead
        for k in range(50):
            est.predict((k + 1) * DT, 0.001, 0.0012)
        assert est.add_vision(0.1, VisionPose(t_c, 0.05, 0.0, 0.0)) is VisionOutcome.APPLIED
    assert ests[0].pose == ests[1].pose


def test_without_latency_compensation_a_frame_counts_as_captured_now():
    off = PoseEstimator(replace(PARAMS, latency_compensation=False), ROBOT, initial=Pose(0.0, 0.0, 0.0))
    on = PoseEstimator(PARAMS, ROBOT, initial=Pose(0.0, 0.0, 0.0))
    for k in range(50):
        for est in (off, on):
            est.predict((k + 1) * DT, 0.001, 0.001)
    off.add_vision(0.1, VisionPose(0.06, 0.06, 0.0, 0.0))
    on.add_vision(0.1, VisionPose(0.1, 0.06, 0.0, 0.0))
    assert off.pose == on.pose


def test_covariance_grows_without_vision_and_shrinks_with_it():
    sim = Unicycle(Pose(0.0, 0.0, 0.0))
    est = PoseEstimator(PARAMS, ROBOT)
    est.add_vision(0.0, VisionPose(0.0, 0.0, 0.0, 0.0))
    traces = []
    for _ in range(250):  # 0.5 s of dead reckoning
        est.predict(sim.t_s + DT, *sim.step(DT, 1.0, 1.0))
        traces.append(np.trace(est.covariance[:2, :2]))  # position variance, m²
    assert np.all(np.diff(traces) > 0)
    for _ in range(5):  # frames 40 ms late shrink every variance
        for _ in range(8):
            est.predict(sim.t_s + DT, *sim.step(DT, 1.0, 1.0))
        p_prior = est.covariance
        t_c = sim.t_s - 0.04
        truth = sim.pose_at(t_c)
        assert est.add_vision(sim.t_s, VisionPose(t_c, *truth)) is VisionOutcome.APPLIED
        assert np.all(np.diag(est.covariance) < np.diag(p_prior))
    assert np.trace(est.covariance[:2, :2]) < 0.05 * traces[-1]


# --- accuracy against the simulator --------------------------------------------

@given(v0=st.floats(0.2, 1.5), w_amp=st.floats(0.0, 3.0), latency=st.floats(0.0, 0.1),
       phase=st.floats(0.0, 1 / 60))
@FAST
def test_noiseless_vision_is_tracked_exactly(v0, w_amp, latency, phase):
    # Exact odometry and exact (but late, off-tick) vision: the filter blends two exact
    # sources.  What remains is the midpoint rule's chord bias Δd Δh²/24 a tick (≤ 4e-9 m
    # at 3.4 mm, 6 mrad), which vision removes only at the small gain K the filter gives
    # it against odometry it trusts far more: bias × (ticks per frame + latency) / K,
    # a few 1e-7 m at the fastest, tightest turns of this sweep (v ≤ 2.25 m/s, |ω| ≤ 3 rad/s).
    sim = Unicycle(Pose(0.5, -0.3, 2.0))
    est = PoseEstimator(PARAMS, ROBOT)
    ticks, _, outcomes = drive(est, sim, 1.5, lambda t: v0 * (1 + 0.5 * math.sin(4 * t)),
                               lambda t: w_amp * math.sin(2 * t), latency_s=latency, phase_s=phase)
    assert outcomes[0] is VisionOutcome.INITIALIZED
    assert set(outcomes[1:]) == {VisionOutcome.APPLIED}
    err = errors(ticks)
    assert err[:, 0].max() < 1e-6 and err[:, 1].max() < 1e-6


def _figure_eight(t: float) -> float:
    return 1.5 * math.sin(1.3 * t)


def test_latency_compensation_removes_the_lag_error():
    # At 1 m/s a frame 40 ms old is 40 mm behind.  Applied "as if now", the filter settles
    # near that lagged pose; applied at its capture time, the error is the vision noise.
    results = {}
    for on in (True, False):
        est = PoseEstimator(replace(PARAMS, latency_compensation=on), ROBOT)
        ticks, _, _ = drive(est, Unicycle(Pose(0.0, 0.0, 0.0)), 3.0, lambda t: 1.0, _figure_eight,
                            vision_sigma=(0.002, 0.01), seed=7)
        results[on] = float(np.sqrt(np.mean(errors(ticks, after_s=0.5)[:, 0] ** 2)))
    assert results[False] > 0.02
    assert results[True] < 0.1 * results[False]


def test_estimate_beats_raw_vision_under_realistic_noise():
    # Vision σ = 2 mm, 0.01 rad at 60 Hz, 40 ms late; odometry with 1 % per-tick wheel slip
    # and encoder quantisation.  Fusing them must beat the raw vision.
    est = PoseEstimator(PARAMS, ROBOT)
    ticks, vision_err, outcomes = drive(
        est, Unicycle(Pose(-1.0, 0.5, 0.3)), 6.0, lambda t: 1.0 + 0.5 * math.sin(t), _figure_eight,
        vision_sigma=(0.002, 0.01), slip=0.01, quantum_m=ROBOT.metres_per_count, seed=3)
    err = errors(ticks, after_s=0.5)
    rmse_pos = float(np.sqrt(np.mean(err[:, 0] ** 2)))
    rmse_h = float(np.sqrt(np.mean(err[:, 1] ** 2)))
    raw_pos = float(np.sqrt(np.mean(vision_err[:, 0] ** 2 + vision_err[:, 1] ** 2)))
    raw_h = float(np.sqrt(np.mean(vision_err[:, 2] ** 2)))
    assert rmse_pos < 0.5 * raw_pos
    assert rmse_h < 0.5 * raw_h
    assert outcomes.count(VisionOutcome.OUTLIER) <= 2


def test_stats_are_a_frozen_snapshot():
    est = PoseEstimator(PARAMS, ROBOT)
    s = est.stats
    assert s == EstimatorStats(0, 0, 0, 0, 0, None)
    with pytest.raises(AttributeError):
        s.resets = 3  # type: ignore[misc]


@settings(max_examples=200, deadline=None)
@given(st.floats(-4, 4), st.floats(-3, 3), st.floats(-math.pi, math.pi),
       st.lists(st.floats(-1, 1), min_size=6, max_size=6), st.floats(1e-4, 1e-1), st.floats(1e-4, 1e-1),
       st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-3.0, 3.0))
def test_the_vision_update_is_filterpys_ekf_update(x, y, h, a, var_m, var_rad, dx, dy, dh):
    """The plain-float update (H = I, Joseph form) gives filterpy's ExtendedKalmanFilter.update."""
    from filterpy.kalman import ExtendedKalmanFilter

    from racbot.server.estimator import _vision_update

    # A covariance that is symmetric positive definite: L Lᵀ plus a floor.
    low = np.array([[a[0], 0, 0], [a[1], a[2], 0], [a[3], a[4], a[5]]]) * 0.05
    P = low @ low.T + np.diag([var_m, var_m, var_rad])
    r = (1e-6, 2e-6, 1e-4)
    z = (x + dx, y + dy, wrap_angle(h + dh))
    ekf = ExtendedKalmanFilter(dim_x=3, dim_z=3)
    ekf.x, ekf.P = np.array([[x], [y], [h]]), P.copy()

    def residual(zz, hx):
        nu = zz - hx
        nu[2, 0] = wrap_angle(float(nu[2, 0]))
        return nu
    ekf.update(np.array(z).reshape(3, 1), lambda _: np.eye(3), lambda xx: xx, R=np.diag(r), residual=residual)
    state = (x, y, h, P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2])
    post, d2, si = _vision_update(state, *z, r)
    assert post[:2] == pytest.approx(ekf.x[:2, 0].tolist(), abs=1e-9)
    assert wrap_angle(post[2] - float(ekf.x[2, 0])) == pytest.approx(0.0, abs=1e-9)
    P1 = ekf.P
    assert post[3:] == pytest.approx([P1[0, 0], P1[0, 1], P1[0, 2], P1[1, 1], P1[1, 2], P1[2, 2]], rel=1e-7, abs=1e-13)
    assert d2 == pytest.approx(float((ekf.y.T @ ekf.SI @ ekf.y).item()), rel=1e-7, abs=1e-9)
    assert si == pytest.approx([ekf.SI[0, 0], ekf.SI[0, 1], ekf.SI[0, 2], ekf.SI[1, 1], ekf.SI[1, 2], ekf.SI[2, 2]],
                               rel=1e-7)


@FAST
@given(st.lists(st.tuples(st.floats(0.0, 0.038), st.floats(-0.002, 0.002), st.floats(-0.002, 0.002)),
                min_size=2, max_size=4))
def test_the_frames_of_one_tick_fused_together_are_the_frames_fused_one_by_one(frames):
    # Several cameras see the robot at once: add_visions re-predicts the later ticks once for all of
    # them; the estimate is the one of add_vision frame after frame, in capture order, to the last bit.
    def run(together: bool) -> tuple:
        robot = Unicycle(Pose(0.0, 0.0, 0.3))
        est = PoseEstimator(PARAMS, ROBOT, initial=robot.pose)
        for _ in range(30):  # 60 ms on an arc, so the frames land inside ticks of travel
            est.predict(robot.t_s + DT, *robot.step(DT, 0.55, 0.8))
        now = robot.t_s
        meas = []
        for back, dx, dy in frames:
            true = robot.pose_at(now - 0.04 + back)
            meas.append(VisionPose(now - 0.04 + back, true.x + dx, true.y + dy, true.h))
        ordered = sorted(meas, key=lambda m: m.t_capture_s)
        outcomes = est.add_visions(now, meas) if together else [est.add_vision(now, m) for m in ordered]
        est.predict(robot.t_s + DT, *robot.step(DT, 0.55, 0.8))
        return est.pose, est.covariance_entries, sorted(o.value for o in outcomes), est.stats
    together = run(True)
    assert "applied" in together[2]
    assert together == run(False)
