"""End-to-end latency of one robot process over Zenoh, against floors measured in the same run.

    .venv/bin/python bench/bench_latency.py [--trials 40] [--seconds 10]

This process is the Zenoh router (127.0.0.1, a free port) and plays the field for
robot blue/0 (encoders at 500 Hz, constant: the robot stands still; vision at 60 Hz,
fixed pose, captured 40 ms before sent); the robot runs as a subprocess.  Measured:
command-to-torque at 500 Hz (setVelocity put to the receipt here of the first torque
> 0.02 N·m off the held torques, one clock; receipt of `accepted` shown for information),
the robot's own vision-to-estimate (frame t_sent to estimate, last 600 frames) and loop
lateness at 500 Hz and 1 kHz (last 2000 ticks, after --seconds in velocity mode), and
the floors: Zenoh one-way (RTT/2 to an echo subprocess, same payload and QoS) and a bare
time.sleep loop at 500 Hz and 1 kHz in a subprocess.  Prints one table and the targets
(PASS/FAIL, informative: exit 0 unless something broke); progress on stderr.  ~1 minute.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np
import zenoh

from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, command_publisher, free_port, open_session, stream_publisher

TEAM, RID = "blue", 0
POSE = (0.5, -0.3, 0.2)
STEP_NM = 0.02
PINGS, WARMUP = 200, 10
T = TypeVar("T")
Items = list[tuple[float, T]]

ECHO = """
import sys, threading
from racbot.wire.net import NetConfig, open_session, command_publisher
s = open_session(NetConfig(connect=(sys.argv[1],)))
pub = command_publisher(s, sys.argv[3])
sub = s.declare_subscriber(sys.argv[2], lambda sample: pub.put(sample.payload.to_bytes()))
token = s.liveliness().declare_token(sys.argv[4])
threading.Event().wait()
"""

BARE = """
import json, sys
import numpy as np
from racbot.server.loop import bare_sleep_lateness
late = np.array(bare_sleep_lateness(float(sys.argv[1]), float(sys.argv[2])))
print(json.dumps({"p50": np.percentile(late, 50), "p99": np.percentile(late, 99), "max": late.max(), "n": late.size}))
"""


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)



def stats_ms(samples: list[float]) -> tuple[float, float, float, int]:
    a = np.array(samples) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max()), int(a.size)


class Feed(Generic[T]):
    """Samples handed over by a Zenoh callback, each with its receipt time; waitable."""

    def __init__(self) -> None:
        self.items: Items[T] = []
        self.cond = threading.Condition()

    def add(self, item: T) -> None:
        with self.cond:
            self.items.append((time.time(), item))
            self.cond.notify_all()

    def wait(self, pred: Callable[[Items[T]], bool], timeout: float, proc: subprocess.Popen[bytes] | None) -> bool:
        """Wait until ``pred(items)``; False on timeout; raises if ``proc`` exits meanwhile."""
        end = time.monotonic() + timeout
        with self.cond:
            while not pred(self.items):
                if (left := end - time.monotonic()) <= 0:
                    return False
                if proc is not None and proc.poll() is not None:
                    raise RuntimeError(f"robot exited with code {proc.returncode}")
                self.cond.wait(min(left, 0.1))
            return True

    def subscribe(self, session: zenoh.Session, key: str, decode: Callable[[bytes], T]) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                self.add(decode(sample.payload.to_bytes()))
            except Exception as exc:  # never raise into Zenoh
                log(f"bad sample on {sample.key_expr}: {exc!r}")
        return session.declare_subscriber(key, on_sample)


@contextlib.contextmanager
def running(cmd: list[str], name: str, stdout: int | None = None) -> Iterator[subprocess.Popen[bytes]]:
    """A subprocess terminated (killed after a timeout) when the block ends, however it ends."""
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdout=stdout, stderr=err)
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=6.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            if proc.returncode not in (0, -15):
                err.seek(0)
                log(f"{name} exited with {proc.returncode}; stderr tail:\n{err.read().decode()[-2000:]}")


def play_field(session: zenoh.Session, keys: wire.Keys, stop: threading.Event) -> None:
    """Encoders at 500 Hz (the robot stands still) and vision at 60 Hz (fixed pose, 40 ms old)."""
    enc = stream_publisher(session, keys.sim_encoder(TEAM, RID), realtime=True)
    vis = stream_publisher(session, keys.vision(0), realtime=True)
    det = (wire.Detection(TEAM, RID, *POSE),)
    deadline = next_frame = time.monotonic()
    frame = 0
    while not stop.is_set():
        now = time.time()
        enc.put(wire.Encoder(now, 1000, 1000).encode())
        if time.monotonic() >= next_frame:
            vis.put(wire.VisionFrame(frame, 0, now - 0.04, time.time(), det).encode())
            frame, next_frame = frame + 1, next_frame + 1 / 60
        deadline += 1 / 500
        stop.wait(max(0.0, deadline - time.monotonic()))


def zenoh_one_way(session: zenoh.Session, keys: wire.Keys, endpoint: str, payload: bytes) -> list[float]:
    """RTT/2 of ``payload`` to an echo process, one ping at a time (seconds)."""
    ping, pong, alive = (f"{keys.prefix}/bench/{k}" for k in ("ping", "pong", "echo"))
    got, up = threading.Event(), threading.Event()
    sub = session.declare_subscriber(pong, lambda _: got.set())
    live = session.liveliness().declare_subscriber(
        alive, lambda s: up.set() if s.kind == zenoh.SampleKind.PUT else None, history=True)
    pub = command_publisher(session, ping)
    out: list[float] = []
    try:
        with running([sys.executable, "-c", ECHO, endpoint, ping, pong, alive], "echo"):
            if not up.wait(15.0):
                raise RuntimeError("echo process never declared its liveliness token")
            for i in range(WARMUP + PINGS):
                got.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                if not got.wait(2.0):
                    raise RuntimeError(f"no pong for ping {i}")
                if i >= WARMUP:
                    out.append((time.perf_counter() - t0) / 2)
    finally:
        for entity in (pub, live, sub):
            entity.undeclare()
    return out


def bare_loop(rate_hz: float, seconds: float) -> dict[str, float]:
    with running([sys.executable, "-c", BARE, str(rate_hz), str(seconds)], "bare loop",
                 stdout=subprocess.PIPE) as proc:
        out, _ = proc.communicate(timeout=seconds + 30)
    return {k: float(v) for k, v in json.loads(out).items()}


@dataclass
class RobotRun:
    cmd: list[float] = field(default_factory=list)       # command-to-torque, s
    accepted: list[float] = field(default_factory=list)  # command-to-accepted event, s
    loop: dict[str, float] = field(default_factory=dict)


class Robot:
    """The bench's view of robot blue/0: its events, states, torques and commands."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys) -> None:
        self.torques: Feed[wire.Torque] = Feed()
        self.events: Feed[wire.Event] = Feed()
        self.states: Feed[wire.State] = Feed()
        self.alive: Feed[bool] = Feed()
        self._subs = [self.torques.subscribe(session, keys.sim_torque(TEAM, RID), wire.Torque.decode),
                      self.events.subscribe(session, keys.event(TEAM, RID), wire.Event.decode),
                      self.states.subscribe(session, keys.state(TEAM, RID), wire.State.decode),
                      session.liveliness().declare_subscriber(
                          keys.alive(TEAM, RID), lambda s: self.alive.add(s.kind == zenoh.SampleKind.PUT),
                          history=True)]
        self.vel = command_publisher(session, keys.command(TEAM, RID, "setVelocity"))
        self.halt_pub = command_publisher(session, keys.command(TEAM, RID, "halt"))
        self.proc: subprocess.Popen[bytes] | None = None

    def state(self) -> wire.State:
        return self.states.items[-1][1]

    def wait_ready(self, alive_from: int, states_from: int) -> None:
        """This process's liveliness token and a localized state, both newer than the given indices."""
        if not self.alive.wait(lambda it: len(it) > alive_from and it[-1][1], 20.0, self.proc):
            raise RuntimeError("robot never declared its liveliness token")
        if not self.states.wait(lambda it: any(s.localized for _, s in it[states_from:]), 20.0, self.proc):
            raise RuntimeError("robot never reported localized: true")

    def halt(self) -> None:
        start = len(self.events.items)
        self.halt_pub.put(wire.encode_halt())
        halted = self.events.wait(lambda it: any(e.kind == "halted" for _, e in it[start:]), 5.0, self.proc)
        if not halted and self.state().mode != "halted":
            raise RuntimeError(f"no 'halted' event after halt (mode {self.state().mode})")

    def command_to_torque(self) -> tuple[float, float, wire.Torque]:
        """Seconds from the setVelocity put to the first torque step and to ``accepted``; the held torques."""
        with self.torques.cond:
            start, held = len(self.torques.items), self.torques.items[-1][1]
        ev0 = len(self.events.items)

        def stepped(q: wire.Torque) -> bool:
            return abs(q.left - held.left) > STEP_NM or abs(q.right - held.right) > STEP_NM
        t0 = time.time()
        self.vel.put(wire.encode_set_velocity(0.8, 0.0, ttl=2.0))
        if not self.torques.wait(lambda it: any(stepped(q) for _, q in it[start:]), 2.0, self.proc):
            raise RuntimeError(f"no torque step within 2 s (held {held.left:.4f}, {held.right:.4f} N·m, "
                               f"mode {self.state().mode})")
        if not self.events.wait(lambda it: any(e.kind == "accepted" for _, e in it[ev0:]), 2.0, self.proc):
            raise RuntimeError("setVelocity was not answered with 'accepted'")
        t_step = next(t for t, q in self.torques.items[start:] if stepped(q))
        t_acc = next(t for t, e in self.events.items[ev0:] if e.kind == "accepted")
        return t_step - t0, t_acc - t0, held

    def measure(self, endpoint: str, rate: float, trials: int, seconds: float) -> RobotRun:
        run = RobotRun()
        cmd = [sys.executable, "-m", "racbot.client.cli", "robot", "--team", TEAM, "--id", str(RID),
               "--drive", "field", "--connect", endpoint, "--rate", f"{rate:g}"]
        alive_from, states_from = len(self.alive.items), len(self.states.items)
        with running(cmd, f"robot @{rate:g} Hz") as self.proc:
            self.wait_ready(alive_from, states_from)
            log(f"robot @{rate:g} Hz up and localized")
            for i in range(trials):
                self.halt()
                time.sleep(0.2)  # spacing between trials, not synchronisation
                step, accepted, held = self.command_to_torque()
                run.cmd.append(step)
                run.accepted.append(accepted)
                if (i + 1) % 10 == 0:
                    log(f"command-to-torque {i + 1}/{trials}: {step * 1e3:.2f} ms "
                        f"(held torques {held.left:+.3f}, {held.right:+.3f} N·m)")
            if trials:
                self.halt()
            before = self.state().loop.get("overruns", 0)
            log(f"driving {seconds:g} s in velocity mode @{rate:g} Hz")
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self.vel.put(wire.encode_set_velocity(0.8, 0.0, ttl=0.5))
                if self.proc.poll() is not None:
                    raise RuntimeError(f"robot exited with code {self.proc.returncode} while driving")
                time.sleep(0.1)  # the renewal period
            run.loop = dict(self.state().loop)
            run.loop["overruns_window"] = run.loop.get("overruns", 0) - before
            log(f"robot @{rate:g} Hz loop: {json.dumps({k: round(v, 6) for k, v in run.loop.items()})}")
        self.proc = None
        return run

    def close(self) -> None:
        for entity in (*self._subs, self.vel, self.halt_pub):
            entity.undeclare()


