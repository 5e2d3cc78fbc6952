"""Lockstep scrimmage speed (issue 11): a whole match in simulated time, beside its physics alone.

    .venv/bin/python bench/bench_match.py [--sizes 6,11] [--seconds 30] [--rounds 3]

For each size N (N a side; 11 on division A, otherwise B) and round, in turn:

- ``match``: ``racbot.client.match.Match`` with the example team strategy on
  both sides for ``--seconds`` of play (500 Hz control, 1 kHz MuJoCo physics,
  the ball, four cameras, the referee), simulated seconds per wall second;
- ``physics``: the same field (``FieldSim``, MuJoCo, the ball, four cameras)
  with every robot on constant torques and no controller, over the same
  simulated time: the floor the controllers, referee and strategies add to.

The table gives medians over rounds, and the share of the match's wall time
that is the physics.  Rounds alternate the two so machine noise hits both.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _match_speed(n: int, seconds: float, seed: int) -> tuple[float, float, dict]:
    from racbot.client.match import Match
    from racbot.client.strategy import load_strategy, stepper

    team = stepper(load_strategy(str(ROOT / "examples" / "strategy_team.py")), "team")
    match = Match(n, n, team, team, duration_s=seconds, seed=seed, division="A" if n > 6 else "B")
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
    print(f"{'game':>8} | {'match x real':>12} {'per round':>22} | {'physics x real':>14} | physics share of match")
    for n in sizes:
        match, physics = [], []
        for r in range(args.rounds):
            speed, simulated, summary = _match_speed(n, args.seconds, seed=r)
            match.append(speed)
            physics.append(_physics_speed(n, simulated, seed=r))
            print(f"  {n} v {n} round {r}: {speed:.2f}x, physics {physics[-1]:.1f}x, score "
                  f"{summary['score']['blue']}:{summary['score']['yellow']}", file=sys.stderr, flush=True)
        m, ph = statistics.median(match), statistics.median(physics)
        rounds = " ".join(f"{s:.2f}" for s in match)
        print(f"{n:>3} v {n:<2} | {m:>11.2f}x {rounds:>22} | {ph:>13.1f}x | {m / ph:>6.0%}", flush=True)


if __name__ == "__main__":
    main()
