"""A whole scrimmage in simulated time, in one process: ``racbot scrimmage --lockstep``.

The same pieces as the real-time scrimmage, on one simulated clock instead of
processes on a network:

    FieldSim (MuJoCo, the ball, four cameras) --frames--> every robot's Controller (500 Hz)
        ^  torques, kicker, dribbler  <------------------'  |  states (50 Hz), answers
        |                                                   v
        '-- the ball placed <-- Placer + Game (40 Hz) <-- SimField --> each team's Strategy.step (20 Hz)

Nothing waits on a wall clock: a match runs as fast as the CPU allows and is
bit-for-bit the same for the same seed.  Each robot obeys the referee's
game rule itself (``Controller.obey``), as a robot process does; the referee
is the same :class:`~racbot.client.game.Game` and kickoff :class:`Placer`
as ``racbot referee``; the strategies are the modules' ``Strategy`` classes
(:mod:`racbot.client.strategy`), called through :class:`SimField`, the
lockstep equivalent of :class:`racbot.client.api.Field`:

- ``world()``, ``robot(team, id)``, ``robots()``, ``game()`` as on a network;
- a robot's ``state``, ``send_velocity``, ``send_position``, ``send_kick``,
  ``send_dribble``, ``send_halt`` (each returns its seq; the robot takes it at its first
  tick ``command_latency_s`` later and answers it then), ``get_config()``
  (answered at once);
- the calls that wait for an answer (``set_position``, ``halt``, ``kick``,
  ``dribble``...) raise :class:`LockstepError`: simulated time cannot pass
  while a strategy waits.

The summary has the real-time scrimmage's keys (ticks are never late or
overrun here: ``overruns`` 0, ``lateness_p99_s`` 0) and ``speed_x_real_time``.
Times are simulated seconds from the start of the match.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import signal
import time
from collections import deque
from typing import Any, Callable

from racbot.client.api import World
from racbot.client.game import Game
from racbot.client.referee import BALL_SEEN_S, PLACE_AGAIN_S, PUBLISH_HZ, Placer, game_state
from racbot.client.values import Named, RobotRef, check_kick, check_position, check_switch, check_velocity
from racbot.server.config import DIVISIONS, ControllerConfig, default_config, flatten
from racbot.server.controller import Controller, Snapshot
from racbot.server.geometry import VisionPose
from racbot.server.node import state_message
from racbot.sim.camera import CameraParams
from racbot.sim.contact import BallParams
from racbot.sim.field import FieldSim
from racbot.wire import codec as wire
from racbot.wire.commands import CommandError, Command, Dribble, Halt, Kick, SetPosition, SetVelocity, game_rule

STATE_RATE_HZ = 50.0       # a robot's state, as a robot process publishes it
COMMAND_LATENCY_S = 0.001  # a command reaches its robot's first tick this long after it was sent
TRUTH_RATE_HZ = 100.0      # ground truth read for the summary (HALT to still, collisions)
STILL_MPS = 0.01           # the real-time scrimmage's (client.scrimmage)
TOUCH_M, TOUCH_CLEAR_M = 0.185, 0.2
END_GRACE_S = 30.0         # the match ends this long after its duration at the latest, as in real time
FINAL_HALT_WAIT_S = 5.0    # after the final HALT, until every robot is still
LOCAL_SHARE_ROBOTS = 8     # with a worker: the field, referee and strategies cost about this many robots' ticks


def _control(controller: Controller, t: float, counts: tuple[int, int], kicked: int, vision: list[VisionPose],
             due: list[Command], torque_time: float | None, rule: str, snapshot: bool) -> tuple:
    """One robot's control tick: (left, right, brake, kick, dribble, accepted, rejected, error, snapshot)."""
    controller.obey(rule)
    try:
        result = controller.tick(t, counts, vision, due, kicked=kicked, torque_time_s=torque_time)
    except Exception as exc:
        reason = f"internal error in the control tick: {type(exc).__name__}: {exc}"[:300]
        controller.fault(t, reason)
        return 0.0, 0.0, True, None, False, 0, len(due), reason, None
    accepted = rejected = 0
    for ev in result.events:
        if ev.kind == "accepted":
            accepted += 1
        elif ev.kind == "rejected":
            rejected += 1
    return (result.torque_left_nm, result.torque_right_nm, result.brake, result.kick, result.dribble, accepted,
            rejected, None, result.snapshot if snapshot else None)


