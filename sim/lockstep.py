"""Lockstep runner: one controller against one simulated robot, on simulated time.

The robot lives on a one-robot :class:`~racbot.sim.field.FieldSim` (the same
physics, ideal or MuJoCo, and camera stepping as ``racbot field``): every ``physics_rate_hz /
control_rate_hz`` physics steps (1 kHz by default) the controller ticks with
the encoder counts, the vision frames that have *arrived* by then and the
commands due, and its torques drive the body until the next tick.  Nothing
waits on a wall clock: a run goes as fast as the CPU allows and is
deterministic for a seed.

The run is recorded at the control rate in a :class:`Trace` of numpy arrays
(ground truth, estimate, reference, velocities, torques, adaptive parameters)
plus the vision samples and the controller's events.
"""

from __future__ import annotations

import math
from array import array
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from racbot.wire.commands import Command
from racbot.server.config import ControllerConfig, RobotParams
from racbot.server.controller import Controller, ControllerEvent, Mode, Snapshot
from racbot.server.geometry import Pose
from racbot.sim.body import BodyState, RobotBody
from racbot.sim.camera import Camera, CameraParams
from racbot.sim.contact import BallParams
from racbot.sim.disturbances import Script
from racbot.sim.field import FieldSim
from racbot.sim.plant import IDEAL, Plant

ROBOT_KEY = ("blue", 0)

_TRACE_COLUMNS = (
    "t", "x", "y", "h", "v", "w",
    "est_x", "est_y", "est_h", "ref_x", "ref_y", "ref_h", "ref_v", "ref_w",
    "v_meas", "w_meas", "v_d", "w_d", "tau_l", "tau_r", "saturation",
    "theta_v1", "theta_v2", "theta_v3", "theta_w1", "theta_w2", "theta_w3",
    "sigma_xy", "terminal",
)
_NO_ESTIMATE = (math.nan, math.nan, math.nan)
_MODE_NAMES = {mode: mode.value for mode in Mode}  # cheaper than ``.value`` every tick


@dataclass
class Trace:
    """A recorded run: one row per control tick (``columns``), vision samples, events."""

    columns: dict[str, np.ndarray]
    modes: list[str]
    vision: np.ndarray  # rows: t_capture, x, y, h, outlier(0/1)
    events: list[ControllerEvent]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def index_at(self, t_s: float) -> int:
        return int(min(np.searchsorted(self.columns["t"], t_s), len(self.columns["t"]) - 1))

    def events_of(self, kind: str) -> list[ControllerEvent]:
        return [e for e in self.events if e.kind == kind]


