"""Lockstep runs: the estimator against a noiseless simulator, determinism, the loop closed."""

import math

import numpy as np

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
