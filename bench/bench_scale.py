"""Robots per process: one ``racbot robot`` a robot against one a team, on the same field and workload.

For each fleet size (half blue, half yellow, ``racbot field`` with the ideal
physics) the bench starts the field and the robots, once with one process a
robot and once with one process a team (``--id 0,1,...``), waits until every
robot is localized, then for ``--seconds`` sends every robot a setPosition
every 2 s (to and fro in its own lane) and measures, in that window:

- the robot processes' CPU (user + system, from ``/proc/PID/stat``), in cores,
  and the field's;
- each robot's scheduled ticks done against those due (``ticks - early_ticks``
  from the state's ``loop`` map over the window, against rate × window), its
  overrun fraction and its lateness p99 (the robot's own window);
- the floor, in the same window: a bare ``time.sleep`` loop at 500 Hz in a
  subprocess (fraction of its ticks more than one period late, and its p99).

``--nice -10,0`` runs each fleet at each niceness (``racbot robot/field
--nice``; the bench and the floor keep theirs), and ``--busy N`` adds N busy
loops (``while True: pass`` subprocesses, ordinary priority, in the fleet's
own session and so its scheduling group) through the window: what a browser
or a build beside the robots does to them.

Prints one table; ``--json`` also writes the figures as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from typing import Sequence

import msgpack

from _probe import PREFIX, Fleet, Probe, log, percentile

RATE_HZ = 500.0
_CLK = os.sysconf("SC_CLK_TCK")
_BUSY = "while True: pass"
_FLOOR = """
import sys, time
from racbot.server.loop import bare_sleep_lateness
late = bare_sleep_lateness(float(sys.argv[1]), float(sys.argv[2]))
print(" ".join(f"{x:.6f}" for x in late))
"""


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK


def fleet_of(n: int) -> list[tuple[str, int]]:
    blue = (n + 1) // 2
    return [("blue", i) for i in range(blue)] + [("yellow", i) for i in range(n - blue)]


def lane(name: str, index: int, n: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """Two points in the robot's own lane across the field (y spread over the robots)."""
    y = -2.5 + 5.0 * (index + 0.5) / n
    return (-1.5, y), (1.5, y)


def workload(probe: Probe, names: Sequence[str], stop: threading.Event) -> int:
    sent, seq, leg = 0, 1, 0
    pubs = {name: probe.publisher(f"{PREFIX}/robot/{name}/cmd/setPosition") for name in names}
    while not stop.is_set():
        for i, name in enumerate(names):
            x, y = lane(name, i, len(names))[leg % 2]
            pubs[name].put(msgpack.packb({"x": x, "y": y, "h": 0.0, "seq": seq}))
            seq += 1
            sent += 1
        leg += 1
        stop.wait(2.0)
    return sent


# --layouts: (one process a team, the robot processes' own arguments, the table's name)
LAYOUTS = {"robot": (False, (), "a process a robot"),
           "team": (True, (), "a process a team"),
           "team-own-keys": (True, ("--drive-keys", "robot"), "a team, own keys")}


def measure(n: int, layout_name: str, seconds: float, nice: int | None = None, busy: int = 0) -> dict:
    robots = fleet_of(n)
    names = [f"{t}/{i}" for t, i in robots]
    per_team, robot_args, layout = LAYOUTS[layout_name]
    log("scale", f"{n} robots, {layout}, niceness {'default' if nice is None else nice}, {busy} busy loops: starting")
    fleet = Fleet(robots, per_team=per_team, extra_args=[] if nice is None else ["--nice", str(nice)],
                  robot_args=robot_args)
    probe = None
    hogs: list[subprocess.Popen] = []
    try:
        probe = Probe(fleet.endpoint, names)
        probe.wait_ready(120.0)
        hogs = [subprocess.Popen([sys.executable, "-c", _BUSY]) for _ in range(busy)]
        procs = sorted(set(fleet.robots.values()), key=id)
        stop = threading.Event()
        load = threading.Thread(target=workload, args=(probe, names, stop), daemon=True)
        load.start()
        stop.wait(3.0)  # the first moves under way
        loops0 = {name: dict(probe.tracks[name].state.get("loop") or {}) for name in names}
        cpu0 = {p.proc.pid: cpu_s(p.proc.pid) for p in [*procs, fleet.field]}
        t0 = time.monotonic()
        floor = subprocess.run([sys.executable, "-c", _FLOOR, str(RATE_HZ), str(seconds)],
                               capture_output=True, text=True, check=True)
        window = time.monotonic() - t0
        cpu1 = {p.proc.pid: cpu_s(p.proc.pid) for p in [*procs, fleet.field]}
        fresh = time.monotonic()
        for name in names:  # a state sent after the window closed
            probe.fresh_state(name, fresh, 5.0)
        loops1 = {name: dict(probe.tracks[name].state.get("loop") or {}) for name in names}
        stop.set()
        load.join(5.0)
        died = [p.args for p in [*procs, fleet.field] if p.proc.poll() is not None]
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        if probe is not None:
            probe.close()
        fleet.close()
    done, overrun, p99 = [], [], []
    for name in names:
        a, b = loops0[name], loops1[name]
        scheduled = (b["ticks"] - b["early_ticks"]) - (a["ticks"] - a["early_ticks"])
        done.append(scheduled / (RATE_HZ * window))
        ticks = b["ticks"] - a["ticks"]
        overrun.append((b["overruns"] - a["overruns"]) / max(1, ticks))
        p99.append(b["lateness_p99"])
    late = [float(x) for x in floor.stdout.split()]
    period = 1.0 / RATE_HZ
    robot_cpu = sum(cpu1[p.proc.pid] - cpu0[p.proc.pid] for p in procs) / window
    return {
        "robots": n, "layout": layout, "processes": len(procs), "window_s": window,
        "nice": "default" if nice is None else nice, "busy": busy,
        "robot_cores": robot_cpu, "field_cores": (cpu1[fleet.field.proc.pid] - cpu0[fleet.field.proc.pid]) / window,
        "ticks_done_worst": min(done), "ticks_done_median": percentile(done, 50),
        "overrun_median": percentile(overrun, 50), "overrun_worst": max(overrun),
        "lateness_p99_median_s": percentile(p99, 50),
        "floor_late_fraction": sum(x > period for x in late) / max(1, len(late)),
        "floor_p99_s": percentile(late, 99), "died": died,
    }


