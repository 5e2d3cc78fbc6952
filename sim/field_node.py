"""The simulated field in real time: ``FieldSim`` served over Zenoh (the process ``racbot field``).

``FieldNode`` is the real-time edge of :class:`racbot.sim.field.FieldSim`::

    sim/<team>/<id>/torque --> [FieldSim, advanced every 2 ms] --> sim/<team>/<id>/encoder  (every wake)
    sim/<team>/torques ----->        |                 --> sim/<team>/encoders      (every wake)
    sim/disturb ---(bounded queue)-->        |                 --> sim/<team>/<id>/truth    (50 Hz)
    sim/ball/place --(same queue)--->        |                 --> sim/ball/truth           (50 Hz, with --ball)
                                              `--------------> --> vision/<camera>          (as frames arrive)

A process hosting several robots of a team sends their torques as one
Torques a tick and reads one Encoders a wake; each encoder key is only
published while someone subscribes to it.  Torques hold until replaced, or for their ``hold`` when they carry one
(then the wheels coast), but the node is also the robots' motor drivers: a
robot whose torques stop for ``torque_timeout_s`` (its process died or
hangs) is braked to a stop, and held, until torques resume; a Torque with
``brake`` set (a robot in fault) brakes and holds the same way.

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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, add_net_args, net_from_args, open_session, stream_publisher
from racbot.server.config import DIVISIONS, FieldParams, RobotParams, default_config
from racbot.server.geometry import Pose
from racbot.server.loop import add_nice_arg, run_ahead
from racbot.sim.camera import CameraParams
from racbot.sim.contact import BallParams, field_mjcf
from racbot.sim.field import PHYSICS, FieldSim, RobotKey
from racbot.sim.plant import IDEAL, PLANTS, Plant
from racbot.wire.keys import parse_robots

# The motor drivers brake after this long without a torque: 125 ticks at 500 Hz.
# Robot processes sharing 2 cores with a field, a viewer and a browser were
# seen to stall ~150 ms; a dead one is still stopped within ~0.4 s.
TORQUE_TIMEOUT_S = 0.25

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
                 physics: str = "ideal", mjcf: str | None = None, ball: bool = False, cameras: int | None = None,
                 field: FieldParams | None = None, clock: Callable[[], float] = time.time,
                 plant: Plant = IDEAL) -> None:
        camera = dataclasses.replace(camera_params or CameraParams(), rate_hz=vision_rate_hz)
        if cameras is not None:
            camera = dataclasses.replace(camera, cameras=cameras)
        if vision_latency_s is not None:
            camera = dataclasses.replace(camera, latency_s=vision_latency_s)
        if vision_noise_m is not None:
            camera = dataclasses.replace(camera, sigma_m=vision_noise_m)
        if net.mode == "client" and not net.connect and not net.zenoh_config:
            raise ValueError("a field that only listens must be a Zenoh router or peer, not a client "
                             "(e.g. NetConfig(listen=..., connect=(), mode='router'))")
        self.sim = FieldSim(robots, poses=poses, robot_params=robot_params, camera_params=camera, seed=seed,
                            physics=physics, mjcf=mjcf, ball=BallParams() if ball else None, field=field,
                            plant=plant)
        self.has_ball = ball
        self.net, self.keys = net, wire.Keys(net.prefix)
        self.robots = self.sim.keys
        self._period_s, self._truth_period_s, self._clock = wake_period_s, 1.0 / truth_rate_hz, clock
        self._lock = threading.Lock()
        if not torque_timeout_s > 0:
            raise ValueError(f"torque_timeout_s must be > 0 s, got {torque_timeout_s!r}")
        self._torque_timeout_s = torque_timeout_s
        # Every key present from the start: callbacks replace values, never resize the dict.
        # (left N·m, right N·m, time.monotonic() of receipt, brake, hold s or inf, kick, dribble,
        # the Torque's own t); never received: -inf.
        self._torques: dict[RobotKey, tuple[float, float, float, bool, float, tuple[int, float] | None, bool,
                                            float]] = {
            key: (0.0, 0.0, -math.inf, False, math.inf, None, False, 0.0) for key in self.robots}
        # The t of the Torque driving each robot's wheels (None: coasting or braked), echoed in its Encoder.
        self._driving: dict[RobotKey, float | None] = {key: None for key in self.robots}
        self._kickers: dict[RobotKey, tuple[tuple[int, float] | None, bool]] = {key: (None, False)
                                                                               for key in self.robots}
        self._trips = 0
        self._read = {key: False for key in self.robots}  # whether someone subscribes to each robot's encoder key
        self._tripped: set[RobotKey] = set()  # braked by the watchdog (not merely silent since the start)
        self._disturbs: queue.Queue[wire.Disturb | wire.PlaceBall] = queue.Queue(maxsize=disturb_queue)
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
            teams = sorted({team for team, _ in self.robots})
            self._subs += [self.session.declare_subscriber(k.sim_torques(team), self._torques_callback(team))
                           for team in teams]
            self._subs.append(self.session.declare_subscriber(k.sim_disturb(), self._on_disturb))
            self._encoder_pubs = {key: stream_publisher(self.session, k.sim_encoder(*key), realtime=True)
                                  for key in self.robots}
            # A team's robots hosted together read one Encoders a wake: (publisher, that team's robots).
            self._team_encoder_pubs = [(stream_publisher(self.session, k.sim_encoders(team), realtime=True),
                                        [key for key in self.robots if key[0] == team]) for team in teams]
            self._truth_pubs = {key: stream_publisher(self.session, k.sim_truth(*key), realtime=True)
                                for key in self.robots}
            self._vision_pubs = {c: stream_publisher(self.session, k.vision(c), realtime=True)
                                 for c in range(camera.camera, camera.camera + camera.cameras)}
            self._ball_pub = None
            if ball:
                self._ball_pub = stream_publisher(self.session, k.sim_ball_truth(), realtime=True)
                self._subs.append(self.session.declare_subscriber(k.sim_ball_place(), self._on_place_ball))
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
                self._store(key, wire.Torque.decode(sample.payload.to_bytes()), time.monotonic())
            except Exception:
                self._count_bad()
        return on_torque

    def _store(self, key: RobotKey, tq: wire.Torque, received: float) -> None:
        """One atomic store of a robot's newest Torque, received then; the loop reads the newest."""
        self._torques[key] = (tq.left, tq.right, received, tq.brake,
                              math.inf if tq.hold is None else tq.hold, tq.kick, tq.dribble, tq.t)

    def _torques_callback(self, team: str) -> Callable[[object], None]:
        def on_torques(sample) -> None:  # a Zenoh thread: never raise
            try:
                bundle = wire.Torques.decode(sample.payload.to_bytes())
                received = time.monotonic()
                ours = [((team, rid), tq) for rid, tq in bundle.robots]
                if not all(key in self._torques for key, _ in ours):
                    raise ValueError("a robot not on this field")  # (the whole bundle, as a bad entry is)
                for key, tq in ours:
                    self._store(key, tq, received)
            except Exception:
                self._count_bad()
        return on_torques

    def _on_disturb(self, sample) -> None:  # a Zenoh thread: never raise
        self._enqueue(sample, wire.Disturb.decode, lambda msg: (msg.team, msg.id) in self.sim.keys)

    def _on_place_ball(self, sample) -> None:  # a Zenoh thread: never raise
        self._enqueue(sample, wire.PlaceBall.decode, lambda msg: self.sim.geometry.contains(*msg.pos))

    def _enqueue(self, sample, decode: Callable[[bytes], object], acceptable: Callable[[object], bool]) -> None:
        """Queue a decoded message for the loop, or count it bad (undecodable, or not for this field)."""
        try:
            msg = decode(sample.payload.to_bytes())
            ok = acceptable(msg)
        except Exception:
            ok = False
        if not ok:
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
                    if isinstance(msg, wire.PlaceBall):
                        sim.place_ball(*msg.pos, *msg.vel)
                    else:
                        sim.disturb(msg, now_s)
                except ValueError:  # e.g. a negative drag force: ignore it like a bad payload
                    self._count_bad()
            sim.advance(now_s)
            t_sim = self.t0_unix + sim.now_s
            # Only to whoever listens: a process hosting several robots reads its team's bundle, one
            # hosting one robot that robot's own key (each check costs under a µs; each put tens).
            for pub, keys in self._team_encoder_pubs:
                if pub.matching_status.matching:
                    pub.put(wire.Encoders(t_sim, tuple((key[1], self._encoder(key, t_sim)) for key in keys)).encode())
            for key, pub in self._encoder_pubs.items():
                matching = pub.matching_status.matching
                if matching:
                    pub.put(self._encoder(key, t_sim).encode())
                if matching != self._read[key]:  # said, so that a robot's log and the field's can be matched up
                    self._read[key] = matching
                    print(f"field: {key[0]}/{key[1]}'s encoder key is {'read' if matching else 'no longer read'} "
                          "on its own", file=sys.stderr, flush=True)
            frames = sim.arrived_frames(now_s)
            for f in frames:
                self._vision_pubs[f.camera].put(wire.VisionFrame(
                    f.frame, f.camera, self.t0_unix + f.t_capture_s, now_unix,
                    tuple(wire.Detection(d.key[0], d.key[1], d.x, d.y, d.h, 1.0) for d in f.detections),
                    tuple(wire.BallDetection(x, y, 1.0) for x, y in f.balls),
                ).encode())
            if sim.now_s >= next_truth_s:
                next_truth_s = max(next_truth_s + self._truth_period_s, sim.now_s)
                for (team, rid), pub in self._truth_pubs.items():
                    pose, v, w = sim.truth((team, rid))
                    pub.put(wire.Truth(t_sim, team, rid, (pose.x, pose.y, pose.h), (v, w)).encode())
                if self._ball_pub is not None:
                    x, y, vx, vy = sim.ball()
                    self._ball_pub.put(wire.BallTruth(t_sim, (x, y), (vx, vy)).encode())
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

    def _encoder(self, key: RobotKey, t_sim: float) -> wire.Encoder:
        left, right = self.sim.encoder(key)
        return wire.Encoder(t_sim, left, right, self.sim.kicked(key), self._driving[key])

    def _apply_torques(self, now_mono: float) -> None:
        """The motor drivers: fresh torques drive the wheels, held ones past their ``hold`` coast, stale ones brake.

        The kicker and dribbler follow the newest Torque while it is fresh; a stale one disarms them."""
        sim, timeout = self.sim, self._torque_timeout_s
        driving = self._driving
        for key, (left, right, received, brake, hold, kick, dribble, sent) in self._torques.items():
            age = now_mono - received
            driving[key] = sent if age <= timeout and not brake and age <= hold else None
            kicker = (kick, dribble) if age <= timeout else (None, False)
            if kicker != self._kickers[key]:
                self._kickers[key] = kicker
                sim.set_kicker(key, *kicker)
            if age <= timeout:
                if key in self._tripped:
                    self._tripped.discard(key)
                    print(f"field: {key[0]}/{key[1]} torques resumed", file=sys.stderr, flush=True)
                if brake:
                    if key not in sim.braking:
                        sim.brake(key)
                elif age <= hold:
                    sim.set_torque(key, left, right)
                else:
                    sim.set_torque(key, 0.0, 0.0)  # held past its hold: the wheels coast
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
        for entity in [*self._subs, *self._encoder_pubs.values(), *(pub for pub, _ in self._team_encoder_pubs),
                       *self._truth_pubs.values(),
                       *self._vision_pubs.values(), self._token, *([self._ball_pub] if self._ball_pub else [])]:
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
    p.add_argument("--division", choices=tuple(DIVISIONS), default="B",
                   help="the SSL field: A (12 x 9 m, goals 1.8 m) or B (9 x 6 m, goals 1 m; the default)")
    p.add_argument("--cameras", type=int, choices=(1, 4), default=1,
                   help="cameras watching the field: 1, or 4 with overlapping quadrants as SSL-Vision's (ids 0-3 on "
                        "vision/0 ... vision/3; a robot near a centre line is in two frames, near the centre in four)")
    p.add_argument("--vision-latency", type=float, default=None, metavar="S",
                   help=f"capture-to-arrival delay (default {CameraParams().latency_s})")
    p.add_argument("--vision-noise", type=float, default=None, metavar="M",
                   help=f"position noise std per axis (default {CameraParams().sigma_m})")
    p.add_argument("--torque-timeout", type=float, default=TORQUE_TIMEOUT_S, metavar="S",
                   help="brake a robot's wheels when its torques stop for this long, as a motor "
                        f"driver's watchdog would (default {TORQUE_TIMEOUT_S})")
    p.add_argument("--physics", choices=PHYSICS, default="ideal",
                   help="ideal: each robot alone on its ground, the controller's own equations; mujoco: one "
                        "MuJoCo world with friction-limited wheels, robot-robot and wall contact (default ideal)")
    p.add_argument("--plant", choices=tuple(PLANTS), default="ideal",
                   help="the robots' true body and the camera: the controller's own model (ideal), or a real "
                        "robot's wheel and wheelbase errors, slip, finite grip, back-EMF, a slower motor, odometry "
                        "noise, camera bias, stamp jitter and mis-identifications (realistic; sim/plant.py; the "
                        "network adds the delays).  Default ideal")
    p.add_argument("--write-model", metavar="FILE.xml",
                   help="with --physics mujoco: write the MJCF model of this field to FILE.xml and exit")
    p.add_argument("--ball", action="store_true",
                   help="with --physics mujoco: put the SSL ball on the centre spot; the camera sees it, its "
                        "truth goes out on sim/ball/truth, and sim/ball/place moves it")
    p.add_argument("--model", metavar="FILE.xml",
                   help="with --physics mujoco: simulate this MJCF model (e.g. one written by --write-model "
                        "and edited) instead of the one built from the robot config")
    add_nice_arg(p, "the physics and the camera")
    add_net_args(p, listen_default=True)


