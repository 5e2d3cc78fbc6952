"""The simulated field: many robot bodies and one overhead camera, on simulated time.

``FieldSim`` is the sans-clock core.  State: the *true* robots, with
``physics="ideal"`` one :class:`RobotBody` per robot key ``(team, id)``, each
alone on its ground, or with ``physics="mujoco"`` one MuJoCo world where
robots collide with each other and the walls (:mod:`racbot.sim.contact`);
one disturbance :class:`Script` per robot, the latest commanded torques (or braking, after ``brake(key)``), one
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

``racbot.sim.field_node`` serves it in real time over Zenoh (``racbot field``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from racbot.server.config import FieldParams, RobotParams, default_config
from racbot.server.drive import EncoderReading
from racbot.server.geometry import Pose, VisionPose
from racbot.sim.body import NO_EFFECTS, RobotBody
from racbot.sim.camera import Camera, CameraFrame, CameraParams
from racbot.sim.contact import BallParams, ContactParams, ContactPhysics
from racbot.sim.disturbances import BlockedWheel, CableDrag, Push, Script, WheelSlip
from racbot.sim.plant import IDEAL, Plant
from racbot.wire.keys import check_robot

if TYPE_CHECKING:  # the simulator needs no codec: it reads a decoded Disturb's fields
    from racbot.wire.codec import Disturb

RobotKey = tuple[str, int]

PHYSICS = ("ideal", "mujoco")  # one RobotBody a robot; or one MuJoCo world with contacts (sim.contact)

FORMATION_SPACING_M = 0.5  # between neighbours in a column, and between columns
FORMATION_X_M = 1.5  # |x| of each team's first column
FORMATION_COLUMN_SIZE = 9  # |y| <= 2 m: well inside the 6 m wide field


# --- robot lists and the starting formation -----------------------------------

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
                 odometry_noise_m2pm: float = 0.0, field: FieldParams | None = None,
                 physics: str = "ideal", contact: ContactParams | None = None, mjcf: str | None = None,
                 ball: BallParams | None = None, plant: Plant = IDEAL) -> None:
        self.keys: tuple[RobotKey, ...] = tuple(robots)
        if not self.keys:
            raise ValueError("FieldSim: need at least one robot")
        if len(set(self.keys)) != len(self.keys):
            raise ValueError("FieldSim: a robot is listed twice")
        for team, rid in self.keys:
            check_robot(team, rid)
        if not (physics_rate_hz > 0 and max_catch_up_s > 0):
            raise ValueError("FieldSim: physics_rate_hz and max_catch_up_s must be > 0")
        start = formation(self.keys) if poses is None else dict(poses)
        field = self.geometry = field or default_config().field
        for key in self.keys:
            if key not in start:
                raise ValueError(f"FieldSim: no initial pose for {key}")
            if not field.contains(start[key].x, start[key].y):
                raise ValueError(f"FieldSim: initial pose of {key} {start[key]} is off the field")
        # The plant (sim.plant) turns the model robot and camera into the true ones; the ideal one
        # changes nothing.  Its wheels act on the ideal physics' bodies (MuJoCo has contacts of its own).
        self.plant = plant
        params = plant.robot(robot_params or default_config().robot)
        camera_params = plant.camera(camera_params or CameraParams())
        odometry_noise_m2pm += plant.odometry_noise_m2pm  # independent random walks: variances add
        wheels = None if plant.wheels.ideal else plant.wheels
        if physics not in PHYSICS:
            raise ValueError(f"FieldSim: physics must be one of {', '.join(PHYSICS)}, got {physics!r}")
        self.physics = physics
        # Ideal: one RobotBody a robot, each on its own ground.  MuJoCo: one world with contacts.
        self.bodies: dict[RobotKey, RobotBody] = {}
        self.world: ContactPhysics | None = None
        if physics == "mujoco":
            self.world = ContactPhysics(self.keys, start, params, field, contact or ContactParams(),
                                        dt_s=1.0 / physics_rate_hz, odometry_noise_m2pm=odometry_noise_m2pm,
                                        seed=seed + 1, mjcf=mjcf, ball=ball)
        elif mjcf is not None or ball is not None:
            raise ValueError("FieldSim: a MuJoCo model or a ball needs physics='mujoco'")
        else:
            self.bodies = {key: RobotBody.at(params, start[key], odometry_noise_m2pm=odometry_noise_m2pm,
                                             seed=seed + 1 + i, wheels=wheels) for i, key in enumerate(self.keys)}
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

    def _check_key(self, key: RobotKey) -> None:
        if key not in self.scripts:
            raise ValueError(f"no robot {key} on this field (robots: {list(self.keys)})")

    def set_torque(self, key: RobotKey, left_nm: float, right_nm: float) -> None:
        """Command both wheel torques of one robot from now on (the motors saturate them)."""
        self._check_key(key)
        if not (math.isfinite(left_nm) and math.isfinite(right_nm)):
            raise ValueError(f"set_torque {key}: torques must be finite, got {left_nm!r}, {right_nm!r}")
        self.torques[key] = (float(left_nm), float(right_nm))
        self.braking.discard(key)

    def brake(self, key: RobotKey) -> None:
        """Stop one robot's wheels from now on, as its motor drivers would (until the next ``set_torque``)."""
        self._check_key(key)
        self.braking.add(key)

    def set_kicker(self, key: RobotKey, kick: tuple[int, float] | None, dribble: bool) -> None:
        """One robot's armed kick ``(id, speed m/s)`` (None: disarmed) and dribbler, from now on.

        Only a field with a ball (MuJoCo physics) has something to kick: on the
        ideal one the kicker never fires."""
        self._check_key(key)
        if self.world is not None:
            self.world.kicker(self.world.index[key], kick, dribble)

    def kicked(self, key: RobotKey) -> int:
        """The id of the last kick the robot's kicker fired (0: none)."""
        self._check_key(key)
        return self.world.kicked[self.world.index[key]] if self.world is not None else 0

    def encoder(self, key: RobotKey) -> tuple[int, int]:
        """Whole (left, right) encoder counts since the field started."""
        self._check_key(key)
        if self.world is not None:
            return self.world.encoder_counts(self.world.index[key])
        return self.bodies[key].encoder_counts

    def truth(self, key: RobotKey) -> tuple[Pose, float, float]:
        """True pose, forward speed (m/s) and yaw rate (rad/s)."""
        self._check_key(key)
        if self.world is not None:
            pose, v, w, _ = self.world.state(self.world.index[key])
            return pose, v, w
        body = self.bodies[key]
        return body.pose, body.state.v, body.state.w

    def ball(self) -> tuple[float, float, float, float]:
        """The ball's true x, y (m) and vx, vy (m/s); ValueError if the field has none."""
        if self.world is None:
            raise ValueError("this field has no ball (a ball needs physics='mujoco')")
        return self.world.ball()

    def place_ball(self, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Teleport the ball to (x, y) with velocity (vx, vy), as a referee's hand (or a kick) would."""
        if self.world is None:
            raise ValueError("this field has no ball (a ball needs physics='mujoco')")
        for name, value in (("x", x), ("y", y), ("vx", vx), ("vy", vy)):
            if not math.isfinite(value):
                raise ValueError(f"place_ball: {name} must be finite, got {value!r}")
        if not self.geometry.contains(x, y):
            raise ValueError(f"place_ball: ({x:.3f}, {y:.3f}) m is off the field")
        self.world.place_ball(x, y, vx, vy)

    def _ball_xy(self) -> tuple[float, float] | None:
        if self.world is None or self.world.ball_params is None:
            return None
        x, y, _, _ = self.world.ball()
        return x, y

    def _pose(self, key: RobotKey) -> Pose:
        return self.world.state(self.world.index[key])[0] if self.world is not None else self.bodies[key].pose

    def _camera_poses(self) -> dict[tuple[str, int, int], Pose]:
        return {(team, rid, self._epoch[(team, rid)]): self._pose((team, rid)) for team, rid in self.keys}

    def advance(self, now_s: float) -> None:
        """Step physics in whole substeps up to ``now_s``; an earlier ``now_s`` does nothing."""
        if not math.isfinite(now_s):
            raise ValueError(f"advance: now_s must be finite, got {now_s!r}")
        steps = math.floor(now_s * self._rate_hz + 1e-6) - self._step
        if steps <= 0:
            return
        skip = max(0, steps - self._max_catch_up_steps)
        dt, camera = self.dt_s, self.camera
        step, next_capture = self._step, camera.next_capture_s
        world = self.world
        if world is None:
            items = [(body, self.scripts[key], None if key in self.braking else self.torques[key])
                     for key, body in self.bodies.items()]
        else:
            world.command([None if key in self.braking else self.torques[key] for key in self.keys])
            scripted = [(i, self.scripts[key]) for i, key in enumerate(self.keys) if self.scripts[key].items]
        for step in range(step, step + steps - skip):
            t = step * dt
            if t >= next_capture:
                camera.step(t, self._camera_poses(), self._ball_xy())
                next_capture = camera.next_capture_s
            if world is not None:
                effects = None
                if scripted:
                    effects = [NO_EFFECTS] * len(self.keys)
                    for i, script in scripted:
                        effects[i] = script.effects(t, dt, world.state(i)[0])
                world.step(None, effects)
                continue
            for body, script, commanded in items:
                torque = body.holding_torques() if commanded is None else commanded
                if script.items:
                    body.step(dt, torque, script.effects(t, dt, body.pose))
                else:
                    body.step(dt, torque)
        self._step = step + 1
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
            camera.step(self.now_s, self._camera_poses(), self._ball_xy())
        for key, script in self.scripts.items():
            if script.items:
                self._prune(key)

    def arrived_frames(self, now_s: float) -> list[CameraFrame]:
        """Every camera frame that has arrived by ``now_s``; detections keyed ``(team, id)``."""
        return [dataclasses.replace(f, detections=tuple(dataclasses.replace(d, key=d.key[:2])
                                                        for d in f.detections))
                for f in self.camera.arrived(now_s)]

    def disturb(self, msg: Disturb, now_s: float) -> None:
        """Start ``msg`` on its robot at ``now_s`` (or at the physics time, if that is later)."""
        key = (msg.team, msg.id)
        self._check_key(key)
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
        else:  # pragma: no cover - Disturb.decode admits only the kinds above
            raise ValueError(f"unknown disturbance {msg.kind!r}")

    def _prune(self, key: RobotKey) -> None:
        """Drop the robot's disturbances that can no longer act (keeps ``Script.effects`` cheap)."""
        now = self.now_s
        items = self.scripts[key].items
        live = [d for d in items if (d.t_s if isinstance(d, Push) else d.t_end_s) > now]
        if len(live) != len(items):
            self.scripts[key] = Script(live)


# --- one robot's field, as its drive ---------------------------------------------------

class SimDrive:
    """A one-robot :class:`FieldSim` behind the drive interface (:mod:`racbot.server.drive`).

    ``racbot robot --drive sim`` runs a self-contained robot with it: each
    ``read(now)`` advances the field to ``now`` (the caller's clock; field
    time 0 at ``t0_s``; catching up as the field does, the camera restarted
    after a skip), ``vision(now)`` hands over the frames of this robot that
    have arrived, and ``write(..., brake=True)`` holds the wheels still.
    ``hold_s``: each written torque drives at most this long, then the wheels
    coast until the next (the motor drivers of ``racbot field`` do the same).
    """

    KEY: RobotKey = ("blue", 0)  # the robot's name on its private field

    def __init__(self, robot: RobotParams, start: Pose, t0_s: float, camera: CameraParams | None = None,
                 seed: int = 0, physics_rate_hz: float = 1000.0, max_catch_up_s: float = 0.05,
                 hold_s: float | None = None) -> None:
        self.field = FieldSim([self.KEY], {self.KEY: start}, robot_params=robot, camera_params=camera, seed=seed,
                              physics_rate_hz=physics_rate_hz, max_catch_up_s=max_catch_up_s)
        self.body = self.field.bodies[self.KEY]
        self._t0 = t0_s
        self.hold_s = hold_s
        self._coast_at: float | None = None  # field time the last torque stops driving
        self._driving_since: float | None = None  # when the torque driving the wheels was written
        self.last_data_s: float | None = None

    def read(self, now_s: float) -> EncoderReading:
        if self._coast_at is not None and now_s - self._t0 > self._coast_at:
            self.field.advance(self._coast_at)
            self.field.set_torque(self.KEY, 0.0, 0.0)
            self._coast_at = self._driving_since = None
        self.field.advance(now_s - self._t0)
        left, right = self.field.encoder(self.KEY)
        self.last_data_s = now_s
        return EncoderReading(self._t0 + self.field.now_s, left, right, self.field.kicked(self.KEY),
                              self._driving_since)

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False,
              kick: tuple[int, float] | None = None, dribble: bool = False) -> None:
        self.field.set_kicker(self.KEY, kick, dribble)
        if brake:
            self.field.brake(self.KEY)
            self._coast_at = self._driving_since = None
        else:
            self.field.set_torque(self.KEY, torque_left_nm, torque_right_nm)
            self._coast_at = None if self.hold_s is None else now_s - self._t0 + self.hold_s
            self._driving_since = now_s

    def vision(self, now_s: float) -> list[VisionPose]:
        out = []
        for frame in self.field.arrived_frames(now_s - self._t0):
            meas = frame.pose_of(self.KEY)
            if meas is not None:
                out.append(VisionPose(meas.t_capture_s + self._t0, meas.x, meas.y, meas.h))
        return out

    def close(self) -> None:
        pass
