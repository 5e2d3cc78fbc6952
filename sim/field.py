"""The simulated field: many robot bodies, one overhead camera, served over Zenoh.

``FieldSim`` is the sans-clock core.  State: one :class:`RobotBody` (the
*true* robot) and one disturbance :class:`Script` per robot key ``(team,
id)``, the latest commanded torques (or braking, after ``brake(key)``), one
shared :class:`Camera` and the physics step count.  Inputs:
``set_torque(key, left, right)`` (N·m), ``brake(key)``,
``disturb(msg, now_s)`` and ``advance(now_s)``, which steps every body at
``physics_rate_hz`` (fixed 1 ms substeps) from the last time to ``now_s``,
catching up at most ``max_catch_up_s`` and counting the rest in
``skipped_s`` (the robots stand still through skipped time, and the camera,
restarted after it, sends nothing of it; frames then in flight are lost and
counted in ``frames_lost``).  Outputs:
``encoder(key)`` (whole counts), ``truth(key)`` (pose, v m/s, w rad/s) and
``arrived_frames(now_s)`` (camera frames, detections keyed ``(team, id)``).
Time starts at 0 s; nothing here reads a clock or touches the network.

``FieldNode`` is the real-time edge (the process ``racbot field``)::

    sim/<team>/<id>/torque --> [FieldSim, advanced every 2 ms] --> sim/<team>/<id>/encoder  (every wake)
    sim/disturb ---(bounded queue)-->        |                 --> sim/<team>/<id>/truth    (50 Hz)
                                              `--------------> --> vision/<camera>          (as frames arrive)

Torques hold until replaced, but the node is also the robots' motor
drivers: a robot whose torques stop for ``torque_timeout_s`` (its process died
or hangs) is braked to a stop, and held, until torques resume.

Its clock is ``time.time()``: sim time ``t`` is UNIX time ``t0 + t``, so
every stamp on the wire is UNIX seconds as the protocol says.  Wakes are
paced on ``time.monotonic()`` deadlines so a wall-clock step cannot stall
the loop; if the wall clock steps back, ``t0`` is moved so sim time never
does.  Units: metres, radians, seconds, newtons.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from racbot.client import wire
from racbot.client.net import NetConfig, add_net_args, net_from_args, open_session, stream_publisher
from racbot.server.config import FieldParams, RobotParams, default_config
from racbot.server.geometry import Pose
from racbot.sim.camera import Camera, CameraParams, VisionFrame
from racbot.sim.disturbances import BlockedWheel, CableDrag, Push, Script, WheelSlip
from racbot.sim.robot import RobotBody

RobotKey = tuple[str, int]

# The motor drivers brake after this long without a torque: 125 ticks at 500 Hz.
# Robot processes sharing 2 cores with a field, a viewer and a browser were
# seen to stall ~150 ms; a dead one is still stopped within ~0.4 s.
TORQUE_TIMEOUT_S = 0.25
FORMATION_SPACING_M = 0.5  # between neighbours in a column, and between columns
FORMATION_X_M = 1.5  # |x| of each team's first column
FORMATION_COLUMN_SIZE = 9  # |y| <= 2 m: well inside the 6 m wide field


# --- robot lists and the starting formation -----------------------------------

def parse_robots(spec: str) -> list[RobotKey]:
    """``"blue:0-2,yellow:0"`` -> ``[("blue", 0), ("blue", 1), ("blue", 2), ("yellow", 0)]``."""
    keys: list[RobotKey] = []
    items = [item.strip() for item in spec.split(",")]
    if not any(items):
        raise ValueError("robots: empty list (expected e.g. 'blue:0-2,yellow:0')")
    for item in items:
        team, sep, ids = (part.strip() for part in item.partition(":"))
        if not sep or not ids:
            raise ValueError(f"robots: {item!r} is not TEAM:ID or TEAM:FIRST-LAST (e.g. 'blue:0-2')")
        if team not in wire.TEAMS:
            raise ValueError(f"robots: unknown team {team!r} in {item!r} (teams: {', '.join(wire.TEAMS)})")
        first, dash, last = (part.strip() for part in ids.partition("-"))
        if not first.isdigit() or (dash and not last.isdigit()):
            raise ValueError(f"robots: bad id or range {ids!r} in {item!r} (expected N or N-M)")
        lo, hi = int(first), int(last) if dash else int(first)
        for rid in (lo, hi):
            if rid > wire.MAX_ROBOT_ID:
                raise ValueError(f"robots: id {rid} in {item!r} is outside 0-{wire.MAX_ROBOT_ID}")
        if hi < lo:
            raise ValueError(f"robots: range {ids!r} in {item!r} runs backwards")
        for rid in range(lo, hi + 1):
            if (team, rid) in keys:
                raise ValueError(f"robots: {team}:{rid} is listed twice")
            keys.append((team, rid))
    return keys


def formation(robots: Iterable[RobotKey]) -> dict[RobotKey, Pose]:
    """Blue on the left half facing +x, yellow on the right facing −x, 0.5 m apart in y.

    Each team fills columns of up to 9 robots (in id order) centred on y = 0,
    the first at |x| = 1.5 m and each further one 0.5 m nearer its own goal.
    """
    out: dict[RobotKey, Pose] = {}
    for team, side, heading in (("blue", -1.0, 0.0), ("yellow", 1.0, math.pi)):
        ids = sorted(rid for t, rid in robots if t == team)
        for j, rid in enumerate(ids):
            col, row = divmod(j, FORMATION_COLUMN_SIZE)
            in_col = min(FORMATION_COLUMN_SIZE, len(ids) - col * FORMATION_COLUMN_SIZE)
            y = (row - (in_col - 1) / 2) * FORMATION_SPACING_M
            out[(team, rid)] = Pose(side * (FORMATION_X_M + col * FORMATION_SPACING_M), y, heading)
    return out


# --- the sans-clock core -------------------------------------------------------------

class FieldSim:
    """Every simulated robot of the field and the camera that watches them, on one clock."""

    def __init__(self, robots: Iterable[RobotKey], poses: Mapping[RobotKey, Pose] | None = None,
                 robot_params: RobotParams | None = None, camera_params: CameraParams | None = None,
                 scripts: Mapping[RobotKey, Script] | None = None, seed: int = 0,
                 physics_rate_hz: float = 1000.0, max_catch_up_s: float = 0.05,
                 odometry_noise_m2pm: float = 0.0, field: FieldParams | None = None) -> None:
        self.keys: tuple[RobotKey, ...] = tuple(robots)
        if not self.keys:
            raise ValueError("FieldSim: need at least one robot")
        if len(set(self.keys)) != len(self.keys):
            raise ValueError("FieldSim: a robot is listed twice")
        for team, rid in self.keys:
            wire.check_robot(team, rid)
        if not (physics_rate_hz > 0 and max_catch_up_s > 0):
            raise ValueError("FieldSim: physics_rate_hz and max_catch_up_s must be > 0")
        start = formation(self.keys) if poses is None else dict(poses)
        field = field or default_config().field
        for key in self.keys:
            if key not in start:
                raise ValueError(f"FieldSim: no initial pose for {key}")
            if not field.contains(start[key].x, start[key].y):
                raise ValueError(f"FieldSim: initial pose of {key} {start[key]} is off the field")
        params = robot_params or default_config().robot
        self.bodies = {key: RobotBody.at(params, start[key], odometry_noise_m2pm=odometry_noise_m2pm,
                                         seed=seed + 1 + i) for i, key in enumerate(self.keys)}
        self.scripts = {key: Script((scripts or {}).get(key, Script()).items) for key in self.keys}
        self.camera = Camera(camera_params or CameraParams(), seed=seed)
        self.torques: dict[RobotKey, tuple[float, float]] = {key: (0.0, 0.0) for key in self.keys}
        self.braking: set[RobotKey] = set()  # robots whose motor drivers hold the wheels still
        self.dt_s = 1.0 / physics_rate_hz
        self._rate_hz = physics_rate_hz
        self._max_catch_up_steps = max(1, round(max_catch_up_s * physics_rate_hz))
        self._step = 0
        self.skipped_s = 0.0
        # The camera knows a robot by (team, id, epoch): ``clear`` starts a new
        # epoch, which carries none of the old occlusion windows.
        self._epoch = {key: 0 for key in self.keys}
        self._hides: dict[RobotKey, list[tuple[float, float]]] = {key: [] for key in self.keys}
        self._seed, self._restarts = seed, 0
        self.frames_lost = 0  # frames in flight when a skip restarted the camera

    @property
    def now_s(self) -> float:
        """The time the bodies have been stepped to."""
        return self._step * self.dt_s

    def _body(self, key: RobotKey) -> RobotBody:
        try:
            return self.bodies[key]
        except KeyError:
            raise ValueError(f"no robot {key} on this field (robots: {list(self.keys)})") from None

    def set_torque(self, key: RobotKey, left_nm: float, right_nm: float) -> None:
        """Command both wheel torques of one robot from now on (the motors saturate them)."""
        self._body(key)
        if not (math.isfinite(left_nm) and math.isfinite(right_nm)):
            raise ValueError(f"set_torque {key}: torques must be finite, got {left_nm!r}, {right_nm!r}")
        self.torques[key] = (float(left_nm), float(right_nm))
        self.braking.discard(key)

    def brake(self, key: RobotKey) -> None:
        """Stop one robot's wheels from now on, as its motor drivers would (until the next ``set_torque``)."""
        self._body(key)
        self.braking.add(key)

    def encoder(self, key: RobotKey) -> tuple[int, int]:
        """Whole (left, right) encoder counts since the field started."""
        return self._body(key).encoder_counts

    def truth(self, key: RobotKey) -> tuple[Pose, float, float]:
        """True pose, forward speed (m/s) and yaw rate (rad/s)."""
        body = self._body(key)
        return body.pose, body.state.v, body.state.w

    def _camera_poses(self) -> dict[tuple[str, int, int], Pose]:
        return {(team, rid, self._epoch[(team, rid)]): body.pose for (team, rid), body in self.bodies.items()}

    def advance(self, now_s: float) -> None:
        """Step physics in whole substeps up to ``now_s``; an earlier ``now_s`` does nothing."""
        if not math.isfinite(now_s):
            raise ValueError(f"advance: now_s must be finite, got {now_s!r}")
        steps = math.floor(now_s * self._rate_hz + 1e-6) - self._step
        if steps <= 0:
            return
        skip = max(0, steps - self._max_catch_up_steps)
        dt, camera = self.dt_s, self.camera
        items = [(body, self.scripts[key], None if key in self.braking else self.torques[key])
                 for key, body in self.bodies.items()]
        for _ in range(steps - skip):
            t = self._step * dt
            if t >= camera.next_capture_s:
                camera.step(t, self._camera_poses())
            for body, script, commanded in items:
                torque = body.holding_torques() if commanded is None else commanded
                if script.items:
                    body.step(dt, torque, script.effects(t, dt, body.pose))
                else:
                    body.step(dt, torque)
            self._step += 1
        if skip:
            # The robots stand still through skipped time and nothing is seen:
            # a fresh camera starts at the new time (the old one would capture
            # every missed instant at once), and frames in flight are lost.
            self._step += skip
            self.skipped_s += skip * dt
            self.frames_lost += camera.in_flight()
            self._restarts += 1
            camera = self.camera = Camera(camera.params, seed=self._seed + self._restarts)
            for key, windows in self._hides.items():
                windows[:] = [(a, b) for a, b in windows if b > self.now_s]
                for a, b in windows:
                    camera.occlude(key + (self._epoch[key],), a, b)
        if self.now_s >= camera.next_capture_s:
            camera.step(self.now_s, self._camera_poses())
        for key in self.keys:
            if self.scripts[key].items:
                self._prune(key)

    def arrived_frames(self, now_s: float) -> list[VisionFrame]:
        """Every camera frame that has arrived by ``now_s``; detections keyed ``(team, id)``."""
        return [dataclasses.replace(f, detections=tuple(dataclasses.replace(d, key=d.key[:2])
                                                        for d in f.detections))
                for f in self.camera.arrived(now_s)]

    def disturb(self, msg: wire.Disturb, now_s: float) -> None:
        """Start ``msg`` on its robot at ``now_s`` (or at the physics time, if that is later)."""
        key = (msg.team, msg.id)
        self._body(key)
        start = max(now_s, self.now_s)
        end = start + msg.duration
        script = self.scripts[key]
        if msg.kind == "block_wheel":
            script.add(BlockedWheel(msg.side, start, end))  # type: ignore[arg-type]
        elif msg.kind == "hide":
            self.camera.occlude(key + (self._epoch[key],), start, end)
            self._hides[key][:] = [(a, b) for a, b in self._hides[key] if b > self.now_s] + [(start, end)]
        elif msg.kind == "push":
            # Strictly after the physics time, so the very next substep applies it.
            script.add(Push(max(start, self.now_s + self.dt_s / 2), msg.ix, msg.iy))
        elif msg.kind == "drag":
            if msg.force < 0:
                raise ValueError(f"drag: force must be >= 0 N (it pulls towards the anchor), got {msg.force!r}")
            script.add(CableDrag(msg.force, msg.anchor[0], msg.anchor[1], start, end))
        elif msg.kind == "slip":
            script.add(WheelSlip(msg.side, msg.ratio, start, end))  # type: ignore[arg-type]
        elif msg.kind == "clear":
            self.scripts[key] = Script()
            self._epoch[key] += 1
            self._hides[key].clear()
        else:  # pragma: no cover - wire.Disturb.decode admits only the kinds above
            raise ValueError(f"unknown disturbance {msg.kind!r}")

    def _prune(self, key: RobotKey) -> None:
        """Drop the robot's disturbances that can no longer act (keeps ``Script.effects`` cheap)."""
        now = self.now_s
        items = self.scripts[key].items
        live = [d for d in items if (d.t_s if isinstance(d, Push) else d.t_end_s) > now]
        if len(live) != len(items):
            self.scripts[key] = Script(live)


