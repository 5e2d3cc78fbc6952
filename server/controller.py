"""The controller: every block of the paper's Fig. 1, one ``tick`` at a time.

State: the command mode (``Mode``), the planner, the estimator, the terminal
regulator, the output limiter, both adaptive channels and a short window of
encoder counts.  Inputs per tick: the time ``now_s`` (monotonic seconds), the
absolute encoder counts ``(left, right)``, the vision poses and the commands
received since the last tick; between ticks ``fault``, ``recover`` and
``reconfigure``.  Outputs: wheel torques (N·m) or ``brake`` (hold the
wheels), a :class:`Snapshot` of the state and the :class:`ControllerEvent` list
(accepted, rejected, arrived, halted, timeout, fault, kicked); the kicker's
armed kick and the dribbler (:mod:`racbot.server.kicker`).

The command modes are a table, ``TRANSITIONS[(mode, command)] -> mode``; a
command with no entry leaves the mode unchanged and is rejected with the
reason in ``REFUSALS``.  Nothing here reads a clock or does I/O.

The loop is late: from computing a torque to seeing a sample taken under
it (the drive echoes the torque's stamp; without the echo, twice the
encoder sample's age).  The odometry is stamped when the encoders were
sampled, and the feedback acts on the estimate and the measured speeds
carried over that delay by the torques sent since (``_carried``, a Smith
predictor on the learned model; ``adaptive.delay_compensation``).  Fed
back as measured, a loop 30 ms late breaks into a saturated yaw
oscillation at the goal.  Past ``adaptive.delay_design_s`` (0, the default:
never) the filtered delay also slows every feedback loop together, its
rates and gains by ``design / delay`` and its integral actions by the
square (``_schedule``; ``Snapshot.loop_delay_s``, ``Snapshot.gain_scale``).

Safety, whatever the reference, the estimate or the clock do
(``config.SafetyParams``):

- every halt (a command, a setVelocity timeout, a stalled loop, the re-arm
  of a fault) brakes from the *estimated pose and the measured velocities*
  at d_max / alpha_max and holds where that brake ends;
- the desired velocities obey the speed, field-boundary and rate limits of
  ``kinematic.OutputLimiter``;
- a setPosition (or a halt's hold) whose reference runs more than
  ``replan_lag_m`` from the estimate (or ``replan_lag_rad`` in heading while
  the path runs) is planned again from the estimate (``Snapshot.replans``);
- the control law's dt is clamped; a gap between ticks longer than ``stall_s``
  drops the running command and brakes (its ``halted`` event says so); shorter
  gaps count in real time for the output's rate limits (up to 0.1 s when gaining
  speed or turning, so a starved loop keeps up with its path) and for braking,
  and the recent worst one widens the field boundary's lag (a starved loop still
  stops inside the field);
- an encoder jump is dropped and the count window re-baselined in every mode;
- ``fault`` holds the wheels (``TickResult.brake``) and says why
  (``Snapshot.fault_reason``);
- of many motion commands in one tick every one is answered in order, but
  only the last one accepted is planned;
- halting, halted and fault disarm the kicker and stop the dribbler, and
  refuse kick and dribble.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from itertools import chain, islice
from dataclasses import dataclass
from typing import Iterable, NamedTuple

from racbot.server.adaptive import AdaptiveChannel, ChannelParams
from racbot.server.allocation import body_wrench, wheel_torques
from racbot.wire.commands import (GAME_RULES, STOP_SPEED_MPS, Command, Dribble, Halt, Kick, RobotMode,
                                  SetPosition, SetVelocity)
from racbot.server.geometry import Pose, VisionPose, pose_error, wrap_angle
from racbot.server.config import ControllerConfig
from racbot.server.estimator import EstimatorStats, PoseEstimator
from racbot.server.kicker import REFUSED_STOPPED, Kicker
from racbot.server.kinematic import OutputLimiter, TerminalRegulator, kanayama
from racbot.server.planner import Planner, Reference


Mode = RobotMode  # the command modes are the wire's: ``State.mode`` reports them as they are


# The members again as module constants, for the tick: looking a member up on an
# Enum class costs about 0.2 µs in Python 3.11, and the tick compares modes often.
_IDLE, _POSITION, _VELOCITY = Mode.IDLE, Mode.POSITION, Mode.VELOCITY
_HALTING, _HALTED, _FAULT = Mode.HALTING, Mode.HALTED, Mode.FAULT
_INACTIVE = frozenset((Mode.IDLE, Mode.FAULT))  # no reference is tracked
_FOLLOWED = frozenset((Mode.POSITION, Mode.HALTING, Mode.HALTED))  # a lagging reference is re-planned
_STOPPED = frozenset((Mode.HALTING, Mode.HALTED, Mode.FAULT))  # the kicker is disarmed, the dribbler off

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

_RUNNING = frozenset((Mode.POSITION, Mode.VELOCITY, Mode.HALTING))  # a stall drops or re-anchors these
# How far a velocity-mode reference may run ahead of a stuck robot (m).
_VELOCITY_LEAD_MAX_M = 0.05
# Encoder increments faster than this multiple of v_max are a sensor fault,
# judged over at least this window (samples and ticks need not line up).
_ENCODER_FAULT_FACTOR = 5.0
_ENCODER_FAULT_MIN_WINDOW_S = 0.01
# After a stall the dead-reckoned pose is this much less certain than odometry says
# (what the wheels cannot see over the gap: a nudge, a little skid).
_STALL_SIGMA_M = 0.02
_STALL_SIGMA_RAD = 0.05
_STALE_SETTLED_FRAMES = 10  # after a stall, fresh frames in a row through the gate before the hold is fixed
# Encoder window for the wheel-speed estimate (ticks).
_SPEED_WINDOW = 4
# Time constant of the differentiator of the feedback correction (s).
_RATE_FILTER_S = 0.015
# How long a robot must stay within tolerance, still, before it has arrived (s).
_ARRIVAL_DWELL_S = 0.1
# A starved loop (ticks late, the wheels coasting between them) plans the field boundary for
# this many of its recent worst gaps of lag: one before the next tick can brake, one more for the
# brake to catch up with its real-time ramp while it only acts at ticks.  The worst gap decays
# with this time constant once the ticks come on time again (s).
_LAG_PER_GAP = 2.0
_GAP_PEAK_DECAY_S = 2.0
# The output's rate limits (and the derivative fed forward from it) count the real time since the
# last tick, up to this (s): a tick that comes late may change the desired velocities by what
# a_max, d_max and alpha_max allow over the time that passed, so a starved loop's output keeps
# up with a path planned at those limits.  Counted in the control law's clamped dt (two periods),
# a loop ticking every 20-40 ms gained speed at a fifth of a_max, fell 0.1 m behind its path,
# was planned again from where it was, and again, and never arrived.  Beyond this a gap ramps
# the output as if this long had passed (and past ``safety.stall_s`` the command is dropped).
_RATE_STEP_MAX_S = 0.1
# The loop delay (from computing a torque to a tick that sees a sample taken under it: measured
# where the drive echoes the torque's stamp; else guessed as twice the encoder sample's age at
# the tick, the torque's way out taken as long as the sample's way back) is followed by a filter
# that rises with the first time constant and falls with the second (s): a delay that lasts
# slows the loop within a fraction of a second, a lone late sample (a stall, handled as one)
# hardly does.  The gain schedule moves in steps of _GAIN_SCALE_STEP (a rebuild of the gains each).
_DELAY_RISE_S = 0.25
_DELAY_FALL_S = 2.0
# The gains are never slowed below this fraction: slower, a robot holding a few centimetres from
# its goal no longer overcomes its own friction (at 0.1, live beside two busy processes, one
# stopped 24 mm short for 30 s).  Past delay_design_s / _GAIN_SCALE_MIN the loop is unprotected.
_GAIN_SCALE_MIN = 0.3
_GAIN_SCALE_STEP = 0.05
# Delay compensation carries the measured speeds forward over at most this long (s): a sample
# older than that is a stall, handled as one.
_PREDICT_HORIZON_S = 0.1
# Reported before the first vision frame (``Snapshot.localized`` is False).
_UNKNOWN_POSE = Pose(0.0, 0.0, 0.0)
_HALTED_REASON = "robot stopped and holds its pose"
_GAME_HALT_REASON = "the referee called HALT: braked to a stop; holds its pose until a new command after the HALT"
_GAME_HALT_REFUSAL = "the referee's HALT is in force: no motion until the game goes on"
_GAME_CAPS = {"stop": "the referee's STOP", "silent": "the referee fell silent (obeyed as STOP)"}
# Under a cap the robot plans and limits its speed this far below it: a robot catching up on its
# path, or wheels driven late by a loaded machine, go faster than commanded (1.554 m/s measured
# in ground truth, planned at 1.5, beside a 3 v 3 demo).
STOP_MARGIN_MPS = 0.1


@dataclass(frozen=True, slots=True)
class ControllerEvent:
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
    fault_reason: str | None = None  # why the mode is fault; None in every other mode
    replans: int = 0                 # references re-planned from the estimate since start
    loop_delay_s: float = 0.0        # the loop delay, filtered (s): a torque after the sample it answers
    gain_scale: float = 1.0          # the feedback gains' schedule (1: as configured; less: slowed for the delay)


class TickResult(NamedTuple):
    torque_left_nm: float
    torque_right_nm: float
    snapshot: Snapshot
    events: tuple[ControllerEvent, ...]
    brake: bool = False  # the drive must hold the wheels still (in fault, or just after a stall; torques 0)
    kick: tuple[int, float] | None = None  # the armed kick: (kick id, speed m/s); None: disarmed
    dribble: bool = False                  # the dribbler is on


def _channel_params(cfg: ControllerConfig, angular: bool) -> ChannelParams:
    r, a = cfg.robot, cfg.adaptive
    if angular:
        moment_max = r.force_max_n * r.half_base_m
        return ChannelParams(r.inertia_kgm2, r.viscous_angular_nmsprad, r.coulomb_moment_nm, a.lambda_w_ps,
                             a.eps_inertia_w, a.eps_friction_w, a.eps_bias_w, a.bound_low, a.bound_high,
                             a.bias_max_fraction * moment_max, friction_floor=0.01 * r.inertia_kgm2,
                             learned_feedback=a.learned_feedback_gain)
    return ChannelParams(r.mass_kg, r.viscous_linear_nspm, r.coulomb_force_n, a.lambda_v_ps,
                         a.eps_inertia_v, a.eps_friction_v, a.eps_bias_v, a.bound_low, a.bound_high,
                         a.bias_max_fraction * r.force_max_n, friction_floor=0.01 * r.mass_kg,
                         learned_feedback=a.learned_feedback_gain)


class Controller:
    """One robot's controller; call :meth:`tick` at the control rate with monotonic ``now_s``."""

    def __init__(self, config: ControllerConfig, initial_pose: Pose | None = None, now_s: float = 0.0) -> None:
        self.config = config
        self.mode = Mode.IDLE
        self.estimator = PoseEstimator(config.estimator, config.robot, initial=initial_pose, now_s=now_s)
        self.planner = Planner(config.limits)
        self.terminal = TerminalRegulator(config.kinematic)
        self.limiter = OutputLimiter(config.limits, config.field, config.safety)
        self.channel_v = AdaptiveChannel(_channel_params(config, angular=False), adapt=config.adaptive.enabled)
        self.channel_w = AdaptiveChannel(_channel_params(config, angular=True), adapt=config.adaptive.enabled)
        self._counts: deque[tuple[float, int, int]] = deque(maxlen=_SPEED_WINDOW + 1)
        self._sent: deque[tuple[float, float, float]] = deque()  # (tick, F, M) of the torques sent, newest last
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
        self._active_name: str | None = None
        self._cmd_v_max: float | None = None  # the running setPosition's own v_max
        self._velocity_cmd = (0.0, 0.0)       # the running setVelocity's (v, angle) as given
        self.game = "none"                    # the referee's rule obeyed (wire.commands.GAME_RULES)
        self._game_next: str | None = None    # a new rule, taken at the next tick
        self._game_cap: float | None = None   # the speed cap of the rule (STOP), if any
        self._game_drive: float | None = None  # ... and the speed driven under it (STOP_MARGIN_MPS below)
        self._halt_reason = _HALTED_REASON    # what the next ``halted`` event says
        self._anchor_pending = False          # a brake waits for a fresh wheel-speed measurement
        self._anchor_after_s = -math.inf      # ... from encoder samples taken after this time
        self._stale_since_s: float | None = None  # after a stall: re-anchor the hold on fresh vision
        self._stale_seen = (0, 0)  # the estimator's (frames applied, outliers + resets) when last looked at
        self._stale_run = 0        # fresh frames applied in a row since the stall
        self._fault_reason: str | None = None
        self._replans = 0
        self._approaches = 0  # manoeuvres (``_approach``) of the running setPosition since it started or arrived
        # Since when it has wanted one, at which offset, and the estimator's doubted frames then.
        self._beside: tuple[float, float, int] | None = None
        self.kicker = Kicker()
        self.loop_delay_s = 0.0  # the loop delay, filtered (see _DELAY_RISE_S)
        self.gain_scale = 1.0    # the feedback gains' schedule: 1 within the design delay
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
        self.limiter.configure(config.limits, config.field, config.safety)
        target = self._target
        self.limiter.target(*((target.x, target.y) if target is not None else (None, None)))
        for channel in (self.channel_v, self.channel_w):
            channel.adapt = config.adaptive.enabled
        self._derive()
        self._schedule(self.gain_scale, force=True)

    def _schedule(self, scale: float, force: bool = False) -> None:
        """Slow every feedback loop by ``scale`` (1: the configured gains).

        A loop delayed past its design is slowed as a whole, so each loop keeps its place
        in the cascade: the rates and the polar regulator's gains times ``scale``, the
        lateral stiffness ``k_y`` and the adaptation rates (integral actions) times its
        square.  The reference's own feed-forward is untouched.
        """
        if scale == self.gain_scale and not force:
            return
        self.gain_scale = scale
        cfg = self.config
        k, a, sq = cfg.kinematic, cfg.adaptive, scale * scale
        if scale != 1.0:
            k = dataclasses.replace(
                k, k_x_ps=k.k_x_ps * scale, k_y_pm2=k.k_y_pm2 * sq, k_h_pm=k.k_h_pm * scale,
                k_h0_radps=k.k_h0_radps * scale, lateral_bandwidth_max_radps=k.lateral_bandwidth_max_radps * scale,
                k_rho_ps=k.k_rho_ps * scale, k_alpha_ps=k.k_alpha_ps * scale, k_hold_h_radps=k.k_hold_h_radps * scale)
            a = dataclasses.replace(
                a, lambda_v_ps=a.lambda_v_ps * scale, lambda_w_ps=a.lambda_w_ps * scale,
                eps_inertia_v=a.eps_inertia_v * sq, eps_friction_v=a.eps_friction_v * sq, eps_bias_v=a.eps_bias_v * sq,
                eps_inertia_w=a.eps_inertia_w * sq, eps_friction_w=a.eps_friction_w * sq, eps_bias_w=a.eps_bias_w * sq)
        self.terminal.gains = k  # the scheduled kinematic gains: Kanayama's law reads them here too
        scheduled = cfg if scale == 1.0 else dataclasses.replace(cfg, kinematic=k, adaptive=a)
        for channel, angular in ((self.channel_v, False), (self.channel_w, True)):
            channel.params = _channel_params(scheduled, angular)

    def _derive(self) -> None:
        """Per-tick constants of the current config, computed once."""
        cfg = self.config
        lim, safety = cfg.limits, cfg.safety
        self._mpc = cfg.robot.metres_per_count
        self._encoder_fault_mps = _ENCODER_FAULT_FACTOR * lim.v_max_mps
        self._period_s = 1.0 / cfg.control_rate_hz
        self._dt_min, self._dt_max = safety.dt_min_s, safety.dt_max_periods * self._period_s
        self._stall_s = safety.stall_s
        self._gap_peak = 0.0
        self._delay_design_s = cfg.adaptive.delay_design_s
        self._compensate = cfg.adaptive.delay_compensation
        self._lag2_m2, self._lag_rad = safety.replan_lag_m ** 2, safety.replan_lag_rad
        self.limiter.v_limit = self._speed_limit()
        self._a_max, self._d_max, self._alpha_max = lim.a_max_mps2, lim.d_max_mps2, lim.alpha_max_radps2

    def _speed_limit(self) -> float:
        """The active speed limit: v_max, a running setPosition's own v_max, the referee's STOP cap."""
        limit = self.config.limits.v_max_mps
        for cap in (self._cmd_v_max, self._game_drive):
            if cap is not None and cap < limit:
                limit = cap
        return limit

    # -- between ticks ----------------------------------------------------------

    def obey(self, rule: str) -> None:
        """Obey the referee's game ``rule`` (one of ``GAME_RULES``) from the next tick on.

        ``halt``: a moving robot brakes and holds (``halted`` says why); motion,
        kick and dribble commands are refused until the rule changes; the robot
        then stays halted until a new command.  ``stop`` and ``silent``: speed
        at most STOP_SPEED_MPS; a running command faster than that is planned
        again at it, new ones are accepted and capped (their answer says so).
        ``run`` and ``none``: no restriction.  Cheap to call every tick.
        """
        if rule == self.game and self._game_next is None:
            return
        if rule not in GAME_RULES:
            raise ValueError(f"game rule must be one of {', '.join(GAME_RULES)}, got {rule!r}")
        self._game_next = rule

    def _enter_game(self, now_s: float, pose: Pose, v: float, w: float) -> None:
        rule, self._game_next = self._game_next, None
        if rule is None or rule == self.game:
            return
        self.game = rule
        cap = self._game_cap = STOP_SPEED_MPS if rule in _GAME_CAPS else None
        drive = self._game_drive = None if cap is None else cap - STOP_MARGIN_MPS
        self.limiter.v_limit = self._speed_limit()
        mode = self.mode
        if rule == "halt":
            self.kicker.stop()  # in every mode: an idle robot's armed kick would still fire under HALT
            if mode is _POSITION or mode is _VELOCITY:
                self.mode = _HALTING
                self._active_seq, self._active_name = None, "halt"
                self._drop_motion()
                self._brake(now_s, pose, v, w, _GAME_HALT_REASON)
        elif cap is not None and self.estimator.initialized:
            if mode is _POSITION and self._target is not None:
                target = self._target
                v_max = drive if self._cmd_v_max is None or self._cmd_v_max > drive else self._cmd_v_max
                self.planner.set_position(now_s, pose, target.x, target.y,
                                          target.h if self._heading_given else None, v_max)
                self._path_end_s = None
            elif mode is _VELOCITY and abs(self._velocity_cmd[0]) > drive:
                self.planner.set_velocity(now_s, pose, math.copysign(drive, self._velocity_cmd[0]),
                                          self._velocity_cmd[1])

    def fault(self, now_s: float, reason: str) -> ControllerEvent | None:
        """Enter ``fault`` for a cause found outside the tick (a tick raised, the drive went quiet).

        The running command is dropped; from the next tick the torques are 0
        and ``TickResult.brake`` is True; commands other than halt are
        refused.  Returns the ``fault`` event to publish, or None when already
        in fault: the first cause is kept (``Snapshot.fault_reason``), so a
        caller may report a persisting cause every tick without flooding.
        """
        if self.mode is _FAULT:
            return None
        self._enter_fault(str(reason))
        return ControllerEvent(now_s, "fault", None, self._fault_reason or "")

    def recover(self, now_s: float, reason: str) -> ControllerEvent | None:
        """The cause of a fault went away (the drive answers again): leave ``fault`` for ``halted``.

        The robot holds its current estimate without moving; the encoder
        window is re-baselined so the first reading after the outage is not
        taken for a jump.  Returns the ``halted`` event (with ``reason``), or
        None, changing nothing, when not in fault.
        """
        if self.mode is not _FAULT:
            return None
        self.mode = _HALTED
        self._fault_reason = None
        self._counts.clear()
        self._rest_output()
        if self.estimator.initialized:
            self.planner.hold(now_s, self.estimator.pose)
            self._held = True
        return ControllerEvent(now_s, "halted", None, str(reason))

    def _enter_fault(self, reason: str) -> None:
        self.mode = _FAULT
        self._fault_reason = reason
        self.kicker.stop()
        self._anchor_pending = False
        self._stale_since_s = None
        self._drop_motion()

    def _drop_motion(self) -> None:
        self._target = None
        self._path_end_s = None
        self._cmd_v_max = None
        self.limiter.v_limit = self._speed_limit()
        self.limiter.target(None, None)
        self._timed_out = False

    def _rest_output(self) -> None:
        self.limiter.reset(0.0, 0.0)
        self._sent.clear()
        self._correction, self._correction_rate = (0.0, 0.0), (0.0, 0.0)

    # -- commands -----------------------------------------------------------

    def _mode_for_commands(self) -> Mode:
        """Braking after a setVelocity timeout takes new commands as if halted."""
        return Mode.HALTED if self.mode is Mode.HALTING and self._timed_out else self.mode

    def _refuse(self, command: Command) -> str | None:
        """Why a command cannot be honoured now, or None."""
        name = COMMAND_NAMES[type(command)]
        if self.game == "halt" and not isinstance(command, Halt):
            return _GAME_HALT_REFUSAL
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

    def _answer(self, now_s: float, commands: Iterable[Command], events: list[ControllerEvent]) -> Command | None:
        """Accept or reject each command in order (mode transitions and events as if applied
        one by one); return the last one accepted, the only one that needs planning: an
        earlier one would be replaced before the reference is ever sampled."""
        last = None
        for command in commands:
            if isinstance(command, (Kick, Dribble)):
                if self.game == "halt" and not (isinstance(command, Dribble) and not command.on):
                    events.append(ControllerEvent(now_s, "rejected", command.seq, _GAME_HALT_REFUSAL))
                elif self.mode in _STOPPED:
                    events.append(ControllerEvent(now_s, "rejected", command.seq,
                                                  REFUSED_STOPPED.format(mode=self.mode.value)))
                else:
                    events.append(ControllerEvent(now_s, "accepted", command.seq, self.kicker.take(now_s, command)))
                continue
            reason = self._refuse(command)
            if reason is not None:
                events.append(ControllerEvent(now_s, "rejected", command.seq, reason))
                continue
            name = COMMAND_NAMES[type(command)]
            was_halted = self.mode is _HALTED
            if isinstance(command, Halt) and self.mode is _HALTING:
                self.mode = _HALTING  # joins the brake running, whatever started it
            else:
                self.mode = TRANSITIONS[(self._mode_for_commands(), name)]
            self._active_seq, self._active_name = command.seq, name
            self._fault_reason = None  # fault only takes halt, which leaves it
            cap, drive = self._game_cap, self._game_drive
            if isinstance(command, SetPosition):
                text = f"setPosition to ({command.x:.3f}, {command.y:.3f})"
                if cap is not None and (command.v_max_mps is None or command.v_max_mps > drive):
                    text += f" at most {cap:.2f} m/s (driven at {drive:.2f}): {_GAME_CAPS[self.game]}"
            elif isinstance(command, SetVelocity):
                self._timed_out = False
                text = f"setVelocity {command.v:.3f} m/s at {command.angle:.3f} rad"
                if cap is not None and abs(command.v) > drive:
                    text += f", capped at {cap:.2f} m/s (driven at {drive:.2f}): {_GAME_CAPS[self.game]}"
            else:
                self._timed_out = False
                text = "halt"
            events.append(ControllerEvent(now_s, "accepted", command.seq, text))
            if was_halted and isinstance(command, Halt):
                # Every accepted halt is followed by a ``halted`` with its seq, here at once:
                # a later command of the same tick must not swallow it.
                events.append(ControllerEvent(now_s, "halted", command.seq, "already halted: holding its pose"))
            last = command
        return last

    def _start(self, now_s: float, command: Command, pose: Pose, v: float, w: float, was_braking: bool) -> None:
        """Plan the accepted ``command`` (from ``pose``, the robot moving at ``(v, w)``)."""
        cap = self._game_drive
        if isinstance(command, SetPosition):
            v_max = command.v_max_mps
            if cap is not None and (v_max is None or v_max > cap):
                v_max = cap
            self.planner.set_position(now_s, pose, command.x, command.y, command.h, v_max)
            target = self.planner.target
            self._target = target if target is not None else Pose(command.x, command.y, pose.h)
            self._heading_given = command.h is not None
            self._arrived = False
            self._approaches = 0
            self._settled_since_s = None
            self._path_end_s = None
            self._anchor_pending = False
            self._stale_since_s = None
            self.terminal.reset()
            self._cmd_v_max = command.v_max_mps
            self.limiter.v_limit = self._speed_limit()
            self.limiter.target(command.x, command.y)
            return
        self._drop_motion()
        if isinstance(command, SetVelocity):
            self._anchor_pending = False
            self._stale_since_s = None
            self._velocity_cmd = (command.v, command.angle)
            v = command.v if cap is None or abs(command.v) <= cap else math.copysign(cap, command.v)
            self.planner.set_velocity(now_s, pose, v, command.angle)
            self._velocity_expires_s = None if command.ttl_s is None else now_s + command.ttl_s
        elif self.mode is _HALTING and not was_braking:
            self._brake(now_s, pose, v, w, _HALTED_REASON)

    def _brake(self, now_s: float, pose: Pose, v: float, w: float, reason: str) -> None:
        """Brake from the robot's pose and measured velocities; the next ``halted`` says ``reason``.

        The output restarts from those velocities too: what it asked of a robot
        that could not follow (held wheels) is not carried into the brake.
        """
        if self._held:
            self.planner.halt(now_s, pose, v, w)
        self._halt_reason = reason
        self.limiter.reset(v, w)

    def _stall(self, now_s: float, gap_s: float, pose: Pose) -> None:
        """The loop was frozen for ``gap_s``: drop the running command, brake where the robot is."""
        what = (f"stalled for {gap_s:.3f} s" if gap_s > 0 else f"clock stepped back {-gap_s:.3f} s")
        if self.mode is _HALTING:
            dropped = "braking again from where the robot is"
        else:
            seq = "" if self._active_seq is None else f" (seq {self._active_seq})"
            dropped = f"the running {self._active_name}{seq} was dropped"
        self.mode = _HALTING
        self._drop_motion()
        # The wheel speeds over the gap are meaningless: hold here until a fresh
        # measurement, then brake from it (``_anchor_pending``).
        self._brake(now_s, pose, 0.0, 0.0, f"the control loop {what}: {dropped}; {_HALTED_REASON}")
        self._anchor_pending = True
        # Samples taken before the loop came back (delivered late, in a burst) measure the
        # speed the robot had while frozen, not the one it has: the anchor waits for newer ones.
        self._anchor_after_s = now_s - self._period_s
        self._correction, self._correction_rate = (0.0, 0.0), (0.0, 0.0)

    # -- the tick -------------------------------------------------------------

    def tick(self, now_s: float, encoder_counts: tuple[int, int],
             vision: Iterable[VisionPose] = (), commands: Iterable[Command] = (),
             encoder_time_s: float | None = None, kicked: int = 0,
             torque_time_s: float | None = None) -> TickResult:
        """One control step at ``now_s`` (monotonic seconds).  ``encoder_time_s``: when the
        counts were sampled, if the drive knows (a networked drive delivers them at its own
        rate); default ``now_s``.  ``kicked``: the id of the last kick the drive fired.
        ``torque_time_s``: when the torque driving the wheels at that sample was computed
        (this clock), if the drive echoes it: the loop delay is then measured, not guessed."""
        result = self._motion(now_s, encoder_counts, vision, commands, encoder_time_s, torque_time_s)
        kicker = self.kicker
        if not kicker.active:
            kicker.update(now_s, kicked)
            return result
        if self.mode in _STOPPED:
            kicker.stop()
        done = kicker.update(now_s, kicked)
        events = result.events + tuple(ControllerEvent(now_s, *e) for e in done) if done else result.events
        return result._replace(events=events, kick=kicker.kick, dribble=kicker.dribble)

    def _motion(self, now_s: float, encoder_counts: tuple[int, int], vision: Iterable[VisionPose],
                commands: Iterable[Command], encoder_time_s: float | None,
                torque_time_s: float | None = None) -> TickResult:
        """The motion part of :meth:`tick`: estimate, mode, reference, control, torques."""
        cfg = self.config
        robot = cfg.robot
        last_tick = self._last_t
        gap = (now_s - last_tick) if last_tick is not None else self._period_s
        stalled = last_tick is not None and (gap > self._stall_s or gap < -self._stall_s)
        dt = self._dt_min if gap < self._dt_min else (self._dt_max if gap > self._dt_max else gap)
        step = 0.0 if gap < 0.0 else (_RATE_STEP_MAX_S if gap > _RATE_STEP_MAX_S else gap)  # for the rate limits
        self._last_t = now_s
        # The loop's recent worst gap between ticks (decaying over _GAP_PEAK_DECAY_S) sets the boundary's
        # lag, and a brake loses speed in real time: a starved loop gets few ticks to brake in.
        brake_step = step
        if 0.0 <= gap <= self._stall_s:
            peak = self._gap_peak * math.exp(-gap / _GAP_PEAK_DECAY_S)
            self._gap_peak = gap if gap > peak else peak
            if gap > step:
                brake_step = gap
        events: list[ControllerEvent] = []

        # Odometry and the wheel-speed estimate from the encoder window.
        left, right = encoder_counts
        t_enc = now_s if encoder_time_s is None else encoder_time_s
        counts = self._counts
        sample_dt = 0.0
        if counts:
            last_t, last_l, last_r = counts[-1]
            d_left = (left - last_l) * self._mpc
            d_right = (right - last_r) * self._mpc
            sample_dt = t_enc - last_t
        else:
            d_left = d_right = 0.0
        jump = abs(d_left) if abs(d_left) > abs(d_right) else abs(d_right)
        allowed = self._encoder_fault_mps * max(sample_dt, gap, _ENCODER_FAULT_MIN_WINDOW_S)
        if jump > allowed or stalled:
            # A jump is dropped; after a stall the increment is real travel, but a speed
            # measured across the gap is not: either way the window starts afresh.
            counts.clear()
            if jump > allowed:
                d_left = d_right = 0.0
                if self.mode is not _FAULT:
                    self._enter_fault(f"encoder jump of {jump:.3f} m in one tick")
                    events.append(ControllerEvent(now_s, "fault", None, self._fault_reason or ""))
        if not counts or sample_dt > 0.0:  # a repeated sample adds nothing to the window
            counts.append((t_enc, left, right))
        # The loop delay, and the feedback slowed beyond the design (1 inside it).
        # Only a fresh sample measures it: a drive that went quiet repeats its last one (and is a
        # fault of its own), and a sample older than a stall is one (handled as such).
        if sample_dt > 0.0:
            delay = (now_s - torque_time_s) if torque_time_s is not None else 2.0 * (now_s - t_enc)
            span = gap if 0.0 < gap < self._stall_s else 0.0
            if 0.0 <= delay < self._stall_s:
                tau = _DELAY_RISE_S if delay > self.loop_delay_s else _DELAY_FALL_S
                self.loop_delay_s += (delay - self.loop_delay_s) * (1.0 - math.exp(-span / tau))
        design = self._delay_design_s
        scale = 1.0
        if design > 0.0 and self.loop_delay_s > design:  # (design 0: the configured gains always)
            scale = design / self.loop_delay_s
            scale = max(_GAIN_SCALE_MIN, math.floor(scale / _GAIN_SCALE_STEP) * _GAIN_SCALE_STEP)
        if scale != self.gain_scale:
            self._schedule(scale)
        self.estimator.predict(t_enc, d_left, d_right)  # the travel up to the sample, stamped when it was taken
        v_meas, w_meas = self._wheel_speeds()
        if stalled and self.estimator.initialized:
            # Where the travel over the gap happened is unknown: no vision frame captured in
            # it can be placed, and the pose is only as good as dead reckoning.  The history
            # starts afresh here; fresh frames are gated against the dead-reckoned pose, its
            # uncertainty grown by _STALL_SIGMA_*, so one stray frame cannot take the estimate
            # (and the hold anchored on it) with it.
            self.estimator.forget_history(now_s if gap > 0.0 else last_tick,  # (predict clamps back)
                                          _STALL_SIGMA_M, _STALL_SIGMA_RAD)
            if self.mode is not _IDLE and self.mode is not _FAULT:
                self._stale_since_s = now_s
                stats = self.estimator.stats
                self._stale_seen = (stats.frames_applied, stats.outliers_rejected + stats.resets)
                self._stale_run = 0

        frames = vision if isinstance(vision, list) else list(vision)
        if frames:  # one re-prediction for the frames of several cameras
            self.estimator.add_visions(now_s, frames)
        localized = self.estimator.initialized
        pose = self.estimator.pose if localized else _UNKNOWN_POSE
        if not self._held and localized:
            self.planner.hold(now_s, pose)
            self._held = True

        if stalled and self.mode in _RUNNING:
            self._stall(now_s, gap, pose)
        if self._game_next is not None:
            self._enter_game(now_s, pose, v_meas, w_meas)
        if commands:
            was_braking = self.mode is _HALTING
            command = self._answer(now_s, commands, events)
            if command is not None:
                self._start(now_s, command, pose, v_meas, w_meas, was_braking)

        mode = self.mode
        if mode is _VELOCITY and self._velocity_expires_s is not None and now_s >= self._velocity_expires_s:
            self.mode = mode = _HALTING
            self._timed_out = True
            self._brake(now_s, pose, v_meas, w_meas, _HALTED_REASON)
            events.append(ControllerEvent(now_s, "timeout", self._active_seq, "setVelocity not renewed within its ttl: braking"))
        if self._anchor_pending and len(counts) > 1 and counts[0][0] >= self._anchor_after_s:
            self._anchor_pending = False
            self._brake(now_s, pose, v_meas, w_meas, self._halt_reason)
        if self._stale_since_s is not None and not self._anchor_pending:
            # After a stall the dead-reckoned pose is corrected by fresh vision, maybe by
            # centimetres (or re-seeded, if the frames fail its gate): a correction is not a
            # place to drive to.  Each one moves the hold to the corrected pose, until
            # _STALE_SETTLED_FRAMES fresh frames in a row have passed the gate.
            stats = self.estimator.stats
            applied, doubted = stats.frames_applied, stats.outliers_rejected + stats.resets
            last_applied, last_doubted = self._stale_seen
            if applied != last_applied or doubted != last_doubted:
                self._stale_seen = (applied, doubted)
                seen = stats.last_vision_capture_s
                if seen is not None and seen >= self._stale_since_s:
                    self._stale_run = 0 if doubted != last_doubted else self._stale_run + applied - last_applied
                    if mode is _HALTING or mode is _HALTED:
                        self._brake(now_s, pose, v_meas, w_meas, self._halt_reason)
                    if self._stale_run >= _STALE_SETTLED_FRAMES:
                        self._stale_since_s = None
        if mode is _VELOCITY:
            self.planner.limit_lead(pose, _VELOCITY_LEAD_MAX_M)
        ref = self.planner.sample(now_s) if self._held else None
        if ref is not None and mode in _FOLLOWED and not self._anchor_pending \
                and self._lagging(now_s, mode, pose, ref):
            self._replans += 1
            if mode is _POSITION:
                # From the measured speeds, but within the limits: a robot spun or shoved past them is
                # braked back to them at once, not planned along its excess (the output keeps the limits).
                v0, w0 = self._within_limits(v_meas, w_meas)
                self.planner.replan(now_s, pose, v0, w0)
                self.limiter.reset(v0, w0)
                self._path_end_s = None
                self.terminal.reset()
            else:
                self._brake(now_s, pose, v_meas, w_meas, self._halt_reason)
            ref = self.planner.sample(now_s)
        if (ref is not None and mode is _POSITION and self._heading_given and not self._anchor_pending
                and self._approaches < cfg.kinematic.approach_attempts and self.planner.finished(now_s)
                and self._target is not None and self.terminal.wants_approach(pose, self._target)):
            # Only an offset that has stood still for approach_dwell_s, every frame meanwhile accepted, is
            # parked: a push is seen by vision a latency later, and the estimate follows it over a few
            # frames, or rejects them until they re-localise it (planned at once, the manoeuvre is sized
            # for the part seen so far, and the next one turns the robot further).
            beside = TerminalRegulator.offsets(pose, self._target)[1]
            stats = self.estimator.stats
            doubted = stats.outliers_rejected + stats.resets
            stood = self._beside
            if stood is None or abs(beside - stood[1]) > cfg.kinematic.approach_lateral_m or doubted != stood[2]:
                self._beside = (now_s, beside, doubted)
            elif now_s - stood[0] >= cfg.kinematic.approach_dwell_s and self._approach(now_s, pose, v_meas, w_meas):
                self._beside = None
                ref = self.planner.sample(now_s)
        else:
            self._beside = None
        if mode is _HALTING and not self._anchor_pending and self.planner.finished(now_s):
            self.mode = _HALTED
            events.append(ControllerEvent(now_s, "halted", self._active_seq, self._halt_reason))
            self._halt_reason = _HALTED_REASON

        if ref is None or self.mode in _INACTIVE or self._anchor_pending:
            # Waiting for a fresh wheel-speed measurement after a stall, the reference is
            # anchored on a pose the encoders have not caught up with: hold the wheels.
            return self._idle_result(now_s, pose, ref, v_meas, w_meas, events)

        # The feedback acts on where the robot is by now, at the speeds it has by now: the estimate
        # and the measured speeds carried over the loop delay (delay compensation), or as measured.
        here, v_fb, w_fb = pose, v_meas, w_meas
        if self._compensate:
            seen = torque_time_s if torque_time_s is not None else now_s - self.loop_delay_s
            here, v_fb, w_fb = self._carried(now_s, seen, pose, v_meas, w_meas)
        error = pose_error(here, ref.pose())
        v_d, w_d = kanayama(error, ref.v, ref.w, self.terminal.gains, self._alpha_max)
        terminal = False
        if self.mode is _POSITION and self._target is not None and self.planner.finished(now_s):
            if self._path_end_s is None:
                self._path_end_s = now_s
            blend = min(1.0, (now_s - self._path_end_s) / cfg.kinematic.blend_time_s)
            v_t, w_t = self.terminal.command(here, self._target, self._heading_given)
            v_d += blend * (v_t - v_d)
            w_d += blend * (w_t - w_d)
            terminal = True
            if self._arrived or not self._is_arrived(pose, v_meas, w_meas):
                self._settled_since_s = None
            elif self._settled_since_s is None:
                self._settled_since_s = now_s
            elif now_s - self._settled_since_s >= _ARRIVAL_DWELL_S:
                self._arrived = True
                self._approaches = 0  # a push after arrival may be parked again
                events.append(ControllerEvent(now_s, "arrived", self._active_seq, "within tolerance of the target and settled"))

        # Limits on the output, whatever the reference does: the active speed limit (or the
        # reference's own speed while it brakes from above it), the field boundary, the rates.
        self.limiter.lag(_LAG_PER_GAP * self._gap_peak)
        v_d, w_d = self.limiter.limit(v_d, w_d, ref.v, ref.w, here, step, brake_step)
        vd_rate, wd_rate = self._rates(v_d, w_d, ref, step if step > dt else dt)

        force = self.channel_v.output(v_fb, v_d, vd_rate)
        moment = self.channel_w.output(w_fb, w_d, wd_rate)
        alloc = wheel_torques(force, moment, robot)
        self.channel_v.adapt_step(dt, alloc.saturated)
        self.channel_w.adapt_step(dt, alloc.saturated)
        sent = self._sent
        sent.append((now_s, *body_wrench(alloc.torque_left_nm, alloc.torque_right_nm, robot)))
        while sent[0][0] < now_s - _PREDICT_HORIZON_S:
            sent.popleft()

        snap = self._snapshot(now_s, pose, ref, error, v_meas, w_meas, v_d, w_d,
                              alloc.torque_left_nm, alloc.torque_right_nm, alloc.scale, terminal)
        return TickResult(alloc.torque_left_nm, alloc.torque_right_nm, snap, tuple(events), False)

    # -- helpers --------------------------------------------------------------

    def _approach(self, now_s: float, pose: Pose, v_meas: float, w_meas: float) -> bool:
        """Park: plan the running setPosition again through a pose on the target's line behind it
        (ahead of it if behind is off the field), ``approach_back_gain`` times the robot's offset
        beside that line away.  False when neither fits on the field."""
        target, k = self._target, self.config.kinematic
        assert target is not None
        beside = abs(TerminalRegulator.offsets(pose, target)[1])
        back = min(max(k.approach_back_gain * beside, k.approach_back_min_m), k.approach_back_max_m)
        c, s = math.cos(target.h), math.sin(target.h)
        field, margin = self.config.field, self.config.robot.body_radius_m
        for sign in (-1.0, 1.0):
            x, y = target.x + sign * back * c, target.y + sign * back * s
            if field.contains(x + math.copysign(margin, x), y + math.copysign(margin, y)):
                break
        else:
            return False
        v0, w0 = self._within_limits(v_meas, w_meas)
        if not self.planner.approach(now_s, pose, Pose(x, y, target.h), v0, w0):
            return False
        self._approaches += 1
        self.limiter.reset(v0, w0)
        self._path_end_s = None
        self._settled_since_s = None
        self.terminal.reset()
        return True

    def _within_limits(self, v: float, w: float) -> tuple[float, float]:
        """Measured speeds clamped to the active limits: where a re-plan starts braking from."""
        v_cap, w_cap = self.limiter.v_limit, self.limiter.w_limit
        return (v_cap if v > v_cap else (-v_cap if v < -v_cap else v),
                w_cap if w > w_cap else (-w_cap if w < -w_cap else w))

    def _lagging(self, now_s: float, mode: Mode, pose: Pose, ref: Reference) -> bool:
        """Whether the reference has run too far from the estimate to be followed."""
        dx, dy = ref.x - pose.x, ref.y - pose.y
        if dx * dx + dy * dy > self._lag2_m2:
            return True
        return (mode is _POSITION and abs(wrap_angle(ref.h - pose.h)) > self._lag_rad
                and not self.planner.finished(now_s))

    def _carried(self, now_s: float, seen_s: float, pose: Pose, v: float, w: float) -> tuple[Pose, float, float]:
        """The estimate and the measured speeds carried to ``now_s`` by the torques not yet seen.

        The newest sample was taken under the torque computed at ``seen_s``: the estimate
        (its odometry) is that of then, and the speeds, averaged over the count window, of
        half a window before.  The torques sent since (each until the next, the newest
        until now) accelerate the learned model of each channel from the measured speeds,
        and those speeds move the pose on from ``seen_s``: a Smith predictor, so the feedback
        acts on the motion the torques being computed will meet, not on one a loop delay
        old.  Without history (at rest, after a stall) the estimate and the speeds stand.
        """
        sent, counts = self._sent, self._counts
        if not sent or len(counts) < 2:
            return pose, v, w
        start = seen_s - 0.5 * (counts[-1][0] - counts[0][0])
        moved = seen_s - 0.5 * self._period_s  # the torque written just after its tick's stamp is unseen too
        first = len(sent)
        while first > 0 and sent[first - 1][0] > start:
            first -= 1
        if first == len(sent):
            return pose, v, w
        # Each channel's learned model, ṡ = (u − θ₂ s − θ₃ − u_c sgn s) / θ₁ (θ₃ stands for minus the
        # disturbance), and the heading's cosine and sine turned on by each tick's small turn (no
        # trigonometry in the loop): this runs once per unseen torque, 20 a tick through a 40 ms loop.
        cv, cw = self.channel_v, self.channel_w
        jv, fv, bv, uv = cv.inertia, cv.friction, cv.bias, cv.params.coulomb
        jw, fw, bw, uw = cw.inertia, cw.friction, cw.bias, cw.params.coulomb
        dx = dy = turned = 0.0
        c, sn = math.cos(pose.h), math.sin(pose.h)
        t, force, moment = sent[first]
        for t_next, force_next, moment_next in chain(islice(sent, first + 1, None), ((now_s, 0.0, 0.0),)):
            span = t_next - t
            force -= fv * v + bv + (uv if v > 1e-3 else (-uv if v < -1e-3 else 0.0))
            moment -= fw * w + bw + (uw if w > 1e-3 else (-uw if w < -1e-3 else 0.0))
            v_next = v + force / jv * span
            w_next = w + moment / jw * span
            if t > moved:
                ds, dh = 0.5 * (v + v_next) * span, 0.5 * (w + w_next) * span
                half = 0.5 * dh
                dx += ds * (c - sn * half)
                dy += ds * (sn + c * half)
                k = 1.0 - half * dh
                c, sn = c * k - sn * dh, sn * k + c * dh
                turned += dh
            v, w = v_next, w_next
            t, force, moment = t_next, force_next, moment_next
        if dx == 0.0 and dy == 0.0 and turned == 0.0:
            return pose, v, w
        return Pose(pose.x + dx, pose.y + dy, wrap_angle(pose.h + turned)), v, w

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
        bounded by the output's rate limits (speed gained at a_max, lost at d_max)."""
        cv, cw = v_d - ref.v, w_d - ref.w
        k = dt / (_RATE_FILTER_S + dt)
        pv, pw = self._correction
        rv, rw = self._correction_rate
        rv += k * ((cv - pv) / dt - rv)
        rw += k * ((cw - pw) / dt - rw)
        self._correction, self._correction_rate = (cv, cw), (rv, rw)
        limiter = self.limiter
        if limiter.v_rate is not None:  # held at a speed cap this tick: no rate to feed forward
            total_v = limiter.v_rate
        else:
            a, d = self._a_max, self._d_max
            hi, lo = (a, -d) if v_d > 0.0 else ((d, -a) if v_d < 0.0 else (a, -a))
            total_v = ref.a + rv
            total_v = hi if total_v > hi else (lo if total_v < lo else total_v)
        if limiter.w_rate is not None:
            total_w = limiter.w_rate
        else:
            alpha = self._alpha_max
            total_w = ref.alpha + rw
            total_w = alpha if total_w > alpha else (-alpha if total_w < -alpha else total_w)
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
                     events: list[ControllerEvent]) -> TickResult:
        self._rest_output()  # the output is 0 here; control resumes from that
        if ref is None:
            ref = Reference(pose.x, pose.y, pose.h, 0.0, 0.0, 0.0, 0.0)
        snap = self._snapshot(now_s, pose, ref, Pose(0.0, 0.0, 0.0), v, w, 0.0, 0.0, 0.0, 0.0, 1.0, False)
        return TickResult(0.0, 0.0, snap, tuple(events), self.mode is _FAULT or self._anchor_pending)

    def _snapshot(self, now_s: float, pose: Pose, ref: Reference, error: Pose, v: float, w: float,
                  v_d: float, w_d: float, tau_l: float, tau_r: float, scale: float, terminal: bool) -> Snapshot:
        estimator, mode = self.estimator, self.mode
        stats = estimator.stats
        age = None if stats.last_vision_capture_s is None else now_s - stats.last_vision_capture_s
        localized = estimator.initialized
        cov = estimator.covariance_entries if localized else ()
        # Positional, in field order: a NamedTuple built from keywords costs twice as much.
        return Snapshot(now_s, mode, localized, pose, cov, ref, error, v, w, v_d, w_d, tau_l, tau_r, scale,
                        self.channel_v.theta, self.channel_w.theta, self._target, self._arrived, terminal,
                        age, stats, self._fault_reason if mode is _FAULT else None, self._replans,
                        self.loop_delay_s, self.gain_scale)
