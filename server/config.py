"""Frozen, validated configuration: the robot's body, limits, gains and noises.

Every value carries its unit in its name.  A config can only be built valid:
``__post_init__`` rejects non-finite and out-of-range values with a message
naming the field.  ``load_config(path)`` reads a TOML file with one table per
dataclass (``[robot]``, ``[limits]``, ``[kinematic]``, ``[adaptive]``,
``[estimator]``, ``[field]``, ``[tolerance]``, ``[safety]``); a table or key left out keeps
the default.  ``default_config()`` loads ``robots/default.toml`` shipped with
the package.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping


DEFAULT_CONFIG_PATH = Path(__file__).parent / "robots" / "default.toml"
DEFAULT_CONTROL_RATE_HZ = 500.0


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range."""


def _check(cfg: object, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = ()) -> None:
    for f in fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            raise ConfigError(f"{type(cfg).__name__}.{f.name} must be finite, got {value!r}")
    for name in positive:
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{type(cfg).__name__}.{name} must be > 0, got {getattr(cfg, name)!r}")
    for name in non_negative:
        if not getattr(cfg, name) >= 0:
            raise ConfigError(f"{type(cfg).__name__}.{name} must be >= 0, got {getattr(cfg, name)!r}")


@dataclass(frozen=True, slots=True)
class RobotParams:
    """The physical robot (see robots/default.toml for the sources of each value)."""

    mass_kg: float = 2.5
    inertia_kgm2: float = 0.0105
    wheel_radius_m: float = 0.025
    wheel_base_m: float = 0.15
    body_radius_m: float = 0.09
    torque_max_nm: float = 0.25
    viscous_linear_nspm: float = 0.6
    viscous_angular_nmsprad: float = 0.004
    coulomb_force_n: float = 0.4
    coulomb_moment_nm: float = 0.01
    motor_time_constant_s: float = 0.004
    encoder_counts_per_rev: int = 14746
    # The motors' no-load speed through the gear, at the wheel: the robot's top speed is
    # wheel_radius_m times this (what a speed limit may ask for at most).
    wheel_speed_max_radps: float = 80.0

    def __post_init__(self) -> None:
        _check(
            self,
            positive=(
                "mass_kg", "inertia_kgm2", "wheel_radius_m", "wheel_base_m",
                "body_radius_m", "torque_max_nm", "encoder_counts_per_rev", "wheel_speed_max_radps",
            ),
            non_negative=(
                "viscous_linear_nspm", "viscous_angular_nmsprad", "coulomb_force_n",
                "coulomb_moment_nm", "motor_time_constant_s",
            ),
        )
        if self.wheel_base_m / 2 > self.body_radius_m:
            raise ConfigError("RobotParams: the wheels must fit inside the body (wheel_base_m / 2 <= body_radius_m)")

    @property
    def half_base_m(self) -> float:
        """The paper's L: half the distance between the wheels."""
        return self.wheel_base_m / 2

    @property
    def force_max_n(self) -> float:
        """Largest body force, both wheels at the torque limit."""
        return 2 * self.torque_max_nm / self.wheel_radius_m

    @property
    def speed_max_mps(self) -> float:
        """The robot's top speed: the wheels at the motors' no-load speed."""
        return self.wheel_speed_max_radps * self.wheel_radius_m

    @property
    def metres_per_count(self) -> float:
        return 2 * math.pi * self.wheel_radius_m / self.encoder_counts_per_rev


@dataclass(frozen=True, slots=True)
class Limits:
    """Motion limits the planner respects."""

    v_max_mps: float = 2.0
    a_max_mps2: float = 3.0
    d_max_mps2: float = 4.0
    w_max_radps: float = 6.0
    alpha_max_radps2: float = 30.0
    a_lat_max_mps2: float = 3.0

    def __post_init__(self) -> None:
        _check(self, positive=tuple(f.name for f in fields(self)))


