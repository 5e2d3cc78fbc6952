"""setPositions on a CPU-starved machine: do they still arrive, and how much later than on a quiet one?

    .venv/bin/python bench/bench_starved.py [--hogs 0,18] [--timeout 25] [--json]

For each count of busy loops in ``--hogs`` (the first is the same run's floor,
normally 0): start that many ``python -c "while True: pass"`` processes at the
ordinary niceness, then ``racbot field`` with blue/0 and its ``racbot robot``,
both with ``--nice 0`` so they compete with the busy loops on equal terms (as the
robots of a test suite do beside a running demo, every one at the same
niceness).  The physics is the field's default (ideal).  blue/0 is sent six
setPositions in turn, three with a heading, each once the last has arrived or
timed out: per target the time from sending to its ``arrived`` event
(``--timeout`` without one is a miss), and the largest yaw rate in ground
truth while it drove (``w_max`` is 6 rad/s).  Per load: the robot's own loop
figures at the end (overruns / ticks, lateness p99, ``loop_delay``) and the
setPositions planned again from the estimate (``replans``).

Exit 1 when a target was missed at the floor's load (a quiet machine must
arrive every time); misses under the busy loops are what the table reports.
Progress on stderr.  About a minute a load.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time

import msgpack

from _probe import PREFIX, Fleet, Probe, log

ROBOT = "blue/0"
TARGETS = ((1.0, 0.2, None), (-1.0, -0.5, 1.5), (0.5, 1.0, None), (0.0, 0.0, 3.0), (1.5, -1.0, None),
           (-0.5, 0.5, -2.0))


def run_load(hogs: int, timeout_s: float) -> dict:
    """One load: ``hogs`` busy loops beside a field and blue/0; the six setPositions' figures."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    fleet = probe = None
    try:
        fleet = Fleet([("blue", 0)], extra_args=["--nice", "0"])
        probe = Probe(fleet.endpoint, [ROBOT])
        probe.wait_ready()
        track = probe.tracks[ROBOT]
        key = f"{PREFIX}/robot/{ROBOT}/cmd/setPosition"
        moves = []
        for i, (x, y, h) in enumerate(TARGETS):
            seq = 1000 + i
            cmd = {"x": x, "y": y, "seq": seq} | ({"h": h} if h is not None else {})
            since = len(probe.events)
            t0 = time.monotonic()
            probe.put(key, msgpack.packb(cmd))
            yaw = [0.0]

            def arrived() -> bool:
                truth = track.truth
                if truth is not None:
                    yaw[0] = max(yaw[0], abs(float(truth["vel"][1])))
                return probe.find_event(ROBOT, "arrived", seq, since) is not None
            ok = probe.wait(arrived, timeout_s)
            took = time.monotonic() - t0
            moves.append({"target": [x, y, h], "arrived": ok, "s": took if ok else None, "yaw_max": yaw[0]})
            log("starved", f"{hogs} busy loops: target {i} {'arrived in %.1f s' % took if ok else 'missed'}, "
                           f"yaw rate up to {yaw[0]:.1f} rad/s")
        loop = (track.state or {}).get("loop") or {}
        return {"hogs": hogs, "moves": moves, "ticks": loop.get("ticks"), "overruns": loop.get("overruns"),
                "lateness_p99": loop.get("lateness_p99"), "loop_delay": loop.get("loop_delay"),
                "replans": loop.get("replans")}
    finally:
        if probe is not None:
            probe.close()
        if fleet is not None:
            fleet.close()
        for proc in busy:
            proc.kill()
            proc.wait()


def row(result: dict) -> str:
    times = [m["s"] for m in result["moves"] if m["arrived"]]
    n = len(result["moves"])
    median = f"{statistics.median(times):.1f}" if times else "-"
    worst = f"{max(times):.1f}" if times else "-"
    yaw = max(m["yaw_max"] for m in result["moves"])
    ticks, over = result["ticks"] or 0, result["overruns"] or 0
    p99 = result["lateness_p99"]
    delay = result["loop_delay"]
    return (f"| {result['hogs']} | {len(times)}/{n} | {median} | {worst} | {yaw:.1f} | {result['replans']} | "
            f"{100.0 * over / ticks if ticks else math.nan:.0f} % | "
            f"{p99 * 1e3 if p99 is not None else math.nan:.1f} | {delay * 1e3 if delay is not None else math.nan:.0f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hogs", default="0,18", help="busy-loop counts, comma-separated; the first is the floor")
    ap.add_argument("--timeout", type=float, default=25.0, help="seconds a setPosition may take to arrive")
    ap.add_argument("--json", action="store_true", help="print the results as JSON after the table")
    args = ap.parse_args()
    loads = [int(n) for n in args.hogs.split(",")]
    results = [run_load(n, args.timeout) for n in loads]
    print("| busy loops | arrived | median s | worst s | yaw rate max (rad/s) | replans | overruns | "
          "lateness p99 (ms) | loop delay (ms) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for result in results:
        print(row(result))
    floor = results[0]
    floor_times = [m["s"] for m in floor["moves"] if m["arrived"]]
    for result in results[1:]:
        times = [m["s"] for m in result["moves"] if m["arrived"]]
        if times and floor_times:
            print(f"{result['hogs']} busy loops: median arrival {statistics.median(times) / statistics.median(floor_times):.2f}"
                  f" x the floor's")
    if args.json:
        print(json.dumps(results))
    return 0 if all(m["arrived"] for m in floor["moves"]) else 1


if __name__ == "__main__":
    sys.exit(main())