@dataclass
class Lockstep:
    """A controller, a body, a camera and a disturbance script on one clock."""

    config: ControllerConfig
    initial_pose: Pose
    camera_params: CameraParams = field(default_factory=CameraParams)
    true_robot: RobotParams | None = None
    script: Script = field(default_factory=Script)
    seed: int = 0
    physics_rate_hz: float = 1000.0
    odometry_noise_m2pm: float = 0.0
    known_start: bool = False
    physics: str = "ideal"  # or "mujoco": the FieldSim's physics (sim.contact)
    ball: BallParams | None = None  # a ball on the centre spot (MuJoCo physics only)
    # Torques (and brakes) reach the motors this long after the tick that computed them, as
    # over a loaded machine's network or a motor board's serial link (0: at once).
    torque_delay_s: float = 0.0
    # The encoder counts the controller gets were sampled this long before its tick (stamped
    # with their sample time, as a networked drive's are).
    encoder_delay_s: float = 0.0
    # How the true robot and camera differ from the controller's model (sim.plant); its
    # delays add to the two above.
    plant: Plant = IDEAL

    def __post_init__(self) -> None:
        ratio = self.physics_rate_hz / self.config.control_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("physics_rate_hz must be a whole multiple of the control rate")
        for name in ("torque_delay_s", "encoder_delay_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
        self._steps_per_tick = int(round(ratio))
        self.torque_delay_s += self.plant.torque_delay_s
        self.encoder_delay_s += self.plant.encoder_delay_s
        self.field = FieldSim([ROBOT_KEY], {ROBOT_KEY: self.initial_pose},
                              robot_params=self.true_robot or self.config.robot, camera_params=self.camera_params,
                              scripts={ROBOT_KEY: self.script}, seed=self.seed, physics_rate_hz=self.physics_rate_hz,
                              max_catch_up_s=1.0, odometry_noise_m2pm=self.odometry_noise_m2pm,
                              field=self.config.field, physics=self.physics, ball=self.ball, plant=self.plant)
        self.controller = Controller(self.config, initial_pose=self.initial_pose if self.known_start else None)
        self._commands: list[tuple[float, Command]] = []
        # What crosses from one ``run`` call to the next, so a run in chunks is the run in one call:
        # torques (and brakes) on their way to the motors, (due, left, right) or (due, None, None);
        # the encoder samples the controller has yet to get (sampled at, counts, the tick whose torque
        # drove the wheels then); the tick whose torque drives the wheels now (None: braked); whether
        # the kicker was armed or the dribbler on at the last tick.
        self._in_flight: deque[tuple[float, float, float] | tuple[float, None, None]] = deque()
        self._samples: deque[tuple[float, tuple[int, int], float | None]] = deque()
        self._driving: float | None = None
        self._kicker_on = False

    @property
    def body(self) -> RobotBody:
        return self.field.bodies[ROBOT_KEY]

    @property
    def camera(self) -> Camera:
        return self.field.camera

    def schedule(self, t_s: float, command: Command) -> None:
        """Deliver ``command`` at the first control tick at or after ``t_s``."""
        self._commands.append((t_s, command))
        self._commands.sort(key=lambda item: item[0])

    @property
    def now_s(self) -> float:
        return self.field.now_s

    def run(self, duration_s: float, on_tick: Callable[[Snapshot], None] | None = None,
            progress: Callable[[float], None] | None = None) -> Trace:
        """Run for ``duration_s`` of simulated time and return the trace."""
        dt = 1.0 / self.physics_rate_hz
        rows = array("d")  # the trace, row after row of len(_TRACE_COLUMNS) floats
        modes: list[str] = []
        vision_rows: list[tuple[float, float, float, float, float]] = []
        events: list[ControllerEvent] = []
        sim, controller, commands, spt = self.field, self.controller, self._commands, self._steps_per_tick
        body = sim.bodies.get(ROBOT_KEY)
        truth = BodyState()  # a MuJoCo world's robot, copied out each tick
        next_progress = 0.0
        kicker_on = self._kicker_on
        delay = self.torque_delay_s
        in_flight = self._in_flight
        encoder_delay = self.encoder_delay_s
        samples = self._samples
        driving = self._driving
        start = round(sim.now_s / dt)
        end = start + int(round(duration_s * self.physics_rate_hz))
        for step in range(-(-start // spt) * spt, end, spt):  # every tick in [start, end)
            t = step * dt
            while in_flight and in_flight[0][0] <= t + 1e-12:  # delayed torques land on their own step
                driving = self._land(in_flight.popleft(), delay)
            sim.advance(t)
            vision = []
            for frame in sim.arrived_frames(t):
                for det in frame.detections:
                    if det.key == ROBOT_KEY:
                        vision.append(frame.pose_of(ROBOT_KEY))
                        vision_rows.append((frame.t_capture_s, det.x, det.y, det.h, float(det.outlier)))
            due = []
            while commands and commands[0][0] <= t + 1e-12:
                due.append(commands.pop(0)[1])
            if encoder_delay > 0.0:
                samples.append((t, sim.encoder(ROBOT_KEY), driving))
                while len(samples) > 1 and samples[1][0] <= t - encoder_delay + 1e-12:
                    samples.popleft()
                sampled_s, counts, driven_by = samples[0]
                result = controller.tick(t, counts, vision, due, encoder_time_s=sampled_s,
                                         kicked=sim.kicked(ROBOT_KEY), torque_time_s=driven_by)
            else:
                result = controller.tick(t, sim.encoder(ROBOT_KEY), vision, due, kicked=sim.kicked(ROBOT_KEY),
                                         torque_time_s=driving)
            if result.kick is not None or result.dribble or kicker_on:
                sim.set_kicker(ROBOT_KEY, result.kick, result.dribble)
                kicker_on = result.kick is not None or result.dribble
            # A fault asks the motor drivers to hold the wheels (TickResult.brake).
            if delay > 0.0:
                in_flight.append((t + delay, None, None) if result.brake
                                 else (t + delay, result.torque_left_nm, result.torque_right_nm))
            elif result.brake:
                sim.brake(ROBOT_KEY)
                driving = None
            else:
                sim.set_torque(ROBOT_KEY, result.torque_left_nm, result.torque_right_nm)
                driving = t
            if result.events:
                events.extend(result.events)
            snap = result.snapshot
            if body is None:
                pose, truth.v, truth.w = sim.truth(ROBOT_KEY)
                truth.x, truth.y, truth.h = pose
            rows.extend(_row(t, truth if body is None else body.state, snap))
            modes.append(_MODE_NAMES[snap.mode])
            if on_tick is not None:
                on_tick(snap)
            if progress is not None and t >= next_progress:
                progress(t)
                next_progress = t + 1.0
        while in_flight and in_flight[0][0] < end * dt - 1e-12:  # those due before the run ends, as in one run
            driving = self._land(in_flight.popleft(), delay)
        self._driving, self._kicker_on = driving, kicker_on
        sim.advance(end * dt)
        table = np.ascontiguousarray(np.frombuffer(rows, dtype=float).reshape(-1, len(_TRACE_COLUMNS)).T)
        columns = dict(zip(_TRACE_COLUMNS, table))
        vision = np.array(vision_rows) if vision_rows else np.zeros((0, 5))
        return Trace(columns, modes, vision, events)

    def _land(self, torque: tuple[float, float, float] | tuple[float, None, None], delay_s: float) -> float | None:
        """A delayed torque (or brake) reaches the motors at its due time: the tick whose torque drives now."""
        due_s, left, right = torque
        self.field.advance(due_s)
        if left is None or right is None:
            self.field.brake(ROBOT_KEY)
            return None
        self.field.set_torque(ROBOT_KEY, left, right)
        return due_s - delay_s


def _row(t: float, s: BodyState, snap: Snapshot) -> tuple[float, ...]:
    ref = snap.reference
    cov = snap.covariance
    est = snap.pose if snap.localized else _NO_ESTIMATE
    return (
        t, s.x, s.y, s.h, s.v, s.w,
        *est, ref.x, ref.y, ref.h, ref.v, ref.w,
        snap.v_mps, snap.w_radps, snap.v_desired_mps, snap.w_desired_radps,
        snap.torque_left_nm, snap.torque_right_nm, snap.saturation,
        *snap.theta_v, *snap.theta_w,
        math.sqrt(max(cov[0] + cov[4], 0.0) / 2) if cov else math.nan, float(snap.terminal),
    )
