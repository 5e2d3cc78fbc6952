"""Lockstep speed of this checkout against another one, in alternating runs.

    .venv/bin/python bench/bench_lockstep.py [--against GIT-REV] [--rounds 3] [--seconds 10]

Each run drives one controller for ``--seconds`` of simulated time (a
setVelocity changed every second, vision at 60 Hz) on the lockstep runner
and reports simulated seconds per wall second, median of five seeds.  With
``--against REV`` the same measurement runs on that revision too (a ``git
worktree`` in a temporary directory, imported through ``PYTHONPATH``), the
two alternating ``--rounds`` times, so machine noise hits both alike; the
table gives each round and the median ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MEASURE = r"""
import statistics, sys, time
from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.sim.lockstep import Lockstep
try:  # the command values moved from racbot.server.commands to racbot.wire.commands in issue 9
    from racbot.server.commands import SetVelocity
except ImportError:
    from racbot.wire.commands import SetVelocity
seconds = float(sys.argv[1])
speeds = []
for seed in range(5):
    run = Lockstep(default_config(), Pose(0.0, 0.0, 0.0), seed=seed)
    for k in range(int(seconds)):
        run.schedule(0.5 + k, SetVelocity(0.5 if k % 2 else -0.5, 0.0, ttl_s=None))
    t0 = time.perf_counter()
    run.run(seconds)
    speeds.append(seconds / (time.perf_counter() - t0))
print(statistics.median(speeds))
"""


def _speed(pythonpath: str | None, seconds: float) -> float:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, "-c", MEASURE, str(seconds)], capture_output=True, text=True,
                         check=True, env=env)
    return float(out.stdout)


def _shim(checkout: Path, into: Path) -> str:
    """A directory whose ``racbot`` namespace maps to ``checkout``'s folders (the installed layout)."""
    pkg = into / "racbot"
    pkg.mkdir()
    for folder in ("server", "client", "sim", "wire"):
        if (checkout / folder).is_dir():
            (pkg / folder).symlink_to(checkout / folder)
    return str(into)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", metavar="GIT-REV", help="also measure this revision, alternating")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = None
        if args.against:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), args.against],
                           check=True)
            shim = Path(tmp) / "shim"
            shim.mkdir()
            other = _shim(tree, shim)
        try:
            rows = []
            for r in range(args.rounds):
                here = _speed(None, args.seconds)
                there = _speed(other, args.seconds) if other else None
                rows.append((here, there))
                print(f"round {r + 1}: this {here:.1f}x" + (f", {args.against} {there:.1f}x" if there else ""),
                      file=sys.stderr, flush=True)
        finally:
            if args.against:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    print(f"{'round':>5} {'this x real time':>17}" + (f" {args.against + ' x real time':>24} {'ratio':>6}"
                                                        if args.against else ""))
    for i, (here, there) in enumerate(rows, 1):
        print(f"{i:>5} {here:>17.1f}" + (f" {there:>24.1f} {here / there:>6.2f}" if there else ""))
    med = statistics.median(h for h, _ in rows)
    line = f"median {med:.1f}x real time"
    if args.against:
        line += f"; ratio this/{args.against} median {statistics.median(h / t for h, t in rows):.2f}"
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
