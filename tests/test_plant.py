"""The realistic plant (sim/plant.py): each factor does to the simulated robot and camera what it says.

Every check is on the simulator alone (bodies, camera frames, the lockstep
trace), against ground truth; the ideal plant must be the model itself, bit
for bit, so that every figure measured before it stands.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.sim.body import BodyState, RobotBody
from racbot.sim.camera import Camera, CameraParams
from racbot.sim.lockstep import Lockstep
from racbot.sim.plant import GRAVITY_MPS2, IDEAL, PLANTS, REALISTIC, Plant, Wheels
from racbot.wire.commands import SetPosition

ROBOT = default_config().robot
DT = 0.001


def _body(wheels: Wheels | None, **state: float) -> RobotBody:
    return RobotBody(ROBOT, BodyState(**state), wheels=wheels)


def _run(body: RobotBody, seconds: float, torques: tuple[float, float]) -> None:
    for _ in range(int(round(seconds / DT))):
        body.step(DT, torques)


def test_the_ideal_plant_is_the_model_bit_for_bit():
    cfg = default_config()
    traces = []
    for plant in (None, IDEAL):
        sim = Lockstep(cfg, Pose(-1.0, -0.5, 0.3), seed=3, **({} if plant is None else {"plant": plant}))
        sim.schedule(0.1, SetPosition(0.5, 0.4, 1.0, seq=1))
        traces.append(sim.run(2.0))
    for name in ("x", "y", "h", "est_x", "tau_l"):
        assert np.array_equal(traces[0][name], traces[1][name], equal_nan=True), name
    assert np.array_equal(traces[0].vision, traces[1].vision)
    assert IDEAL.robot(ROBOT) is ROBOT and IDEAL.camera(CameraParams()) == CameraParams()


def test_unequal_wheel_radii_make_the_encoders_misjudge_the_travel():
    body = _body(Wheels(radius_scale=(1.01, 0.995)))
    _run(body, 2.0, (0.05, 0.05))
    assert abs(body.state.h) < 1e-9 and body.state.x > 1.0  # straight ahead (the moment stays in Coulomb's grip)
    per_count = 2 * math.pi * ROBOT.wheel_radius_m / ROBOT.encoder_counts_per_rev
    left, right = (c * per_count for c in body.encoder_counts)  # what the controller's odometry believes
    assert left == pytest.approx(body.state.x / 1.01, abs=2 * per_count)  # the bigger wheel turns less
    assert right == pytest.approx(body.state.x / 0.995, abs=2 * per_count)
    ideal = _body(None)
    _run(ideal, 2.0, (0.05, 0.05))
    assert [c * per_count for c in ideal.encoder_counts] == pytest.approx([ideal.state.x] * 2, abs=2 * per_count)


def test_a_wheel_asked_for_more_than_its_traction_slips_and_the_encoder_counts_the_spin():
    limit = 0.5  # mu: about half the torque limit's force
    body = _body(Wheels(traction_mu=limit))
    _run(body, 0.3, (ROBOT.torque_max_nm, ROBOT.torque_max_nm))
    accel = body.state.v / 0.3
    assert accel <= limit * GRAVITY_MPS2 + 1e-9  # the ground gives no more than mu g
    assert body.state.slip_left > 0.05 and body.state.slip_right > 0.05
    rolled = body.state.wheel_left_rad * ROBOT.wheel_radius_m
    assert rolled > body.state.x + 0.01  # the wheel turned further than the robot went
    gripping = _body(None)
    _run(gripping, 0.3, (ROBOT.torque_max_nm, ROBOT.torque_max_nm))
    assert gripping.state.v > 1.5 * body.state.v
    # Ease off: the slip ends and the wheel grips again.
    _run(body, 0.3, (0.01, 0.01))
    assert body.state.slip_left == 0.0 and body.state.slip_right == 0.0


def test_a_turn_faster_than_the_lateral_grip_skids_the_robot_outwards():
    fast = {"v": 2.0, "w": 5.0}  # v w = 10 m/s² > 0.7 g
    skidding = _body(Wheels(lateral_mu=0.7), **fast)
    _run(skidding, 0.05, (0.0, 0.0))
    assert skidding.state.u < -0.05  # outwards of a left turn: to the right
    holding = _body(Wheels(lateral_mu=0.7), v=1.0, w=2.0)  # 2 m/s² < 0.7 g: the tyres hold
    _run(holding, 0.05, (0.0, 0.0))
    assert abs(holding.state.u) < 1e-9
    ideal = _body(None, **fast)
    _run(ideal, 0.05, (0.0, 0.0))
    assert ideal.state.u == 0.0


def test_back_emf_keeps_full_torque_below_the_motors_no_load_speed():
    top = ROBOT.wheel_radius_m * ROBOT.wheel_speed_max_radps
    body = _body(Wheels(back_emf=True))
    _run(body, 4.0, (ROBOT.torque_max_nm, ROBOT.torque_max_nm))
    assert 0.8 * top < body.state.v < top
    ideal = _body(None)
    _run(ideal, 4.0, (ROBOT.torque_max_nm, ROBOT.torque_max_nm))
    assert ideal.state.v > 1.5 * top


def _still_frames(params: CameraParams, seconds: float, seed: int = 0):
    camera = Camera(params, seed=seed)
    pose = {("blue", 0): Pose(0.5, 0.2, 0.0)}
    frames = []
    for k in range(int(seconds * params.rate_hz) + 1):
        t = k / params.rate_hz
        camera.step(t, pose)
        frames += camera.arrived(t)
    return frames, pose[("blue", 0)]


def test_a_camera_bias_is_shared_by_a_frames_robots_and_drifts_slowly():
    params = dataclasses.replace(CameraParams(drop_probability=0.0, outlier_probability=0.0), sigma_m=0.0005,
                                 bias_m=0.003, bias_time_s=20.0)
    frames, truth = _still_frames(params, 60.0)
    errors = np.array([(d.x - truth.x, d.y - truth.y) for f in frames for d in f.detections])
    second = errors[:60].mean(axis=0)  # one second of frames
    assert np.linalg.norm(second) > 0.0005  # a bias, not white noise around zero (3σ of the mean is 0.2 mm)
    assert np.linalg.norm(errors[60:120].mean(axis=0) - second) < 0.002  # a second later: nearly the same
    assert 0.0005 < errors.std(axis=0).max() < 0.01
    plain, _ = _still_frames(dataclasses.replace(params, bias_m=0.0), 60.0)
    plain_errors = np.array([(d.x - truth.x, d.y - truth.y) for f in plain for d in f.detections])
    assert np.linalg.norm(plain_errors.mean(axis=0)) < 0.0002


def test_a_misidentified_robot_is_reported_a_set_distance_away_for_a_while():
    params = CameraParams(drop_probability=0.0, outlier_probability=0.0, misid_probability=0.02,
                          misid_distance_m=0.3, misid_duration_s=0.5)
    frames, truth = _still_frames(params, 30.0)
    offsets = [math.dist((d.x, d.y), (truth.x, truth.y)) for f in frames for d in f.detections]
    swapped = [o > 0.2 for o in offsets]
    assert 0 < sum(swapped) < len(swapped) / 2
    assert all(0.28 < o < 0.32 for o, s in zip(offsets, swapped) if s)
    runs, run = [], 0
    for s in swapped:
        run = run + 1 if s else (runs.append(run) or 0) if run else 0
    assert runs and min(runs) >= 0.5 * params.rate_hz - 1  # each swap lasts its 0.5 s


def test_frame_stamps_jitter_around_the_capture_instant():
    params = CameraParams(drop_probability=0.0, stamp_jitter_s=0.002)
    frames, _ = _still_frames(params, 20.0)
    errors = np.array([f.t_capture_s - f.frame / params.rate_hz for f in frames])
    assert 0.0015 < errors.std() < 0.0025 and abs(errors.mean()) < 0.0005


def test_the_realistic_plant_differs_from_the_model_in_every_factor():
    r = REALISTIC
    assert PLANTS == {"ideal": IDEAL, "realistic": REALISTIC}
    assert not r.wheels.ideal and r.wheels.traction_mu < math.inf and r.wheels.lateral_mu < math.inf
    true = r.robot(ROBOT)
    assert true.wheel_base_m == pytest.approx(ROBOT.wheel_base_m * r.wheel_base_scale)
    assert true.motor_time_constant_s > ROBOT.motor_time_constant_s
    camera = r.camera(CameraParams())
    assert camera.sigma_m > CameraParams().sigma_m and camera.bias_m > 0 and camera.stamp_jitter_s > 0
    assert camera.misid_probability > 0
    assert min(r.odometry_noise_m2pm, r.torque_delay_s, r.encoder_delay_s) > 0
    with pytest.raises(ValueError, match="wheel_base_scale"):
        Plant(wheel_base_scale=3.0)
    with pytest.raises(ValueError, match="traction_mu"):
        Wheels(traction_mu=0.0)


def test_racbot_scenario_runs_on_the_plant_asked_for_and_says_which():
    out = {}
    for plant in ("ideal", "realistic"):
        proc = subprocess.run([sys.executable, "-m", "racbot.client.cli", "scenario", "fig3b-velocity", "--plant",
                               plant, "--json"], capture_output=True, text=True, timeout=300)
        assert proc.returncode in (0, 1), proc.stderr[-2000:]  # 1: a check failed (the plant may defeat it)
        out[plant] = json.loads(proc.stdout)
        assert out[plant]["plant"] == plant and f"plant {plant}" in proc.stderr
    assert out["ideal"]["checks_passed"]
    assert out["realistic"]["estimate_rmse_m"] != out["ideal"]["estimate_rmse_m"]


def test_the_realism_ablation_measures_each_factor_alone_and_all_together(tmp_path):
    from racbot.sim.plant import factors
    from racbot.sim.plots import plot_result
    from racbot.sim.scenarios import realism_ablation

    result = realism_ablation(runs=1)
    table = result.extra["table"]
    assert list(table) == ["ideal", *factors(), "all"] and len(table) == 14
    assert table["ideal"]["success_rate"] == 1.0
    assert result.metrics["camera_bias_p95_position_error_m"] == table["camera bias"]["p95_position_error_m"]
    assert table["all"]["p95_position_error_m"] != table["ideal"]["p95_position_error_m"]
    assert plot_result(result, tmp_path / "ablation.png").stat().st_size > 10_000