@dataclass(frozen=True, slots=True)
class KinematicGains:
    """Kanayama tracking gains (errata eqs. 10-11) and the terminal regulator.

    Lateral loop about a reference at speed v_r: ω_n = |v_r| √k_y, damping
    ζ = k_h / (2 √k_y) (0.7 here); ``k_h0_radps`` keeps heading correction at
    v_r = 0.  ω_n is capped at ``lateral_bandwidth_max_radps``.
    """

    k_x_ps: float = 6.0
    k_y_pm2: float = 400.0
    k_h_pm: float = 28.0
    k_h0_radps: float = 3.0
    # Above |v_r| = lateral_bandwidth_max / √k_y the lateral gains are scheduled
    # down so ω_n stays at this value (the velocity loop must stay faster).
    lateral_bandwidth_max_radps: float = 12.0
    # Terminal regulator: the polar law (Aicardi et al. 1995) for a target without heading.
    k_rho_ps: float = 2.0
    k_alpha_ps: float = 3.0
    # Gentle near the goal: a turn towards a goal 2 mm away must not overshoot.
    terminal_v_max_mps: float = 0.15
    terminal_w_max_radps: float = 2.0
    blend_time_s: float = 0.15
    # Deadband: inside it the regulator holds still instead of chasing noise,
    # correcting heading and longitudinal error only (gain k_hold_h_radps).
    k_hold_h_radps: float = 8.0
    hold_position_m: float = 0.0015
    hold_heading_rad: float = 0.004
    resume_position_m: float = 0.003
    resume_heading_rad: float = 0.009
    # Parking, with a heading given: a robot whose path ended more than approach_lateral_m beside the
    # target's line (the regulator closes only the error along it and in heading) backs up along the
    # line, approach_back_gain times that offset (within the min and max), and drives in again; at most
    # approach_attempts times a command (and again after each arrival).  The heading leaves the target's
    # by about atan(1.5 / approach_back_gain) on the way (4° here), for offsets up to
    # approach_back_max_m / approach_back_gain (25 mm); the estimated offset must first stand still
    # (within approach_lateral_m, every frame accepted) for approach_dwell_s: a push is seen a vision
    # latency late, and the estimate follows it over a few frames.
    approach_lateral_m: float = 0.002
    approach_back_gain: float = 20.0
    approach_back_min_m: float = 0.06
    approach_back_max_m: float = 0.5
    approach_attempts: int = 3  # 0: never park (a lateral error stays)
    approach_dwell_s: float = 0.1

    def __post_init__(self) -> None:
        _check(self, positive=tuple(f.name for f in fields(self) if f.name != "approach_attempts"),
               non_negative=("approach_attempts",))
        if self.resume_position_m <= self.hold_position_m or self.resume_heading_rad <= self.hold_heading_rad:
            raise ConfigError("KinematicGains: resume thresholds must exceed hold thresholds (hysteresis)")
        if self.approach_lateral_m >= self.resume_position_m:
            raise ConfigError("KinematicGains: approach_lateral_m must be below resume_position_m (a robot "
                              "held beside its target's line within approach_lateral_m must stay held)")
        if self.approach_back_max_m < self.approach_back_min_m:
            raise ConfigError("KinematicGains: approach_back_max_m must be at least approach_back_min_m")