def main(args: argparse.Namespace) -> int:
    """Run the field until SIGINT or SIGTERM; 2 on bad arguments, 1 if the network cannot be joined."""
    try:
        robots = parse_robots(args.robots)
        if args.ball and args.physics != "mujoco":
            raise ValueError("--ball needs contact physics: add --physics mujoco")
        if args.write_model:
            return _write_model(robots, args)
        mjcf = None
        if args.model:
            if args.physics != "mujoco":
                raise ValueError("--model is a MuJoCo model: add --physics mujoco")
            try:
                mjcf = Path(args.model).read_text()
            except OSError as exc:
                raise ValueError(f"cannot read {args.model}: {exc.strerror}") from None
        net = net_from_args(args, listen_default=True)
        niceness = run_ahead(args.nice)  # before the session's threads start: they inherit it
        node = FieldNode(net, robots, seed=args.seed, vision_rate_hz=args.vision_rate,
                         vision_latency_s=args.vision_latency, vision_noise_m=args.vision_noise,
                         torque_timeout_s=args.torque_timeout, physics=args.physics, mjcf=mjcf,
                         ball=args.ball, cameras=args.cameras, field=DIVISIONS[args.division],
                         plant=PLANTS[args.plant])
    except ValueError as exc:  # includes ConfigError
        print(f"racbot field: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # zenoh.ZError and friends: an endpoint in use, a bad config file
        if "in use" in str(exc) and net.listen:
            print(f"racbot field: {_who_listens(net)}", file=sys.stderr)
        else:
            print(f"racbot field: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        where = (f"listening on {', '.join(net.listen)}" if net.listen else f"connecting to {', '.join(net.connect)}")
        count = f"{len(robots)} robot" + ("" if len(robots) == 1 else "s")
        print(f"field: {count}, {where}, prefix {net.prefix}, {niceness}", file=sys.stderr, flush=True)
        node.run(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        node.close()
    return 0


def _write_model(robots: Sequence[RobotKey], args: argparse.Namespace) -> int:
    if args.physics != "mujoco":
        raise ValueError("--write-model writes the MuJoCo model: add --physics mujoco")
    cfg = default_config()
    try:
        Path(args.write_model).write_text(field_mjcf(robots, cfg.robot, DIVISIONS[args.division],
                                                     ball=BallParams() if args.ball else None))
    except OSError as exc:
        raise ValueError(f"cannot write {args.write_model}: {exc.strerror}") from None
    print(f"field: wrote the MuJoCo model of {len(robots)} robots to {args.write_model}", file=sys.stderr)
    return 0


def _who_listens(net: NetConfig) -> str:
    """What holds the field's endpoint: another field (its ``sim/alive`` token answers) or something else."""
    where = ", ".join(net.listen)
    try:
        probe = open_session(NetConfig(connect=net.listen, prefix=net.prefix, zenoh_config=net.zenoh_config))
    except Exception:
        probe = None
    if probe is not None:
        try:
            alive = any(getattr(r, "ok", None) is not None
                        for r in probe.liveliness().get(wire.Keys(net.prefix).sim_alive(), timeout=1.0))
        finally:
            probe.close()
        if alive:
            return (f"a field already runs at {where} (prefix {net.prefix}): stop it first, "
                    "or start this one with --listen tcp/127.0.0.1:PORT")
    return f"{where} is in use by another program: start the field with --listen tcp/127.0.0.1:PORT"
