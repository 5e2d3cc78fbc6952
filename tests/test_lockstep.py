"""Lockstep runs: the estimator against a noiseless simulator, determinism, the loop closed."""

import dataclasses
import math

import numpy as np
import pytest

from racbot.wire.commands import SetPosition, SetVelocity
from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.sim.camera import CameraParams
from racbot.sim.lockstep import Lockstep

CFG = default_config()
PERFECT_CAMERA = CameraParams(sigma_m=0.0, sigma_rad=0.0, jitter_s=0.0, drop_probability=0.0,
                              outlier_probability=0.0)


def test_the_ekf_tracks_a_noiseless_simulator():
    # No vision noise, no wheel noise: the only errors left are encoder
    # quantisation (10.7 µm a count) and the 1 ms camera sampling.
    sim = Lockstep(CFG, Pose(-1.0, 0.0, 0.3), camera_params=PERFECT_CAMERA, seed=3)
    sim.schedule(0.1, SetVelocity(1.0, 1.0))
    sim.schedule(1.5, SetVelocity(0.8, -2.0))
    tr = sim.run(3.0)
    sel = tr["t"] > 0.2
    err = np.hypot(tr["est_x"][sel] - tr["x"][sel], tr["est_y"][sel] - tr["y"][sel])
    assert err.max() < 2e-4
    assert np.abs(np.angle(np.exp(1j * (tr["est_h"][sel] - tr["h"][sel])))).max() < 2e-3


def test_same_seed_same_run_other_seed_other_run():
    def run(seed):
        sim = Lockstep(CFG, Pose(0.0, 0.0, 0.0), seed=seed)
        sim.schedule(0.1, SetPosition(0.5, 0.3, 1.0))
        return sim.run(1.0)
    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["est_h"], b["est_h"], equal_nan=True)
    assert not np.array_equal(a["est_x"], c["est_x"])


def test_a_setposition_arrives_and_reports_it():
    sim = Lockstep(CFG, Pose(0.4, -0.3, 2.0), seed=1)
    sim.schedule(0.1, SetPosition(-0.2, 0.1, -1.0, seq=3))
    tr = sim.run(4.0)
    assert [e.kind for e in tr.events] == ["accepted", "arrived"]
    assert math.hypot(tr["x"][-1] + 0.2, tr["y"][-1] - 0.1) < 0.005
    assert tr.modes[-1] == "position"


def test_torques_that_land_late_still_bring_the_robot_to_rest_at_its_goal():
    # A loaded machine delays every torque by 10-20 ms (measured beside two busy processes:
    # torque transit p99 9.6 ms, encoder transit p99 10.7 ms).  With the paper's learned feedback
    # gain (adaptive.learned_feedback_gain) this robot never arrives at 16 ms: its yaw loop breaks
    # into a saturated 8 Hz oscillation, ±3 rad/s at the goal.
    for physics in ("ideal", "mujoco"):
        sim = Lockstep(CFG, Pose(-1.5, 0.0, 0.0), seed=2, physics=physics, torque_delay_s=0.016)
        sim.schedule(0.5, SetPosition(-0.5, 0.0, 0.0, seq=1))
        tr = sim.run(8.0)
        assert [e.kind for e in tr.events] == ["accepted", "arrived"], (physics, tr.events)
        rest = tr["t"] > 5.0
        assert np.abs(tr["w"][rest]).max() < 0.1, physics
        assert np.hypot(tr["x"][rest] + 0.5, tr["y"][rest]).max() < 0.005, physics


def test_a_torque_delay_holds_each_torque_back_by_exactly_that_long():
    sim = Lockstep(CFG, Pose(0.0, 0.0, 0.0), known_start=True, torque_delay_s=0.01)
    sim.schedule(0.1, SetVelocity(1.0, 0.0))
    tr = sim.run(0.3)
    first_torque = tr["t"][np.argmax(tr["tau_l"] != 0)]
    first_motion = tr["t"][np.argmax(np.abs(tr["v"]) > 1e-9)]
    assert 0.0095 < first_motion - first_torque < 0.0125  # 10 ms, then the next tick sees the motion
    with pytest.raises(ValueError, match="torque_delay_s"):
        Lockstep(CFG, Pose(0.0, 0.0, 0.0), torque_delay_s=-0.001)
    with pytest.raises(ValueError, match="encoder_delay_s"):
        Lockstep(CFG, Pose(0.0, 0.0, 0.0), encoder_delay_s=math.inf)


def test_a_loop_delayed_40_ms_arrives_as_an_undelayed_one_does():
    # 40 ms from a wheel-speed sample to its torque, half each way (encoder stamps show their age).
    # Fed back as measured (adaptive.delay_compensation = false), the yaw loop breaks into a saturated
    # oscillation (±8 rad/s) and never arrives; carried over the delay by the torques sent since, the
    # feedback meets the robot where it is by now: it arrives, on the ideal plant about when it
    # does without any delay (2.39 s against 2.32 s after the command).
    undelayed = Lockstep(CFG, Pose(-1.5, -0.5, 0.0), seed=2)
    undelayed.schedule(0.5, SetPosition(0.5, 0.3, 1.57, seq=1))
    t_undelayed = undelayed.run(6.0).events_of("arrived")[0].t_s
    for physics in ("ideal", "mujoco"):
        sim = Lockstep(CFG, Pose(-1.5, -0.5, 0.0), seed=2, physics=physics, torque_delay_s=0.02,
                       encoder_delay_s=0.02)
        sim.schedule(0.5, SetPosition(0.5, 0.3, 1.57, seq=1))
        tr = sim.run(10.0)
        assert [e.kind for e in tr.events] == ["accepted", "arrived"], (physics, tr.events)
        if physics == "ideal":
            assert tr.events_of("arrived")[0].t_s < t_undelayed + 0.5, tr.events
        rest = tr["t"] > 8.0
        assert np.abs(tr["w"][rest]).max() < 0.1, physics
        assert np.hypot(tr["x"][rest] - 0.5, tr["y"][rest] - 0.3).max() < 0.005, physics


