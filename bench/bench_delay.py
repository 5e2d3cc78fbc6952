"""Loop delay: how late may torques land before a robot can no longer come to rest at its goal?

    .venv/bin/python bench/bench_delay.py [--delays 0,10,20,30,40,60,80,100] [--live 3]

Lockstep (deterministic, simulated time): a robot at (-1.5, -0.5, 0) is sent
to (0.5, 0.3, h=1.57) (the README's move) and watched for 12 s while the
loop is ``delay`` ms long, half each way: every encoder sample reaches the
controller (stamped with its sample time) and every torque the motors that
much late.  Four controllers, in the same run:

- ``paper``: the errata's eq. 12 (``adaptive.learned_feedback_gain``), the
  measured speeds fed back (``adaptive.delay_compensation = false``), the
  configured gains always (``adaptive.delay_design_s = 0``);
- ``nominal gain``: this checkout's adaptive law, otherwise as ``paper``;
- ``scheduled``: ``nominal gain`` with the gains slowed by the measured
  delay past ``adaptive.delay_design_s`` = 20 ms (opt-in; the default is 0);
- ``compensated``: this checkout's defaults: ``nominal gain`` with the
  estimate and the speeds carried over the loop delay by the torques sent
  since (a Smith predictor).

On the ideal plant and on MuJoCo contact physics (wheels that slip, finite
grip).  Each row: whether and when (after the command) it arrived, its
largest yaw rate after t = 10 s (at rest: ~0), the gain scale at the end and
the learned yaw inertia θ_w1 over the nominal one.

``--live N``: N real runs a controller of ``racbot field --physics mujoco``
with two robots beside two busy-loop processes (a loaded 2-core machine),
blue/0 sent from (-1.5, 0) to (-0.5, 0, h=0) (30 s timeout), each
controller set through the config queryable.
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

DESIGN_S = 0.02  # adaptive.delay_design_s of the scheduled controller (opt-in: the default is 0)
LAWS = {"paper": {"learned_feedback_gain": True, "delay_design_s": 0.0, "delay_compensation": False},
        "nominal gain": {"learned_feedback_gain": False, "delay_design_s": 0.0, "delay_compensation": False},
        "scheduled": {"learned_feedback_gain": False, "delay_design_s": DESIGN_S, "delay_compensation": False},
        "compensated": {"learned_feedback_gain": False, "delay_design_s": 0.0, "delay_compensation": True}}


def lockstep_row(delay_ms: float, physics: str, law: dict) -> tuple[str, float, float, float]:
    cfg = default_config().replace(adaptive=law)
    half = delay_ms / 2000
    sim = Lockstep(cfg, Pose(-1.5, -0.5, 0.0), seed=2, physics=physics, torque_delay_s=half, encoder_delay_s=half)
    sim.schedule(0.5, SetPosition(0.5, 0.3, 1.57, seq=1))
    tr = sim.run(12.0)
    arrived = [e.t_s for e in tr.events_of("arrived")]
    rest = tr["t"] > 10.0
    return (f"{arrived[0] - 0.5:.2f} s" if arrived else "never", float(np.abs(tr["w"][rest]).max()),
            sim.controller.gain_scale, float(tr["theta_w1"][-1] / cfg.robot.inertia_kgm2))


def live_runs(runs: int) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from harness import Network, Watch  # the suite's process harness: loopback, free ports
    from racbot.client import Field

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    rows = []
    try:
        for name, law in LAWS.items():
            for k in range(runs):
                net = Network([("blue", 0), ("yellow", 0)], extra_field_args=["--physics", "mujoco"])
                try:
                    watch = Watch(net.endpoint)
                    try:
                        watch.wait(lambda: all(watch.states.get(n, {}).get("localized")
                                               for n in ("blue/0", "yellow/0")), what="both robots localized")
                        with Field(connect=net.endpoint) as field:
                            blue = field.robot("blue", 0)
                            changes = {f"adaptive.{key}": value for key, value in law.items()}
                            assert blue.set_config(changes).accepted
                            start = time.monotonic()
                            out = blue.set_position(-0.5, 0.0, h=0.0, wait=True, timeout=30.0)
                            took = time.monotonic() - start
                        x, y, h = watch.truth["blue/0"]["pose"]
                        loop = watch.states["blue/0"]["loop"]
                        rows.append((name, k, f"{took:.1f} s" if out.arrived else "never (30 s)",
                                     math.hypot(x + 0.5, y) * 1000, abs(h), loop["lateness_p99"] * 1000,
                                     loop["loop_delay"] * 1000, loop["gain_scale"]))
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
    print("| controller | run | arrived after | final position error mm | final heading error rad "
          "| loop lateness p99 ms | loop_delay ms | gain_scale |")
    print("|---|---|---|---|---|---|---|---|")
    for name, k, arrived, pos, head, late, delay, scale in rows:
        print(f"| {name} | {k + 1} | {arrived} | {pos:.1f} | {head:.2f} | {late:.1f} | {delay:.0f} | {scale:.2f} |")


def lockstep_table(delays: list[float]) -> None:
    print("lockstep: (-1.5, -0.5, 0) to (0.5, 0.3, h=1.57), 12 s, the loop delayed half each way")
    print("| plant | loop delay ms | controller | arrived after | max |ω| after 10 s, rad/s | gain_scale "
          "| θ_w1 / nominal |")
    print("|---|---|---|---|---|---|---|")
    for physics in ("ideal", "mujoco"):
        for delay in delays:
            for name, law in LAWS.items():
                arrived, w, scale, theta = lockstep_row(delay, physics, law)
                print(f"| {physics} | {delay:g} | {name} | {arrived} | {w:.2f} | {scale:.2f} | {theta:.2f} |",
                      flush=True)



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--delays", default="0,10,20,30,40,60,80,100", help="loop delays to try, ms ('': none)")
    ap.add_argument("--live", type=int, default=0, metavar="N", help="also N live runs a law under load")
    args = ap.parse_args()
    delays = [float(d) for d in args.delays.split(",") if d.strip()]
    if delays:
        lockstep_table(delays)
    if args.live:
        live_runs(args.live)


if __name__ == "__main__":
    main()