def report(one_way: list[float], bare: dict[float, dict[str, float]], r500: RobotRun, r1k: RobotRun) -> None:
    ow, cmd, acc = stats_ms(one_way), stats_ms(r500.cmd), stats_ms(r500.accepted)
    l500, l1k = r500.loop, r1k.loop
    rows: list[tuple[str, float, float, float | None, str, str]] = [
        ("command-to-torque @500 Hz", *cmd[:3], str(cmd[3]), "zenoh one-way"),
        ("  (info) command-to-'accepted' event", *acc[:3], str(acc[3]), "zenoh one-way"),
        ("vision-to-estimate @500 Hz", l500.get("vision_to_estimate_p50", float("nan")) * 1e3,
         l500.get("vision_to_estimate_p99", float("nan")) * 1e3, None, "≤600", "zenoh one-way"),
    ]
    for name, lp in (("500 Hz", l500), ("1 kHz", l1k)):
        rows.append((f"loop lateness @{name} ({lp['overruns_window']:.0f} overruns)", lp["lateness_p50"] * 1e3,
                     lp["lateness_p99"] * 1e3, lp["lateness_max"] * 1e3, "≤2000", f"bare loop @{name}"))
    rows.append(("floor: zenoh one-way (RTT/2)", *ow[:3], str(ow[3]), ""))
    for rate, b in bare.items():
        rows.append((f"floor: bare sleep loop @{rate:g} Hz", b["p50"] * 1e3, b["p99"] * 1e3, b["max"] * 1e3,
                     f"{b['n']:.0f}", ""))
    print(f"\n{'measurement':<42}{'median ms':>10}{'p99 ms':>10}{'max ms':>10}{'n':>8}  floor")
    for name, med, p99, mx, n, floor in rows:
        print(f"{name:<42}{med:>10.3f}{p99:>10.3f}{'-' if mx is None else f'{mx:.3f}':>10}{n:>8}  {floor}")
    period = 2.0
    b500, b1k = bare[500.0]["p99"] * 1e3, bare[1000.0]["p99"] * 1e3
    p500, p1k = l500["lateness_p99"] * 1e3, l1k["lateness_p99"] * 1e3
    targets = [
        (f"command-to-torque median {cmd[0]:.3f} <= one-way median {ow[0]:.3f} + {period:g}",
         cmd[0] <= ow[0] + period),
        (f"command-to-torque p99 {cmd[1]:.3f} <= one-way p99 {ow[1]:.3f} + bare p99 {b500:.3f} + {period:g}",
         cmd[1] <= ow[1] + b500 + period),
        (f"loop lateness p99 @500 Hz {p500:.3f} <= 1.5 x bare p99 {b500:.3f}", p500 <= 1.5 * b500),
        (f"loop lateness p99 @1 kHz {p1k:.3f} <= 1.5 x bare p99 {b1k:.3f}", p1k <= 1.5 * b1k),
    ]
    print("\ntargets (informative)")
    for text, ok in targets:
        print(f"  {'PASS' if ok else 'FAIL'}  {text} ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40, help="command-to-torque trials (default 40)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per loop measurement (default 10)")
    args = ap.parse_args()
    if args.trials < 1 or args.seconds <= 0:
        ap.error("--trials must be >= 1 and --seconds > 0")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = wire.Keys()
    payload = wire.encode_set_velocity(0.8, 0.0, ttl=2.0)
    session = open_session(NetConfig(connect=(), listen=(endpoint,), mode="router"))
    stop = threading.Event()
    field_sim = threading.Thread(target=play_field, args=(session, keys, stop), daemon=True)
    field_sim.start()
    robot = Robot(session, keys)
    try:
        log(f"router on {endpoint}; zenoh one-way floor ({PINGS} pings, {len(payload)}-byte payload)")
        one_way = zenoh_one_way(session, keys, endpoint, payload)
        bare = {}
        for rate in (500.0, 1000.0):
            log(f"bare sleep loop @{rate:g} Hz for {args.seconds:g} s")
            bare[rate] = bare_loop(rate, args.seconds)
        r500 = robot.measure(endpoint, 500.0, args.trials, args.seconds)
        r1k = robot.measure(endpoint, 1000.0, 0, args.seconds)
    except RuntimeError as exc:
        log(f"FAILED: {exc}")
        return 1
    finally:
        stop.set()
        field_sim.join(2.0)
        robot.close()
        session.close()
    report(one_way, bare, r500, r1k)
    return 0


if __name__ == "__main__":
    sys.exit(main())