def test_late_encoder_samples_end_the_path_on_target_so_the_robot_never_turns_back():
    # Encoder samples reaching the controller 10 ms after they were taken: their travel is dead-reckoned
    # at the time they were taken, where the vision frames (stamped at capture) meet it.  Stamped at
    # their arrival, the estimate fused 2 m/s of motion 10 ms out of step with vision, the robot ended
    # its path 6 mm short, and the terminal regulator swung it 2.3 rad round to face the goal and back.
    # (The stamps matter with or without the delay compensation; on MuJoCo, uncompensated, the yaw
    # loop itself still swings 0.67 rad after the path at this delay.)
    for physics, compensations in (("ideal", (True, False)), ("mujoco", (True,))):
        for compensation in compensations:
            cfg = CFG.replace(adaptive={"delay_compensation": compensation})
            sim = Lockstep(cfg, Pose(-1.5, -0.5, 0.0), seed=2, physics=physics, encoder_delay_s=0.01)
            sim.schedule(0.5, SetPosition(0.5, 0.3, 1.57, seq=1))
            tr = sim.run(6.0)
            assert [e.kind for e in tr.events] == ["accepted", "arrived"], (physics, compensation, tr.events)
            turned = np.flatnonzero(np.abs(tr["h"] - 1.57) < 0.05)[0]  # the path's final turn reached the heading
            assert np.abs(tr["h"][turned:] - 1.57).max() < 0.1, (physics, compensation)


def test_a_loop_delayed_past_its_design_is_slowed_and_still_comes_to_rest():
    # 30 ms from a wheel-speed sample to its torque, half each way, fed back as measured
    # (adaptive.delay_compensation = false): with the configured gains always (adaptive.delay_design_s
    # = 0, the default) the yaw loop oscillates at ±6.6-7.0 rad/s and never arrives; slowed by the
    # measured delay, it arrives and rests.
    scheduled = CFG.replace(adaptive={"delay_design_s": 0.02, "delay_compensation": False})
    for physics in ("ideal", "mujoco"):
        sim = Lockstep(scheduled, Pose(-1.5, -0.5, 0.0), seed=2, physics=physics, torque_delay_s=0.015,
                       encoder_delay_s=0.015)
        sim.schedule(0.5, SetPosition(0.5, 0.3, 1.57, seq=1))
        tr = sim.run(12.0)
        assert [e.kind for e in tr.events] == ["accepted", "arrived"], (physics, tr.events)
        rest = tr["t"] > 10.0
        assert np.abs(tr["w"][rest]).max() < 0.1, physics
        assert np.hypot(tr["x"][rest] - 0.5, tr["y"][rest] - 0.3).max() < 0.01, physics
        assert 0.4 < sim.controller.gain_scale < 1.0, physics


def test_a_robot_crossing_four_cameras_quadrants_fuses_every_camera_and_arrives():
    # From the -x -y quadrant across the centre (seen by all four cameras there) to the +x +y one.
    cameras = dataclasses.replace(CameraParams(), cameras=4)
    sim = Lockstep(CFG, Pose(-1.0, -0.6, 0.5), camera_params=cameras, seed=4)
    sim.schedule(0.1, SetPosition(1.0, 0.6, 0.0, seq=3))
    tr = sim.run(6.0)
    assert [e.kind for e in tr.events] == ["accepted", "arrived"], tr.events
    assert math.hypot(tr["x"][-1] - 1.0, tr["y"][-1] - 0.6) < 0.005
    sel = tr["t"] > 0.3
    err = np.hypot(tr["est_x"][sel] - tr["x"][sel], tr["est_y"][sel] - tr["y"][sel])
    assert err.max() < 0.01  # two or four sightings of one capture fuse as independent measurements
    gating = sim.controller.estimator.stats
    # More frames applied than the 360 capture instants (one camera, less its 1 % of drops, applies fewer):
    # crossing the overlaps it was seen twice or four times a capture, and none counted out of order.
    assert gating.frames_applied > 60 * 6.0 and gating.out_of_order == 0, gating


@pytest.mark.parametrize("chunk_s", [0.25, 0.011])
def test_a_run_in_chunks_is_the_run_in_one_call(chunk_s):
    # The battery steps its runs 0.25 s at a time to stop early: with torque and encoder delays
    # (the realistic plant's) the torques in flight and the samples not yet delivered must carry
    # over from one call to the next, or each chunk drops them (seed 90 of the battery arrived
    # 0.9 s apart, run in chunks and in one call). Chunk boundaries between ticks too.
    from racbot.sim.plant import REALISTIC

    def sim():
        s = Lockstep(default_config(), Pose(-1.0, 0.5, 0.3), seed=4, plant=REALISTIC)
        s.schedule(0.2, SetPosition(1.0, -0.5, 2.0, seq=1))
        return s

    whole, parts = sim(), sim()
    one = whole.run(2.2)
    pieces = []
    while parts.now_s < 2.2 - 1e-9:
        pieces.append(parts.run(min(chunk_s, 2.2 - parts.now_s)))
    assert whole.body.pose == parts.body.pose
    for column in ("t", "x", "y", "h", "tau_l", "tau_r", "est_x"):
        np.testing.assert_array_equal(one[column], np.concatenate([p[column] for p in pieces]))
    assert [(e.t_s, e.kind) for e in one.events] == [(e.t_s, e.kind) for p in pieces for e in p.events]
