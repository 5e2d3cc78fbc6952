"""``racbot scrimmage``: two teams, a ball and a referee on one simulated field, then a summary.

Starts, as child processes on 127.0.0.1: ``racbot field`` (MuJoCo contact
physics and the ball), ``racbot robot`` processes of up to six robots of a
team each (``--per-process``), ``racbot referee`` and one ``racbot strategy`` a team (and
``racbot view`` with ``--view``).  It watches the game from the network (the
referee's state, the field's ground truth, the robots' states and events)
and ends every process when the referee ends the game, at ``--duration``
plus its pauses, or on Ctrl-C; then it prints the summary (``--json``: one
JSON object).  ``--secure DIR``: every process joins a secured field with its
role's credentials from DIR (``racbot secure init``, run here when DIR has
none): the field as the router, each team's robots and strategy as that team,
the referee, and the viewer as the referee (its page steers the game).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import zenoh

from racbot.client.api import Field, RobotRef
from racbot.client.demo import ROBOTS_PER_PROCESS, process_groups
from racbot.client.values import leave
from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, free_port

_READY_TIMEOUT_S = 60.0
_EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DEFAULT_STRATEGY = str(_EXAMPLES / "strategy_team.py")
STILL_MPS = 0.01          # a robot slower than this (ground truth) is still
TOUCH_M = 0.185           # robot centres nearer than this: a collision (two 0.09 m bodies)
TOUCH_CLEAR_M = 0.2       # ... counted again only once they were this far apart
_END_GRACE_S = 30.0
_BEHIND_FRACTION = 0.8    # a robot that ran fewer of its ticks than this fell behind (the summary warns)       # beyond the game's length: the referee's pauses and kickoffs


class _Child:
    """A child process whose stderr is kept (last lines) and whose stdout is collected."""

    def __init__(self, name: str, args: Sequence[str], ready: str) -> None:
        self.name = name
        self.proc = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.ready = threading.Event()
        self.lines: list[str] = []
        self.out: list[str] = []
        self.stopping = False
        self.may_end = False  # it ends by itself when its work is done (the referee, at the game's end)
        self._ready_text = ready
        self._threads = [threading.Thread(target=self._read_err, daemon=True),
                         threading.Thread(target=self._read_out, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines = (self.lines + [line.rstrip()])[-20:]
            if line.startswith(self._ready_text):
                self.ready.set()

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.out.append(line.rstrip())

    @property
    def died(self) -> bool:
        """It ended before it was asked to (or with an error)."""
        code = self.proc.poll()
        return code is not None and (not (self.stopping or self.may_end) or code not in (0, -signal.SIGINT, -signal.SIGTERM))

    def stop(self, timeout: float = 15.0) -> None:
        self.stopping = True
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        for t in self._threads:
            t.join(5.0)


class Monitor:
    """The game as the network shows it: HALTs to stillness, collisions, answers, loop statistics."""

    def __init__(self, field: Field, robots: list[RobotRef]) -> None:
        self.field = field
        self.robots = robots
        self._lock = threading.Lock()
        self.speed: dict[RobotRef, float] = {}
        self.pose: dict[RobotRef, tuple[float, float]] = {}
        self._halt_since: float | None = None
        self._counter: int | None = None
        self.halt_still_s: list[float] = []
        self.collisions = 0
        self._touching: set[tuple[RobotRef, RobotRef]] = set()
        self.answers: dict[RobotRef, dict[str, int]] = {r: {"accepted": 0, "rejected": 0} for r in robots}
        self.first_loop: dict[RobotRef, tuple[float, dict[str, float]]] = {}
        self.last_loop: dict[RobotRef, tuple[float, dict[str, float]]] = {}
        self.game: wire.GameState | None = None
        keys = field.keys
        s = field.session
        self._subs = [s.declare_subscriber(keys.all_truth(), self._on_truth),
                      s.declare_subscriber(keys.all_states(), self._on_state),
                      s.declare_subscriber(keys.all_events(), self._on_event)]
        field.on_game(self._on_game)

    def _on_game(self, game: wire.GameState) -> None:
        with self._lock:
            if game.counter != self._counter:
                self._counter = game.counter
                if game.command == "HALT" and self._halt_since is None:
                    self._halt_since = time.monotonic()
                elif game.command != "HALT":
                    self._halt_since = None
            self.game = game

    def _on_truth(self, sample: zenoh.Sample) -> None:
        try:
            truth = wire.Truth.decode(sample.payload.to_bytes())
        except wire.DecodeError:
            return
        ref = RobotRef(truth.team, truth.id)
        with self._lock:
            self.speed[ref] = abs(truth.vel[0])
            self.pose[ref] = (truth.pose[0], truth.pose[1])
            if self._halt_since is not None and len(self.speed) == len(self.robots) \
                    and max(self.speed.values()) < STILL_MPS:
                self.halt_still_s.append(time.monotonic() - self._halt_since)
                self._halt_since = None
            for other, (x, y) in self.pose.items():
                if other == ref:
                    continue
                pair = (min(ref, other), max(ref, other))
                d = math.hypot(truth.pose[0] - x, truth.pose[1] - y)
                if d < TOUCH_M and pair not in self._touching:
                    self._touching.add(pair)
                    self.collisions += 1
                elif d > TOUCH_CLEAR_M:
                    self._touching.discard(pair)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = wire.State.decode(sample.payload.to_bytes())
        except wire.DecodeError:
            return
        ref = RobotRef(state.team, state.id)
        with self._lock:
            self.first_loop.setdefault(ref, (state.t, dict(state.loop)))
            self.last_loop[ref] = (state.t, dict(state.loop))

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            event = wire.Event.decode(sample.payload.to_bytes())
            team, rid, _ = self.field.keys.parse_robot(str(sample.key_expr))
        except (wire.DecodeError, ValueError):
            return
        with self._lock:
            counts = self.answers.get(RobotRef(team, rid))
            if counts is not None and event.kind in counts:
                counts[event.kind] += 1

    def robot_summary(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        with self._lock:
            for ref in self.robots:
                first, last = self.first_loop.get(ref), self.last_loop.get(ref)
                if first is None or last is None:
                    out[str(ref)] = {"ticks": 0, "early_ticks": 0, "ticks_scheduled": 0, "overruns": 0,
                                     "lateness_p99_s": None,
                                     "commands_rejected": self.answers[ref]["rejected"]}  # type: ignore[dict-item]
                    continue
                (t0, l0), (t1, l1) = first, last
                out[str(ref)] = {
                    # The scheduled ticks it ran: the early ones a command wakes are extra, counted apart.
                    "ticks": int(l1.get("ticks", 0) - l1.get("early_ticks", 0) - l0.get("ticks", 0)
                                 + l0.get("early_ticks", 0)),
                    "early_ticks": int(l1.get("early_ticks", 0) - l0.get("early_ticks", 0)),
                    "ticks_scheduled": int(round((t1 - t0) * l1.get("rate_hz", 0.0))),
                    "overruns": int(l1.get("overruns", 0) - l0.get("overruns", 0)),
                    "lateness_p99_s": l1.get("lateness_p99"),
                    "commands_accepted": self.answers[ref]["accepted"],
                    "commands_rejected": self.answers[ref]["rejected"],
                }
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def add_scrimmage_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--division", choices=("A", "B"), default="B",
                   help="the SSL field: B (9 x 6 m, six a side; the default) or A (12 x 9 m, eleven a side)")
    p.add_argument("--blue", type=int, default=None, metavar="N", help="robots of the blue team (default 6; 11 on A)")
    p.add_argument("--yellow", type=int, default=None, metavar="N", help="robots of the yellow team (default 6; 11 on A)")
    p.add_argument("--strategy-blue", default=DEFAULT_STRATEGY, metavar="MODULE",
                   help="blue's strategy: a module name or .py file with play(field, team, stop) "
                        "(default examples/strategy_team.py)")
    p.add_argument("--strategy-yellow", default=DEFAULT_STRATEGY, metavar="MODULE", help="yellow's strategy")
    p.add_argument("--duration", type=float, default=120.0, metavar="S", help="seconds of play (default 120)")
    p.add_argument("--seed", type=int, default=0, help="the field's random seed (default 0)")
    p.add_argument("--kickoff-wait", type=float, default=15.0, metavar="S",
                   help="the referee starts a kickoff after S seconds even if robots are not in place (default 15)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="the robots' control rate (default the robot config's, 500 Hz)")
    p.add_argument("--per-process", type=int, default=ROBOTS_PER_PROCESS, metavar="N",
                   help=f"robots of a team a `racbot robot` process, driven as one bus (default {ROBOTS_PER_PROCESS}: "
                        "a team a process at 6 a side, two at 11)")
    p.add_argument("--view", action="store_true", help="also serve the viewer (its URL is printed)")
    p.add_argument("--port", type=int, default=None, help="with --view: the viewer's port (default 8080 or the next free)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--endpoint", default=None, metavar="ENDPOINT",
                   help="the field's Zenoh endpoint, for your own tools to join (default tcp/127.0.0.1:<a free port>)")
    p.add_argument("--lockstep", action="store_true",
                   help="play the match in simulated time in this one process, as fast as the CPU allows and the "
                        "same for the same --seed (the strategies' Strategy classes; no network, no --view)")
    p.add_argument("--workers", type=int, choices=(0, 1), default=None,
                   help="with --lockstep: 1 ticks part of the robots in a second process (the same match, faster "
                        "on two cores; the default on a machine with two or more), 0 keeps them all in this one")
    p.add_argument("--secure", default=None, metavar="DIR",
                   help="a secured field (SECURITY.md): every process with its role's credentials from DIR, "
                        "made there (racbot secure init, on tls/127.0.0.1:<a free port>) when DIR has none")


def _credentials(directory: str, robots: list[RobotRef], endpoint: str | None) -> tuple[dict[str, Path], str]:
    """The role files in ``directory`` ({role: file}, made there if it has none) and the field's endpoint."""
    from racbot.client.secure import init

    out = Path(directory)
    if not (out / "passwords.txt").exists():
        endpoint = endpoint or f"tls/127.0.0.1:{free_port()}"
        files = init(out, [(r.team, r.id) for r in robots], routers=[endpoint])
        print(f"racbot scrimmage: credentials for every role written to {out} (racbot secure init)",
              file=sys.stderr, flush=True)
        return files, endpoint
    needed = ["router", "referee", "viewer", *wire.TEAMS,
              *(f"robots-{team}" for team in wire.TEAMS)]
    files = {role: out / f"{role}.json5" for role in needed}
    if missing := [str(f) for f in files.values() if not f.exists()]:
        raise ValueError(f"{out} holds credentials without {', '.join(missing)}: make them again with "
                         f"racbot secure init {out} --robots blue:0-5,yellow:0-5 --force")
    if endpoint is None:
        endpoint = json.loads(files["router"].read_text())["listen"]["endpoints"][0]
    return files, endpoint


