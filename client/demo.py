"""``racbot demo``: a simulated field, its robots and the viewer, all on this machine.

Starts ``racbot field``, ``racbot robot`` processes of up to six robots
of a team each (one loop, one session and one drive bus for them) and ``racbot view``
as child processes on 127.0.0.1, waits until each says it is ready, prints
the viewer's URL (it opens nothing) and runs until Ctrl-C or SIGTERM, which
end every process it started.  A child that dies ends the demo with its
last words.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
from typing import Sequence

from racbot.client.viewer.options import DEFAULT_PORT, claim_port, port_number
from racbot.wire.net import DEFAULT_ENDPOINT

_READY_TIMEOUT_S = 30.0
# Robots a process: a process drives its robots as one bus (one Torques a tick), so twelve robots in
# two processes keep 97 % of their ticks where one key a robot kept 67 % (BENCHMARKS.md, bench_scale.py).
ROBOTS_PER_PROCESS = 6


def process_groups(ids: list[int], per_process: int = ROBOTS_PER_PROCESS) -> list[list[int]]:
    """A team's robot ids split into the ``racbot robot`` processes that host them, as evenly as can be
    (11 at 6 a process: 6 and 5)."""
    if per_process < 1:
        raise ValueError(f"robots a process must be at least 1, got {per_process}")
    count = -(-len(ids) // per_process)
    size, extra = divmod(len(ids), count) if count else (0, 0)
    groups, start = [], 0
    for k in range(count):
        end = start + size + (1 if k < extra else 0)
        groups.append(ids[start:end])
        start = end
    return groups


class _Child:
    def __init__(self, name: str, args: Sequence[str], ready: str, on_exit: threading.Event) -> None:
        self.name = name
        # Its own session: a Ctrl-C in the terminal reaches the demo only, which then
        # ends the children in order (robots brake before the field goes away).
        self.proc = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", *args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.ready = threading.Event()
        self.lines: list[str] = []
        self._ready_text = ready
        self._on_exit = on_exit
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines = (self.lines + [line.rstrip()])[-20:]
            if line.startswith(self._ready_text):  # "racbot field: cannot ..." is not "field: ..."
                self.ready.set()
        self.proc.wait()
        self._on_exit.set()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def add_demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", default="blue:0,yellow:0", metavar="SPEC",
                   help="robots on the field, e.g. blue:0-2,yellow:0-1 (default: one per team)")
    p.add_argument("--host", default="127.0.0.1", help="viewer address (default 127.0.0.1)")
    p.add_argument("--port", type=port_number, default=None,
                   help=f"viewer port; an explicit port that is taken is an error (default {DEFAULT_PORT}, "
                        "or the next free one)")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help=f"the field's Zenoh endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--prefix", default="racbot", help="key prefix (default racbot)")


def main(args: argparse.Namespace) -> int:
    from racbot.wire.keys import parse_robots
    try:
        robots = parse_robots(args.robots)
    except ValueError as exc:
        print(f"racbot demo: {exc}", file=sys.stderr)
        return 2
    if args.port is not None:
        try:  # a taken viewer port fails the demo at once, before anything starts
            claim_port(args.host, args.port)
        except (OSError, ValueError) as exc:
            print(f"racbot demo: {exc}", file=sys.stderr)
            return 1
    net = ["--prefix", args.prefix]
    ended = threading.Event()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    children: list[_Child] = []
    try:
        field = _Child("field", ["field", "--robots", args.robots, "--listen", args.endpoint, *net], "field: ", ended)
        children.append(field)
        if not _ready(field, stop, ended):
            return 0 if stop.is_set() else _failed(children)
        teams = {team: [rid for t, rid in robots if t == team] for team, _ in robots}
        for team, ids in teams.items():  # up to ROBOTS_PER_PROCESS of a team share a process and its loop
            for chunk in process_groups(ids):
                spec = ",".join(map(str, chunk))
                children.append(_Child(f"robots {team}/{spec}", ["robot", "--team", team, "--id", spec,
                                                                  "--connect", args.endpoint, *net],
                                       f"robot {team}/{chunk[0]}: ", ended))
        port = [] if args.port is None else ["--port", str(args.port)]
        children.append(_Child("viewer", ["view", "--host", args.host, *port, "--connect", args.endpoint, *net],
                               "viewer: ", ended))
        for child in children[1:]:
            if not _ready(child, stop, ended):
                return 0 if stop.is_set() else _failed(children)
        url = next((line.split("viewer: ", 1)[1] for line in children[-1].lines if "viewer: " in line),
                   f"http://{args.host}:{args.port or DEFAULT_PORT}")
        print(f"racbot demo: {len(robots)} robots on the field; open {url}  (Ctrl-C ends everything)", flush=True)
        while not stop.is_set():
            if ended.wait(0.5) and any(c.proc.poll() is not None for c in children):
                return _failed(children)
        return 0
    finally:
        for child in reversed(children):  # viewer, robot processes, then the field
            child.stop()


def _ready(child: _Child, stop: threading.Event, ended: threading.Event) -> bool:
    waited = 0.0
    while not child.ready.wait(0.2):
        waited += 0.2
        if stop.is_set() or child.proc.poll() is not None or waited > _READY_TIMEOUT_S:
            return False
    return True


def _failed(children: list[_Child]) -> int:
    for child in children:
        if child.proc.poll() is not None or not child.ready.is_set():
            print(f"racbot demo: {child.name} failed:", file=sys.stderr)
            for line in child.lines[-5:]:
                print(f"  {line}", file=sys.stderr)
            break
    return 1
