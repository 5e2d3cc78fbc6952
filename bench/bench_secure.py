"""The cost of a secured field: blue's command latency and the router's CPU, plain beside secured.

    .venv/bin/python bench/bench_secure.py [--trials 200] [--idle 10]

Three fields run at once, each ``racbot field`` (the router, ideal physics) with
blue/0 and its ``racbot robot`` process, on free loopback ports (one robot a field,
so that the three together leave the machine room: with two robots each, 2 cores
were saturated and every figure was 20x the quiet one):

- ``plain``: TCP, no credentials (the default);
- ``secured``: ``racbot secure init`` credentials: mutual TLS, user/password and the
  access_control rules, every process with its role's file;
- ``secured + --log-denials``: the same, the field also reporting refusals (Zenoh logs
  every routed message's access decision to it).

Blue's strategy is a ``racbot.client.Field`` in this process, one a field (with
``blue.json5`` where secured).  Per trial round, for each field in turn (interleaved,
so the machine's noise falls on all three alike): ``halt()`` (a command: put to the
robot's ``accepted`` event, as the library reports it) and ``get_config()`` (a
query and its reply).  Then each field process's CPU over ``--idle`` seconds of
routing its robot's streams (vision 60 Hz, encoders and torques 500 Hz, states
50 Hz).  One table, medians and p99 with the ratio to plain; progress on stderr.
About a minute.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _probe import Process, log
from racbot.client import Field
from racbot.client.secure import init
from racbot.wire.net import NetConfig, free_port

ROBOTS = [("blue", 0)]  # one robot a field: three fields at once must not saturate 2 cores
TICKS_S = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_S


class Setup:
    """One field, its two robots and blue's client: plain, or secured (with or without --log-denials)."""

    def __init__(self, name: str, secrets: Path | None, log_denials: bool = False) -> None:
        self.name = name
        scheme = "tcp" if secrets is None else "tls"
        self.endpoint = f"{scheme}/127.0.0.1:{free_port()}"
        files = None if secrets is None else init(secrets, ROBOTS, routers=[self.endpoint])
        role = (lambda r: []) if files is None else (lambda r: ["--zenoh-config", str(files[r])])
        self.processes: list[Process] = []
        spec = ",".join(f"{t}:{i}" for t, i in ROBOTS)
        self.field = self._start(["field", "--robots", spec, "--listen", self.endpoint, *role("router"),
                                  *(["--log-denials"] if log_denials else [])], "listening on")
        for team, rid in ROBOTS:
            self._start(["robot", "--team", team, "--id", str(rid), "--connect", self.endpoint,
                         *role(f"robot-{team}-{rid}")], "drive field")
        self.client = Field(NetConfig(connect=(self.endpoint,),
                                      zenoh_config=None if files is None else str(files["blue"])))
        self.robot = self.client.robot("blue", 0)
        self.robot.wait_state(timeout=120.0)
        self.halt_ms: list[float] = []
        self.config_ms: list[float] = []

    def _start(self, args: list[str], ready: str) -> Process:
        proc = Process(args, ready)
        self.processes.append(proc)
        proc.wait_ready(120.0)  # a loaded machine starts processes slowly
        return proc

    def trial(self) -> None:
        t0 = time.perf_counter()
        outcome = self.robot.halt()
        t1 = time.perf_counter()
        if not outcome.accepted:
            raise RuntimeError(f"{self.name}: halt not accepted: {outcome.reason}")
        self.robot.get_config()
        t2 = time.perf_counter()
        self.halt_ms.append((t1 - t0) * 1e3)
        self.config_ms.append((t2 - t1) * 1e3)

    def close(self) -> None:
        self.client.close()
        for proc in reversed(self.processes):
            proc.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--idle", type=float, default=10.0, help="seconds of routing over which CPU is measured")
    args = ap.parse_args()
    setups: list[Setup] = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            log("secure", "starting three fields (plain, secured, secured + --log-denials)")
            setups = [Setup("plain", None), Setup("secured", Path(tmp) / "a"),
                      Setup("secured + --log-denials", Path(tmp) / "b", log_denials=True)]
            for n in range(args.trials + 5):
                for s in setups:
                    s.trial()
                if n < 5:  # warm-up rounds: connections, first queries
                    for s in setups:
                        s.halt_ms.clear(), s.config_ms.clear()
                if n % 50 == 0:
                    log("secure", f"round {n}/{args.trials + 5}")
            log("secure", f"field CPU over {args.idle:.0f} s of routing")
            before = [cpu_s(s.field.proc.pid) for s in setups]
            t0 = time.monotonic()
            time.sleep(args.idle)  # the measurement window itself
            elapsed = time.monotonic() - t0
            cores = [(cpu_s(s.field.proc.pid) - b) / elapsed for s, b in zip(setups, before)]
        finally:
            for s in setups:
                s.close()
    base = setups[0]
    print(f"{'setup':26s} {'halt p50 ms':>11s} {'p99':>7s} {'x plain':>7s}  {'config p50 ms':>13s} {'p99':>7s} "
          f"{'x plain':>7s}  {'field CPU':>9s}")
    for s, core in zip(setups, cores):
        h50, h99 = np.percentile(s.halt_ms, [50, 99])
        c50, c99 = np.percentile(s.config_ms, [50, 99])
        print(f"{s.name:26s} {h50:11.3f} {h99:7.3f} {h50 / statistics.median(base.halt_ms):7.2f}  {c50:13.3f} "
              f"{c99:7.3f} {c50 / statistics.median(base.config_ms):7.2f}  {core:7.3f} c")
    print(f"n = {len(base.halt_ms)} trials each, interleaved; field CPU in cores over {args.idle:.0f} s "
          f"routing 1 robot's streams")
    return 0


if __name__ == "__main__":
    sys.exit(main())
