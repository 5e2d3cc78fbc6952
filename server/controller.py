"""The controller: every block of the paper's Fig. 1, one ``tick`` at a time.

State: the command mode (``Mode``), the planner, the estimator, the terminal
regulator, both adaptive channels and a short window of encoder counts.
Inputs per tick: the time ``now_s``, the absolute encoder counts
``(left, right)``, the vision poses and the commands received since the last
tick.  Outputs: wheel torques (N·m), a :class:`Snapshot` of the state and the
:class:`Event` list (accepted, rejected, arrived, halted, fault).

The command modes are a table, ``TRANSITIONS[(mode, command)] -> mode``; a
command with no entry leaves the mode unchanged and is rejected with the
reason in ``REFUSALS``.  Nothing here reads a clock or does I/O.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Iterable, NamedTuple

from racbot.server.adaptive import AdaptiveChannel, ChannelParams
from racbot.server.allocation import wheel_torques
from racbot.server.commands import Command, Halt, SetPosition, SetVelocity, VisionPose
from racbot.server.config import ControllerConfig
from racbot.server.estimator import EstimatorStats, PoseEstimator
from racbot.server.geometry import Pose, pose_error, wrap_angle
from racbot.server.kinematic import TerminalRegulator, kanayama
from racbot.server.planner import Planner, Reference


class Mode(str, Enum):
    IDLE = "idle"
    POSITION = "position"
    VELOCITY = "velocity"
    HALTING = "halting"
    HALTED = "halted"
    FAULT = "fault"


# The members again as module constants, for the tick: looking a member up on an
# Enum class costs about 0.2 µs in Python 3.11, and the tick compares modes often.
_POSITION, _VELOCITY = Mode.POSITION, Mode.VELOCITY
_HALTING, _HALTED, _FAULT = Mode.HALTING, Mode.HALTED, Mode.FAULT
_INACTIVE = frozenset((Mode.IDLE, Mode.FAULT))  # no reference is tracked

COMMAND_NAMES: dict[type, str] = {SetPosition: "setPosition", SetVelocity: "setVelocity", Halt: "halt"}

TRANSITIONS: dict[tuple[Mode, str], Mode] = {
    (Mode.IDLE, "setPosition"): Mode.POSITION,
    (Mode.IDLE, "setVelocity"): Mode.VELOCITY,
    (Mode.IDLE, "halt"): Mode.HALTING,
    (Mode.POSITION, "setPosition"): Mode.POSITION,
    (Mode.POSITION, "setVelocity"): Mode.VELOCITY,
    (Mode.POSITION, "halt"): Mode.HALTING,
    (Mode.VELOCITY, "setPosition"): Mode.POSITION,
    (Mode.VELOCITY, "setVelocity"): Mode.VELOCITY,
    (Mode.VELOCITY, "halt"): Mode.HALTING,
    (Mode.HALTING, "halt"): Mode.HALTING,
    (Mode.HALTED, "setPosition"): Mode.POSITION,
    (Mode.HALTED, "setVelocity"): Mode.VELOCITY,
    (Mode.HALTED, "halt"): Mode.HALTED,
    (Mode.FAULT, "halt"): Mode.HALTING,
}

REFUSALS: dict[Mode, str] = {
    Mode.HALTING: "robot is halting; send commands once it reports halted",
    Mode.FAULT: "robot is in fault; send halt to re-arm it",
}

# Desired velocities are clipped to this multiple of the planner's limits, so
# feedback can catch up with the reference but never asks for the impossible.
_FEEDBACK_HEADROOM = 1.25
# How far a velocity-mode reference may run ahead of a stuck robot (m).
_VELOCITY_LEAD_MAX_M = 0.05
# Encoder increments faster than this multiple of v_max are a sensor fault,
# judged over at least this window (samples and ticks need not line up).
_ENCODER_FAULT_FACTOR = 5.0
_ENCODER_FAULT_MIN_WINDOW_S = 0.01
# Encoder window for the wheel-speed estimate (ticks).
_SPEED_WINDOW = 4
# Time constant of the differentiator of the feedback correction (s).
_RATE_FILTER_S = 0.015
# How long a robot must stay within tolerance, still, before it has arrived (s).
_ARRIVAL_DWELL_S = 0.1
# Reported before the first vision frame (``Snapshot.localized`` is False).
_UNKNOWN_POSE = Pose(0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Event:
    t_s: float
    kind: str
    seq: int | None
    reason: str


class Snapshot(NamedTuple):
    """The controller's state after a tick (SI units).

    Immutable like the other values; a NamedTuple because one is built every
    tick and tuple construction is several times cheaper than a frozen dataclass.
    """

    t_s: float
    mode: Mode
    localized: bool
    pose: Pose
    covariance: tuple[float, ...]  # row-major 3x3; empty before localisation
    reference: Reference
    error: Pose
    v_mps: float
    w_radps: float
    v_desired_mps: float
    w_desired_radps: float
    torque_left_nm: float
    torque_right_nm: float
    saturation: float
    theta_v: tuple[float, float, float]
    theta_w: tuple[float, float, float]
    target: Pose | None
    arrived: bool
    terminal: bool
    vision_age_s: float | None
    estimator: EstimatorStats


class TickResult(NamedTuple):
    torque_left_nm: float
    torque_right_nm: float
    snapshot: Snapshot
    events: tuple[Event, ...]


def _channel_params(cfg: ControllerConfig, angular: bool) -> ChannelParams:
    r, a = cfg.robot, cfg.adaptive
    if angular:
        moment_max = r.force_max_n * r.half_base_m
        return ChannelParams(r.inertia_kgm2, r.viscous_angular_nmsprad, r.coulomb_moment_nm, a.lambda_w_ps,
                             a.eps_inertia_w, a.eps_friction_w, a.eps_bias_w, a.bound_low, a.bound_high,
                             a.bias_max_fraction * moment_max, friction_floor=0.01 * r.inertia_kgm2)
    return ChannelParams(r.mass_kg, r.viscous_linear_nspm, r.coulomb_force_n, a.lambda_v_ps,
                         a.eps_inertia_v, a.eps_friction_v, a.eps_bias_v, a.bound_low, a.bound_high,
                         a.bias_max_fraction * r.force_max_n, friction_floor=0.01 * r.mass_kg)


class Controller:
    """One robot's controller; call :meth:`tick` at the control rate."""

    def __init__(self, config: ControllerConfig, initial_pose: Pose | None = None, now_s: float = 0.0) -> None:
        self.config = config
        self.mode = Mode.IDLE
        self.estimator = PoseEstimator(config.estimator, config.robot, initial=initial_pose, now_s=now_s)
        self.planner = Planner(config.limits)
        self.terminal = TerminalRegulator(config.kinematic)
        self.channel_v = AdaptiveChannel(_channel_params(config, angular=False), adapt=config.adaptive.enabled)
        self.channel_w = AdaptiveChannel(_channel_params(config, angular=True), adapt=config.adaptive.enabled)
        self._counts: deque[tuple[float, int, int]] = deque(maxlen=_SPEED_WINDOW + 1)
        self._last_t: float | None = None
        self._target: Pose | None = None
        self._heading_given = False
        self._arrived = False
        self._settled_since_s: float | None = None
        self._path_end_s: float | None = None
        self._correction = (0.0, 0.0)       # (v_d − v_r, ω_d − ω_r) of the last tick
        self._correction_rate = (0.0, 0.0)  # its low-passed derivative
        self._held = False
        self._velocity_expires_s: float | None = None
        self._timed_out = False
        self._active_seq: int | None = None  # seq of the command being carried out, on its later events
        self._derive()
        if initial_pose is not None:
            self.planner.hold(now_s, initial_pose)
            self._held = True

    def reconfigure(self, config: ControllerConfig) -> None:
        """Adopt new limits, gains and tolerances between ticks (see ``config.RUNTIME_SECTIONS``).

        The body model and the estimator keep the values they were built
        with; the adaptive parameters keep what they have learnt.
        """
        if config.robot != self.config.robot or config.estimator != self.config.estimator:
            raise ValueError("robot and estimator parameters cannot change while running")
        self.config = config
        self.planner.limits = config.limits
        self.terminal.gains = config.kinematic
        for channel, angular in ((self.channel_v, False), (self.channel_w, True)):
            channel.params = _channel_params(config, angular)
            channel.adapt = config.adaptive.enabled
        self._derive()

    def _derive(self) -> None:
        """Per-tick constants of the current config, computed once."""
        lim = self.config.limits
        self._mpc = self.config.robot.metres_per_count
        self._encoder_fault_mps = _ENCODER_FAULT_FACTOR * lim.v_max_mps
        self._v_cap = _FEEDBACK_HEADROOM * lim.v_max_mps
        self._w_cap = _FEEDBACK_HEADROOM * lim.w_max_radps
        self._a_cap = 2 * max(lim.a_max_mps2, lim.d_max_mps2)
        self._alpha_cap = 2 * lim.alpha_max_radps2

    # -- commands -----------------------------------------------------------

    def _mode_for_commands(self) -> Mode:
        """Braking after a setVelocity timeout takes new commands as if halted."""
        return Mode.HALTED if self.mode is Mode.HALTING and self._timed_out else self.mode

    def _refuse(self, command: Command) -> str | None:
        """Why a command cannot be honoured now, or None."""
        name = COMMAND_NAMES[type(command)]
        if (self._mode_for_commands(), name) not in TRANSITIONS:
            return REFUSALS.get(self.mode, f"{name} not allowed in mode {self.mode.value}")
        if isinstance(command, Halt):
            return None
        if not self.estimator.initialized:
            return "robot has no pose yet: waiting for the first vision frame"
        lim = self.config.limits
        if isinstance(command, SetPosition):
            if not self.config.field.contains(command.x, command.y):
                f = self.config.field
                return (f"target ({command.x:.3f}, {command.y:.3f}) m is outside the field "
                        f"(|x| <= {f.length_m / 2 + f.boundary_m:.2f}, |y| <= {f.width_m / 2 + f.boundary_m:.2f})")
            if command.v_max_mps is not None and command.v_max_mps > lim.v_max_mps:
                return f"v_max {command.v_max_mps:.3f} m/s exceeds the robot's limit {lim.v_max_mps:.3f} m/s"
        if isinstance(command, SetVelocity) and abs(command.v) > lim.v_max_mps:
            return f"speed {command.v:.3f} m/s exceeds the robot's limit {lim.v_max_mps:.3f} m/s"
        return None

    def _apply(self, now_s: float, command: Command, pose: Pose) -> Event:
        reason = self._refuse(command)
        name = COMMAND_NAMES[type(command)]
        if reason is not None:
            return Event(now_s, "rejected", command.seq, reason)
        self.mode = TRANSITIONS[(self._mode_for_commands(), name)]
        self._active_seq = command.seq
        if isinstance(command, SetPosition):
            self.planner.set_position(now_s, pose, command.x, command.y, command.h, command.v_max_mps)
            target = self.planner.target
            self._target = target if target is not None else Pose(command.x, command.y, pose.h)
            self._heading_given = command.h is not None
            self._arrived = False
            self._settled_since_s = None
            self._path_end_s = None
            self.terminal.reset()
            return Event(now_s, "accepted", command.seq, f"setPosition to ({command.x:.3f}, {command.y:.3f})")
        self._target = None
        self._path_end_s = None
        if isinstance(command, SetVelocity):
            self.planner.set_velocity(now_s, pose, command.v, command.angle)
            self._velocity_expires_s = None if command.ttl_s is None else now_s + command.ttl_s
            self._timed_out = False
            return Event(now_s, "accepted", command.seq, f"setVelocity {command.v:.3f} m/s at {command.angle:.3f} rad")
        self._timed_out = False
        if self.mode is Mode.HALTING:
            self.planner.halt(now_s)
        return Event(now_s, "accepted", command.seq, "halt")

    # -- the tick -------------------------------------------------------------

    def tick(self, now_s: float, encoder_counts: tuple[int, int],
             vision: Iterable[VisionPose] = (), commands: Iterable[Command] = (),
             encoder_time_s: float | None = None) -> TickResult:
        """One control step.  ``encoder_time_s``: when the counts were sampled, if the
        drive knows (a networked drive delivers them at its own rate); default ``now_s``."""
        cfg = self.config
        robot = cfg.robot
        dt = (now_s - self._last_t) if self._last_t is not None else 1.0 / cfg.control_rate_hz
        dt = max(dt, 1e-6)
        self._last_t = now_s
        events: list[Event] = []

        # Odometry and the wheel-speed estimate from the encoder window.
        left, right = encoder_counts
        t_enc = now_s if encoder_time_s is None else encoder_time_s
        sample_dt = 0.0
        if self._counts:
            last_t, last_l, last_r = self._counts[-1]
            d_left = (left - last_l) * self._mpc
            d_right = (right - last_r) * self._mpc
            sample_dt = t_enc - last_t
        else:
            d_left = d_right = 0.0
        if not self._counts or sample_dt > 0.0:  # a repeated sample adds nothing to the window
            self._counts.append((t_enc, left, right))
        jump = abs(d_left) if abs(d_left) > abs(d_right) else abs(d_right)
        allowed = self._encoder_fault_mps * max(sample_dt, dt, _ENCODER_FAULT_MIN_WINDOW_S)
        if jump > allowed and self.mode is not _FAULT:
            self.mode = _FAULT
            events.append(Event(now_s, "fault", None, f"encoder jump of {jump:.3f} m in one tick"))
            d_left = d_right = 0.0
        self.estimator.predict(now_s, d_left, d_right)
        v_meas, w_meas = self._wheel_speeds()

        for meas in vision:
            self.estimator.add_vision(now_s, meas)
        localized = self.estimator.initialized
        pose = self.estimator.pose if localized else _UNKNOWN_POSE
        if not self._held and localized:
            self.planner.hold(now_s, pose)
            self._held = True

        for command in commands:
            events.append(self._apply(now_s, command, pose))

        if (self.mode is _VELOCITY and self._velocity_expires_s is not None
                and now_s >= self._velocity_expires_s):
            self.mode = _HALTING
            self._timed_out = True
            self.planner.halt(now_s)
            events.append(Event(now_s, "timeout", self._active_seq, "setVelocity not renewed within its ttl: braking"))
        if self.mode is _VELOCITY:
            self.planner.limit_lead(pose, _VELOCITY_LEAD_MAX_M)
        ref = self.planner.sample(now_s) if self._held else None
        if self.mode is _HALTING and self.planner.finished(now_s):
            self.mode = _HALTED
            events.append(Event(now_s, "halted", self._active_seq, "robot stopped and holds its pose"))

        if ref is None or self.mode in _INACTIVE:
            return self._idle_result(now_s, pose, ref, v_meas, w_meas, events)

        error = pose_error(pose, ref.pose())
        v_d, w_d = kanayama(error, ref.v, ref.w, cfg.kinematic)
        terminal = False
        if self.mode is _POSITION and self._target is not None and self.planner.finished(now_s):
            if self._path_end_s is None:
                self._path_end_s = now_s
            blend = min(1.0, (now_s - self._path_end_s) / cfg.kinematic.blend_time_s)
            v_t, w_t = self.terminal.command(pose, self._target, self._heading_given)
            v_d += blend * (v_t - v_d)
            w_d += blend * (w_t - w_d)
            terminal = True
            if self._arrived or not self._is_arrived(pose, v_meas, w_meas):
                self._settled_since_s = None
            elif self._settled_since_s is None:
                self._settled_since_s = now_s
            elif now_s - self._settled_since_s >= _ARRIVAL_DWELL_S:
                self._arrived = True
                events.append(Event(now_s, "arrived", self._active_seq, "within tolerance of the target and settled"))

        v_cap, w_cap = self._v_cap, self._w_cap
        v_d = min(max(v_d, -v_cap), v_cap)
        w_d = min(max(w_d, -w_cap), w_cap)
        vd_rate, wd_rate = self._rates(v_d, w_d, ref, dt)

        force = self.channel_v.output(v_meas, v_d, vd_rate)
        moment = self.channel_w.output(w_meas, w_d, wd_rate)
        alloc = wheel_torques(force, moment, robot)
        self.channel_v.adapt_step(dt, alloc.saturated)
        self.channel_w.adapt_step(dt, alloc.saturated)

        snap = self._snapshot(now_s, pose, ref, error, v_meas, w_meas, v_d, w_d,
                              alloc.torque_left_nm, alloc.torque_right_nm, alloc.scale, terminal)
        return TickResult(alloc.torque_left_nm, alloc.torque_right_nm, snap, tuple(events))

    # -- helpers --------------------------------------------------------------

    def _wheel_speeds(self) -> tuple[float, float]:
        if len(self._counts) < 2:
            return 0.0, 0.0
        t0, l0, r0 = self._counts[0]
        t1, l1, r1 = self._counts[-1]
        span = t1 - t0
        if span <= 0:
            return 0.0, 0.0
        mpc = self._mpc
        vl = (l1 - l0) * mpc / span
        vr = (r1 - r0) * mpc / span
        return (vl + vr) / 2, (vr - vl) / self.config.robot.wheel_base_m

    def _rates(self, v_d: float, w_d: float, ref: Reference, dt: float) -> tuple[float, float]:
        """Rates of the desired velocities: the reference's own acceleration, fed forward
        exactly, plus a low-passed derivative of the feedback correction on top of it,
        bounded by what the robot can do."""
        cv, cw = v_d - ref.v, w_d - ref.w
        k = dt / (_RATE_FILTER_S + dt)
        pv, pw = self._correction
        rv, rw = self._correction_rate
        rv += k * ((cv - pv) / dt - rv)
        rw += k * ((cw - pw) / dt - rw)
        self._correction, self._correction_rate = (cv, cw), (rv, rw)
        a_cap, w_cap = self._a_cap, self._alpha_cap
        total_v = min(max(ref.a + rv, -a_cap), a_cap)
        total_w = min(max(ref.alpha + rw, -w_cap), w_cap)
        return total_v, total_w

    def _is_arrived(self, pose: Pose, v_meas: float, w_meas: float) -> bool:
        """Inside the tolerance, still, and the terminal regulator holding."""
        if not self.terminal.holding:
            return False
        tol = self.config.tolerance
        target = self._target
        assert target is not None
        if (pose.distance_to(target) > tol.position_m or abs(v_meas) > tol.speed_mps
                or abs(w_meas) * self.config.robot.body_radius_m > tol.speed_mps):
            return False
        return not self._heading_given or abs(wrap_angle(target.h - pose.h)) <= tol.heading_rad

    def _idle_result(self, now_s: float, pose: Pose, ref: Reference | None, v: float, w: float,
                     events: list[Event]) -> TickResult:
        self._correction, self._correction_rate = (0.0, 0.0), (0.0, 0.0)
        if ref is None:
            ref = Reference(pose.x, pose.y, pose.h, 0.0, 0.0, 0.0, 0.0)
        snap = self._snapshot(now_s, pose, ref, Pose(0.0, 0.0, 0.0), v, w, 0.0, 0.0, 0.0, 0.0, 1.0, False)
        return TickResult(0.0, 0.0, snap, tuple(events))

    def _snapshot(self, now_s: float, pose: Pose, ref: Reference, error: Pose, v: float, w: float,
                  v_d: float, w_d: float, tau_l: float, tau_r: float, scale: float, terminal: bool) -> Snapshot:
        stats = self.estimator.stats
        age = None if stats.last_vision_capture_s is None else now_s - stats.last_vision_capture_s
        cov = self.estimator.covariance_entries if self.estimator.initialized else ()
        return Snapshot(
            t_s=now_s, mode=self.mode, localized=self.estimator.initialized, pose=pose,
            covariance=cov, reference=ref, error=error,
            v_mps=v, w_radps=w, v_desired_mps=v_d, w_desired_radps=w_d,
            torque_left_nm=tau_l, torque_right_nm=tau_r, saturation=scale,
            theta_v=self.channel_v.theta, theta_w=self.channel_w.theta,
            target=self._target, arrived=self._arrived, terminal=terminal,
            vision_age_s=age, estimator=stats,
        )