@dataclass(frozen=True, slots=True)
class AdaptiveGains:
    """Model-reference adaptive velocity control (errata eqs. 12-13).

    Per channel: the reference model rate ``lambda``, the learning rates
    ``eps_*`` of the inertia, friction and bias parameters, and projection
    bounds as fractions of the nominal inertia and friction.
    """

    lambda_v_ps: float = 25.0
    lambda_w_ps: float = 30.0
    eps_inertia_v: float = 0.4
    eps_friction_v: float = 2.0
    eps_bias_v: float = 300.0
    eps_inertia_w: float = 0.0004
    eps_friction_w: float = 0.002
    eps_bias_w: float = 2.0
    bound_low: float = 0.3
    bound_high: float = 3.0
    bias_max_fraction: float = 0.6
    enabled: bool = True
    # True: the errata's eq. 12 exactly, the learned inertia scales the feedback gain too
    # (it climbs under loop delay and takes the loop with it: see server/adaptive.py).
    learned_feedback_gain: bool = False
    # The loop delay the gains are designed for (s): measured beyond it (a loaded machine, a slow
    # link to the motors), every feedback gain, kinematic and adaptive, is slowed by
    # delay_design_s / delay (see server/controller.py); 0 (the default for now: slowed, a robot on
    # a loaded machine spins no more but takes 4-14 s where it took 2-3) keeps the configured gains.
    delay_design_s: float = 0.0
    # Feed back the speeds the wheels have by now, not the ones the encoders last saw: the measured
    # speeds carried over the loop delay by the torques sent since (a Smith predictor on the learned
    # model; see server/controller.py).  False feeds back the measured speeds, as the paper does.
    delay_compensation: bool = True

    def __post_init__(self) -> None:
        _check(self, positive=("lambda_v_ps", "lambda_w_ps", "bound_low", "bound_high", "bias_max_fraction"),
               non_negative=("eps_inertia_v", "eps_friction_v", "eps_bias_v",
                             "eps_inertia_w", "eps_friction_w", "eps_bias_w", "delay_design_s"))
        if not self.bound_low < 1.0 < self.bound_high:
            raise ConfigError("AdaptiveGains: need bound_low < 1 < bound_high")


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Extended Kalman filter noises, gating and latency handling (section 5.4).

    Odometry noise grows with distance: σ_Δd = k_d·|Δd| + floor, σ_Δh =
    k_h·|Δh| + k_dh·|Δd|, plus a random walk of ``odo_wheel_var_m2pm`` (m² per
    metre rolled) on each wheel.  Vision noise is per frame.  ``gate_chi2`` is the
    Mahalanobis threshold on a 3-dof innovation (16.27 ≈ 99.9 %).
    """

    odo_k_d: float = 0.02
    odo_k_h: float = 0.03
    odo_k_dh_radpm: float = 0.02
    odo_wheel_var_m2pm: float = 1e-6
    odo_floor_m: float = 1e-5
    odo_floor_rad: float = 1e-5
    vision_sigma_m: float = 0.002
    vision_sigma_rad: float = 0.01
    initial_sigma_m: float = 0.5
    initial_sigma_rad: float = 1.0
    gate_chi2: float = 16.27
    # Re-localisation from frames the gate rejects, when they run in a chain (each within
    # chain_sigmas of the last, carried by odometry, and at most chain_gap_s after it) whose mean
    # fails the gate too: a chain of relocalize_frames within relocalize_near_m of the estimate is
    # this robot (two touching robots' centres are 0.18 m apart: the estimate had drifted, by slip,
    # a push or a model error); a farther one re-seeds only after reset_after_rejections frames
    # over reseed_after_s (a robot carried away; another robot read as this one for less than that
    # is never taken).
    reset_after_rejections: int = 30
    relocalize_frames: int = 8
    relocalize_near_m: float = 0.15
    reseed_after_s: float = 1.5
    chain_sigmas: float = 5.0
    chain_gap_s: float = 0.25
    history_s: float = 0.5
    latency_compensation: bool = True

    def __post_init__(self) -> None:
        _check(self, positive=("vision_sigma_m", "vision_sigma_rad", "initial_sigma_m", "initial_sigma_rad",
                               "gate_chi2", "reset_after_rejections", "history_s", "odo_floor_m", "odo_floor_rad",
                               "relocalize_frames", "relocalize_near_m", "reseed_after_s", "chain_sigmas",
                               "chain_gap_s"),
               non_negative=("odo_k_d", "odo_k_h", "odo_k_dh_radpm", "odo_wheel_var_m2pm"))


@dataclass(frozen=True, slots=True)
class FieldParams:
    """Playing area (SSL division B by default); targets must lie inside it."""

    length_m: float = 9.0
    width_m: float = 6.0
    boundary_m: float = 0.3
    goal_width_m: float = 1.0   # inside the posts (SSL division B; A: 1.8)
    goal_depth_m: float = 0.18  # from the goal line to the back wall's inner face

    def __post_init__(self) -> None:
        _check(self, positive=("length_m", "width_m", "goal_width_m", "goal_depth_m"), non_negative=("boundary_m",))
        if self.goal_width_m >= self.width_m:
            raise ConfigError(f"FieldParams: the goal ({self.goal_width_m} m) must be narrower than the field")

    def contains(self, x_m: float, y_m: float) -> bool:
        """Whether a point lies on the field, its boundary strip included."""
        return (abs(x_m) <= self.length_m / 2 + self.boundary_m
                and abs(y_m) <= self.width_m / 2 + self.boundary_m)


# The SSL's two fields: division A (12 x 9 m, goals 1.8 m) and B (9 x 6 m, goals 1 m), boundary 0.3 m.
DIVISIONS: dict[str, FieldParams] = {
    "A": FieldParams(length_m=12.0, width_m=9.0, boundary_m=0.3, goal_width_m=1.8, goal_depth_m=0.18),
    "B": FieldParams(),
}


@dataclass(frozen=True, slots=True)
class Tolerance:
    """When a setPosition counts as arrived."""

    position_m: float = 0.003
    heading_rad: float = 0.0087
    speed_mps: float = 0.02

    def __post_init__(self) -> None:
        _check(self, positive=tuple(f.name for f in fields(self)))


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """What the controller does when the reference, the estimate or the clock misbehave.

    ``replan_lag_m``: a setPosition whose reference is farther than this from
    the estimate (blocked wheels, a push, a vision correction) is planned
    again from the estimate; so is a halt's hold.  ``replan_lag_rad``: the
    same for the heading while the path runs.  ``stall_s``: a gap between
    ticks longer than this (the process was frozen or starved) drops the
    running command and brakes.  The control law's dt is clamped to
    [``dt_min_s``, ``dt_max_periods`` control periods].  Field boundary: the
    desired speed towards an edge is limited so the robot stops, braking at
    ``d_max`` after ``boundary_lag_s`` of loop lag, with its centre
    ``boundary_margin_m`` inside the field's outer edge.  ``torque_hold_s``:
    each torque the robot sends holds at most this long at the motor drivers,
    then they let the wheels coast (a starved loop cannot keep accelerating
    on its last torque).
    """

    replan_lag_m: float = 0.1
    replan_lag_rad: float = 0.5
    stall_s: float = 1.0
    dt_min_s: float = 1e-4
    dt_max_periods: float = 2.0
    boundary_margin_m: float = 0.02
    boundary_lag_s: float = 0.05
    torque_hold_s: float = 0.02

    def __post_init__(self) -> None:
        _check(self, positive=("replan_lag_m", "replan_lag_rad", "stall_s", "dt_min_s", "dt_max_periods",
                               "torque_hold_s"),
               non_negative=("boundary_margin_m", "boundary_lag_s"))
        if self.dt_max_periods < 1.0:
            raise ConfigError("SafetyParams.dt_max_periods must be >= 1 (a tick is one period long)")


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything a robot's controller needs; one TOML file."""

    robot: RobotParams = dataclasses.field(default_factory=RobotParams)
    limits: Limits = dataclasses.field(default_factory=Limits)
    kinematic: KinematicGains = dataclasses.field(default_factory=KinematicGains)
    adaptive: AdaptiveGains = dataclasses.field(default_factory=AdaptiveGains)
    estimator: EstimatorParams = dataclasses.field(default_factory=EstimatorParams)
    field: FieldParams = dataclasses.field(default_factory=FieldParams)
    tolerance: Tolerance = dataclasses.field(default_factory=Tolerance)
    safety: SafetyParams = dataclasses.field(default_factory=SafetyParams)
    control_rate_hz: float = DEFAULT_CONTROL_RATE_HZ

    def __post_init__(self) -> None:
        _check(self, positive=("control_rate_hz",))
        if self.safety.stall_s <= self.safety.dt_max_periods / self.control_rate_hz:
            raise ConfigError("safety.stall_s must exceed the largest dt (dt_max_periods control periods)")
        check_bounds(self)

    def replace(self, **sections: Any) -> "ControllerConfig":
        """A copy with some sections replaced (each a dataclass or a mapping of changes)."""
        changes = {}
        for name, value in sections.items():
            current = getattr(self, name)
            if isinstance(value, Mapping):
                value = _build(type(current), value, base=current)
            changes[name] = value
        return dataclasses.replace(self, **changes)