def _worker(conn: Any, config: ControllerConfig, count: int) -> None:
    """A second process's robots: ``count`` controllers ticked as the match asks, answered in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the match's to handle: it ends this one
    controllers = [Controller(config) for _ in range(count)]
    while (msg := conn.recv()) is not None:
        t, torque_time, rule, snapshot, items = msg
        conn.send([_control(controllers[i], t, counts, kicked, vision, due, torque_time, rule, snapshot)
                   for i, (counts, kicked, vision, due) in enumerate(items)])
    conn.close()


class LockstepError(RuntimeError):
    """A strategy asked for what simulated time cannot give (a call that waits for an answer)."""


def _waits(name: str) -> Callable[..., Any]:
    def refuse(self: "SimRobot", *_: Any, **__: Any) -> Any:
        raise LockstepError(f"{name}() waits for the robot's answer, and simulated time cannot pass while a "
                            f"strategy waits: use send_{name.removeprefix('set_')}() in a lockstep match")
    refuse.__name__ = name
    return refuse


class SimRobot(Named):
    """One robot as a strategy sees it in a lockstep match (the streaming half of ``client.robot.Robot``)."""

    set_position = _waits("set_position")
    set_velocity = _waits("set_velocity")
    kick = _waits("kick")
    dribble = _waits("dribble")
    halt = _waits("halt")

    def __init__(self, match: "Match", ref: RobotRef, config: ControllerConfig, local: bool = True) -> None:
        self._match = match
        self.ref = ref
        self.config = config
        self.controller = Controller(config) if local else None  # None: it runs in the worker process
        self.rule = "none"  # the game rule it obeys
        self.inbox: deque[tuple[float, Command]] = deque()
        self.vision: list[VisionPose] = []
        self.published: Snapshot | None = None  # the latest state "on the wire" (STATE_RATE_HZ)
        self._state: wire.State | None = None
        self.kicker_on = False  # the kicker armed or the dribbler on at the latest tick
        self.ticks = self.accepted = self.rejected = self.tick_errors = 0

    @property
    def state(self) -> wire.State | None:
        """The latest state the robot published (None before its first)."""
        snap = self.published
        if snap is None:
            return None
        if self._state is None or self._state.t != snap.t_s:
            loop = {"ticks": float(self.ticks), "rate_hz": self.config.control_rate_hz, "overruns": 0.0,
                    "tick_errors": float(self.tick_errors)}
            self._state = state_message(snap, self.ref.team, self.ref.id, 0.0, loop, self.rule)
        return self._state

    def _send(self, make: Callable[[int], Command]) -> int:
        seq = self._match.next_seq()
        try:
            command = make(seq)
        except CommandError as exc:  # what the robot would reject on decoding: answered, nothing sent
            self.rejected += 1
            self._match.rejections.append((self._match.now_s, str(self.ref), str(exc)))
            return seq
        self.inbox.append((self._match.now_s + self._match.command_latency_s, command))
        return seq

    def send_velocity(self, v: float, angle: float, *, ttl: float = wire.DEFAULT_TTL_S) -> int:
        check_velocity(v, angle, ttl)
        return self._send(lambda seq: SetVelocity(float(v), float(angle), seq=seq, ttl_s=float(ttl)))

    def send_position(self, x: float, y: float, h: float | None = None, *, v_max: float | None = None) -> int:
        check_position(x, y, h, v_max)
        return self._send(lambda seq: SetPosition(float(x), float(y), None if h is None else float(h),
                                                  None if v_max is None else float(v_max), seq=seq))

    def send_kick(self, speed: float, *, ttl: float = wire.DEFAULT_KICK_TTL_S) -> int:
        check_kick(speed, ttl)
        return self._send(lambda seq: Kick(float(speed), float(ttl), seq=seq))

    def send_halt(self) -> int:
        return self._send(lambda seq: Halt(seq=seq))

    def send_dribble(self, on: bool = True) -> int:
        check_switch(on)
        return self._send(lambda seq: Dribble(on, seq=seq))

    def get_config(self, timeout: float = 0.0) -> dict[str, Any]:
        return flatten(self.config)


class SimField:
    """The lockstep equivalent of :class:`racbot.client.api.Field`, for strategies and the referee."""

    def __init__(self, match: "Match") -> None:
        self._match = match

    def world(self) -> World:
        m = self._match
        robots = {ref: st for ref, robot in m.robots.items() if (st := robot.state) is not None}
        ball = m.ball_seen
        return World(robots, None if ball is None else (ball[0], ball[1]), None if ball is None else ball[2],
                     m.game_message)

    def robot(self, team: str, id: int) -> SimRobot:
        ref = RobotRef(team, id)
        if ref not in self._match.robots:
            raise ValueError(f"no robot {ref} in this match")
        return self._match.robots[ref]

    def robots(self, timeout: float = 0.0) -> list[RobotRef]:
        return sorted(self._match.robots)

    def game(self, timeout: float = 0.0) -> wire.GameState | None:
        return self._match.game_message


@dataclasses.dataclass
class Match:
    """Two teams, their strategies, the referee and the field on one simulated clock; :meth:`run` it."""

    blue: int
    yellow: int
    strategy_blue: type
    strategy_yellow: type
    duration_s: float = 120.0
    seed: int = 0
    division: str = "B"
    rate_hz: float | None = None
    kickoff_wait_s: float = 15.0
    command_latency_s: float = COMMAND_LATENCY_S
    physics_rate_hz: float = 1000.0
    # A second process ticks some robots' controllers while this one steps the field and ticks the
    # rest (the same results to the last bit: only where each controller runs differs).  None: one
    # when the machine has two cores or more and the match four robots or more.
    workers: int | None = None

    def __post_init__(self) -> None:
        for name in ("blue", "yellow"):
            if not 1 <= getattr(self, name) <= wire.MAX_ROBOT_ID + 1:
                raise ValueError(f"--{name} must be 1-{wire.MAX_ROBOT_ID + 1}, got {getattr(self, name)}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration_s!r}")
        if self.division not in DIVISIONS:
            raise ValueError(f"division must be one of {', '.join(DIVISIONS)}, got {self.division!r}")
        config = dataclasses.replace(default_config(), field=DIVISIONS[self.division])
        if self.rate_hz is not None:
            config = dataclasses.replace(config, control_rate_hz=float(self.rate_hz))
        ratio = self.physics_rate_hz / config.control_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"the control rate ({config.control_rate_hz:g} Hz) must divide the "
                             f"{self.physics_rate_hz:g} Hz physics")
        self.config = config
        self._steps_per_tick = int(round(ratio))
        refs = [RobotRef("blue", i) for i in range(self.blue)] + [RobotRef("yellow", i) for i in range(self.yellow)]
        self.sim = FieldSim([(r.team, r.id) for r in refs], robot_params=config.robot,
                            camera_params=dataclasses.replace(CameraParams(), cameras=4), seed=self.seed,
                            physics_rate_hz=self.physics_rate_hz, max_catch_up_s=1.0, field=config.field,
                            physics="mujoco", ball=BallParams())
        if self.workers is None:
            self.workers = 1 if (os.cpu_count() or 1) >= 2 and len(refs) >= 4 else 0
        if self.workers not in (0, 1):
            raise ValueError(f"workers must be 0 or 1, got {self.workers!r}")
        # This process steps the physics, the referee and the strategies, worth about six robots' ticks:
        # it keeps that many fewer than half of the robots, the worker the rest.
        local = len(refs) if not self.workers else max(0, (len(refs) - LOCAL_SHARE_ROBOTS) // 2)
        self.robots: dict[RobotRef, SimRobot] = {ref: SimRobot(self, ref, config, local=i < local)
                                                 for i, ref in enumerate(refs)}
        self.now_s = 0.0
        self._seq = 0
        self.rejections: list[tuple[float, str, str]] = []  # (t, robot, reason) of commands refused on sending
        self.ball_seen: tuple[float, float, float] | None = None  # (x, y, capture t) of the latest ball seen
        self.field = SimField(self)
        self.game = Game(config.field, self.duration_s, 0.0, kickoff_max_s=self.kickoff_wait_s)
        self.placer = Placer(self.field, self.game)
        self.game_message: wire.GameState | None = None
        self.strategies = {"blue": self.strategy_blue(self.field, "blue"),
                           "yellow": self.strategy_yellow(self.field, "yellow")}
        self.died: list[str] = []
        self.failure: str | None = None  # what a strategy raised, when one did
        self.wall_s = 0.0  # the run's wall time so far
        # What the summary counts, in ground truth.
        self.halt_still_s: list[float] = []
        self._halt_since: float | None = None
        self._counter: int | None = None
        self.collisions = 0
        self._touching: set[tuple[int, int]] = set()

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    # -- the referee ------------------------------------------------------------------------

    def _referee(self, now: float) -> None:
        ball = self.ball_seen
        seen = None if ball is None or now - ball[2] > BALL_SEEN_S else (ball[0], ball[1])
        for action in self.game.update(now, seen, self.placer.in_place()):
            if action.kind == "place_ball" and action.at is not None:
                self.sim.place_ball(*action.at)
                self.ball_seen = None  # the old sighting is not where the ball is now
            elif action.kind == "kickoff" and action.team is not None:
                self.placer.kickoff(action.team)
        self.game_message = game_state(self.game, 0.0)

    # -- ground truth for the summary ---------------------------------------------------------

    def _heard(self, now: float) -> None:
        """A new referee command: a HALT starts the clock to every robot still."""
        game = self.game
        if game.counter != self._counter:
            self._counter = game.counter
            if game.command == "HALT" and self._halt_since is None:
                self._halt_since = now
            elif game.command != "HALT":
                self._halt_since = None

    def _watch(self, now: float) -> None:
        world = self.sim.world
        assert world is not None
        poses = []
        fastest = 0.0
        for i in range(len(self.sim.keys)):
            pose, v, _w, _ = world.state(i)
            fastest = max(fastest, abs(v))
            poses.append((pose.x, pose.y))
        if self._halt_since is not None and fastest < STILL_MPS:
            self.halt_still_s.append(now - self._halt_since)
            self._halt_since = None
        for i, (xi, yi) in enumerate(poses):
            for j in range(i + 1, len(poses)):
                d = math.hypot(xi - poses[j][0], yi - poses[j][1])
                if d < TOUCH_M and (i, j) not in self._touching:
                    self._touching.add((i, j))
                    self.collisions += 1
                elif d > TOUCH_CLEAR_M:
                    self._touching.discard((i, j))

    # -- the match ----------------------------------------------------------------------------

    def _inputs(self, t: float, index: int, robot: SimRobot) -> tuple:
        """What a robot's tick at ``t`` takes: encoder counts, the last kick fired, its vision, the commands due."""
        due: list[Command] = []
        inbox = robot.inbox
        while inbox and inbox[0][0] <= t + 1e-12:
            due.append(inbox.popleft()[1])
        vision, robot.vision = robot.vision, []
        world = self.sim.world
        assert world is not None
        return world.encoder_counts(index), world.kicked[index], vision, due

    def _apply(self, key: tuple[str, int], robot: SimRobot, out: tuple) -> None:
        """A robot's tick (``_control``'s outcome) on the field: torques or brakes, kicker, answers, state."""
        sim = self.sim
        left, right, brake, kick, dribble, accepted, rejected, error, snap = out
        if error is not None:  # as a robot process does: this robot faults, the match goes on
            robot.tick_errors += 1
            robot.rejected += rejected
            sim.brake(key)
            return
        robot.ticks += 1
        if kick is not None or dribble or robot.kicker_on:
            sim.set_kicker(key, kick, dribble)
            robot.kicker_on = kick is not None or dribble
        if brake:
            sim.brake(key)
        else:
            sim.set_torque(key, left, right)
        robot.accepted += accepted
        robot.rejected += rejected
        if snap is not None:
            robot.published = snap

    def run(self, progress: Callable[[float], None] | None = None) -> dict[str, Any]:
        """Play the match to its end (the referee's final HALT, robots still) and return the summary."""
        sim, game = self.sim, self.game
        dt = 1.0 / self.physics_rate_hz
        spt = self._steps_per_tick
        tick_s = spt * dt
        state_every = max(1, round(self.config.control_rate_hz / STATE_RATE_HZ))
        truth_every = max(1, round(self.config.control_rate_hz / TRUTH_RATE_HZ))
        local = [((ref.team, ref.id), robot) for ref, robot in self.robots.items() if robot.controller is not None]
        remote = [((ref.team, ref.id), robot) for ref, robot in self.robots.items() if robot.controller is None]
        keyed = local + remote  # this process's robots first, then the worker's
        conn = process = None
        if remote:
            spawn = multiprocessing.get_context("spawn")  # no fork of a process holding MuJoCo's and numpy's state
            conn, child = spawn.Pipe()
            process = spawn.Process(target=_worker, args=(child, self.config, len(remote)), daemon=True,
                                    name="racbot-match-worker")
            process.start()
            child.close()
        by_key = {key: robot for key, robot in keyed}
        assert sim.world is not None
        index = sim.world.index  # (team, id) -> the robot's place in the MuJoCo world
        referee_period, next_referee, next_place_again = 1.0 / PUBLISH_HZ, 0.0, PLACE_AGAIN_S
        strategies = list(self.strategies.items())
        next_step = {team: 0.0 for team, _ in strategies}
        game.start(0.0)
        self.game_message = game_state(game, 0.0)
        limit = self.duration_s + END_GRACE_S
        end_at: float | None = None
        torque_time: float | None = None  # when the torque driving the wheels at this tick was computed
        driving: float | None = None      # ... and at the next one
        next_progress = 0.0
        try:
            k = 0
            started = time.perf_counter()
            while True:
                self.wall_s = time.perf_counter() - started
                t = k * tick_s
                self.now_s = t
                # The field stands at t, driven since the last tick by the torques of the tick before it.
                for frame in sim.camera.arrived(t):
                    for d in frame.detections:
                        robot = by_key.get(d.key[:2])
                        if robot is not None:
                            robot.vision.append(VisionPose(frame.t_capture_s, d.x, d.y, d.h))
                    if frame.balls:
                        bx, by = frame.balls[-1]
                        self.ball_seen = (bx, by, frame.t_capture_s)
                # Every robot's tick at t (under the game rule as the referee left it at the last tick),
                # while this process judges the game, lets the strategies decide and steps the field on
                # under the torques it already has: a tick's torques reach the motors one control period
                # later (as a robot process's reach the field's next wake), so the worker's robots and
                # this process's field run side by side, and the match is the same wherever each
                # controller runs.
                rule = game_rule(game.command, silent=False)
                snapshot = k % state_every == 0
                inputs = [self._inputs(t, index[key], robot) for key, robot in keyed]
                if remote:
                    try:
                        conn.send((t, torque_time, rule, snapshot, inputs[len(local):]))
                    except OSError as exc:  # the worker died between ticks (see the recv below)
                        self.died.append("lockstep worker")
                        self.failure = f"the lockstep worker process ended: {exc!r} (exit {process.exitcode})"
                        break
                if k % truth_every == 0:
                    self._watch(t)
                if t >= next_referee - 1e-12:
                    self._referee(t)
                    next_referee += referee_period
                if t >= next_place_again - 1e-12:
                    self.placer.place_again()
                    next_place_again += PLACE_AGAIN_S
                for team, strategy in strategies:
                    if t >= next_step[team] - 1e-12 and f"strategy {team}" not in self.died:
                        next_step[team] += 1.0 / float(strategy.rate_hz)
                        try:
                            strategy.step(self.field.world())
                        except Exception as exc:  # the real-time scrimmage ends when a strategy dies: so here
                            self.died.append(f"strategy {team}")
                            self.failure = f"strategy {team} raised {type(exc).__name__}: {exc}"
                self._heard(t)
                sim.advance(t + tick_s)
                outs = [_control(robot.controller, t, *inputs[i], torque_time, rule, snapshot)
                        for i, (_, robot) in enumerate(local)]
                if remote:
                    try:
                        outs += conn.recv()
                    except (EOFError, OSError) as exc:  # the worker died: the match ends, as it would without a robot
                        self.died.append("lockstep worker")
                        self.failure = f"the lockstep worker process ended: {exc!r} (exit {process.exitcode})"
                        break
                for (key, robot), out in zip(keyed, outs):
                    self._apply(key, robot, out)
                    robot.rule = rule
                torque_time = driving
                driving = t  # the torques just applied drive the wheels from the next tick
                if progress is not None and t >= next_progress:
                    next_progress = t + 1.0
                    progress(t)
                k += 1
                if self.died or t >= limit:
                    break
                if end_at is None and game.stage == "POST_GAME" and game.command == "HALT":
                    end_at = t + FINAL_HALT_WAIT_S
                if end_at is not None and (self._halt_since is None or t >= end_at):
                    break
        finally:
            if conn is not None and process is not None:
                try:
                    conn.send(None)
                except OSError:
                    pass
                process.join(10.0)
                if process.is_alive():
                    process.kill()
                conn.close()
        self.wall_s = time.perf_counter() - started
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """The match so far, with the real-time scrimmage's keys (``racbot scrimmage --json``)."""
        sim_s, wall_s = self.now_s, self.wall_s
        ref = self.game.summary()
        robots = {str(r.ref): {"ticks": r.ticks, "early_ticks": 0, "ticks_scheduled": r.ticks, "overruns": 0,
                               "lateness_p99_s": 0.0,
                               "commands_accepted": r.accepted, "commands_rejected": r.rejected,
                               "tick_errors": r.tick_errors}
                  for r in self.robots.values()}
        halts = self.halt_still_s
        return {
            "score": ref["score"],
            "goals": ref["goals"],
            "kickoffs": ref["kickoffs"],
            "kickoffs_reached": ref["kickoffs_reached"],
            "halts": len(halts),
            "halt_still_max_s": max(halts) if halts else None,
            "collisions": self.collisions,
            "commands_accepted": sum(r.accepted for r in self.robots.values()),
            "commands_rejected": sum(r.rejected for r in self.robots.values()),
            "processes_died": len(self.died),
            "died": list(self.died),
            "robots": robots,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "lockstep": True,
            "simulated_s": round(sim_s, 3),
            "wall_s": round(wall_s, 1),
            "speed_x_real_time": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        }
