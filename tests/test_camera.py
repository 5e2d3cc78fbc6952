"""The simulated vision system: rate, latency, noise, drops, outliers, occlusion, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racbot.sim.camera import Camera, CameraParams, CameraFrame
from racbot.server.geometry import Pose, VisionPose, wrap_angle

PHYSICS_DT_S = 1e-3
EXACT = CameraParams(
    sigma_m=0.0, sigma_rad=0.0, latency_s=0.040, jitter_s=0.0, drop_probability=0.0, outlier_probability=0.0
)


def run(camera: Camera, duration_s: float, poses, dt_s: float = PHYSICS_DT_S) -> list[CameraFrame]:
    """Step a camera like the runner does (t = i·dt) and collect every frame that arrives."""
    frames: list[CameraFrame] = []
    steps = round(duration_s / dt_s)
    for i in range(steps + 1):
        now_s = i * dt_s
        camera.step(now_s, poses(now_s) if callable(poses) else poses)
        frames.extend(camera.arrived(now_s))
    frames.extend(camera.arrived(math.inf))
    return frames


def many_robots(n: int) -> dict[tuple[str, int], Pose]:
    return {("blue", i): Pose(0.1 * i - 1.0, 0.05 * i, 0.3 * i - 2.0) for i in range(n)}


def test_sixty_hz_over_ten_seconds_gives_600_captures():
    # Instants k/60 in [0, 10] s: k = 0..600, i.e. 601 including both ends.
    camera = Camera(CameraParams(drop_probability=0.0), seed=1)
    frames = run(camera, 10.0, {"r": Pose(0.0, 0.0, 0.0)})
    assert abs(camera.stats.frames_captured - 600) <= 1
    assert len(frames) == camera.stats.frames_captured
    assert sorted(f.frame for f in frames) == list(range(len(frames)))
    for f in frames:
        # Taken at the first 1 ms step at or after k/60, and stamped with that step's time.
        assert f.frame / 60.0 - 1e-9 <= f.t_capture_s < f.frame / 60.0 + 0.001


def test_accumulated_time_still_captures_every_instant():
    # A runner adding 1 ms each step drifts by ~1e-13 s; no instant may be skipped or doubled.
    camera = Camera(EXACT, seed=0)
    now_s = 0.0
    for _ in range(10_000):
        now_s += PHYSICS_DT_S
        camera.step(now_s, {"r": Pose(0.0, 0.0, 0.0)})
    frames = camera.arrived(math.inf)
    assert [f.frame for f in frames] == list(range(1, 601))


def test_capture_uses_the_pose_given_at_the_capturing_step():
    # The pose is x = now: at 60 Hz capture k is taken on the first 1 ms step >= k/60.
    camera = Camera(EXACT, seed=0)
    frames = run(camera, 1.0, lambda t: {"r": Pose(t, 0.0, 0.0)})
    for f in frames:
        x = f.pose_of("r").x
        assert f.t_capture_s - 1e-9 <= x < f.t_capture_s + PHYSICS_DT_S


def test_latency_mean_and_never_negative():
    params = CameraParams(latency_s=0.040, jitter_s=0.003, drop_probability=0.0)
    frames = run(Camera(params, seed=2), 10.0, {"r": Pose(0.0, 0.0, 0.0)})
    delays = np.array([f.t_arrival_s - f.t_capture_s for f in frames])
    assert delays.min() >= 0.0
    assert delays.mean() == pytest.approx(0.040, abs=0.0005)  # std err 0.003/sqrt(600) ≈ 1.2e-4
    assert delays.std() == pytest.approx(0.003, rel=0.15)


def test_large_jitter_is_clamped_at_capture_and_may_reorder():
    params = CameraParams(rate_hz=200.0, latency_s=0.002, jitter_s=0.010, drop_probability=0.0)
    camera = Camera(params, seed=3)
    frames = run(camera, 2.0, {"r": Pose(0.0, 0.0, 0.0)})
    arrivals = [f.t_arrival_s for f in frames]
    assert arrivals == sorted(arrivals)  # delivered in arrival order
    assert all(f.t_arrival_s >= f.t_capture_s for f in frames)
    assert any(f.t_arrival_s == f.t_capture_s for f in frames)  # clamped ones
    captures = [f.frame for f in frames]
    assert captures != sorted(captures)  # jitter reordered captures
    assert sorted(captures) == list(range(len(frames)))  # each exactly once


def test_arrived_releases_a_frame_only_when_its_time_comes():
    camera = Camera(EXACT, seed=0)
    camera.step(0.0, {"r": Pose(1.0, 2.0, 0.5)})
    assert camera.arrived(0.039) == []
    (frame,) = camera.arrived(0.040)
    assert frame.t_arrival_s == pytest.approx(0.040)
    assert camera.arrived(1.0) == []


def test_noise_statistics_and_wrapped_heading():
    # 20 robots x 1000 frames: the std of the std estimate is sigma/sqrt(2N) ≈ 0.5 %.
    params = CameraParams(rate_hz=1000.0, sigma_m=0.002, sigma_rad=0.01, drop_probability=0.0, outlier_probability=0.0)
    truth = many_robots(20)
    truth[("yellow", 0)] = Pose(0.0, 0.0, math.pi - 0.005)  # noise pushes it across ±π
    frames = run(Camera(params, seed=4), 1.0, truth)
    ex, ey, eh, hs = [], [], [], []
    for f in frames:
        for d in f.detections:
            ex.append(d.x - truth[d.key].x)
            ey.append(d.y - truth[d.key].y)
            eh.append(wrap_angle(d.h - truth[d.key].h))
            hs.append(d.h)
    assert np.std(ex) == pytest.approx(0.002, rel=0.1)
    assert np.std(ey) == pytest.approx(0.002, rel=0.1)
    assert np.std(eh) == pytest.approx(0.01, rel=0.1)
    assert abs(np.mean(ex)) < 1e-4
    assert all(-math.pi < h <= math.pi for h in hs)
    assert min(hs) < 0.0  # some headings near π did wrap to near -π


def test_drops_and_outliers_occur_at_their_probabilities():
    params = CameraParams(
        rate_hz=1000.0, sigma_m=0.0, drop_probability=0.1, outlier_probability=0.05,
        outlier_min_m=0.05, outlier_max_m=0.30,
    )
    truth = many_robots(5)
    camera = Camera(params, seed=5)
    frames = run(camera, 5.0, truth)
    s = camera.stats
    assert s.frames_captured == 5001
    assert s.frames_dropped / s.frames_captured == pytest.approx(0.1, abs=0.015)  # 3.5 std errs
    assert len(frames) == s.frames_captured - s.frames_dropped
    assert s.detections == 5 * len(frames)
    assert s.outliers / s.detections == pytest.approx(0.05, abs=0.006)
    outliers = [d for f in frames for d in f.detections if d.outlier]
    assert len(outliers) == s.outliers
    jumps = [math.hypot(d.x - truth[d.key].x, d.y - truth[d.key].y) for d in outliers]
    assert 0.05 - 1e-9 <= min(jumps) and max(jumps) <= 0.30 + 1e-9
    assert np.mean(jumps) == pytest.approx(0.175, abs=0.01)  # uniform length on [0.05, 0.30]
    # With sigma_m = 0 every non-outlier sits exactly on the truth.
    assert all(d.x == truth[d.key].x for f in frames for d in f.detections if not d.outlier)


def test_occlusion_hides_exactly_that_robot_in_that_window():
    camera = Camera(EXACT, seed=6)
    camera.occlude(("blue", 1), 1.0, 2.0)
    camera.occlude(("blue", 1), 3.0, 3.0)  # empty window: hides nothing
    truth = many_robots(3)
    frames = run(camera, 4.0, truth)
    for f in frames:
        keys = {d.key for d in f.detections}
        hidden = 1.0 <= f.t_capture_s < 2.0
        assert keys == (set(truth) - {("blue", 1)} if hidden else set(truth))
        assert (f.pose_of(("blue", 1)) is None) == hidden
    # Instants k/60 in [1, 2): k = 60..119.
    assert camera.stats.occluded == 60


def test_occlusion_does_not_change_other_robots_noise():
    truth = many_robots(3)
    plain = run(Camera(CameraParams(drop_probability=0.0), seed=7), 2.0, truth)
    hidden_cam = Camera(CameraParams(drop_probability=0.0), seed=7)
    hidden_cam.occlude(("blue", 0), 0.5, 1.5)
    hidden = run(hidden_cam, 2.0, truth)
    for a, b in zip(plain, hidden, strict=True):
        assert a.pose_of(("blue", 2)) == b.pose_of(("blue", 2))


def test_same_seed_same_frames_different_seed_different():
    truth = many_robots(4)
    a = run(Camera(CameraParams(), seed=8), 3.0, truth)
    b = run(Camera(CameraParams(), seed=8), 3.0, truth)
    c = run(Camera(CameraParams(), seed=9), 3.0, truth)
    assert a == b
    assert a != c


def test_multiple_robots_in_one_frame_and_pose_of():
    truth = {("blue", 0): Pose(1.0, 0.5, 0.2), ("yellow", 3): Pose(-2.0, 1.0, -3.0)}
    camera = Camera(CameraParams(camera=2, drop_probability=0.0), seed=10)
    frames = run(camera, 0.1, truth)
    for f in frames:
        assert f.camera == 2
        assert [d.key for d in f.detections] == list(truth)
        vp = f.pose_of(("yellow", 3))
        assert isinstance(vp, VisionPose) and vp.t_capture_s == f.t_capture_s
        assert vp.x == pytest.approx(-2.0, abs=0.02)
    assert frames[0].pose_of(("blue", 9)) is None


def test_zero_noise_gives_exact_poses():
    # An unwrapped true heading (7 rad) comes out wrapped; in-range ones unchanged bit for bit.
    truth = {"a": Pose(0.123456789, -1.5, 0.1), "b": Pose(2.0, 3.0, math.pi), "c": Pose(0.0, 0.0, 7.0)}
    frames = run(Camera(EXACT, seed=11), 1.0, truth)
    assert len(frames) == 61
    for f in frames:
        assert f.t_arrival_s == f.t_capture_s + 0.040
        for key, pose in truth.items():
            h = pose.h if -math.pi < pose.h <= math.pi else wrap_angle(pose.h)  # wrap(0.1) != 0.1 in floats
            assert f.pose_of(key) == VisionPose(f.t_capture_s, pose.x, pose.y, h)


def test_first_step_late_start_does_not_replay_the_past():
    camera = Camera(EXACT, seed=0)
    camera.step(5.0, {"r": Pose(0.0, 0.0, 0.0)})  # 5.0 = 300/60: captured
    camera.step(5.001, {"r": Pose(0.0, 0.0, 0.0)})
    assert [f.frame for f in camera.arrived(math.inf)] == [300]


def test_time_going_backwards_is_rejected():
    camera = Camera(EXACT, seed=0)
    camera.step(1.0, {})
    with pytest.raises(ValueError, match="backwards"):
        camera.step(0.5, {})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("rate_hz", 0.0),
        ("rate_hz", math.inf),
        ("sigma_m", -0.1),
        ("sigma_rad", math.nan),
        ("latency_s", -0.001),
        ("jitter_s", -1.0),
        ("drop_probability", 1.5),
        ("outlier_probability", -0.1),
        ("outlier_min_m", 0.5),  # above outlier_max_m = 0.30
        ("camera", -1),
    ],
)
def test_invalid_params_are_rejected_with_the_field_named(field, value):
    with pytest.raises(ValueError, match=field):
        CameraParams(**{field: value})


def test_invalid_occlusion_window_is_rejected():
    camera = Camera(EXACT)
    with pytest.raises(ValueError, match="t_end_s"):
        camera.occlude("r", 2.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        camera.occlude("r", 0.0, math.inf)


def test_four_cameras_see_their_quadrants_and_a_robot_near_a_centre_line_twice():
    import dataclasses
    camera = Camera(dataclasses.replace(EXACT, cameras=4, overlap_m=0.3, camera=0), seed=3)
    poses = {"ne": Pose(2.0, 1.0, 0.0),        # +x +y only: camera 0
             "centre": Pose(0.1, -0.1, 0.5),   # within the overlap of all four
             "west": Pose(-2.0, 0.2, 1.0)}     # -x, near y = 0: cameras 1 (-x +y) and 2 (-x -y)
    camera.step(0.0, poses, ball=(-1.0, -1.0))
    frames = camera.arrived(math.inf)
    assert sorted(f.camera for f in frames) == [0, 1, 2, 3] and {f.frame for f in frames} == {0}
    seen = {f.camera: {d.key for d in f.detections} for f in frames}
    assert seen == {0: {"ne", "centre"}, 1: {"centre", "west"}, 2: {"centre", "west"}, 3: {"centre"}}
    assert [f.camera for f in frames if f.balls] == [2]  # the ball at (-1, -1): camera 2's quadrant only
    for f in frames:  # every camera sees a robot where it is (noise off here), stamped at the same capture
        assert f.t_capture_s == 0.0
        for d in f.detections:
            assert (d.x, d.y) == (poses[d.key].x, poses[d.key].y)
    assert camera.stats.frames_captured == 1  # capture instants, not frames


def test_a_field_is_seen_by_one_camera_or_four():
    with pytest.raises(Exception, match="cameras must be 1 or 4"):
        CameraParams(cameras=2)
    with pytest.raises(Exception, match="overlap_m must be >= 0"):
        CameraParams(cameras=4, overlap_m=-0.1)