def _robot_processes(team: str, count: int, endpoint: str, extra: list[str], per_process: int) -> list[_Child]:
    out = []
    for chunk in process_groups(list(range(count)), per_process):
        spec = ",".join(map(str, chunk))
        out.append(_Child(f"robots {team}/{spec}", ["robot", "--team", team, "--id", spec, "--connect", endpoint, *extra],
                          f"robot {team}/{chunk[0]}: "))
    return out


def _wait_ready(children: list[_Child], stop: threading.Event) -> _Child | None:
    """The first child that failed to get ready, or None once all are."""
    deadline = time.monotonic() + _READY_TIMEOUT_S
    for child in children:
        while not child.ready.wait(0.2):
            if stop.is_set() or child.proc.poll() is not None or time.monotonic() > deadline:
                return child
    return None


def main(args: argparse.Namespace) -> int:
    side = 11 if args.division == "A" else 6
    args.blue = side if args.blue is None else args.blue
    args.yellow = side if args.yellow is None else args.yellow
    for name, count in (("blue", args.blue), ("yellow", args.yellow)):
        if not 1 <= count <= wire.MAX_ROBOT_ID + 1:
            print(f"racbot scrimmage: --{name} must be 1-{wire.MAX_ROBOT_ID + 1}, got {count}", file=sys.stderr)
            return 2
    if not args.duration > 0:
        print(f"racbot scrimmage: --duration must be > 0 s, got {args.duration}", file=sys.stderr)
        return 2
    if not 1 <= args.per_process <= wire.MAX_ROBOT_ID + 1:
        print(f"racbot scrimmage: --per-process must be 1-{wire.MAX_ROBOT_ID + 1}, got {args.per_process}",
              file=sys.stderr)
        return 2
    if args.lockstep:
        return _lockstep(args)
    if args.workers is not None:
        print("racbot scrimmage: --workers goes with --lockstep (in real time the robots run in processes of up "
              "to --per-process)", file=sys.stderr)
        return 2
    robots = [RobotRef("blue", i) for i in range(args.blue)] + [RobotRef("yellow", i) for i in range(args.yellow)]
    files: dict[str, Path] = {}
    if args.secure is not None:
        try:
            files, endpoint = _credentials(args.secure, robots, args.endpoint)
        except (ValueError, OSError, KeyError, IndexError) as exc:
            print(f"racbot scrimmage: --secure {args.secure}: {exc}", file=sys.stderr)
            return 2
    else:
        endpoint = args.endpoint or f"tcp/127.0.0.1:{free_port()}"

    def role(name: str) -> list[str]:
        return ["--zenoh-config", str(files[name])] if files else []
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    spec = f"blue:0-{args.blue - 1},yellow:0-{args.yellow - 1}"
    children: list[_Child] = []
    monitor: Monitor | None = None
    field: Field | None = None
    robot_summary: dict[str, Any] | None = None
    started = time.monotonic()
    try:
        children.append(_Child("field", ["field", "--robots", spec, "--listen", endpoint, "--physics", "mujoco",
                                         "--ball", "--cameras", "4", "--division", args.division,
                                         "--seed", str(args.seed), *role("router")], "field: "))
        if (failed := _wait_ready(children, stop)) is not None:
            return _failed(failed, stop)
        rate = ["--division", args.division] + ([] if args.rate is None else ["--rate", str(args.rate)])
        children += (_robot_processes("blue", args.blue, endpoint, rate + role("robots-blue"), args.per_process)
                     + _robot_processes("yellow", args.yellow, endpoint, rate + role("robots-yellow"),
                                        args.per_process))
        if (failed := _wait_ready(children, stop)) is not None:
            return _failed(failed, stop)
        field = Field(NetConfig(connect=(endpoint,), zenoh_config=str(files["viewer"]) if files else None))
        monitor = Monitor(field, robots)
        if args.view:
            port = [] if args.port is None else ["--port", str(args.port)]
            children.append(_Child("viewer", ["view", "--connect", endpoint, "--division", args.division, *port,
                                              *role("referee")],
                                   "viewer: "))
        # The referee holds the final HALT until the strategies have ended: a referee that ends frees the
        # robots (they obey no referee again), and a strategy still running then would drive them.
        referee = _Child("referee", ["referee", "--connect", endpoint, "--duration", str(args.duration),
                                     "--kickoff-wait", str(args.kickoff_wait), "--division", args.division,
                                     "--json", "--hold-at-end", *role("referee")], "referee: ")
        referee.may_end = True
        children.append(referee)
        for team, module in (("blue", args.strategy_blue), ("yellow", args.strategy_yellow)):
            children.append(_Child(f"strategy {team}", ["strategy", module, "--team", team, "--connect", endpoint,
                                                        *role(team)],
                                   "strategy: "))
        if (failed := _wait_ready(children, stop)) is not None:
            return _failed(failed, stop)
        if args.view:
            url = next((line.split("viewer: ", 1)[1] for line in children[-4].lines if "viewer: " in line), "")
            print(f"racbot scrimmage: viewer on {url}", file=sys.stderr, flush=True)
        print(f"racbot scrimmage: {args.blue} v {args.yellow}, {args.duration:g} s of play (Ctrl-C ends it)",
              file=sys.stderr, flush=True)
        last_report = time.monotonic()
        end_by = time.monotonic() + args.duration + _END_GRACE_S
        while not stop.is_set() and referee.proc.poll() is None and time.monotonic() < end_by:
            if any(c.died for c in children):
                break
            if monitor.game is not None and monitor.game.stage == "POST_GAME" and monitor.game.command == "HALT":
                break  # the game is over
            stop.wait(0.5)
            if time.monotonic() - last_report > 10.0 and monitor.game is not None:
                g = monitor.game
                print(f"racbot scrimmage: {g.time_left:5.0f} s left, blue {g.score[0]} : {g.score[1]} yellow, "
                      f"{g.command}", file=sys.stderr, flush=True)
                last_report = time.monotonic()
        halt_end = time.monotonic() + 5.0  # the final HALT: let the robots come to rest before the count
        while monitor._halt_since is not None and time.monotonic() < halt_end and not stop.is_set():
            stop.wait(0.1)
        robot_summary = monitor.robot_summary()  # the game's window: not the robots' braking at shutdown
    finally:
        died = [c.name for c in children if c.died]
        for child in reversed(children):  # strategies, referee, viewer, robots, then the field
            if child.name == "referee" and child.proc.poll() is None:
                child.stop(30.0)
            else:
                child.stop()
        if robot_summary is None:
            robot_summary = monitor.robot_summary() if monitor is not None else {}
        if monitor is not None:
            monitor.close()
        if field is not None:
            field.close()
    for child in children:
        if child.name in died:
            print(f"racbot scrimmage: {child.name} died (exit {child.proc.returncode}); its last words:", file=sys.stderr)
            for line in child.lines[-8:]:
                print(f"  {line}", file=sys.stderr)
    referee_summary = _referee_summary(children)
    summary = _summary(referee_summary, monitor, robot_summary, died, args, time.monotonic() - started)
    if args.json:
        print(json.dumps(summary))
    else:
        _print(summary)
    leave(0 if not died else 1)


