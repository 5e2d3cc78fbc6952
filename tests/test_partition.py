"""A network partition between a strategy and its robot (issue 8), on two private hosts.

Two network namespaces joined by a link through a switch of their own
(``tests/netns.py``)::

    namespace "field"                                          namespace "team"
    racbot field, the router, on 10.213.0.1:7447 -- switch -- 10.213.0.2: the strategy,
      and on 127.0.0.1:7447 for                                 a racbot.client.Field,
    racbot robot --team blue --id 0                             a Zenoh client of 10.213.0.1:7447
    observer: blue/0's truth, events, mode, and whether the router routes to the strategy

The strategy drives blue/0 with ``set_velocity`` (renewed by the library),
then the link is cut silently: every frame dropped both ways, carrier, routes
and sockets untouched, no FIN or RST (``netns.Link.cut("drop")``), so neither
Zenoh end learns anything until its lease runs out.  protocol.md's promise: a
strategy cut off stops its robots within ``ttl`` plus the braking time; the
robot then stays still; once the link is back, the same strategy process
commands the robot again, nothing restarted.  Two cuts: a short one, which
the Zenoh sessions survive (TCP delivers what it held back), and one held
until the strategy's session has closed on the lease (the client reconnects).

The test talks to the two helper processes it starts (``OBSERVER`` in the
field's namespace, ``STRATEGY`` in the team's) through JSON lines on their
stdin and stdout, and waits on those messages, never on a sleep.  Times are
UNIX seconds from one clock (every process runs on this machine): the field
stamps each truth sample, the strategy its answers, the test the cut and the
restore.  The figures measured are printed: ``pytest -s`` shows them as they
come, ``-rP`` after the run.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from typing import Any, Callable

import pytest

from netns import Lab, Namespace, NetnsError
from racbot.wire import codec as wire
from racbot.server.config import default_config

ROBOT = ("blue", 0)
PORT = 7447  # each namespace has ports of its own: nothing else running can hold it
V_MPS = 0.5
ANGLE_RAD = 0.0  # blue/0 starts at (-1.5, 0) facing +x: drive towards the centre
HOME = (-1.5, 0.0)
TTL_S = wire.DEFAULT_TTL_S
BRAKING_S = V_MPS / default_config().limits.d_max_mps2  # 0.5 m/s at 4 m/s²: 0.125 s
MARGIN_S = 1.5  # a loaded 2-core machine: scheduling, Zenoh, the 50 Hz truth
STOP_LIMIT_S = TTL_S + BRAKING_S + MARGIN_S
STILL_MPS = 0.01
STILL_M = 0.01
TRUTH_HZ = 50
REST_SAMPLES = TRUTH_HZ // 2  # at rest: 0.5 s of consecutive still samples (braking ends with a small rebound)
HOLD_SAMPLES = 2 * TRUTH_HZ  # the short cut lasts 2 s past the stop
HOME_TOLERANCE_M = 0.02
START_TIMEOUT_S = 30.0
EVENT_TIMEOUT_S = 15.0
ARRIVAL_TIMEOUT_S = 30.0
# A silent session closes after Zenoh's lease (10 s by default) without a message from the other end.
LEASE_TIMEOUT_S = 40.0
# The client retries its router every 1 s, backing off to 4 s (Zenoh's defaults); each command waits 2 s.
RECONNECT_TIMEOUT_S = 60.0
PROBE_KEY = "racbot/test/partition/strategy"  # subscribed by the strategy, watched by the observer

OBSERVER = """
import json, sys, threading, time
from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, open_session

team, rid = sys.argv[2], int(sys.argv[3])
keys = wire.Keys(wire.DEFAULT_PREFIX)
lock = threading.Lock()
last_state = None

def emit(**obj):
    with lock:
        print(json.dumps(obj), flush=True)

def on_truth(sample):
    t = wire.Truth.decode(sample.payload.to_bytes())
    emit(kind="truth", t=t.t, pose=list(t.pose), vel=list(t.vel))

def on_event(sample):
    e = wire.Event.decode(sample.payload.to_bytes())
    emit(kind="event", t=e.t, event=e.kind, seq=e.seq, command=e.command, reason=e.reason)

def on_state(sample):
    global last_state
    s = wire.State.decode(sample.payload.to_bytes())
    if (s.mode, s.localized) != last_state:  # changes only: the stream itself is 50 Hz
        last_state = (s.mode, s.localized)
        emit(kind="state", t=s.t, mode=s.mode, localized=s.localized)

