"""What the fuzz campaign and the flood bench share: a loopback fleet and a raw Zenoh observer.

Written from protocol.md alone, like ``tests/test_system.py``'s ``Watch``: raw
``zenoh`` + ``msgpack``, keys spelled out, no import of the codec
(``racbot.wire.codec``, the module under test, is not trusted to judge itself).

- :class:`Fleet` starts ``racbot field`` on a free ``tcp/127.0.0.1`` port and one
  ``racbot robot`` per robot, each waited for by the line it prints once ready;
  ``close()`` ends every one (SIGTERM, then SIGKILL).  A local copy of
  ``tests/harness.py``'s ``Network`` start logic, so ``bench/`` needs no
  ``sys.path`` edit.
- :class:`Probe` is one Zenoh client session (multicast scouting and shared
  memory off, one explicit endpoint) that records truth, states and events with
  their receipt times (``time.monotonic()``), follows the liveliness tokens, and
  sends commands with the protocol's command QoS.

Every wait is on a condition with a deadline; nothing here sleeps to let time pass.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import msgpack
import zenoh

from racbot.wire.net import free_port

PREFIX = "racbot"
READY_S = 30.0          # a process is up within this long, even on a loaded 2-core machine
EVENT_LIMIT_BYTES = 1024  # protocol.md: events are at most this large



def loopback_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    return conf


def log(tag: str, msg: str) -> None:
    print(f"[{tag}] {msg}", file=sys.stderr, flush=True)


# --- the fleet ----------------------------------------------------------------------

class Process:
    """A ``racbot`` subcommand whose stderr is read line by line on a thread."""

    def __init__(self, args: Sequence[str], ready: str) -> None:
        self.args = list(args)
        self.proc = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", *args],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: deque[str] = deque(maxlen=200)
        self.timed: deque[tuple[float, str]] = deque(maxlen=5000)  # (time.monotonic(), line)
        self._ready_text = ready
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            self.timed.append((time.monotonic(), line.rstrip()))
            if self._ready_text in line:
                self.ready.set()

    def wait_ready(self, timeout: float = READY_S) -> None:
        if not self.ready.wait(timeout):
            raise TimeoutError(f"racbot {self.args[0]} not ready after {timeout} s: {list(self.lines)[-5:]}")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def said(self, text: str, t0: float, t1: float) -> int:
        """Lines printed between monotonic times t0 and t1 that contain ``text``."""
        return sum(t0 <= t <= t1 and text in line for t, line in list(self.timed))

    def last_words(self) -> str:
        """The last line of stderr that says something (a traceback's exception line)."""
        for line in reversed(self.lines):
            if line.strip() and not line.startswith(" "):
                return line.strip()[:200]
        return ""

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


class Fleet:
    """``racbot field`` listening on a free loopback port, and one ``racbot robot`` a robot.

    ``per_team``: one ``racbot robot --team T --id 0,1,...`` process a team instead; ``robots`` then maps each
    robot to its team's process.
    """

    def __init__(self, robots: Sequence[tuple[str, int]], per_team: bool = False,
                 extra_args: Sequence[str] = (), robot_args: Sequence[str] = ()) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        extra = list(extra_args)  # given to the field and every robot process (e.g. --nice 0)
        robot_extra = [*extra, *robot_args]  # ... and to the robot processes only
        self.processes: list[Process] = []
        self.robots: dict[str, Process] = {}
        spec = ",".join(f"{team}:{rid}" for team, rid in robots)
        try:
            self.field = self._start(["field", "--robots", spec, "--listen", self.endpoint, *extra], "listening on")
            self.field.wait_ready()
            if per_team:
                teams = {team: [rid for t, rid in robots if t == team] for team, _ in robots}
                procs = {team: self._start(["robot", "--team", team, "--id", ",".join(map(str, ids)),
                                            "--connect", self.endpoint, *robot_extra], "drive field")
                         for team, ids in teams.items()}
                for team, rid in robots:
                    self.robots[f"{team}/{rid}"] = procs[team]
            else:
                for team, rid in robots:
                    self.robots[f"{team}/{rid}"] = self._start(
                        ["robot", "--team", team, "--id", str(rid), "--connect", self.endpoint, *robot_extra],
                        "drive field")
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


# --- the observer --------------------------------------------------------------------

class EventRecord(NamedTuple):
    t: float          # time.monotonic() of receipt
    robot: str        # "blue/0"
    kind: str
    seq: object       # as sent by the robot (an integer, or None)
    command: object
    size: int         # payload bytes


@dataclass
class Track:
    """What one robot's streams said, as received here."""

    state: dict | None = None
    state_t: float = -math.inf
    truth: dict | None = None
    truth_t: float = -math.inf
    alive: bool | None = None
    token_lost_t: float | None = None  # time.monotonic() the liveliness token went away
    events_over_limit: int = 0
    max_event_bytes: int = 0
    bad_payloads: int = 0   # robot-published payloads this observer could not decode

    def __post_init__(self) -> None:
        self.state_times: deque[float] = deque(maxlen=20000)
        self.loops: deque[tuple[float, dict]] = deque(maxlen=20000)
        self.speeds: deque[tuple[float, float]] = deque(maxlen=20000)  # (receipt, |v| in truth)
        self.kinds: Counter[str] = Counter()


def _robot_of(key: str) -> str:
    parts = key.split("/")
    return f"{parts[2]}/{parts[3]}"


def speed_of(truth: dict | None) -> float:
    if not truth:
        return math.nan
    return abs(float(truth["vel"][0]))


class Probe:
    """A raw Zenoh observer and sender on one loopback client session."""

    def __init__(self, endpoint: str, robots: Sequence[str],
                 keep: Callable[[EventRecord], bool] | None = None) -> None:
        """``keep``: which events to record in ``events`` (default all; every one is counted in ``kinds``)."""
        self.session = zenoh.open(loopback_config(endpoint))
        self.cond = threading.Condition()
        self.tracks = {name: Track() for name in robots}
        self.events: list[EventRecord] = []
        self.keep = keep
        self.n_events = 0
        s = self.session
        self._subs = [
            s.declare_subscriber(f"{PREFIX}/sim/*/*/truth", self._on_truth),
            s.declare_subscriber(f"{PREFIX}/robot/*/*/state", self._on_state),
            s.declare_subscriber(f"{PREFIX}/robot/*/*/event", self._on_event),
            s.liveliness().declare_subscriber(f"{PREFIX}/robot/*/*/alive", self._on_alive, history=True),
        ]
        self._pubs: dict[str, zenoh.Publisher] = {}

    def _track(self, key: str) -> Track | None:
        return self.tracks.get(_robot_of(key))

    def _on_truth(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        tr = self._track(str(sample.key_expr))
        if tr is None:
            return
        try:
            truth = msgpack.unpackb(sample.payload.to_bytes())
            speed = speed_of(truth)
        except Exception:
            return
        with self.cond:
            tr.truth, tr.truth_t = truth, now
            tr.speeds.append((now, speed))
            self.cond.notify_all()

    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        tr = self._track(str(sample.key_expr))
        if tr is None:
            return
        try:
            state = msgpack.unpackb(sample.payload.to_bytes())
            loop = state.get("loop") or {}
        except Exception:
            with self.cond:
                tr.bad_payloads += 1
            return
        with self.cond:
            tr.state, tr.state_t = state, now
            tr.state_times.append(now)
            tr.loops.append((now, loop))
            self.cond.notify_all()

    def _on_event(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        key = str(sample.key_expr)
        tr = self._track(key)
        if tr is None:
            return
        raw = sample.payload.to_bytes()
        try:
            ev = msgpack.unpackb(raw)
            rec = EventRecord(now, _robot_of(key), str(ev.get("kind")), ev.get("seq"), ev.get("command"), len(raw))
        except Exception:
            with self.cond:
                tr.bad_payloads += 1
            return
        with self.cond:
            tr.kinds[rec.kind] += 1
            tr.max_event_bytes = max(tr.max_event_bytes, rec.size)
            if rec.size > EVENT_LIMIT_BYTES:
                tr.events_over_limit += 1
            if self.keep is None or self.keep(rec):
                self.events.append(rec)
            self.n_events += 1
            self.cond.notify_all()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        tr = self._track(str(sample.key_expr))
        if tr is None:
            return
        with self.cond:
            tr.alive = sample.kind == zenoh.SampleKind.PUT
            if not tr.alive and tr.token_lost_t is None:
                tr.token_lost_t = time.monotonic()
            self.cond.notify_all()

    # -- waiting ---------------------------------------------------------------------

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """True once ``predicate()`` holds (checked under the lock), False after ``timeout`` s."""
        with self.cond:
            return self.cond.wait_for(predicate, timeout)

    def wait_ready(self, timeout: float = READY_S) -> None:
        """Every robot localized, alive, and its truth seen."""
        ok = self.wait(lambda: all(t.state and t.state.get("localized") and t.truth and t.alive
                                   for t in self.tracks.values()), timeout)
        if not ok:
            missing = [n for n, t in self.tracks.items() if not (t.state and t.state.get("localized") and t.truth)]
            raise TimeoutError(f"robots not localized after {timeout} s: {missing}")

    def fresh_state(self, robot: str, after: float, timeout: float) -> dict | None:
        """The first state of ``robot`` received after monotonic time ``after``, or None."""
        tr = self.tracks[robot]
        if self.wait(lambda: tr.state_t > after, timeout):
            return tr.state
        return None

    def find_event(self, robot: str, kind: str, seq: object, since: int = 0) -> EventRecord | None:
        for rec in self.events[since:]:
            if rec.robot == robot and rec.kind == kind and rec.seq == seq:
                return rec
        return None

    def wait_event(self, robot: str, kind: str, seq: object, since: int, timeout: float) -> EventRecord | None:
        found: list[EventRecord] = []

        def match() -> bool:
            rec = self.find_event(robot, kind, seq, since)
            if rec is not None:
                found.append(rec)
            return rec is not None
        return found[0] if self.wait(match, timeout) else None

    def token_query(self, robot: str, timeout: float = 5.0, attempts: int = 3) -> tuple[bool, list[str]]:
        """Ask the network now whether ``robot``'s liveliness token is declared: (found, what each try got)."""
        tries: list[str] = []
        pause = threading.Event()
        for _ in range(attempts):
            t0 = time.monotonic()
            replies = list(self.session.liveliness().get(f"{PREFIX}/robot/{robot}/alive", timeout=timeout))
            ok = sum(reply.ok is not None for reply in replies)
            tries.append(f"{ok} ok, {len(replies) - ok} err in {time.monotonic() - t0:.3f} s")
            if ok:
                return True, tries
            pause.wait(0.5)
        return False, tries

    # -- sending -----------------------------------------------------------------------

    def publisher(self, key: str, timeout: float = READY_S) -> zenoh.Publisher:
        """A command publisher (reliable, block, express, interactive-high), once matched."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                                                 reliability=zenoh.Reliability.RELIABLE)
            end = time.monotonic() + timeout
            stop = threading.Event()
            while not pub.matching_status.matching and time.monotonic() < end:
                stop.wait(0.005)  # matching status can only be polled; bounded
            self._pubs[key] = pub
        return pub

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


# --- small statistics -------------------------------------------------------------------

def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0-100) by linear interpolation; NaN when empty."""
    if not values:
        return math.nan
    xs = sorted(values)
    pos = (len(xs) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def max_gap(times: Sequence[float]) -> float:
    return max((b - a for a, b in zip(times, times[1:])), default=math.nan)


def loop_figures(loop: dict | None) -> dict:
    """The loop statistics the benches print, as the robot sent them (absent ones are None)."""
    loop = loop or {}
    names = ("ticks", "overruns", "lateness_p99", "tick_p99", "commands_received", "dropped_commands",
             "bad_frames", "vision_dropped", "config_queries")
    return {name: loop.get(name) for name in names}
