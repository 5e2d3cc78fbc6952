"""Loop delay: how late may torques land before a robot can no longer come to rest at its goal?

    .venv/bin/python bench/bench_delay.py [--delays 0,8,12,16,20,24,30] [--live 3]

Lockstep (deterministic, simulated time): a robot at (-1.5, 0) is sent to
(-0.5, 0, h=0) and watched for 8 s while every torque reaches the motors
``delay`` ms after the tick that computed it, once with this checkout's
adaptive law (the nominal feedback gain) and once with the paper's
(``adaptive.learned_feedback_gain``), on the ideal plant and on MuJoCo
contact physics (wheels that slip, finite grip).  Each row: whether and
when it arrived, its largest yaw rate after t = 5 s (at rest: ~0), and the
learned yaw inertia θ_w1 over the nominal one at the end.

``--live N``: N real runs of ``racbot field --physics mujoco`` with two robots
beside two busy-loop processes (a loaded 2-core machine), blue/0 sent the
same way (30 s timeout), with each law set through the config queryable.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from racbot.server.config import default_config  # noqa: E402
from racbot.server.geometry import Pose  # noqa: E402
from racbot.sim.lockstep import Lockstep  # noqa: E402
from racbot.wire.commands import SetPosition  # noqa: E402

LAWS = {"nominal gain": False, "paper (learned)": True}


def lockstep_row(delay_ms: float, physics: str, learned: bool) -> tuple[str, float, float]:
    cfg = default_config().replace(adaptive={"learned_feedback_gain": learned})
    sim = Lockstep(cfg, Pose(-1.5, 0.0, 0.0), seed=2, physics=physics, torque_delay_s=delay_ms / 1000)
    sim.schedule(0.5, SetPosition(-0.5, 0.0, 0.0, seq=1))
    tr = sim.run(8.0)
    arrived = [e.t_s for e in tr.events_of("arrived")]
    rest = tr["t"] > 5.0
    return (f"{arrived[0] - 0.5:.2f} s" if arrived else "never", float(np.abs(tr["w"][rest]).max()),
            float(tr["theta_w1"][-1] / cfg.robot.inertia_kgm2))


def live_runs(runs: int) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from harness import Network, Watch  # the suite's process harness: loopback, free ports
    from racbot.client import Field

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    rows = []
    try:
        for name, learned in LAWS.items():
            for k in range(runs):
                net = Network([("blue", 0), ("yellow", 0)], extra_field_args=["--physics", "mujoco"])
                try:
                    watch = Watch(net.endpoint)
                    try:
                        watch.wait(lambda: all(watch.states.get(n, {}).get("localized")
                                               for n in ("blue/0", "yellow/0")), what="both robots localized")
                        with Field(connect=net.endpoint) as field:
                            blue = field.robot("blue", 0)
                            assert blue.set_config({"adaptive.learned_feedback_gain": learned}).accepted
                            start = time.monotonic()
                            out = blue.set_position(-0.5, 0.0, h=0.0, wait=True, timeout=30.0)
                            took = time.monotonic() - start
                        x, y, h = watch.truth["blue/0"]["pose"]
                        loop = watch.states["blue/0"]["loop"]
                        rows.append((name, k, f"{took:.1f} s" if out.arrived else "never (30 s)",
                                     math.hypot(x + 0.5, y) * 1000, abs(h), loop["lateness_p99"] * 1000))
                        print(f"  live {name} run {k + 1}/{runs}: {rows[-1][2]}", file=sys.stderr, flush=True)
                    finally:
                        watch.close()
                finally:
                    net.close()
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    print("\nlive: racbot field --physics mujoco, two robots, beside two busy-loop processes")
    print("| law | run | arrived after | final position error mm | final heading error rad | loop lateness p99 ms |")
    print("|---|---|---|---|---|---|")
    for name, k, arrived, pos, head, late in rows:
        print(f"| {name} | {k + 1} | {arrived} | {pos:.1f} | {head:.2f} | {late:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delays", default="0,8,12,16,20,24,30", help="torque delays to try, ms ('': none)")
    ap.add_argument("--live", type=int, default=0, metavar="N", help="also N live runs a law under load")
    args = ap.parse_args()
    delays = [float(d) for d in args.delays.split(",") if d.strip()]
    if delays:
        lockstep_table(delays)
    if args.live:
        live_runs(args.live)


def lockstep_table(delays: list[float]) -> None:
    print("lockstep: (-1.5, 0) to (-0.5, 0, h=0), 8 s, torques landing late")
    print("| plant | delay ms | law | arrived after | max |ω| after 5 s, rad/s | θ_w1 / nominal at the end |")
    print("|---|---|---|---|---|---|")
    for physics in ("ideal", "mujoco"):
        for delay in delays:
            for name, learned in LAWS.items():
                arrived, w, theta = lockstep_row(delay, physics, learned)
                print(f"| {physics} | {delay:g} | {name} | {arrived} | {w:.2f} | {theta:.2f} |", flush=True)


if __name__ == "__main__":
    main()