session = open_session(NetConfig(connect=(sys.argv[1],)))
subs = [session.declare_subscriber(keys.sim_truth(team, rid), on_truth),
        session.declare_subscriber(keys.event(team, rid), on_event),
        session.declare_subscriber(keys.state(team, rid), on_state)]
# The router's view of the strategy: whether its subscription on PROBE_KEY is still routed here.
probe = session.declare_publisher(sys.argv[4])
watcher = probe.declare_matching_listener(lambda status: emit(kind="router", matching=status.matching, t=time.time()))
sys.stdin.read()  # until the test ends this process
"""

STRATEGY = """
import json, sys, threading, time
import zenoh
from racbot.client import Field

team, rid = sys.argv[2], int(sys.argv[3])
lock = threading.Lock()

def emit(**obj):
    with lock:
        print(json.dumps(obj), flush=True)

field = Field(connect=sys.argv[1])
robot = field.robot(team, rid)

def on_transport(event):
    emit(kind="transport", up=event.kind == zenoh.SampleKind.PUT, t=time.time())

# The Field's own session (private to the library): the test watches Zenoh lose and re-open it.
listener = field._session.info.declare_transport_events_listener(on_transport, history=True)
probe = field._session.declare_subscriber(sys.argv[4], lambda sample: None)  # for the observer's matching listener
emit(kind="ready")
for line in sys.stdin:
    cmd = json.loads(line)
    t_sent = time.time()
    if cmd["do"] == "velocity":
        outcome = robot.set_velocity(cmd["v"], cmd["angle"])
    elif cmd["do"] == "position":
        outcome = robot.set_position(cmd["x"], cmd["y"], wait=True, timeout=cmd["timeout"])
    else:
        emit(kind="status", renewing=robot.renewing, t=time.time())
        continue
    emit(kind="outcome", do=cmd["do"], accepted=outcome.accepted, arrived=outcome.arrived, reason=outcome.reason,
         seq=outcome.seq, t_sent=t_sent, t=time.time())
"""


class Lines:
    """A process's output read on a thread, line by line (JSON when ``parse``), with waits on conditions."""

    def __init__(self, name: str, stream, parse: bool, ready: str | None = None) -> None:
        self.name = name
        self.items: list[Any] = []
        self.cond = threading.Condition()
        self.ready = threading.Event()
        self.explain: Callable[[], str] = lambda: ""  # added to a timed-out wait's message
        self._parse = parse
        self._ready = ready
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            line = line.rstrip("\n")
            item: Any = line
            if self._parse:
                try:
                    item = json.loads(line)
                except json.JSONDecodeError:
                    item = {"kind": "text", "text": line}
            with self.cond:
                self.items.append(item)
                self.cond.notify_all()
            if self._ready is not None and self._ready in line:
                self.ready.set()
        with self.cond:
            self.items.append({"kind": "eof"} if self._parse else "<eof>")
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[list[Any]], Any], timeout: float, what: str) -> Any:
        """Wait until ``predicate(items)`` is truthy and return its value; AssertionError naming ``what``."""
        found = None

        def check() -> bool:
            nonlocal found
            found = predicate(self.items)
            return bool(found)
        with self.cond:
            timed_out = not self.cond.wait_for(check, timeout)
        if timed_out:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}\n{self.explain()}")
        return found

    def tail(self, n: int = 8) -> list[Any]:
        with self.cond:
            return [i for i in self.items if not (isinstance(i, dict) and i.get("kind") == "truth")][-n:]

    def join(self, timeout: float = 5.0) -> None:
        self._thread.join(timeout)


def speed(sample: dict) -> float:
    return abs(sample["vel"][0])


