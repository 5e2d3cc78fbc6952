"""The field's physics step time: MuJoCo contact physics (with the ball) beside the ideal model.

    .venv/bin/python bench/bench_physics.py [--robots 12 22] [--seconds 5] [--rounds 3]

For each robot count, a ``FieldSim`` in the SSL formation steps ``--seconds``
of simulated time at 1 kHz, one ``advance`` per physics step (camera
captures at 60 Hz included), with every robot driven by torques that change
every 0.5 s (a mix of straight runs and turns: robots meet robots and walls
on the contact field).  Measured per step: median and p99 wall time, and
real-time factor (simulated seconds per wall second).  The ideal model (one
``RobotBody`` a robot, no contact) runs the same robots and torques in the
same round, alternating with the contact field ``--rounds`` times so the
machine's noise hits both; the table gives the medians over rounds and the
ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from racbot.sim.contact import BallParams
from racbot.sim.field import FieldSim, formation

DT_S = 0.001


def _keys(n: int) -> list[tuple[str, int]]:
    return [("blue", i) for i in range((n + 1) // 2)] + [("yellow", i) for i in range(n // 2)]


def measure(physics: str, n: int, seconds: float, seed: int = 0) -> tuple[float, float, float]:
    """(median step s, p99 step s, real-time factor) of ``n`` robots on ``physics``."""
    keys = _keys(n)
    ball = BallParams() if physics == "mujoco" else None
    sim = FieldSim(keys, formation(keys), physics=physics, ball=ball, seed=seed)
    if ball is not None:
        sim.place_ball(0.0, 0.0, 2.0, 1.0)
    rng = np.random.default_rng(seed)
    steps = round(seconds / DT_S)
    times = np.empty(steps)
    start = time.perf_counter()
    for k in range(steps):
        if k % 500 == 0:  # new torques every 0.5 s
            for key in keys:
                base, turn = rng.uniform(-0.15, 0.2), rng.uniform(-0.05, 0.05)
                sim.set_torque(key, base - turn, base + turn)
        t0 = time.perf_counter()
        sim.advance((k + 1) * DT_S)
        times[k] = time.perf_counter() - t0
    wall = time.perf_counter() - start
    return float(np.median(times)), float(np.percentile(times, 99)), seconds / wall


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[12, 22])
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds a run (default 5)")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    rows = []
    for n in args.robots:
        got: dict[str, list[tuple[float, float, float]]] = {"ideal": [], "mujoco": []}
        for r in range(args.rounds):
            for physics in ("ideal", "mujoco"):
                got[physics].append(measure(physics, n, args.seconds, seed=r))
                print(f"physics: {n} robots, round {r + 1}/{args.rounds}, {physics} done", file=sys.stderr, flush=True)
        med = {ph: tuple(statistics.median(x[i] for x in runs) for i in range(3)) for ph, runs in got.items()}
        rows.append((n, med["ideal"], med["mujoco"]))
    print(f"physics step at 1 kHz, {args.seconds:g} s simulated a run, medians of {args.rounds} rounds")
    print("robots | ideal: step med us  p99 us   x real | mujoco+ball: step med us  p99 us   x real | "
          "step ratio (med)")
    for n, ideal, contact in rows:
        print(f"{n:6d} | {ideal[0] * 1e6:18.1f} {ideal[1] * 1e6:7.1f} {ideal[2]:8.1f} | "
              f"{contact[0] * 1e6:24.1f} {contact[1] * 1e6:7.1f} {contact[2]:8.1f} | {contact[0] / ideal[0]:10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
