"""The scrimmage in real time on this machine: how many of their control ticks the robots get, by game size.

    python bench/bench_scrimmage.py --sizes 1,2,3,6 --duration 40 [--seed 0] [--rate HZ] [--per-process 3,6]

Runs ``racbot scrimmage --blue N --yellow N --json`` for each size in turn
(the example strategies, MuJoCo with the ball, the referee) and prints one
row a game from its summary: the robots' ticks done / scheduled (all robots
together, and the worst), their median lateness p99, the longest HALT to
every robot still (ground truth), kickoffs prepared and reached, commands
rejected, goals, processes that died.  The smallest game is the baseline of
the same run: the machine's noise shows in it too.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def run(n: int, duration: float, seed: int, rate: float | None, per_process: int | None = None) -> dict:
    args = [sys.executable, "-m", "racbot.client.cli", "scrimmage", "--blue", str(n), "--yellow", str(n),
            "--duration", str(duration), "--seed", str(seed), "--json"]
    if n > 6:
        args += ["--division", "A"]
    if per_process is not None:
        args += ["--per-process", str(per_process)]
    if rate is not None:
        args += ["--rate", str(rate)]
    out = subprocess.run(args, capture_output=True, text=True, timeout=duration + 600)
    lines = out.stdout.strip().splitlines()
    if not lines:
        raise RuntimeError(f"{n} v {n}: no summary; stderr: {out.stderr[-2000:]}")
    return json.loads(lines[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,2,3,6", help="robots a side, comma-separated (default 1,2,3,6)")
    p.add_argument("--duration", type=float, default=40.0, help="seconds of play a game (default 40)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=None, help="the robots' control rate (default 500 Hz)")
    p.add_argument("--per-process", default=None,
                   help="robots of a team a process, comma-separated to compare (racbot scrimmage --per-process; "
                        "default: its default)")
    a = p.parse_args()
    layouts = [None] if a.per_process is None else [int(v) for v in a.per_process.split(",")]
    print("| game | a process | ticks done / scheduled (all) | worst robot | lateness p99 (median robot) | longest HALT to still "
          "| kickoffs (reached) | rejected | goals | died | wall |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n, per in ((n, per) for n in [int(v) for v in a.sizes.split(",")] for per in layouts):
        start = time.monotonic()
        s = run(n, a.duration, a.seed, a.rate, per)
        robots = s["robots"].values()
        done, sched = sum(r["ticks"] for r in robots), sum(r["ticks_scheduled"] for r in robots)
        worst = min(r["ticks"] / r["ticks_scheduled"] for r in robots if r["ticks_scheduled"])
        p99 = sorted(r["lateness_p99_s"] or 0.0 for r in robots)[len(s["robots"]) // 2]
        halt = s["halt_still_max_s"]
        print(f"| {n} v {n} | {'default' if per is None else per} | {done / sched:.0%} | {worst:.0%} | {p99 * 1e3:.1f} ms | "
              f"{'-' if halt is None else f'{halt:.2f} s'} | {s['kickoffs']} ({s['kickoffs_reached']}) | "
              f"{s['commands_rejected']} | {sum(s['score'].values())} | {s['processes_died']} | "
              f"{time.monotonic() - start:.0f} s |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