def _lockstep(args: argparse.Namespace) -> int:
    """``--lockstep``: the match in simulated time (racbot.client.match), then the same summary."""
    from racbot.client.match import Match
    from racbot.client.strategy import load_strategy, stepper

    refused = [name for name, on in (("--view", args.view), ("--secure", args.secure is not None),
                                     ("--endpoint", args.endpoint is not None), ("--port", args.port is not None)) if on]
    if refused:
        print(f"racbot scrimmage: --lockstep runs without a network: {', '.join(refused)} cannot go with it",
              file=sys.stderr)
        return 2
    try:
        blue = stepper(load_strategy(args.strategy_blue), args.strategy_blue)
        yellow = stepper(load_strategy(args.strategy_yellow), args.strategy_yellow)
        match = Match(args.blue, args.yellow, blue, yellow, duration_s=args.duration, seed=args.seed,
                      division=args.division, rate_hz=args.rate, kickoff_wait_s=args.kickoff_wait,
                      workers=args.workers)
    except ValueError as exc:
        print(f"racbot scrimmage: {exc}", file=sys.stderr)
        return 2
    print(f"racbot scrimmage: {args.blue} v {args.yellow}, {args.duration:g} s of play in lockstep "
          f"(simulated time, seed {args.seed})", file=sys.stderr, flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    started = time.perf_counter()

    def progress(t: float) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        if t > 0 and int(t) % 10 == 0:
            g = match.game
            print(f"racbot scrimmage: {t:5.0f} s simulated ({t / (time.perf_counter() - started):.1f}x real time), "
                  f"{g.time_left:5.0f} s left, blue {g.score['blue']} : {g.score['yellow']} yellow, {g.command}",
                  file=sys.stderr, flush=True)
    try:
        summary = match.run(progress)
    except KeyboardInterrupt:
        summary = match.summary()
        summary["interrupted"] = True
    if match.failure:
        print(f"racbot scrimmage: {match.failure}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        _print(summary)
        print(f"simulated {summary['simulated_s']:.1f} s in {summary['wall_s']:.1f} s: "
              f"{summary['speed_x_real_time']}x real time")
    return 0 if not summary["died"] else 1


def _referee_summary(children: list[_Child]) -> dict[str, Any]:
    referee = next((c for c in children if c.name == "referee"), None)
    for line in reversed(referee.out if referee is not None else []):
        try:
            return json.loads(line)  # type: ignore[no-any-return]
        except ValueError:
            continue
    return {}


def _summary(ref: dict[str, Any], monitor: Monitor | None, robots: dict[str, Any], died: list[str],
             args: argparse.Namespace, wall_s: float) -> dict[str, Any]:
    answers = monitor.answers.values() if monitor is not None else []
    halts = monitor.halt_still_s if monitor is not None else []
    return {
        "score": ref.get("score", {"blue": 0, "yellow": 0}),
        "goals": ref.get("goals", []),
        "kickoffs": ref.get("kickoffs", 0),
        "kickoffs_reached": ref.get("kickoffs_reached", 0),
        "halts": len(halts),
        "halt_still_max_s": max(halts) if halts else None,
        "collisions": monitor.collisions if monitor is not None else 0,
        "commands_accepted": sum(a["accepted"] for a in answers),
        "commands_rejected": sum(a["rejected"] for a in answers),
        "processes_died": len(died),
        "died": died,
        "robots": robots,
        "seed": args.seed,
        "duration_s": args.duration,
        "wall_s": round(wall_s, 1),
    }


def _print(s: dict[str, Any]) -> None:
    goals = ", ".join(f"{g['team']} at {g['time']:.1f} s" for g in s["goals"]) or "none"
    print(f"score: blue {s['score']['blue']} : {s['score']['yellow']} yellow (goals: {goals})")
    print(f"kickoffs: {s['kickoffs']}, {s['kickoffs_reached']} with every robot in place; "
          f"HALTs: {s['halts']}, longest to every robot still {s['halt_still_max_s'] or 0:.2f} s; "
          f"collisions: {s['collisions']}")
    print(f"commands: {s['commands_accepted']} accepted, {s['commands_rejected']} rejected; "
          f"processes died: {s['processes_died']} {s['died'] or ''}")
    behind = [name for name, r in s["robots"].items()
              if r["ticks_scheduled"] and r["ticks"] < _BEHIND_FRACTION * r["ticks_scheduled"]]
    if behind:
        print(f"warning: {len(behind)} of {len(s['robots'])} robots ran fewer than {_BEHIND_FRACTION:.0%} of their "
              "control ticks: this machine is too busy for this game in real time (fewer robots, or --rate); "
              "see BENCHMARKS.md, 'The scrimmage'")
    for name, r in s["robots"].items():
        p99 = r.get("lateness_p99_s")
        print(f"  {name}: ticks {r['ticks']}/{r['ticks_scheduled']}, overruns {r['overruns']}, "
              f"lateness p99 {'-' if p99 is None else f'{p99 * 1e3:.1f} ms'}, rejected {r['commands_rejected']}")


def _failed(child: _Child, stop: threading.Event) -> int:
    if stop.is_set():
        return 0
    print(f"racbot scrimmage: {child.name} failed to start:", file=sys.stderr)
    for line in child.lines[-5:]:
        print(f"  {line}", file=sys.stderr)
    return 1
