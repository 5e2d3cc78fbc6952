"""Lockstep scrimmage speed (issue 11): a whole match in simulated time, beside its physics alone.

    .venv/bin/python bench/bench_match.py [--sizes 6,11] [--seconds 30] [--rounds 3]

For each size N (N a side; 11 on division A, otherwise B) and round, in turn:

- ``match``: ``racbot.client.match.Match`` with the example team strategy on
  both sides for ``--seconds`` of play (500 Hz control, 1 kHz MuJoCo physics,
  the ball, four cameras, the referee), simulated seconds per wall second,
  with a worker process (``workers=1``, the default on two cores) and
  without one (``workers=0``: every controller in the match's process);
- ``physics``: the same field (``FieldSim``, MuJoCo, the ball, four cameras)
  with every robot on constant torques and no controller, over the same
  simulated time: the floor the controllers, referee and strategies add to.

The table gives medians over rounds; each round runs the three in turn, so
machine noise hits them alike, and checks that the two matches were the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _match_speed(n: int, seconds: float, seed: int, workers: int) -> tuple[float, float, dict]:
    from racbot.client.match import Match
    from racbot.client.strategy import load_strategy, stepper

    team = stepper(load_strategy(str(ROOT / "examples" / "strategy_team.py")), "team")
    match = Match(n, n, team, team, duration_s=seconds, seed=seed, division="A" if n > 6 else "B",
                  workers=workers)
    summary = match.run()
    return summary["speed_x_real_time"], summary["simulated_s"], summary


def _physics_speed(n: int, simulated_s: float, seed: int) -> float:
    from racbot.server.config import DIVISIONS, default_config
    from racbot.sim.camera import CameraParams
    from racbot.sim.contact import BallParams
    from racbot.sim.field import FieldSim

    config = default_config()
    keys = [("blue", i) for i in range(n)] + [("yellow", i) for i in range(n)]
    sim = FieldSim(keys, robot_params=config.robot, camera_params=dataclasses.replace(CameraParams(), cameras=4),
                   seed=seed, max_catch_up_s=1.0, field=DIVISIONS["A" if n > 6 else "B"], physics="mujoco",
                   ball=BallParams())
    for i, key in enumerate(keys):
        sim.set_torque(key, 0.02 * (1 + i % 3), 0.02 * (1 + (i + 1) % 3))
    tick = 0.002
    steps = int(simulated_s / tick)
    t0 = time.perf_counter()
    for k in range(1, steps + 1):  # advanced tick by tick, as the match does, frames taken each tick
        sim.advance(k * tick)
        sim.camera.arrived(k * tick)
    return steps * tick / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="6,11", help="robots a side, comma-separated (default 6,11)")
    p.add_argument("--seconds", type=float, default=30.0, help="seconds of play a match (default 30)")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"lockstep match: {args.seconds:g} s of play a run, {args.rounds} rounds, medians", flush=True)
    print(f"{'game':>8} | {'with a worker':>13} {'per round':>16} | {'one process':>11} | {'worker gain':>11} | "
          f"{'physics alone':>13}")
    for n in sizes:
        shared, alone, physics = [], [], []
        for r in range(args.rounds):
            speed, simulated, summary = _match_speed(n, args.seconds, seed=r, workers=1)
            shared.append(speed)
            speed0, _, summary0 = _match_speed(n, args.seconds, seed=r, workers=0)
            alone.append(speed0)
            physics.append(_physics_speed(n, simulated, seed=r))
            same = {k: v for k, v in summary.items() if k not in ("wall_s", "speed_x_real_time")} == \
                {k: v for k, v in summary0.items() if k not in ("wall_s", "speed_x_real_time")}
            print(f"  {n} v {n} round {r}: {speed:.2f}x with a worker, {speed0:.2f}x without, physics "
                  f"{physics[-1]:.1f}x, score {summary['score']['blue']}:{summary['score']['yellow']}, "
                  f"{'the same match' if same else 'A DIFFERENT MATCH'}", file=sys.stderr, flush=True)
        m, m0, ph = statistics.median(shared), statistics.median(alone), statistics.median(physics)
        rounds = " ".join(f"{s:.2f}" for s in shared)
        print(f"{n:>3} v {n:<2} | {m:>12.2f}x {rounds:>16} | {m0:>10.2f}x | {m / m0:>10.2f}x | {ph:>12.1f}x",
              flush=True)

if __name__ == "__main__":
    main()
