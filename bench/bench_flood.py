"""Halts under a 10 kHz command flood: are they answered and obeyed as fast as on a quiet network?

    .venv/bin/python bench/bench_flood.py [--halts 30] [--rate 10000] [--seconds 60] [--json]

Starts ``racbot field`` with blue/0, blue/1 and yellow/0 and their ``racbot robot``
processes on a free ``tcp/127.0.0.1`` port (``_probe.Fleet``).  Each halt goes to
blue/0 while it drives, in turn on its robot key, its team's key and everyone's
(``--halts`` halts a phase, the three scopes in turn):

- phase A, quiet: blue/0 is driven by a setVelocity (1 m/s, alternately along +x
  and -x), halted once in truth it is above 0.5 m/s;
- phase B, flood: a second process (this file with ``--flood``) sends blue/0
  ``--rate`` valid setPosition a second (``v_max`` 1 m/s; the target the next
  corner of a square inscribed in a 1.5 m circle, moved on once blue/0 is
  within 0.3 m of it: the same target repeated, as a strategy sending every
  tick does, so the running plan is kept and blue/0 keeps driving), and each
  halt goes once blue/0 is above 0.5 m/s.

Per halt: send -> blue/0's ``accepted`` event with the halt's seq (robot-key
halts echo it; team and all halts carry it too), send -> its ``halted`` event
with that seq, and send -> the first ground-truth sample
(``sim/blue/0/truth``, 50 Hz) under 0.05 m/s (under a flood the robot drives
off again as soon as it holds, so "still" is the first slow sample, not a
lasting rest).  The speed at each send is kept: halts are compared from
similar speeds.  Per phase: blue/0's state rate and largest state gap, its
loop lateness p99 (largest reported), its ``dropped_commands`` over the phase,
its largest ground-truth speed against the commanded cap and its limit, and
the flood rate achieved.  A halt unanswered within ``--answer-timeout`` is a
miss (and counted "late" if its answer came afterwards).

Exit 1 on a miss (blue/0's or another targeted robot's), a halt never
followed by ``halted``, a truth speed above the flood's ``v_max`` (+0.05 m/s),
a robot process that died, or a phase with no halt sent; 2 if the fleet could
not start.  Progress on stderr.  ~1 minute (``--seconds``): a miss costs its
deadlines, so under a flood fewer than ``--halts`` may fit; the table says how
many were sent.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Sequence

import msgpack
import zenoh

from _probe import PREFIX, EventRecord, Fleet, Probe, log, loop_figures, loopback_config, max_gap, percentile

ROBOTS = (("blue", 0), ("blue", 1), ("yellow", 0))
ROBOT = "blue/0"
SCOPES = {"robot": f"{PREFIX}/robot/blue/0/cmd/halt", "team": f"{PREFIX}/team/blue/cmd/halt",
          "all": f"{PREFIX}/cmd/halt"}
TARGETS = {"robot": ("blue/0",), "team": ("blue/0", "blue/1"), "all": ("blue/0", "blue/1", "yellow/0")}
MOVING_MPS = 0.5         # a halt is sent once blue/0 is this fast in ground truth
STILL_MPS = 0.05         # "still": the first truth sample under this speed
FLOOD_V_MAX_MPS = 1.0    # the cap every flood setPosition carries
SPEED_SLACK_MPS = 0.05   # truth above the cap by more than this fails the run
CIRCLE_CENTRE, CIRCLE_RADIUS_M = (-2.0, 0.0), 1.5  # the flood drives blue/0 round this circle's square (m)
CORNER_REACHED_M = 0.3
FLOOD_SEQ = 5_000_000
HALT_SEQ = 3_000_000


# --- the flooding process ---------------------------------------------------------------

def flood(endpoint: str, key: str, rate: float, duration: float) -> int:
    """Send valid setPositions to ``key`` at ``rate``/s for ``duration`` s (or until SIGTERM).

    The target is one of the four corners of a square inscribed in the circle
    (CIRCLE_CENTRE, CIRCLE_RADIUS_M), moved on to the next once ground truth puts
    blue/0 within CORNER_REACHED_M of it; in between the same target is sent
    again and again, which keeps the running plan (a new target every message
    would make the robot brake and plan afresh each tick).  Prints ``ready`` once
    matched, then one JSON line ``{"sent", "seconds", "rate"}``.
    """
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(loopback_config(endpoint))
    where = [CIRCLE_CENTRE[0] + CIRCLE_RADIUS_M, CIRCLE_CENTRE[1]]

    def on_truth(sample: zenoh.Sample) -> None:
        try:
            pose = msgpack.unpackb(sample.payload.to_bytes())["pose"]
            where[:] = [float(pose[0]), float(pose[1])]
        except Exception:
            pass
    try:
        sub = session.declare_subscriber(f"{PREFIX}/sim/{ROBOT}/truth", on_truth)
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                        priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                                        reliability=zenoh.Reliability.RELIABLE)
        end = time.monotonic() + 15.0
        while not pub.matching_status.matching and time.monotonic() < end:
            stop.wait(0.005)  # matching status can only be polled; bounded
        print("ready", flush=True)
        sent, t0 = 0, time.monotonic()
        end = t0 + duration
        pause = threading.Event()
        cx, cy = CIRCLE_CENTRE
        corner = 0
        while not stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            due = int((now - t0) * rate)
            if sent >= due:
                pause.wait(0.0005)
                continue
            x, y = (cx + CIRCLE_RADIUS_M * math.cos(corner * math.pi / 2),
                    cy + CIRCLE_RADIUS_M * math.sin(corner * math.pi / 2))
            if math.dist(where, (x, y)) < CORNER_REACHED_M:
                corner = (corner + 1) % 4
                continue
            while sent < due:
                pub.put(msgpack.packb({"x": x, "y": y, "seq": FLOOD_SEQ + sent, "v_max": FLOOD_V_MAX_MPS}))
                sent += 1
        elapsed = time.monotonic() - t0
        print(json.dumps({"sent": sent, "seconds": elapsed, "rate": sent / elapsed if elapsed > 0 else 0.0}),
              flush=True)
        pub.undeclare()
        sub.undeclare()
    finally:
        session.close()
    return 0


class Flooder:
    """The ``--flood`` child process; its stdout lines are read on a thread."""

    def __init__(self, endpoint: str, rate: float, duration: float) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, "--flood", endpoint, "--rate", str(rate),
                                      "--flood-seconds", str(duration)],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def line(self, timeout: float) -> str | None:
        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            return None

    def stop(self, timeout: float = 10.0) -> dict:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout)
        self._reader.join(timeout)
        while (line := self.line(0.0)) is not None:
            if line.startswith("{"):
                return json.loads(line)
        return {}


# --- one halt -------------------------------------------------------------------------------

@dataclass
class Halt:
    phase: str
    scope: str
    seq: int
    t_send: float
    speed_at_send: float
    accepted_s: float | None = None
    halted_s: float | None = None
    still_s: float | None = None
    others_answered: bool = True   # every other robot the scope names answered too
    late: bool = False             # answered, but after the answer timeout


@dataclass
class Phase:
    name: str
    t0: float = 0.0
    t1: float = 0.0
    halts: list[Halt] = field(default_factory=list)
    loop_before: dict = field(default_factory=dict)
    loop_after: dict = field(default_factory=dict)
    flood: dict = field(default_factory=dict)


class Bench:
    def __init__(self, fleet: Fleet, args: argparse.Namespace) -> None:
        self.fleet, self.args = fleet, args
        self.probe = Probe(fleet.endpoint, list(fleet.robots), keep=self._keep)
        self.track = self.probe.tracks[ROBOT]
        self.n = 0

    @staticmethod
    def _keep(rec: EventRecord) -> bool:
        # the flood's ~10k answers a second are counted, not kept
        return not (isinstance(rec.seq, int) and rec.seq >= FLOOD_SEQ)

    def speed(self) -> float:
        tr = self.track.truth
        return abs(float(tr["vel"][0])) if tr else math.nan

    def first_slow(self, after: float) -> float | None:
        """Receipt time of the first truth sample after ``after`` under STILL_MPS (call under the lock)."""
        found = None
        for t, v in reversed(self.track.speeds):
            if t <= after:
                break
            if v < STILL_MPS:
                found = t
        return found

    def halt(self, phase: Phase, scope: str) -> Halt:
        """Send one halt of ``scope`` and time its answers; every wait ends by one deadline."""
        a, probe = self.args, self.probe
        seq = HALT_SEQ + self.n
        self.n += 1
        start = len(probe.events)
        h = Halt(phase.name, scope, seq, time.monotonic(), self.speed())
        probe.put(SCOPES[scope], msgpack.packb({"seq": seq}))
        answer_by = h.t_send + a.answer_timeout
        done_by = answer_by + 1.0  # halted and still: braking from 1 m/s takes 0.25 s more
        left = lambda deadline: max(0.0, deadline - time.monotonic())  # noqa: E731
        acc = probe.wait_event(ROBOT, "accepted", seq, start, left(answer_by))
        if acc is not None:
            h.accepted_s = acc.t - h.t_send
        done = probe.wait_event(ROBOT, "halted", seq, start, left(done_by))
        if done is not None:
            h.halted_s = done.t - h.t_send
        slow: list[float] = []

        def still() -> bool:
            t = self.first_slow(h.t_send)
            if t is not None:
                slow.append(t)
            return t is not None
        if probe.wait(still, left(done_by)):
            h.still_s = slow[0] - h.t_send
        for other in TARGETS[scope][1:]:
            if probe.wait_event(other, "accepted", seq, start, left(answer_by)) is None:
                h.others_answered = False
        return h

    def wait_moving(self, timeout: float) -> bool:
        return self.probe.wait(lambda: self.speed() > MOVING_MPS, timeout)

    def loop_now(self) -> dict:
        return loop_figures((self.probe.fresh_state(ROBOT, time.monotonic(), 2.0) or {}).get("loop"))

    def quiet(self, budget_s: float) -> Phase:
        a, probe = self.args, self.probe
        ph = Phase("quiet", loop_before=self.loop_now())
        ph.t0 = time.monotonic()
        scopes = list(SCOPES)
        for k in range(a.halts):
            if time.monotonic() - ph.t0 > budget_s:
                log("flood", f"quiet phase: budget of {budget_s:.0f} s spent after {k} halts")
                break
            start = len(probe.events)
            seq = HALT_SEQ + 900_000 + k
            probe.put(f"{PREFIX}/robot/{ROBOT}/cmd/setVelocity",
                      msgpack.packb({"v": 1.0, "angle": 0.0 if k % 2 == 0 else math.pi, "ttl": 3.0, "seq": seq}))
            if probe.wait_event(ROBOT, "accepted", seq, start, a.answer_timeout) is None or not self.wait_moving(5.0):
                log("flood", f"quiet phase: blue/0 did not drive off (trial {k}); mode {self._mode()}")
                self._halt_and_hold()
                continue
            h = self.halt(ph, scopes[k % 3])
            ph.halts.append(h)
            if h.halted_s is None:
                self._halt_and_hold()
        ph.t1 = time.monotonic()
        ph.loop_after = self.loop_now()
        return ph

    def flooded(self, budget_s: float) -> Phase:
        a = self.args
        ph = Phase("flood", loop_before=self.loop_now())
        flooder = Flooder(self.fleet.endpoint, a.rate, budget_s + 10.0)
        try:
            if flooder.line(15.0) != "ready":
                raise RuntimeError("the flooding process did not start")
            ph.t0 = time.monotonic()
            scopes = list(SCOPES)
            for k in range(a.halts):
                if time.monotonic() - ph.t0 > budget_s:
                    log("flood", f"flood phase: budget of {budget_s:.0f} s spent after {k} halts")
                    break
                if not self.wait_moving(5.0):
                    log("flood", f"flood phase: blue/0 not driving (trial {k}); mode {self._mode()}")
                    continue
                ph.halts.append(self.halt(ph, scopes[k % 3]))
                if k % 10 == 9:
                    log("flood", f"flood phase: {k + 1} halts")
            ph.t1 = time.monotonic()
            ph.loop_after = self.loop_now()
        finally:
            ph.flood = flooder.stop()
        return ph

    def _mode(self) -> str | None:
        return (self.track.state or {}).get("mode")

    def _halt_and_hold(self) -> None:
        """Between quiet trials: blue/0 halted (its mode says so) before the next drive."""
        start = len(self.probe.events)
        seq = HALT_SEQ + 950_000 + self.n
        self.n += 1
        self.probe.put(SCOPES["robot"], msgpack.packb({"seq": seq}))
        self.probe.wait_event(ROBOT, "accepted", seq, start, self.args.answer_timeout)
        self.probe.wait(lambda: self._mode() == "halted", self.args.answer_timeout)

    def late_answers(self, phases: Sequence[Phase]) -> None:
        for ph in phases:
            for h in ph.halts:
                if h.accepted_s is None and self.probe.find_event(ROBOT, "accepted", h.seq) is not None:
                    h.late = True

    def figures(self, ph: Phase, v_limit: float) -> dict:
        tr = self.track
        with self.probe.cond:  # the callbacks append to these deques
            times = [t for t in tr.state_times if ph.t0 <= t <= ph.t1]
            loops = [lp for t, lp in tr.loops if ph.t0 <= t <= ph.t1]
            speeds = [v for t, v in tr.speeds if ph.t0 <= t <= ph.t1]
        late = [lp["lateness_p99"] for lp in loops if lp.get("lateness_p99") is not None]
        b, e = ph.loop_before.get("dropped_commands"), ph.loop_after.get("dropped_commands")
        span = ph.t1 - ph.t0
        scopes = {}
        for scope in SCOPES:
            hs = [h for h in ph.halts if h.scope == scope]
            acc = [h.accepted_s for h in hs if h.accepted_s is not None]
            hal = [h.halted_s for h in hs if h.halted_s is not None]
            still = [h.still_s for h in hs if h.still_s is not None]
            scopes[scope] = {
                "speed_at_send_mps": percentile([h.speed_at_send for h in hs], 50),
                "n": len(hs), "answered": len(acc), "late": sum(h.late for h in hs), "halted": len(hal),
                "still": len(still), "others_answered": sum(h.others_answered for h in hs),
                "accepted_ms": {"median": percentile(acc, 50) * 1e3, "p99": percentile(acc, 99) * 1e3,
                                "max": max(acc, default=math.nan) * 1e3},
                "halted_ms": {"median": percentile(hal, 50) * 1e3, "p99": percentile(hal, 99) * 1e3,
                              "max": max(hal, default=math.nan) * 1e3},
                "still_ms": {"median": percentile(still, 50) * 1e3, "p99": percentile(still, 99) * 1e3},
            }
        return {
            "seconds": span, "scopes": scopes,
            "state_rate_hz": (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0.0,
            "state_gap_max_ms": max_gap(times) * 1e3 if len(times) > 1 else None,
            "lateness_p99_max_ms": max(late) * 1e3 if late else None,
            "lateness_p99_end_ms": None if ph.loop_after.get("lateness_p99") is None
            else ph.loop_after["lateness_p99"] * 1e3,
            "overruns": None if ph.loop_after.get("overruns") is None
            else ph.loop_after["overruns"] - (ph.loop_before.get("overruns") or 0),
            "dropped_commands": None if e is None else e - (b or 0),
            "truth_speed_max_mps": max(speeds, default=math.nan),
            "v_max_mps": FLOOD_V_MAX_MPS if ph.name == "flood" else 1.0, "robot_limit_mps": v_limit,
            "field_watchdog_trips": self.fleet.field.said(f"{ROBOT} sent no torque", ph.t0, ph.t1 + 0.5),
            "flood": ph.flood,
        }

    def close(self) -> None:
        self.probe.close()


def run(fleet: Fleet, args: argparse.Namespace, t_program: float) -> dict:
    """Both phases; ``t_program``: when the program started (time.monotonic()), for the --seconds budget."""
    bench = Bench(fleet, args)
    try:
        bench.probe.wait_ready()
        cfg = {}
        for reply in bench.probe.session.get(f"{PREFIX}/robot/{ROBOT}/config", timeout=10.0):
            if reply.ok is not None:
                cfg = msgpack.unpackb(reply.ok.payload.to_bytes()).get("config", {})
        v_limit = float(cfg.get("limits.v_max_mps", math.nan))
        # the quiet phase takes ~0.7 s a halt; the flood phase up to 3 s (a miss waits out its deadlines)
        budget = max(5.0, 0.4 * (args.seconds - (time.monotonic() - t_program)))
        log("flood", f"phase A (quiet): {args.halts} halts, at most {budget:.0f} s")
        quiet = bench.quiet(budget)
        budget = max(5.0, args.seconds - (time.monotonic() - t_program) - 6.0)  # 6 s: stopping and shutting down
        log("flood", f"phase B: flooding blue/0 with {args.rate:.0f} setPosition/s; {args.halts} halts, "
                     f"at most {budget:.0f} s")
        flooded = bench.flooded(budget)
        bench._halt_and_hold()
        bench.late_answers([quiet, flooded])
        phases = {ph.name: bench.figures(ph, v_limit) for ph in (quiet, flooded)}
        halts = [h for ph in (quiet, flooded) for h in ph.halts]
        alive = {r: p.alive() for r, p in fleet.robots.items()}
        f = phases["flood"]
        checks = {
            "every_halt_answered": all(h.accepted_s is not None and h.others_answered for h in halts),
            "every_halt_halted": all(h.halted_s is not None for h in halts),
            "speed_within_cap": not f["truth_speed_max_mps"] > FLOOD_V_MAX_MPS + SPEED_SLACK_MPS,
            "robots_alive": all(alive.values()),
            "halts_sent": len(quiet.halts) > 0 and len(flooded.halts) > 0,
        }
        return {"phases": phases, "alive": alive, "misses": sum(h.accepted_s is None for h in halts),
                "halts": [h.__dict__ for h in halts], "checks": checks, "ok": all(checks.values())}
    finally:
        bench.close()


def _ms(v: float | None) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def print_table(res: dict, out=sys.stdout) -> None:
    p = lambda s="": print(s, file=out)  # noqa: E731
    p("halts to blue/0 while it drives: send -> 'accepted', -> 'halted' (events with the halt's seq), "
      f"-> first truth sample < {STILL_MPS} m/s; ms")
    p(f"{'phase':6} {'scope':6} {'n':>3} {'answ':>4} {'late':>4} {'others':>6} | {'acc med':>8} {'acc p99':>8} "
      f"{'acc max':>8} | {'hlt med':>8} {'hlt p99':>8} {'hlt n':>5} | {'still med':>9} {'still p99':>9} {'n':>3} "
      f"| {'v0 m/s':>6}")
    for name, ph in res["phases"].items():
        for scope, s in ph["scopes"].items():
            p(f"{name:6} {scope:6} {s['n']:>3} {s['answered']:>4} {s['late']:>4} {s['others_answered']:>6} | "
              f"{_ms(s['accepted_ms']['median']):>8} {_ms(s['accepted_ms']['p99']):>8} "
              f"{_ms(s['accepted_ms']['max']):>8} | {_ms(s['halted_ms']['median']):>8} "
              f"{_ms(s['halted_ms']['p99']):>8} {s['halted']:>5} | {_ms(s['still_ms']['median']):>9} "
              f"{_ms(s['still_ms']['p99']):>9} {s['still']:>3} | {s['speed_at_send_mps']:>6.2f}")
    p()
    p(f"{'blue/0':6} {'state Hz':>8} {'gap max ms':>10} {'late p99 max ms':>15} {'overruns':>8} {'dropped':>8} "
      f"{'truth v max':>11} {'cap':>5} {'limit':>5} {'wdog':>4} {'secs':>5} | flood")
    for name, ph in res["phases"].items():
        fl = ph["flood"]
        flood = f"{fl['sent']} sent in {fl['seconds']:.1f} s = {fl['rate']:.0f}/s" if fl else "-"
        p(f"{name:6} {ph['state_rate_hz']:>8.1f} {_ms(ph['state_gap_max_ms']):>10} "
          f"{_ms(ph['lateness_p99_max_ms']):>15} {str(ph['overruns']) if ph['overruns'] is not None else '-':>8} "
          f"{str(ph['dropped_commands']) if ph['dropped_commands'] is not None else '-':>8} "
          f"{ph['truth_speed_max_mps']:>11.3f} {ph['v_max_mps']:>5.2f} {ph['robot_limit_mps']:>5.2f} "
          f"{ph['field_watchdog_trips']:>4} {ph['seconds']:>5.1f} | {flood}")
    p()
    dead = [r for r, ok in res["alive"].items() if not ok]
    if dead:
        p(f"robot processes that died: {', '.join(dead)}")
    p(f"halts unanswered within the timeout: {res['misses']}  (wdog: the field's motor-driver watchdog braked "
      "blue/0 for want of torques, counted from the field's log)")
    p("checks: " + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in res["checks"].items()))
    p("RESULT: " + ("PASS" if res["ok"] else "FAIL"))


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--halts", type=int, default=30, help="halts a phase, the three scopes in turn (default 30)")
    p.add_argument("--rate", type=float, default=10000.0, help="flood setPositions a second (default 10000)")
    p.add_argument("--seconds", type=float, default=60.0, help="the whole run at most about this long (default 60)")
    p.add_argument("--answer-timeout", type=float, default=2.0,
                   help="a halt unanswered after this long is a miss (default 2 s)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout "
                                                       "(the table goes to stderr)")
    p.add_argument("--flood", metavar="ENDPOINT", help=argparse.SUPPRESS)
    p.add_argument("--flood-seconds", type=float, default=30.0, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    t_program = time.monotonic()
    args = parse_args(argv)
    if args.flood:
        return flood(args.flood, SCOPES["robot"].replace("/halt", "/setPosition"), args.rate, args.flood_seconds)

    def stop(*_: object) -> None:
        raise SystemExit(3)  # unwinds through the finally blocks: every process is ended
    signal.signal(signal.SIGTERM, stop)
    try:
        fleet = Fleet(ROBOTS)
    except (TimeoutError, OSError) as exc:
        log("flood", f"the fleet did not start: {exc}")
        return 2
    try:
        log("flood", f"field and {len(fleet.robots)} robots on {fleet.endpoint}")
        result = run(fleet, args, t_program)
    finally:
        fleet.close()
    print_table(result, sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(result, default=str))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