def print_table(rows: Sequence[dict], out=sys.stdout) -> None:
    print(f"{'robots':>6}  {'layout':<18} {'procs':>5}  {'nice':>7}  {'busy':>4}  {'robot cores':>11}  {'field cores':>11}  "
          f"{'ticks done worst/median':>23}  {'overruns median/worst':>21}  {'late p99 median':>15}  "
          f"{'floor late>1T / p99':>19}", file=out)
    for r in rows:
        print(f"{r['robots']:>6}  {r['layout']:<18} {r['processes']:>5}  {r['nice']:>7}  {r['busy']:>4}  {r['robot_cores']:>11.2f}  "
              f"{r['field_cores']:>11.2f}  {100 * r['ticks_done_worst']:>10.0f} % / {100 * r['ticks_done_median']:>4.0f} %  "
              f"{100 * r['overrun_median']:>8.1f} % / {100 * r['overrun_worst']:>5.1f} %  "
              f"{1000 * r['lateness_p99_median_s']:>12.2f} ms  "
              f"{100 * r['floor_late_fraction']:>6.2f} % / {1000 * r['floor_p99_s']:.2f} ms", file=out)
        if r["died"]:
            print(f"        died: {r['died']}", file=out)
    by = {(r["robots"], r["layout"], r["nice"], r["busy"]): r for r in rows}
    for n, layout, nice, busy in by:
        if layout == "a process a team" and (a := by.get((n, "a process a robot", nice, busy))):
            b = by[n, layout, nice, busy]
            print(f"{n} robots, niceness {nice}, {busy} busy: a process a team uses "
                  f"{b['robot_cores'] / a['robot_cores']:.2f}x the robot CPU of a process a robot", file=out)
        if layout == "a process a team" and (a := by.get((n, "a team, own keys", nice, busy))):
            b = by[n, layout, nice, busy]
            print(f"{n} robots, niceness {nice}, {busy} busy: one bus a team uses {b['robot_cores'] / a['robot_cores']:.2f}x "
                  f"the robot CPU and {b['field_cores'] / a['field_cores']:.2f}x the field CPU of own keys", file=out)
        if nice == 0 and (a := next((r for k, r in by.items() if k[:2] == (n, layout) and k[3] == busy
                                     and k[2] not in (0, "default")), None)):
            b = by[n, layout, nice, busy]
            print(f"{n} robots, {layout}, {busy} busy: at niceness {a['nice']} the lateness p99 is "
                  f"{a['lateness_p99_median_s'] / b['lateness_p99_median_s']:.2f}x and the scheduled ticks done "
                  f"{a['ticks_done_median'] / b['ticks_done_median']:.2f}x those at niceness 0", file=out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="6,12", help="fleet sizes, comma-separated (default 6,12)")
    p.add_argument("--seconds", type=float, default=20.0, help="measured window per run (default 20)")
    p.add_argument("--layouts", default="robot,team", help="robot (a process a robot), team (a process a team, "
                   "its robots on one bus: one Torques a tick), team-own-keys (a process a team, each robot on its "
                   "own torque and encoder keys), comma-separated (default robot,team)")
    p.add_argument("--nice", default=None, help="niceness of the field and robots, comma-separated, "
                                                "e.g. -10,0 (default: theirs)")
    p.add_argument("--busy", type=int, default=0, help="busy loops beside the fleet through the window (default 0)")
    p.add_argument("--json", metavar="FILE", help="also write the figures here")
    args = p.parse_args(argv)
    nices = [None] if args.nice is None else [int(x) for x in args.nice.split(",")]
    layouts = [x.strip() for x in args.layouts.split(",")]
    unknown = [x for x in layouts if x not in LAYOUTS]
    if unknown:
        p.error(f"unknown layout {unknown[0]!r}: choose from {', '.join(LAYOUTS)}")
    rows = []
    for n in (int(x) for x in args.robots.split(",")):
        for layout in layouts:
            for nice in nices:
                rows.append(measure(n, layout, args.seconds, nice, args.busy))
                print_table(rows[-1:], out=sys.stderr)
    print_table(rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