_SECTIONS = {f.name: f for f in fields(ControllerConfig) if f.name != "control_rate_hz"}


# -- physical bounds of what may change while the robot runs --------------------------------

HALT_STILL_S = 2.0   # the SSL's promise: every robot still within 2 s of a HALT
HALT_BRAKE_S = 1.5   # of which braking from v_max at d_max may take this much (the rest: loop, motors)
_G_MPS2 = 9.81
_LEARNING_RATE_MAX_X = 100.0  # adaptive.eps_*: at most this many times the shipped rate
_DAMPING_MIN, _DAMPING_MAX = 0.2, 5.0  # of the lateral loop, ζ = k_h / (2 √k_y)


def bounds(cfg: ControllerConfig) -> dict[str, tuple[float, float, str | tuple[str, str]]]:
    """``{"section.key": (low, high, why)}`` for every key a running robot's config may change.

    The bounds follow from the robot's body and motors (``robot.*``), the control rate and the
    SSL's 2 s HALT; a gain's bound from the loop it sits in.  A low bound of 0 excludes 0 where
    the key must be positive (the sections' own checks).  ``why``: one reason for both bounds,
    or ``(why_low, why_high)``.
    """
    rb, lim, kin, ada = cfg.robot, cfg.limits, cfg.kinematic, cfg.adaptive
    accel = rb.force_max_n / rb.mass_kg
    top = rb.speed_max_mps
    turn = 2 * top / rb.wheel_base_m
    cascade_v = f"a loop faster than the speed loop it drives (adaptive.lambda_v_ps = {ada.lambda_v_ps:g}/s) is unstable"
    cascade_w = f"a loop faster than the turn loop it drives (adaptive.lambda_w_ps = {ada.lambda_w_ps:g}/s) is unstable"
    discrete = (f"λ × the control period at most 0.5, a quarter of the discrete loop's stability limit "
                f"(at {cfg.control_rate_hz:g} Hz)")
    shipped = AdaptiveGains()
    out: dict[str, tuple[float, float, str | tuple[str, str]]] = {
        "limits.v_max_mps": (0.0, top, "the robot's top speed (robot.wheel_speed_max_radps × wheel_radius_m)"),
        "limits.a_max_mps2": (0.0, accel, "both wheels at robot.torque_max_nm"),
        "limits.d_max_mps2": (lim.v_max_mps / HALT_BRAKE_S, accel,
                              (f"braking from limits.v_max_mps must take at most {HALT_BRAKE_S:g} s, so a HALT "
                               f"leaves the robot still within {HALT_STILL_S:g} s", "both wheels at robot.torque_max_nm")),
        "limits.w_max_radps": (0.0, turn, "the wheels at the robot's top speed, in opposite directions"),
        "limits.alpha_max_radps2": (0.0, rb.force_max_n * rb.half_base_m / rb.inertia_kgm2,
                                    "both wheels at robot.torque_max_nm, in opposite directions"),
        "limits.a_lat_max_mps2": (0.0, _G_MPS2, "1 g: more needs tyres gripping with a friction above 1"),
        "kinematic.k_x_ps": (0.0, ada.lambda_v_ps, cascade_v),
        "kinematic.k_rho_ps": (0.0, ada.lambda_v_ps, cascade_v),
        "kinematic.k_h0_radps": (0.0, ada.lambda_w_ps, cascade_w),
        "kinematic.lateral_bandwidth_max_radps": (0.0, ada.lambda_w_ps, cascade_w),
        "kinematic.k_alpha_ps": (0.0, ada.lambda_w_ps, cascade_w),
        "kinematic.k_hold_h_radps": (0.0, ada.lambda_w_ps, cascade_w),
        "kinematic.k_y_pm2": ((kin.k_h_pm / (2 * _DAMPING_MAX)) ** 2, (kin.k_h_pm / (2 * _DAMPING_MIN)) ** 2,
                              f"the lateral loop's damping k_h / (2 √k_y) within [{_DAMPING_MIN:g}, {_DAMPING_MAX:g}]"),
        "kinematic.k_h_pm": (2 * _DAMPING_MIN * math.sqrt(kin.k_y_pm2), 2 * _DAMPING_MAX * math.sqrt(kin.k_y_pm2),
                             f"the lateral loop's damping k_h / (2 √k_y) within [{_DAMPING_MIN:g}, {_DAMPING_MAX:g}]"),
        "kinematic.terminal_v_max_mps": (0.0, lim.v_max_mps, "at most limits.v_max_mps"),
        "kinematic.terminal_w_max_radps": (0.0, lim.w_max_radps, "at most limits.w_max_radps"),
        "kinematic.blend_time_s": (0.0, 1.0, "a blend into the regulator longer than 1 s is a second path"),
        "kinematic.hold_position_m": (0.0, 0.05, "a deadband, not a second tolerance"),
        "kinematic.hold_heading_rad": (0.0, 0.1, "a deadband, not a second tolerance"),
        "kinematic.resume_position_m": (0.0, 0.1, "a deadband, not a second tolerance"),
        "kinematic.resume_heading_rad": (0.0, 0.2, "a deadband, not a second tolerance"),
        "kinematic.approach_lateral_m": (0.0, 0.05, "a deadband, not a second tolerance"),
        "kinematic.approach_back_gain": (1.0, 100.0, ("backing up less than the offset turns the robot "
                                                      "across its target's line", "a manoeuvre, not a second path")),
        "kinematic.approach_back_min_m": (0.0, 1.0, "a manoeuvre, not a second path"),
        "kinematic.approach_back_max_m": (0.0, 1.0, "a manoeuvre, not a second path"),
        "kinematic.approach_attempts": (0.0, 20.0, "a robot that fails 20 manoeuvres is blocked: it holds"),
        "kinematic.approach_dwell_s": (0.0, 2.0, "a robot beside its target for 2 s has waited long enough"),
        "adaptive.lambda_v_ps": (0.0, 0.5 * cfg.control_rate_hz, discrete),
        "adaptive.lambda_w_ps": (0.0, 0.5 * cfg.control_rate_hz, discrete),
        "adaptive.bound_low": (0.05, 1.0, "a learned inertia or friction between 5 % and 100 % of the nominal"),
        "adaptive.bound_high": (1.0, 20.0, "a learned inertia or friction at most 20 times the nominal"),
        "adaptive.bias_max_fraction": (0.0, 1.0, "a learned bias takes at most the whole torque"),
        "adaptive.delay_design_s": (0.0, 0.2, "a loop delayed 0.2 s is stalled, not slow"),
        "field.length_m": (1.0, 24.0, "up to twice the SSL's largest field (division A, 12 m)"),
        "field.width_m": (1.0, 18.0, "up to twice the SSL's largest field (division A, 9 m)"),
        "field.boundary_m": (0.0, 2.0, "a boundary strip of at most 2 m"),
        "field.goal_width_m": (0.0, cfg.field.width_m, "narrower than the field"),
        "field.goal_depth_m": (0.0, 1.0, "a goal at most 1 m deep"),
        "tolerance.position_m": (0.0, 0.1, "arrived within 10 cm at most"),
        "tolerance.heading_rad": (0.0, 0.35, "arrived within 20° at most"),
        "tolerance.speed_mps": (0.0, 0.5, "still means below 0.5 m/s at most"),
    }
    for name in ("eps_inertia_v", "eps_friction_v", "eps_bias_v", "eps_inertia_w", "eps_friction_w", "eps_bias_w"):
        out[f"adaptive.{name}"] = (0.0, _LEARNING_RATE_MAX_X * getattr(shipped, name),
                                   f"at most {_LEARNING_RATE_MAX_X:g} times the shipped rate: faster learning chases "
                                   f"the noise")
    return out


