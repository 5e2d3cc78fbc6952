"""The robot process: one robot's controller on the network, in real time.

This is the edge of the sans-I/O core: it owns the Zenoh session, the codec
and the clock (``time.time()``: UNIX seconds, the protocol's time base).
Zenoh callbacks never block and never raise: they append raw payloads to
bounded queues and wake the loop; the loop decodes them, ticks the
:class:`~racbot.server.controller.Controller` and publishes.

Subscriptions: this robot's ``cmd/*``, its team's and everyone's ``halt``,
and ``vision/*``.  Publications: ``state`` (50 Hz by default), ``event`` (one a
command, arrival, halt, timeout, fault), the ``alive`` liveliness token and
the ``config`` queryable.  A command that cannot be decoded or honoured is
answered with a ``rejected`` event and changes nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import signal
import sys
import threading
import time
from collections import deque
from typing import Callable

import zenoh

from racbot.client import wire
from racbot.client.net import NetConfig, add_net_args, event_publisher, net_from_args, open_session, stream_publisher
from racbot.server.commands import Command, VisionPose
from racbot.server.config import ConfigError, ControllerConfig, default_config, flatten, load_config, with_changes
from racbot.server.controller import COMMAND_NAMES, Controller, Event, Snapshot, TickResult
from racbot.server.drive import Drive, FieldDrive
from racbot.server.loop import RealTimeLoop

_INBOX = 256          # commands waiting for the next tick
_VISION_INBOX = 32    # vision frames waiting for the next tick
_SHUTDOWN_BRAKE_S = 2.5


class RobotNode:
    """One robot: controller, drive, Zenoh endpoints, real-time loop."""

    def __init__(self, net: NetConfig, team: str, robot_id: int, config: ControllerConfig,
                 drive_factory: Callable[[zenoh.Session, wire.Keys], Drive] | None = None,
                 state_rate_hz: float = 50.0, session: zenoh.Session | None = None) -> None:
        wire.check_robot(team, robot_id)
        self.team, self.id = team, robot_id
        self.keys = wire.Keys(net.prefix)
        self.config = config
        self.controller = Controller(config)
        self._own_session = session is None
        self.session = session if session is not None else open_session(net)
        factory = drive_factory or (lambda s, k: FieldDrive(s, k, team, robot_id))
        self.drive: Drive = factory(self.session, self.keys)
        self.loop = RealTimeLoop(config.control_rate_hz, self._tick)
        self._state_every = max(1, round(config.control_rate_hz / state_rate_hz))
        self._scheduled = 0
        self._inbox: deque[tuple[str, bytes]] = deque()
        self._vision: deque[bytes] = deque(maxlen=_VISION_INBOX)
        self._pending_config: deque[ControllerConfig] = deque(maxlen=4)
        self._waiting: list[Command] = []  # decoded before the drive's first encoder reading
        self._lock = threading.Lock()
        self.dropped_commands = 0
        self.rejected = 0
        self.bad_frames = 0
        self._vision_latency: deque[float] = deque(maxlen=600)
        self.last_snapshot: Snapshot | None = None
        self.stop = threading.Event()

        k, s = self.keys, self.session
        self._state_pub = stream_publisher(s, k.state(team, robot_id))
        self._event_pub = event_publisher(s, k.event(team, robot_id))
        self._subs = [
            s.declare_subscriber(f"{k.prefix}/robot/{team}/{robot_id}/cmd/*", self._on_command),
            s.declare_subscriber(k.team_halt(team), self._on_command),
            s.declare_subscriber(k.all_halt(), self._on_command),
            s.declare_subscriber(k.vision("*"), self._on_vision),
        ]
        self._queryable = s.declare_queryable(k.config(team, robot_id), self._on_config)
        self._token = s.liveliness().declare_token(k.alive(team, robot_id))

    # -- Zenoh callbacks: hand over and return ---------------------------------

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            payload = sample.payload.to_bytes()
            with self._lock:
                if len(self._inbox) >= _INBOX:
                    self.dropped_commands += 1
                    return
                self._inbox.append((name, payload))
            self.loop.wake.set()
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"robot {self.team}/{self.id}: command callback failed: {exc!r}", file=sys.stderr)

    def _on_vision(self, sample: zenoh.Sample) -> None:
        try:
            self._vision.append(sample.payload.to_bytes())
            self.loop.wake.set()  # fuse it now rather than up to a period later
        except Exception as exc:
            print(f"robot {self.team}/{self.id}: vision callback failed: {exc!r}", file=sys.stderr)

    def _on_config(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                changes = wire.decode_config_set(payload)
                new = with_changes(self.config, changes) if changes else self.config
            except (wire.DecodeError, ConfigError) as exc:
                query.reply(query.key_expr, wire.encode_config_reply(False, flatten(self.config), str(exc)))
                return
            if changes:
                self.config = new
                self._pending_config.append(new)
            query.reply(query.key_expr, wire.encode_config_reply(True, flatten(new),
                                                                 "applied" if changes else ""))
        except Exception as exc:
            print(f"robot {self.team}/{self.id}: config callback failed: {exc!r}", file=sys.stderr)

    # -- the loop ------------------------------------------------------------------

    def _drain(self, now_s: float) -> tuple[list[Command], list[wire.Event]]:
        commands: list[Command] = []
        rejections: list[wire.Event] = []
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
        for name, payload in items:
            try:
                commands.append(wire.decode_command(name, payload))
            except wire.DecodeError as exc:
                self.rejected += 1
                rejections.append(wire.Event(now_s, "rejected", exc.seq, exc.reason, name))
        return commands, rejections

    def _vision_poses(self) -> tuple[list[VisionPose], list[float]]:
        """This robot's detections in the waiting frames, and the frames' send times."""
        poses, sent = [], []
        while self._vision:
            try:
                frame = wire.VisionFrame.decode(self._vision.popleft())
            except wire.DecodeError:
                self.bad_frames += 1
                continue
            for d in frame.robots:
                if d.team == self.team and d.id == self.id:
                    poses.append(VisionPose(frame.t_capture, d.x, d.y, d.h))
                    sent.append(frame.t_sent)
        return poses, sent

    def _tick(self, early: bool) -> None:
        now = time.time()
        while self._pending_config:
            self.controller.reconfigure(self._pending_config.popleft())
        commands, rejections = self._drain(now)
        for ev in rejections:
            self._event_pub.put(ev.encode())
        commands = self._waiting + commands
        reading = self.drive.read(now)
        if reading is None:  # no encoder yet: nothing to control, commands wait
            self._waiting = commands
            return
        self._waiting = []
        vision, sent = self._vision_poses()
        vision += self.drive.vision(now)
        result = self.controller.tick(now, (reading.left, reading.right), vision, commands,
                                      encoder_time_s=reading.t_s)
        self.drive.write(now, result.torque_left_nm, result.torque_right_nm)
        if sent:  # vision-to-estimate: frame sent -> estimate updated and torques out (same host clock)
            done = time.time()
            self._vision_latency.extend(done - t for t in sent)
        self.last_snapshot = result.snapshot
        self._publish_events(result, commands)
        if not early:
            self._scheduled += 1
            if self._scheduled % self._state_every == 0:
                self._publish_state(result.snapshot)

    def _publish_events(self, result: TickResult, commands: list[Command]) -> None:
        # The controller answers each command in order, with other events after.
        names = iter(_name(c) for c in commands)
        for ev in result.events:
            command = next(names, None) if ev.kind in ("accepted", "rejected") else None
            if ev.kind == "rejected":
                self.rejected += 1
            self._event_pub.put(_wire_event(ev, command).encode())

    def _publish_state(self, snap: Snapshot) -> None:
        self._state_pub.put(self.state_message(snap).encode())

    def state_message(self, snap: Snapshot) -> wire.State:
        ref = snap.reference
        est = snap.estimator
        target = None if snap.target is None else (snap.target.x, snap.target.y, snap.target.h)
        loop = self.loop.stats().as_dict()
        loop["dropped_commands"] = self.dropped_commands
        loop["bad_frames"] = self.bad_frames
        if self._vision_latency:
            lat = sorted(self._vision_latency)
            loop["vision_to_estimate_p50"] = lat[len(lat) // 2]
            loop["vision_to_estimate_p99"] = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
        return wire.State(
            t=snap.t_s, team=self.team, id=self.id, mode=snap.mode.value,
            pose=(snap.pose.x, snap.pose.y, snap.pose.h), vel=(snap.v_mps, snap.w_radps), target=target,
            localized=snap.localized, cov=snap.covariance, ref=(ref.x, ref.y, ref.h, ref.v, ref.w),
            error=(snap.error.x, snap.error.y, snap.error.h), vel_desired=(snap.v_desired_mps, snap.w_desired_radps),
            torque=(snap.torque_left_nm, snap.torque_right_nm), theta_v=snap.theta_v, theta_w=snap.theta_w,
            arrived=snap.arrived, vision_age=snap.vision_age_s,
            gating={"applied": est.frames_applied, "outliers": est.outliers_rejected, "too_late": est.too_late,
                    "out_of_order": est.out_of_order, "resets": est.resets},
            loop=loop,
        )

    # -- lifetime ----------------------------------------------------------------------

    def run(self) -> None:
        """Run until ``stop`` is set, then brake, publish a last state and leave."""
        self.loop.run(self.stop)
        self._brake_and_hold()

    def _brake_and_hold(self) -> None:
        with self._lock:
            self._inbox.clear()
            self._inbox.append(("halt", wire.encode_halt()))
        end = time.monotonic() + _SHUTDOWN_BRAKE_S
        stopped = threading.Event()
        while time.monotonic() < end:
            self._tick(False)
            snap = self.last_snapshot
            if snap is None or snap.mode.value in ("halted", "idle", "fault"):
                break
            stopped.wait(self.loop.period_s)
        if self.last_snapshot is not None:
            self._publish_state(self.last_snapshot)
        self.drive.write(time.time(), 0.0, 0.0)

    def close(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()
        for sub in self._subs:
            sub.undeclare()
        self.drive.close()
        self._state_pub.undeclare()
        self._event_pub.undeclare()
        self.loop.wake.close()
        if self._own_session:
            self.session.close()


def _name(command: Command) -> str:
    return COMMAND_NAMES[type(command)]


def _wire_event(ev: Event, command: str | None) -> wire.Event:
    return wire.Event(ev.t_s, ev.kind, ev.seq, ev.reason, command)


# --- racbot robot ---------------------------------------------------------------------

def add_robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--team", required=True, choices=wire.TEAMS)
    p.add_argument("--id", type=int, required=True, help=f"robot id 0-{wire.MAX_ROBOT_ID}")
    p.add_argument("--drive", choices=("field", "sim"), default="field",
                   help="field: wheels simulated by `racbot field`; sim: a self-contained simulated robot")
    p.add_argument("--config", metavar="FILE.toml", help="robot config (default: the shipped robot)")
    p.add_argument("--rate", type=float, help="control rate in Hz (default: the config's, 500)")
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "H"), default=(0.0, 0.0, 0.0),
                   help="start pose of the --drive sim body (m, m, rad)")
    p.add_argument("--seed", type=int, default=0)
    add_net_args(p)


def main(args: argparse.Namespace) -> int:
    try:
        wire.check_robot(args.team, args.id)
        config = load_config(args.config) if args.config else default_config()
        if args.rate:
            config = dataclasses.replace(config, control_rate_hz=float(args.rate))
    except (ValueError, OSError) as exc:
        print(f"racbot robot: {exc}", file=sys.stderr)
        return 2
    net = net_from_args(args)
    factory = None
    if args.drive == "sim":
        from racbot.server.geometry import Pose
        from racbot.sim.drive import SimDrive
        start = Pose(*args.start)
        t0 = time.time()
        factory = lambda s, k: SimDrive(config.robot, start, t0, seed=args.seed)  # noqa: E731
    # Zenoh callbacks run on other threads: let the control loop take the GIL back
    # within 0.5 ms instead of Python's default 5 ms.
    sys.setswitchinterval(0.0005)
    node = RobotNode(net, args.team, args.id, config, drive_factory=factory)
    # Everything built so far lives as long as the process: keep it out of the
    # cyclic collector so its full passes stay short inside the loop.
    gc.collect()
    gc.freeze()

    def request_stop(*_: object) -> None:
        node.stop.set()
        node.loop.wake.set()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    print(f"robot {args.team}/{args.id}: {config.control_rate_hz:.0f} Hz, drive {args.drive}, "
          f"prefix {net.prefix}", file=sys.stderr, flush=True)
    try:
        node.run()
    finally:
        node.close()
    print(f"robot {args.team}/{args.id}: stopped", file=sys.stderr, flush=True)
    return 0
