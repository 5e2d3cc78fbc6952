"""Start and end real ``racbot`` processes on 127.0.0.1 for the system tests, and watch them.

``Watch`` is a raw Zenoh + msgpack observer written from protocol.md alone
(no import of the codec).  Every wait is on an event (a line printed once a process is ready, a
received message), bounded by a timeout; every process started is ended.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from typing import Mapping, Sequence

import msgpack
import zenoh

from racbot.wire.net import free_port

TIMEOUT_S = 30.0  # generous: the suite must pass on a loaded 2-core machine



class Process:
    """A ``racbot`` subcommand whose stderr is read on a thread, line by line.

    ``prefix``: an argv the command runs under, which must exec it in place (``ip netns exec NS``).
    """

    def __init__(self, args: Sequence[str], ready: str | None = None, prefix: Sequence[str] = ()) -> None:
        self.args = list(args)
        self.proc = subprocess.Popen([*prefix, sys.executable, "-m", "racbot.client.cli", *args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._said = threading.Condition()
        self._ready_text = ready
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._said:
                self.lines.append(line.rstrip())
                self._said.notify_all()
            if self._ready_text is not None and self._ready_text in line:
                self.ready.set()

    def wait_line(self, text: str, since: int = 0, timeout: float = TIMEOUT_S) -> str:
        """The first line from index ``since`` on that contains ``text``; TimeoutError naming it."""
        found: list[str] = []
        with self._said:
            if not self._said.wait_for(lambda: found.extend(l for l in self.lines[since:] if text in l) or found,
                                       timeout):
                raise TimeoutError(f"{self.args[0]} never said {text!r} in {timeout} s: {self.lines[-5:]}")
        return found[0]

    def wait_ready(self, timeout: float = 2 * TIMEOUT_S) -> None:  # a process start on a loaded machine
        if not self.ready.wait(timeout):
            raise TimeoutError(f"{self.args[0]} not ready after {timeout} s: {self.lines[-5:]}")

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        self._reader.join(timeout)
        return self.proc.returncode


class Network:
    """``racbot field`` listening on a free loopback port, and one ``racbot robot`` per robot.

    ``per_team``: one ``racbot robot --team T --id 0,1,...`` process a team instead (``robots`` then maps
    each robot to its team's process).  ``extra_robot_args``: more arguments for one robot's process
    (e.g. its credentials' ``--zenoh-config``).  ``scheme``: ``tls`` for a secured field.
    """

    def __init__(self, robots: Sequence[tuple[str, int]], extra_field_args: Sequence[str] = (),
                 per_team: bool = False, extra_robot_args: Mapping[tuple[str, int], Sequence[str]] = {},
                 scheme: str = "tcp") -> None:
        self.port = free_port()
        self.endpoint = f"{scheme}/127.0.0.1:{self.port}"
        spec = ",".join(f"{team}:{rid}" for team, rid in robots)
        self.processes: list[Process] = []
        try:
            self.field = self._start(["field", "--robots", spec, "--listen", self.endpoint, *extra_field_args],
                                     "listening on")
            self.field.wait_ready()
            if per_team:
                teams = {team: [rid for t, rid in robots if t == team] for team, _ in robots}
                procs = {team: self._start(["robot", "--team", team, "--id", ",".join(map(str, ids)),
                                            "--connect", self.endpoint], "drive field") for team, ids in teams.items()}
                self.robots = {(team, rid): procs[team] for team, rid in robots}
            else:
                self.robots = {(team, rid): self._start(["robot", "--team", team, "--id", str(rid),
                                                         "--connect", self.endpoint,
                                                         *extra_robot_args.get((team, rid), ())], "drive field")
                               for team, rid in robots}
            for proc in set(self.robots.values()):
                proc.wait_ready()
        except BaseException:
            self.close()
            raise

    def _start(self, args: list[str], ready: str) -> Process:
        proc = Process(args, ready)
        self.processes.append(proc)
        return proc

    def close(self) -> None:
        for proc in reversed(self.processes):
            proc.stop()


class Watch:
    """Raw Zenoh subscriber to truth, events and states, with waits on conditions."""

    def __init__(self, endpoint: str, zenoh_config: str | None = None) -> None:
        """``zenoh_config``: a Zenoh config file to join with (credentials, ``racbot secure init``)."""
        conf = zenoh.Config.from_file(zenoh_config) if zenoh_config else zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/shared_memory/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
        self.session = zenoh.open(conf)
        self.cond = threading.Condition()
        self.truth: dict[str, dict] = {}
        self.truth_log: dict[str, list[tuple[float, dict]]] = {}  # (time.monotonic() received, truth)
        self.states: dict[str, dict] = {}
        self.state_log: list[dict] = []  # every state received, in order
        self.events: list[tuple[str, dict]] = []
        self.alive: dict[str, bool] = {}
        s = self.session
        self._subs = [
            s.declare_subscriber("racbot/sim/*/*/truth", self._on("truth")),
            s.declare_subscriber("racbot/robot/*/*/state", self._on("states")),
            s.declare_subscriber("racbot/robot/*/*/event", self._on_event),
            s.liveliness().declare_subscriber("racbot/robot/*/*/alive", self._on_alive, history=True),
        ]
        self._pubs: dict[str, zenoh.Publisher] = {}

    def _on(self, table: str):
        def cb(sample: zenoh.Sample) -> None:
            robot = "/".join(str(sample.key_expr).split("/")[2:4])
            msg = msgpack.unpackb(sample.payload.to_bytes())
            with self.cond:
                getattr(self, table)[robot] = msg
                if table == "truth":
                    self.truth_log.setdefault(robot, []).append((time.monotonic(), msg))
                else:
                    self.state_log.append(msg)
                self.cond.notify_all()
        return cb

    def truth_since(self, robot: str, t0: float) -> list[dict]:
        """The truth samples of ``robot`` received since ``time.monotonic()`` was ``t0``."""
        with self.cond:
            return [m for t, m in self.truth_log.get(robot, []) if t >= t0]

    def _on_event(self, sample: zenoh.Sample) -> None:
        robot = "/".join(str(sample.key_expr).split("/")[2:4])
        with self.cond:
            self.events.append((robot, msgpack.unpackb(sample.payload.to_bytes())))
            self.cond.notify_all()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        robot = "/".join(str(sample.key_expr).split("/")[2:4])
        with self.cond:
            self.alive[robot] = sample.kind == zenoh.SampleKind.PUT
            self.cond.notify_all()

    def wait(self, predicate, timeout: float = TIMEOUT_S, what: str = "condition"):
        with self.cond:
            if not self.cond.wait_for(predicate, timeout):
                raise AssertionError(f"timed out waiting for {what}; {self.describe()}")

    def describe(self) -> str:
        """What each robot last said about itself, for a failure's message."""
        parts = []
        for robot, s in sorted(self.states.items()):
            loop = s.get("loop", {})
            truth = self.truth.get(robot, {})
            parts.append(f"{robot}: mode {s.get('mode')} pose {[round(v, 3) for v in s.get('pose', ())]} "
                         f"target {s.get('target')} vel_desired {[round(v, 3) for v in s.get('vel_desired', ())]} "
                         f"torque {[round(v, 3) for v in s.get('torque', ())]} truth "
                         f"{[round(v, 3) for v in truth.get('pose', ())]} v {truth.get('vel')} "
                         f"ticks {loop.get('ticks')} overruns {loop.get('overruns')} "
                         f"late p99 {loop.get('lateness_p99')} loop_delay {loop.get('loop_delay')} "
                         f"vision_age {s.get('vision_age')} gating {s.get('gating')}")
        return " | ".join(parts) or "no robot state received"

    def event(self, robot: str, kind: str, seq=None, since: int = 0, timeout: float = TIMEOUT_S) -> dict:
        found: list[dict] = []
        scanned = [since]  # each check looks only at events that arrived since the last one:
        # under a flood (10,000 answers a second) rescanning them all is quadratic and starves the callbacks

        def match() -> bool:
            events, start = self.events, scanned[0]
            scanned[0] = len(events)
            found.extend(e for r, e in events[start:] if r == robot and e["kind"] == kind
                         and (seq is None or e["seq"] == seq))
            return bool(found)
        self.wait(match, timeout, f"{kind} event from {robot} (seq {seq})")
        return found[0]

    def put(self, key: str, payload: bytes) -> None:
        if key not in self._pubs:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
            end = time.monotonic() + TIMEOUT_S
            while not pub.matching_status.matching and time.monotonic() < end:
                time.sleep(0.005)  # matching status is only polled here; bounded
            self._pubs[key] = pub
        self._pubs[key].put(payload)

    def speed(self, robot: str) -> float:
        return abs(self.truth[robot]["vel"][0])

    def at_rest_at(self, robot: str, x: float, y: float, tol_m: float = 0.01) -> bool:
        """Ground truth puts ``robot`` within ``tol_m`` of (x, y) and still (under 1 cm/s)."""
        truth = self.truth.get(robot)
        return (truth is not None and math.hypot(truth["pose"][0] - x, truth["pose"][1] - y) < tol_m
                and abs(truth["vel"][0]) < 0.01)

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        for s in self._subs:
            s.undeclare()
        self.session.close()