def check_bounds(cfg: ControllerConfig) -> None:
    """ConfigError naming the first value outside its physical bound (:func:`bounds`), and why."""
    flat = flatten(cfg)
    for key, (low, high, why) in bounds(cfg).items():
        value = flat[key]
        why_low, why_high = (why, why) if isinstance(why, str) else why
        if value < low:
            raise ConfigError(f"{key} = {value:g} is below {low:.4g}: {why_low}")
        if value > high:
            raise ConfigError(f"{key} = {value:g} is above {high:.4g}: {why_high}")


def _build(cls: type, table: Mapping[str, Any], base: Any | None = None) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = set(table) - set(known)
    if unknown:
        raise ConfigError(f"[{cls.__name__}] unknown keys: {', '.join(sorted(unknown))}")
    values = {name: getattr(base, name) for name in known} if base is not None else {}
    for name, value in table.items():
        default = getattr(base, name) if base is not None else known[name].default
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"[{cls.__name__}] {name} must be true or false, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"[{cls.__name__}] {name} must be an integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"[{cls.__name__}] {name} must be a number, got {value!r}")
        else:
            value = float(value)
        values[name] = value
    return cls(**values)


def config_from_mapping(data: Mapping[str, Any]) -> ControllerConfig:
    """Build a config from a parsed TOML document."""
    unknown = set(data) - set(_SECTIONS) - {"control_rate_hz", "name", "description"}
    if unknown:
        raise ConfigError(f"unknown config tables: {', '.join(sorted(unknown))}")
    sections = {}
    for name, f in _SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, Mapping):
            raise ConfigError(f"[{name}] must be a table")
        sections[name] = _build(f.default_factory().__class__, table)  # type: ignore[misc]
    rate = data.get("control_rate_hz", DEFAULT_CONTROL_RATE_HZ)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        raise ConfigError(f"control_rate_hz must be a number, got {rate!r}")
    return ControllerConfig(**sections, control_rate_hz=float(rate))