class Scene:
    """The two hosts, the link, the four processes, and waits on what the observer and the strategy say."""

    def __init__(self, lab: Lab) -> None:
        self.lab = lab
        self.field_ns = lab.namespace("field")
        self.team_ns = lab.namespace("team")
        self.link = lab.link(self.field_ns, self.team_ns)
        # Try the cut before starting anything: where tc or the qdisc is missing the test skips.
        self.link.cut()
        self.link.restore()
        self.logs: dict[str, Lines] = {}
        self._stdin: dict[str, Any] = {}

    def start(self) -> None:
        team, rid = ROBOT
        local = f"tcp/127.0.0.1:{PORT}"
        remote = f"tcp/{self.link.address(self.field_ns)}:{PORT}"
        self._racbot("field", ["field", "--robots", f"{team}:{rid}", "--listen", remote, "--listen", local],
                     "listening on")
        self._racbot("robot", ["robot", "--team", team, "--id", str(rid), "--connect", local], "drive field")
        self.watch = self._script("observer", self.field_ns, OBSERVER, local)
        strategy = self._script("strategy", self.team_ns, STRATEGY, remote)
        self.team, self._strategy_in = strategy, self._stdin["strategy"]
        self.watch.wait_for(lambda items: any(i["kind"] == "state" and i["localized"] for i in items),
                            START_TIMEOUT_S, "blue/0 localized (its state, seen by the observer)")
        self.watch.wait_for(lambda items: any(i["kind"] == "truth" for i in items), START_TIMEOUT_S,
                            "blue/0's ground truth at the observer")
        self.team.wait_for(lambda items: any(i["kind"] == "ready" for i in items), START_TIMEOUT_S,
                           "the strategy's Field to open")

    def _racbot(self, name: str, args: list[str], ready: str) -> None:
        proc = self.field_ns.popen([sys.executable, "-m", "racbot.client.cli", *args], stdin=subprocess.DEVNULL,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        log = self.logs[name] = Lines(name, proc.stderr, parse=False, ready=ready)
        if not log.ready.wait(START_TIMEOUT_S):
            raise AssertionError(f"racbot {name} not ready after {START_TIMEOUT_S} s\n{self.diagnosis()}")

    def _script(self, name: str, host: Namespace, source: str, endpoint: str) -> Lines:
        team, rid = ROBOT
        proc = host.popen([sys.executable, "-c", source, endpoint, team, str(rid), PROBE_KEY], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._stdin[name] = proc.stdin
        self.logs[name + " stderr"] = Lines(name + " stderr", proc.stderr, parse=False)
        log = self.logs[name] = Lines(name, proc.stdout, parse=True)
        log.explain = self.diagnosis
        return log

    def diagnosis(self) -> str:
        """The last lines of every process (truth left out)."""
        return "\n".join(f"  {name}: {log.tail()}" for name, log in self.logs.items())

    def close(self) -> list[str]:
        problems = self.lab.close()  # ends every process, deletes the link and both namespaces
        for log in self.logs.values():
            log.join()
        return problems

    # --- the strategy -------------------------------------------------------------------

    def command(self, **cmd: Any) -> dict:
        """One command to the strategy process; its answer."""
        start = len(self.team.items)
        self._strategy_in.write(json.dumps(cmd) + "\n")
        self._strategy_in.flush()
        return self.team.wait_for(
            lambda items: next((i for i in items[start:] if i["kind"] in ("outcome", "status")), None),
            cmd.get("timeout", 0.0) + EVENT_TIMEOUT_S, f"the strategy's answer to {cmd}")

    def wait_transport(self, up: bool, since: int, timeout: float, what: str) -> dict:
        return self.team.wait_for(
            lambda items: next((i for i in items[since:] if i["kind"] == "transport" and i["up"] == up), None),
            timeout, what)

    # --- the observer -------------------------------------------------------------------

    def truth(self, since: int = 0) -> list[dict]:
        return [i for i in self.watch.items[since:] if i["kind"] == "truth"]

    def wait_truth(self, predicate: Callable[[dict], bool], since: int, timeout: float, what: str) -> tuple[int, dict]:
        """The first truth sample from observer index ``since`` on that satisfies ``predicate``: (index, sample)."""
        return self.watch.wait_for(lambda items: next(((n, i) for n, i in enumerate(items[since:], since)
                                                       if i["kind"] == "truth" and predicate(i)), None),
                                   timeout, what)

    def wait_rest(self, since: int, after_s: float, timeout: float) -> tuple[int, dict]:
        """The first truth sample stamped after ``after_s`` that begins REST_SAMPLES still ones: (index, sample)."""
        def rest(items: list[Any]) -> tuple[int, dict] | None:
            first, count = None, 0
            for n, i in enumerate(items[since:], since):
                if i["kind"] != "truth" or i["t"] <= after_s:
                    continue
                if speed(i) >= STILL_MPS:
                    first, count = None, 0
                    continue
                first, count = (n, i) if first is None else first, count + 1
                if count >= REST_SAMPLES:
                    return first
            return None
        return self.watch.wait_for(rest, timeout, f"blue/0 at rest (< {STILL_MPS} m/s for {REST_SAMPLES} samples)")

    def count_events(self, kind: str, command: str | None, since: int) -> int:
        return sum(1 for i in self.watch.items[since:] if i["kind"] == "event" and i["event"] == kind
                   and (command is None or i["command"] == command))


@pytest.fixture(scope="module")
def scene():
    lab = Lab()
    built = None
    try:
        try:
            built = Scene(lab)
        except NetnsError as exc:
            pytest.skip(f"cannot build the two network namespaces and the veth link this test needs "
                        f"(it needs root, or CAP_SYS_ADMIN and CAP_NET_ADMIN, and iproute2's ip and tc): {exc}")
        built.start()
        yield built
    finally:
        problems = built.close() if built is not None else lab.close()
        assert not problems, problems


def _drive(scene: Scene) -> None:
    """The strategy's set_velocity, renewed by the library: seen in ground truth and in the robot's events."""
    start = len(scene.watch.items)
    outcome = scene.command(do="velocity", v=V_MPS, angle=ANGLE_RAD)
    assert outcome["accepted"], outcome["reason"]
    scene.wait_truth(lambda s: speed(s) > 0.8 * V_MPS, start, EVENT_TIMEOUT_S, "blue/0 driving at the commanded speed")
    # Renewed for longer than one ttl: more setVelocity accepted, and still driving.
    scene.watch.wait_for(lambda _: scene.count_events("accepted", "setVelocity", start) >= 4, EVENT_TIMEOUT_S,
                         "the library's renewals accepted by the robot")
    recent = [speed(s) for s in scene.truth(start)[-10:]]  # the last 0.2 s: one late tick may dip one sample
    assert sorted(recent)[len(recent) // 2] > 0.8 * V_MPS, recent


def _cut_and_stop(scene: Scene, label: str) -> tuple[float, int]:
    """Cut the link mid-setVelocity; the robot must be at rest within ttl + braking + margin.  (t_cut, index)."""
    since = len(scene.watch.items)
    scene.link.cut()
    t_cut = time.time()
    index, rest = scene.wait_rest(since, t_cut, EVENT_TIMEOUT_S)
    stop_s = rest["t"] - t_cut
    print(f"[{label}] at rest {stop_s:.3f} s after the cut (ttl {TTL_S} s + braking {BRAKING_S:.3f} s; "
          f"asserted < {STOP_LIMIT_S:.3f} s)", flush=True)
    assert stop_s < STOP_LIMIT_S, f"blue/0 took {stop_s:.3f} s to stop after the cut (limit {STOP_LIMIT_S:.3f} s)"
    assert scene.count_events("timeout", None, since) >= 1, "the robot stopped without publishing timeout"
    return t_cut, index


def _assert_still_since(scene: Scene, index: int, what: str) -> None:
    samples = scene.truth(index)
    anchor = samples[0]["pose"][:2]
    fastest = max(speed(s) for s in samples)
    farthest = max(math.dist(anchor, s["pose"][:2]) for s in samples)
    assert fastest < STILL_MPS and farthest < STILL_M, \
        (f"blue/0 moved {what}: up to {fastest:.3f} m/s and {farthest:.3f} m over {len(samples)} samples; "
         f"moving: {[(round(s['t'] - samples[0]['t'], 2), s['vel']) for s in samples if speed(s) >= STILL_MPS]}")


def _renewing_while_cut(scene: Scene, label: str) -> None:
    """Cut off, the library stops renewing (no answer for two ttls): the link's return restarts nothing."""
    deadline = time.monotonic() + EVENT_TIMEOUT_S
    while (status := scene.command(do="status"))["renewing"] and time.monotonic() < deadline:
        time.sleep(0.1)  # the status is polled; bounded by the deadline
    print(f"[{label}] while cut off the strategy's library reports renewing={status['renewing']}", flush=True)
    assert not status["renewing"], "the library kept renewing a robot that no longer answers"


def _restore_and_command(scene: Scene, label: str) -> float:
    """Restore the link; the same strategy process's set_position must work again, in ground truth.  t_restore."""
    since = len(scene.watch.items)
    scene.link.restore()
    t_restore = time.time()
    deadline = time.monotonic() + RECONNECT_TIMEOUT_S
    attempts: list[dict] = []
    while not (attempts and attempts[-1]["accepted"]) and time.monotonic() < deadline:
        # An attempt nobody answers returns after the Field's answer timeout (2 s).
        attempts.append(scene.command(do="position", x=HOME[0], y=HOME[1], timeout=ARRIVAL_TIMEOUT_S))
    outcome = attempts[-1]
    assert outcome["accepted"], f"no set_position accepted within {RECONNECT_TIMEOUT_S} s of the restore: {attempts}"
    assert outcome["arrived"], outcome["reason"]
    _, home = scene.wait_truth(lambda s: math.dist(s["pose"][:2], HOME) < HOME_TOLERANCE_M and speed(s) < STILL_MPS,
                               since, EVENT_TIMEOUT_S, f"blue/0 still at {HOME} in ground truth")
    moved = max((speed(s) for s in scene.truth(since) if s["t"] > t_restore), default=0.0)
    accepted = scene.watch.wait_for(lambda items: next((i for i in items[since:] if i["kind"] == "event"
                                                        and i["event"] == "accepted" and i["seq"] == outcome["seq"]),
                                                       None), EVENT_TIMEOUT_S, "the robot's accepted event")
    print(f"[{label}] after the restore: set_position accepted on attempt {len(attempts)} "
          f"(earlier: {[a['reason'] for a in attempts[:-1]]}), sent {outcome['t_sent'] - t_restore:.3f} s after "
          f"the restore, accepted by the robot {accepted['t'] - t_restore:.3f} s and reported arrived to the strategy "
          f"{outcome['t'] - t_restore:.3f} s after it; blue/0 drove home at up to "
          f"{moved:.2f} m/s and was still there {home['t'] - t_restore:.3f} s after the restore; "
          f"{scene.count_events('accepted', 'setVelocity', since)} setVelocity accepted by the robot since the "
          f"restore", flush=True)
    assert moved > 0.1, "blue/0 never moved after the restore"
    return t_restore


def _history(scene: Scene, team_since: int, watch_since: int, t0: float) -> str:
    """The strategy's session opening and closing, and the router routing to it or not, in s from ``t0``."""
    session = [(round(i["t"] - t0, 3), "open" if i["up"] else "closed") for i in scene.team.items[team_since:]
               if i["kind"] == "transport"]
    router = [(round(i["t"] - t0, 3), "routes" if i["matching"] else "dropped") for i in scene.watch.items[watch_since:]
              if i["kind"] == "router"]
    garbled = sum(1 for line in scene.logs["strategy stderr"].items if "undecodable" in line)
    return (f"the strategy's session {session or 'unchanged'}; the router's subscription to the strategy "
            f"{router or 'unchanged'}; undecodable messages at the strategy so far: {garbled}")


def test_a_short_partition_stops_the_robot_and_commands_work_after_it(scene):
    # Shorter than the Zenoh lease: neither end closes its session; TCP holds what it could not send.
    _drive(scene)
    team_since, watch_since = len(scene.team.items), len(scene.watch.items)
    t_cut, rest = _cut_and_stop(scene, "short cut")
    try:
        scene.watch.wait_for(lambda _: len(scene.truth(rest)) >= HOLD_SAMPLES, EVENT_TIMEOUT_S,
                             f"{HOLD_SAMPLES} truth samples after the stop")
        _assert_still_since(scene, rest, "during a short partition")
        _renewing_while_cut(scene, "short cut")
    except BaseException:
        scene.link.restore()  # for the next test
        raise
    t_restore = _restore_and_command(scene, "short cut")
    print(f"[short cut] in s from the cut, restored at {t_restore - t_cut:.3f}: "
          f"{_history(scene, team_since, watch_since, t_cut)}", flush=True)


def test_a_partition_past_the_lease_stops_the_robot_and_the_client_reconnects(scene):
    # Held until the strategy's Zenoh session closes on its lease, and restored at once: the client
    # reconnects while the router may still hold the old session (its lease check is slower).
    _drive(scene)
    team_since, watch_since = len(scene.team.items), len(scene.watch.items)
    t_cut, rest = _cut_and_stop(scene, "long cut")
    try:
        lost = scene.wait_transport(False, team_since, LEASE_TIMEOUT_S,
                                    "the strategy's Zenoh session to close on its lease")
        print(f"[long cut] the strategy's session closed {lost['t'] - t_cut:.3f} s after the cut", flush=True)
        _assert_still_since(scene, rest, "while cut off, until the strategy's session closed")
        _renewing_while_cut(scene, "long cut")
    except BaseException:
        scene.link.restore()
        raise
    restored_at = len(scene.team.items)
    t_restore = _restore_and_command(scene, "long cut")
    up = scene.wait_transport(True, restored_at, RECONNECT_TIMEOUT_S, "the strategy's Zenoh session to re-open")
    # The router routes to the strategy (again, if it had dropped it): its matching listener's last word.
    scene.watch.wait_for(lambda items: [i["matching"] for i in items[watch_since:] if i["kind"] == "router"][-1:]
                         in ([], [True]), RECONNECT_TIMEOUT_S, "the router to route to the strategy again")
    print(f"[long cut] the strategy's session re-opened {up['t'] - t_restore:.3f} s after the restore; in s from "
          f"the cut, restored at {t_restore - t_cut:.3f}: {_history(scene, team_since, watch_since, t_cut)}",
          flush=True)