# --- the real-time node -----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class NodeStats:
    """Counters since the node started."""

    wakes: int
    overruns: int  # wakes that found their deadline already a whole period past
    bad_payloads: int  # torque or disturb payloads that did not decode, or named no robot here
    disturbs_dropped: int  # disturb messages lost to a full queue
    skipped_s: float  # sim time not simulated because the loop fell behind
    frames_sent: int
    frames_lost: int  # frames in flight when a skip restarted the camera
    watchdog_trips: int  # times a robot's torques stopped for torque_timeout_s and its wheels were braked


class FieldNode:
    """``FieldSim`` in real time on a Zenoh session; ``run(stop)`` in one thread, then ``close()``."""

    def __init__(self, net: NetConfig, robots: Sequence[RobotKey], seed: int = 0, vision_rate_hz: float = 60.0,
                 vision_latency_s: float | None = None, vision_noise_m: float | None = None,
                 camera_params: CameraParams | None = None, robot_params: RobotParams | None = None,
                 poses: Mapping[RobotKey, Pose] | None = None, wake_period_s: float = 0.002,
                 truth_rate_hz: float = 50.0, disturb_queue: int = 64, torque_timeout_s: float = TORQUE_TIMEOUT_S,
                 clock: Callable[[], float] = time.time) -> None:
        camera = dataclasses.replace(camera_params or CameraParams(), rate_hz=vision_rate_hz)
        if vision_latency_s is not None:
            camera = dataclasses.replace(camera, latency_s=vision_latency_s)
        if vision_noise_m is not None:
            camera = dataclasses.replace(camera, sigma_m=vision_noise_m)
        if net.mode == "client" and not net.connect and not net.zenoh_config:
            raise ValueError("a field that only listens must be a Zenoh router or peer, not a client "
                             "(e.g. NetConfig(listen=..., connect=(), mode='router'))")
        self.sim = FieldSim(robots, poses=poses, robot_params=robot_params, camera_params=camera, seed=seed)
        self.net, self.keys = net, wire.Keys(net.prefix)
        self.robots = self.sim.keys
        self._period_s, self._truth_period_s, self._clock = wake_period_s, 1.0 / truth_rate_hz, clock
        self._lock = threading.Lock()
        if not torque_timeout_s > 0:
            raise ValueError(f"torque_timeout_s must be > 0 s, got {torque_timeout_s!r}")
        self._torque_timeout_s = torque_timeout_s
        # Every key present from the start: callbacks replace values, never resize the dict.
        # (left N·m, right N·m, time.monotonic() of receipt); never received: -inf.
        self._torques: dict[RobotKey, tuple[float, float, float]] = {
            key: (0.0, 0.0, -math.inf) for key in self.robots}
        self._trips = 0
        self._tripped: set[RobotKey] = set()  # braked by the watchdog (not merely silent since the start)
        self._disturbs: queue.Queue[wire.Disturb] = queue.Queue(maxsize=disturb_queue)
        self._bad = self._dropped = self._wakes = self._overruns = self._frames = 0
        self._closing = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self.ready = threading.Event()  # set once run() has started its clock
        self.t0_unix = math.nan
        self.session = open_session(net)
        try:
            k = self.keys
            self._subs = [self.session.declare_subscriber(k.sim_torque(*key), self._torque_callback(key))
                          for key in self.robots]
            self._subs.append(self.session.declare_subscriber(k.sim_disturb(), self._on_disturb))
            self._encoder_pubs = {key: stream_publisher(self.session, k.sim_encoder(*key), realtime=True)
                                  for key in self.robots}
            self._truth_pubs = {key: stream_publisher(self.session, k.sim_truth(*key), realtime=True)
                                for key in self.robots}
            self._vision_pub = stream_publisher(self.session, k.vision(camera.camera), realtime=True)
            self._token = self.session.liveliness().declare_token(k.sim_alive())
        except BaseException:
            self.session.close()
            raise

    def _count_bad(self) -> None:
        with self._lock:
            self._bad += 1

    def _torque_callback(self, key: RobotKey) -> Callable[[object], None]:
        def on_torque(sample) -> None:  # a Zenoh thread: never raise
            try:
                tq = wire.Torque.decode(sample.payload.to_bytes())
                self._torques[key] = (tq.left, tq.right, time.monotonic())  # one atomic store; the loop reads the newest
            except Exception:
                self._count_bad()
        return on_torque

    def _on_disturb(self, sample) -> None:  # a Zenoh thread: never raise
        try:
            msg = wire.Disturb.decode(sample.payload.to_bytes())
            if (msg.team, msg.id) not in self.sim.bodies:
                raise ValueError("no such robot here")
        except Exception:
            self._count_bad()
            return
        try:
            self._disturbs.put_nowait(msg)
        except queue.Full:
            with self._lock:
                self._dropped += 1

    def stats(self) -> NodeStats:
        with self._lock:
            return NodeStats(self._wakes, self._overruns, self._bad, self._dropped, self.sim.skipped_s, self._frames,
                             self.sim.frames_lost, self._trips)

    def run(self, stop: threading.Event) -> None:
        """Serve the field until ``stop`` is set (or ``close()`` is called)."""
        self._idle.clear()
        try:
            self._loop(stop)
        finally:
            self._idle.set()

    def _loop(self, stop: threading.Event) -> None:
        sim, clock, period = self.sim, self._clock, self._period_s
        self.t0_unix = clock() - sim.now_s
        next_truth_s = sim.now_s
        deadline = time.monotonic()
        self.ready.set()
        while not (stop.is_set() or self._closing.is_set()):
            now_unix = clock()
            if now_unix - self.t0_unix < sim.now_s:  # the wall clock stepped back
                self.t0_unix = now_unix - sim.now_s
            now_s = now_unix - self.t0_unix
            self._apply_torques(time.monotonic())
            while True:
                try:
                    msg = self._disturbs.get_nowait()
                except queue.Empty:
                    break
                try:
                    sim.disturb(msg, now_s)
                except ValueError:  # e.g. a negative drag force: ignore it like a bad payload
                    self._count_bad()
            sim.advance(now_s)
            t_sim = self.t0_unix + sim.now_s
            for key, pub in self._encoder_pubs.items():
                left, right = sim.encoder(key)
                pub.put(wire.Encoder(t_sim, left, right).encode())
            frames = sim.arrived_frames(now_s)
            for f in frames:
                self._vision_pub.put(wire.VisionFrame(
                    f.frame, f.camera, self.t0_unix + f.t_capture_s, now_unix,
                    tuple(wire.Detection(d.key[0], d.key[1], d.x, d.y, d.h, 1.0) for d in f.detections),
                ).encode())
            if sim.now_s >= next_truth_s:
                next_truth_s = max(next_truth_s + self._truth_period_s, sim.now_s)
                for (team, rid), pub in self._truth_pubs.items():
                    pose, v, w = sim.truth((team, rid))
                    pub.put(wire.Truth(t_sim, team, rid, (pose.x, pose.y, pose.h), (v, w)).encode())
            deadline += period
            lag = time.monotonic() - deadline
            with self._lock:
                self._wakes += 1
                self._frames += len(frames)
                if lag > period:
                    self._overruns += 1
            if lag > period:
                deadline += lag  # fell behind: restart the schedule from now, do not burst
            else:
                time.sleep(max(0.0, -lag))

    def _apply_torques(self, now_mono: float) -> None:
        """The motor drivers' watchdog: fresh torques drive the wheels, stale ones brake them."""
        sim, timeout = self.sim, self._torque_timeout_s
        for key, (left, right, received) in self._torques.items():
            if now_mono - received <= timeout:
                if key in self._tripped:
                    self._tripped.discard(key)
                    print(f"field: {key[0]}/{key[1]} torques resumed", file=sys.stderr, flush=True)
                sim.set_torque(key, left, right)
            elif key not in sim.braking:
                sim.brake(key)
                if received > -math.inf:
                    self._tripped.add(key)
                    with self._lock:
                        self._trips += 1
                    print(f"field: {key[0]}/{key[1]} sent no torque for {timeout * 1e3:.0f} ms: "
                          "its wheels are braked until torques resume", file=sys.stderr, flush=True)

    def close(self) -> None:
        """Stop ``run`` if it is still going, undeclare everything and close the session."""
        self._closing.set()
        self._idle.wait(timeout=1.0)
        if self.session.is_closed():
            return
        for entity in [*self._subs, *self._encoder_pubs.values(), *self._truth_pubs.values(),
                       self._vision_pub, self._token]:
            try:
                entity.undeclare()
            except Exception:  # already gone with the session: nothing left to release
                pass
        self.session.close()

    def __enter__(self) -> "FieldNode":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# --- racbot field ------------------------------------------------------------------------------

