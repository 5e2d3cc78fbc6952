"""Cost of one control tick and lockstep speed, for one robot.

    .venv/bin/python bench/bench_tick.py [--seconds 20]

Prints a table: the controller tick (median, p99 µs) while driving (also
through a 40 ms loop, with the delay compensation on and off), its EKF
predict and vision update parts, and the lockstep speed (simulated seconds
per wall second) at 500 Hz control / 1 kHz physics.  A floor is measured in
the same run for comparison: the cost of a bare 3x3 numpy ``F P Fᵀ``, the
smallest piece of linear algebra a filter step can do.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from racbot.wire.commands import SetVelocity
from racbot.server.geometry import Pose, VisionPose
from racbot.server.config import default_config
from racbot.server.estimator import PoseEstimator
from racbot.sim.lockstep import Lockstep


def _pct(samples: list[float], q: float) -> float:
    return float(np.percentile(samples, q))


def bench_ticks(seconds: float, name: str = "tick", delay_s: float = 0.0,
                compensation: bool = True) -> dict[str, list[float]]:
    """Time each controller tick inside a lockstep drive (commands and vision included), the loop
    ``delay_s`` long (half each way) and the delay compensation on or off."""
    cfg = default_config().replace(adaptive={"delay_compensation": compensation})
    sim = Lockstep(cfg, Pose(-2.0, -1.0, 0.0), seed=1, torque_delay_s=delay_s / 2, encoder_delay_s=delay_s / 2)
    for i, angle in enumerate((0.0, 1.3, -1.0, 2.5)):
        sim.schedule(0.2 + i * seconds / 4, SetVelocity(1.0, angle))
    real_tick = sim.controller.tick
    ticks: list[float] = []

    def timed(*args, **kwargs):
        t0 = time.perf_counter_ns()
        out = real_tick(*args, **kwargs)
        ticks.append((time.perf_counter_ns() - t0) / 1000)
        return out

    sim.controller.tick = timed  # type: ignore[method-assign]
    sim.run(seconds)
    return {name: ticks[50:]}


def bench_estimator(n: int) -> dict[str, list[float]]:
    cfg = default_config()
    est = PoseEstimator(cfg.estimator, cfg.robot, initial=Pose(0.0, 0.0, 0.0))
    predict, update = [], []
    t = 0.0
    x = 0.0
    for k in range(n):
        t += 0.002
        x += 0.002
        t0 = time.perf_counter_ns()
        est.predict(t, 0.002, 0.002)
        predict.append((time.perf_counter_ns() - t0) / 1000)
        if k % 8 == 0 and k > 50:
            meas = VisionPose(t - 0.040, x - 0.040, 0.0005, 0.0)
            t0 = time.perf_counter_ns()
            est.add_vision(t, meas)
            update.append((time.perf_counter_ns() - t0) / 1000)
    return {"ekf predict": predict[100:], "ekf vision update (40 ms late)": update}


def bench_floor(n: int) -> list[float]:
    F = np.eye(3) + 0.01
    P = np.eye(3)
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        P = F @ P @ F.T
        P /= P[0, 0]
        out.append((time.perf_counter_ns() - t0) / 1000)
    return out


def bench_lockstep(seconds: float) -> float:
    cfg = default_config()
    sim = Lockstep(cfg, Pose(-2.0, -1.0, 0.0), seed=2)
    sim.schedule(0.2, SetVelocity(1.0, 0.5))
    t0 = time.perf_counter()
    sim.run(seconds)
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="lockstep repeats (median reported)")
    args = parser.parse_args()

    rows = {}
    rows.update(bench_ticks(args.seconds))
    rows.update(bench_ticks(args.seconds, "tick, 40 ms loop, compensated", 0.04))
    rows.update(bench_ticks(args.seconds, "tick, 40 ms loop, uncompensated", 0.04, compensation=False))
    rows.update(bench_estimator(int(args.seconds * 500)))
    rows["floor: numpy 3x3 F P Fᵀ"] = bench_floor(int(args.seconds * 500))
    floor = statistics.median(rows["floor: numpy 3x3 F P Fᵀ"])
    print(f"{'measurement':36s} {'median µs':>10s} {'p99 µs':>10s} {'× floor':>8s} {'n':>7s}")
    for name, samples in rows.items():
        med = statistics.median(samples)
        print(f"{name:36s} {med:10.1f} {_pct(samples, 99):10.1f} {med / floor:8.1f} {len(samples):7d}")
    speeds = sorted(bench_lockstep(args.seconds) for _ in range(args.repeats))
    print(f"\nlockstep 500 Hz control / 1 kHz physics: median {speeds[len(speeds) // 2]:.1f}x real time "
          f"(runs: {', '.join(f'{s:.1f}' for s in speeds)})")


if __name__ == "__main__":
    main()