def load_config(path: str | Path) -> ControllerConfig:
    """Load a robot config from a TOML file."""
    with open(path, "rb") as fh:
        try:
            data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: {exc}") from exc
    return config_from_mapping(data)


def default_config() -> ControllerConfig:
    """The robot shipped with RACBOT-RT (robots/default.toml)."""
    return load_config(DEFAULT_CONFIG_PATH)


# Sections that can change while the robot runs; the others shape the body
# model and the filter, which are built once (restart the robot to change them).
RUNTIME_SECTIONS = ("limits", "kinematic", "adaptive", "tolerance", "field")


def flatten(cfg: ControllerConfig) -> dict[str, float | int | bool]:
    """Every value as ``"section.key": value`` (what the config queryable returns)."""
    out: dict[str, float | int | bool] = {"control_rate_hz": cfg.control_rate_hz}
    for name in _SECTIONS:
        section = getattr(cfg, name)
        for f in fields(section):
            out[f"{name}.{f.name}"] = getattr(section, f.name)
    return out


def with_changes(cfg: ControllerConfig, changes: Mapping[str, Any],
                 allowed_sections: tuple[str, ...] = RUNTIME_SECTIONS) -> ControllerConfig:
    """A validated copy with ``{"section.key": value}`` changes, or ConfigError naming the problem."""
    grouped: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        section, _, name = key.partition(".")
        if section not in _SECTIONS or not name:
            raise ConfigError(f"unknown config key {key!r} (use 'section.key', sections: {', '.join(_SECTIONS)})")
        if section not in allowed_sections:
            raise ConfigError(f"{key} cannot change while the robot runs (runtime sections: "
                              f"{', '.join(allowed_sections)}); restart the robot with a new config file")
        grouped.setdefault(section, {})[name] = value
    return cfg.replace(**grouped)