def add_field_args(p: argparse.ArgumentParser) -> None:
    """The options of ``racbot field``."""
    p.add_argument("--robots", required=True, metavar="SPEC",
                   help="robots to simulate, e.g. blue:0-2,yellow:0 (teams blue, yellow; ids 0-15)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the camera and the bodies (default 0)")
    p.add_argument("--vision-rate", type=float, default=60.0, metavar="HZ", help="camera frame rate (default 60)")
    p.add_argument("--vision-latency", type=float, default=None, metavar="S",
                   help=f"capture-to-arrival delay (default {CameraParams().latency_s})")
    p.add_argument("--vision-noise", type=float, default=None, metavar="M",
                   help=f"position noise std per axis (default {CameraParams().sigma_m})")
    p.add_argument("--torque-timeout", type=float, default=TORQUE_TIMEOUT_S, metavar="S",
                   help="brake a robot's wheels when its torques stop for this long, as a motor "
                        f"driver's watchdog would (default {TORQUE_TIMEOUT_S})")
    add_net_args(p, listen_default=True)


def main(args: argparse.Namespace) -> int:
    """Run the field until SIGINT or SIGTERM; 2 on bad arguments, 1 if the network cannot be joined."""
    try:
        robots = parse_robots(args.robots)
        net = net_from_args(args, listen_default=True)
        node = FieldNode(net, robots, seed=args.seed, vision_rate_hz=args.vision_rate,
                         vision_latency_s=args.vision_latency, vision_noise_m=args.vision_noise,
                         torque_timeout_s=args.torque_timeout)
    except ValueError as exc:  # includes ConfigError
        print(f"racbot field: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # zenoh.ZError and friends: an endpoint in use, a bad config file
        print(f"racbot field: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        where = (f"listening on {', '.join(net.listen)}" if net.listen else f"connecting to {', '.join(net.connect)}")
        count = f"{len(robots)} robot" + ("" if len(robots) == 1 else "s")
        print(f"field: {count}, {where}, prefix {net.prefix}", file=sys.stderr, flush=True)
        node.run(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        node.close()
    return 0
