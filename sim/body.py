"""The simulated robot body: the paper's dynamic model with its wheels and encoders.

State: pose (x, y, h) in the field frame, forward speed ``v`` (m/s), yaw rate
``w`` (rad/s), a lateral skid speed ``u`` (m/s, zero unless pushed sideways),
the two motor torques (N·m) and the two wheel angles (rad).

Dynamics (errata eqs. 1-3, reduced to the body frame, left wheel 1, right 2)::

    m v̇ = (τ_l + τ_r)/R − c v − F_c sgn v + F_ext·ĥ
    I ẇ = L (τ_r − τ_l)/R − c_w w − M_c sgn w

with the non-holonomic constraint ``ẋ sin h − ẏ cos h = 0`` held by the
wheels (a sideways push skids and decays in ``skid_time_s``).  Each motor
follows its commanded torque with a first-order lag and saturates at
``torque_max_nm``.  Encoders count ``encoder_counts_per_rev`` a revolution of
the wheel and report whole counts.

Disturbances (see ``sim.disturbances``) act through :class:`Effects`: a
blocked wheel pins that wheel's ground speed to zero (the robot pivots about
it), slip spins a wheel faster than the ground moves and weakens its grip, a
constant force (the power cable) and impulses (pushes) act on the body.

A real robot's wheels (``wheels``, a :class:`racbot.sim.plant.Wheels`; None
is the ideal body above, bit for bit) add per-wheel radii, friction-limited
traction (beyond ``traction_mu`` of the weight a wheel carries it slips:
ground force at the limit, the excess torque spinning the wheel up against
its inertia, the encoder counting the spin), finite lateral grip (the
sideways force that keeps the robot on its wheels' line, ``m (v w - u /
skid_time_s)``, is held up to ``lateral_mu`` of the weight; beyond it the
robot skids outwards) and back-EMF (the torque that drives a wheel falls
linearly to zero at the motor's no-load speed).

Inputs: commanded wheel torques (N·m) and ``dt_s``.  Outputs: the true pose
and the encoder counts.  No wall clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from racbot.server.config import RobotParams
from racbot.server.geometry import Pose, wrap_angle

if TYPE_CHECKING:
    from racbot.sim.plant import Wheels


@dataclass(slots=True)
class Effects:
    """What the disturbances do to the body during one physics step."""

    blocked_left: bool = False
    blocked_right: bool = False
    slip_left: float = 0.0
    slip_right: float = 0.0
    force_world_n: tuple[float, float] = (0.0, 0.0)
    impulse_world_ns: tuple[float, float] = (0.0, 0.0)
    angular_impulse_nms: float = 0.0


NO_EFFECTS = Effects()

HOLD_TIME_S = 0.02  # a braking motor driver stops its wheel's ground speed with this time constant
GRAVITY_MPS2 = 9.81


class _Constants(NamedTuple):
    """The parameters ``step`` reads, fetched once (attribute lookups add up at 1 kHz)."""

    R: float  # wheel radius, m
    L: float  # half the wheel base, m
    torque_max_nm: float
    mass_kg: float
    inertia_kgm2: float
    viscous_linear_nspm: float
    viscous_angular_nmsprad: float
    coulomb_force_n: float
    coulomb_moment_nm: float


@dataclass(slots=True)
class BodyState:
    x: float = 0.0
    y: float = 0.0
    h: float = 0.0
    v: float = 0.0
    w: float = 0.0
    u: float = 0.0
    torque_left: float = 0.0
    torque_right: float = 0.0
    wheel_left_rad: float = 0.0
    wheel_right_rad: float = 0.0
    # A real body's slipping wheels (surface speed minus ground speed, m/s; 0 while they grip).
    slip_left: float = 0.0
    slip_right: float = 0.0


@dataclass(slots=True)
class RobotBody:
    """One simulated differential-drive robot.

    ``params`` is the *true* robot, which may differ from the controller's
    model.  ``odometry_noise_m2pm`` adds a random walk to each wheel's
    measured travel: variance per metre rolled (wheel-ground contact noise).
    """

    params: RobotParams
    state: BodyState = field(default_factory=BodyState)
    odometry_noise_m2pm: float = 0.0
    skid_time_s: float = 0.05
    seed: int = 0
    wheels: "Wheels | None" = None  # a real robot's wheels (sim.plant); None: the ideal body
    _rng: np.random.Generator = field(init=False, repr=False)
    _encoder_offset_left_rad: float = field(default=0.0, init=False)
    _encoder_offset_right_rad: float = field(default=0.0, init=False)
    _lag_dt_s: float = field(default=-1.0, init=False, repr=False)
    _lag_k: float = field(default=1.0, init=False, repr=False)
    _consts: _Constants = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        p = self.params
        self._consts = _Constants(p.wheel_radius_m, p.half_base_m, p.torque_max_nm, p.mass_kg, p.inertia_kgm2,
                                  p.viscous_linear_nspm, p.viscous_angular_nmsprad, p.coulomb_force_n,
                                  p.coulomb_moment_nm)

    @classmethod
    def at(cls, params: RobotParams, pose: Pose, **kwargs: object) -> "RobotBody":
        return cls(params, BodyState(x=pose.x, y=pose.y, h=wrap_angle(pose.h)), **kwargs)  # type: ignore[arg-type]

    @property
    def pose(self) -> Pose:
        s = self.state
        return Pose(s.x, s.y, s.h)

    @property
    def encoder_counts(self) -> tuple[int, int]:
        """Whole encoder counts of the (left, right) wheel since start."""
        s = self.state
        scale = self.params.encoder_counts_per_rev / (2 * math.pi)
        return (math.floor((s.wheel_left_rad + self._encoder_offset_left_rad) * scale),
                math.floor((s.wheel_right_rad + self._encoder_offset_right_rad) * scale))

    def holding_torques(self, stop_time_s: float = HOLD_TIME_S) -> tuple[float, float]:
        """What a motor driver commands to stop the wheels: each wheel's ground speed
        driven to zero with time constant ``stop_time_s`` (the motor limit then saturates it)."""
        s, c = self.state, self._consts
        L = c.L
        gain = c.R * 0.5 * c.mass_kg / stop_time_s  # N·m per m/s: half the mass on each wheel
        return -gain * (s.v - L * s.w), -gain * (s.v + L * s.w)

    def step(self, dt_s: float, torque_cmd: tuple[float, float], effects: Effects = NO_EFFECTS) -> None:
        if self.wheels is not None:
            self._step_real(dt_s, torque_cmd, effects, self.wheels)
            return
        s = self.state
        R, L, lim, m, inertia, c_v, c_w, f_coulomb, m_coulomb = self._consts
        disturbed = effects is not NO_EFFECTS

        # Motors: the command saturated, then a first-order lag towards it.
        torque_l, torque_r = self._motors(dt_s, torque_cmd)

        # Wheel forces on the ground; a slipping wheel transmits less.
        f_l = torque_l / R
        f_r = torque_r / R
        ch, sh = math.cos(s.h), math.sin(s.h)
        force = f_l + f_r
        if disturbed:
            f_l *= 1.0 - effects.slip_left
            f_r *= 1.0 - effects.slip_right
            fx, fy = effects.force_world_n
            force = f_l + f_r + fx * ch + fy * sh
        force -= c_v * s.v
        moment = L * (f_r - f_l) - c_w * s.w

        v_new = _coulomb(s.v + force / m * dt_s, f_coulomb / m * dt_s)
        w_new = _coulomb(s.w + moment / inertia * dt_s, m_coulomb / inertia * dt_s)
        u_new = s.u
        if disturbed:
            v_new, w_new, u_new = self._disturb(effects, v_new, w_new, u_new, ch, sh)
        if u_new:
            u_new *= math.exp(-dt_s / self.skid_time_s)

        self._move(dt_s, v_new, w_new, u_new, ch, sh)
        # Wheels: ground travel of each wheel, faster when slipping.
        self._roll(effects, (v_new - L * w_new) * dt_s, (v_new + L * w_new) * dt_s, R, R)

    def _motors(self, dt_s: float, torque_cmd: tuple[float, float]) -> tuple[float, float]:
        """The motors' torques after this step: the command saturated, then the first-order lag."""
        s, lim = self.state, self._consts.torque_max_nm
        cmd_l, cmd_r = torque_cmd
        if not -lim <= cmd_l <= lim:
            cmd_l = lim if cmd_l > 0 else -lim
        if not -lim <= cmd_r <= lim:
            cmd_r = lim if cmd_r > 0 else -lim
        if dt_s != self._lag_dt_s:
            self._lag_dt_s = dt_s
            tau_m = self.params.motor_time_constant_s
            self._lag_k = 1.0 if tau_m == 0 else 1.0 - math.exp(-dt_s / tau_m)
        s.torque_left += (cmd_l - s.torque_left) * self._lag_k
        s.torque_right += (cmd_r - s.torque_right) * self._lag_k
        return s.torque_left, s.torque_right

    def _step_real(self, dt_s: float, torque_cmd: tuple[float, float], effects: Effects, wheels: "Wheels") -> None:
        """One step of a real robot's body: slipping wheels, finite grip, back-EMF (module docstring)."""
        s = self.state
        R, L, lim, m, inertia, c_v, c_w, f_coulomb, m_coulomb = self._consts
        radius = (R * wheels.radius_scale[0], R * wheels.radius_scale[1])
        tau = list(self._motors(dt_s, torque_cmd))
        ground = (s.v - L * s.w, s.v + L * s.w)  # each wheel's contact point, m/s along the heading
        slip = [s.slip_left, s.slip_right]
        if wheels.back_emf:
            top = self.params.wheel_speed_max_radps
            for i in (0, 1):
                spin = (ground[i] + slip[i]) / radius[i]
                if tau[i] * spin > 0:  # driving: the motor's speed eats its torque
                    tau[i] = math.copysign(min(abs(tau[i]), lim * max(0.0, 1.0 - abs(spin) / top)), tau[i])
        # Traction: each wheel pushes the ground with at most mu of the weight it carries.
        grip_n = wheels.traction_mu * m * GRAVITY_MPS2 / 2
        mass_at_rim = [wheels.inertia_kgm2 / (r * r) for r in radius]
        f = [0.0, 0.0]
        for i in (0, 1):
            demand = tau[i] / radius[i]
            if slip[i] == 0.0 and abs(demand) <= grip_n:
                f[i] = demand  # gripping
                continue
            sign = math.copysign(1.0, slip[i] if slip[i] != 0.0 else demand)
            f[i] = sign * grip_n  # sliding friction opposes the slip
            new_slip = slip[i] + (demand - f[i]) / mass_at_rim[i] * dt_s
            slip[i] = 0.0 if new_slip * sign <= 0.0 else new_slip  # grips again once the slip ends
        f_l, f_r = f
        ch, sh = math.cos(s.h), math.sin(s.h)
        force = f_l + f_r
        disturbed = effects is not NO_EFFECTS
        if disturbed:
            f_l *= 1.0 - effects.slip_left
            f_r *= 1.0 - effects.slip_right
            fx, fy = effects.force_world_n
            force = f_l + f_r + fx * ch + fy * sh
        force -= c_v * s.v
        moment = L * (f_r - f_l) - c_w * s.w
        # Lateral grip: the sideways acceleration that keeps the robot on its wheels' line (and
        # ends a skid), held up to lateral_mu g; the rest is a skid, the frame turning under it.
        u = s.u
        if wheels.lateral_mu == math.inf:
            du = -u * (1.0 - math.exp(-dt_s / self.skid_time_s))
            dv_turn = 0.0
        else:
            need = s.w * s.v - u / self.skid_time_s
            cap = wheels.lateral_mu * GRAVITY_MPS2
            held = min(max(need, -cap), cap)
            du = (held - s.w * s.v) * dt_s
            dv_turn = s.w * u * dt_s  # the body frame turns: sideways speed becomes forward speed
        v_new = _coulomb(s.v + force / m * dt_s + dv_turn, f_coulomb / m * dt_s)
        w_new = _coulomb(s.w + moment / inertia * dt_s, m_coulomb / inertia * dt_s)
        u_new = u + du
        if disturbed:
            v_new, w_new, u_new = self._disturb(effects, v_new, w_new, u_new, ch, sh)

        self._move(dt_s, v_new, w_new, u_new, ch, sh)
        s.slip_left, s.slip_right = slip
        # Wheels: ground travel plus the slip, each on its own radius.
        self._roll(effects, (v_new - L * w_new + slip[0]) * dt_s, (v_new + L * w_new + slip[1]) * dt_s, *radius)

    def _move(self, dt_s: float, v: float, w: float, u: float, ch: float, sh: float) -> None:
        """The pose after the step: the exact arc for (v, w), plus the skid ``u``; the new speeds."""
        s = self.state
        dh = w * dt_s
        if abs(dh) < 1e-9:
            dx_body, dy_body = v * dt_s, 0.0
        else:
            radius = v / w
            dx_body, dy_body = radius * math.sin(dh), radius * (1.0 - math.cos(dh))
        dy_body += u * dt_s
        s.x += dx_body * ch - dy_body * sh
        s.y += dx_body * sh + dy_body * ch
        h = s.h + dh
        s.h = h if -math.pi < h <= math.pi else wrap_angle(h)
        s.v, s.w, s.u = v, w, u

    def _roll(self, effects: Effects, travel_l: float, travel_r: float, radius_l: float, radius_r: float) -> None:
        """Turn the wheels by each one's travel (m) on its radius: none when blocked, more when slipping."""
        s = self.state
        if effects is not NO_EFFECTS:
            travel_l = 0.0 if effects.blocked_left else travel_l / (1.0 - effects.slip_left)
            travel_r = 0.0 if effects.blocked_right else travel_r / (1.0 - effects.slip_right)
        s.wheel_left_rad += travel_l / radius_l
        s.wheel_right_rad += travel_r / radius_r
        if self.odometry_noise_m2pm > 0.0:
            sd = math.sqrt(self.odometry_noise_m2pm)
            self._encoder_offset_left_rad += sd * math.sqrt(abs(travel_l)) * self._rng.standard_normal() / radius_l
            self._encoder_offset_right_rad += sd * math.sqrt(abs(travel_r)) * self._rng.standard_normal() / radius_r

    def _disturb(self, effects: Effects, v: float, w: float, u: float, ch: float, sh: float
                 ) -> tuple[float, float, float]:
        """Pushes and blocked wheels: the new (v, w, u) after this step's impulses."""
        c = self._consts
        L, m, inertia = c.L, c.mass_kg, c.inertia_kgm2
        # Impulses (pushes): the forward part and the moment change (v, w);
        # the sideways part makes the robot skid.
        ix, iy = effects.impulse_world_ns
        if ix or iy or effects.angular_impulse_nms:
            v += (ix * ch + iy * sh) / m
            u += (-ix * sh + iy * ch) / m
            w += effects.angular_impulse_nms / inertia
        # A blocked wheel: the impulse at that wheel that zeroes its ground
        # speed, v ∓ L w = 0, applied through the body's mass and inertia.
        if effects.blocked_left and effects.blocked_right:
            return 0.0, 0.0, u
        if effects.blocked_left or effects.blocked_right:
            side = -1.0 if effects.blocked_left else 1.0  # the blocked wheel's ground speed is v + side·L·w
            eff_inv = 1.0 / m + L * L / inertia
            lam = -(v + side * L * w) / eff_inv
            v += lam / m
            w += side * L * lam / inertia
        return v, w, u


def _coulomb(speed: float, dv: float) -> float:
    """Coulomb friction of at most ``dv`` this step: opposes motion, never reverses it."""
    if speed > dv:
        return speed - dv
    if speed < -dv:
        return speed + dv
    return 0.0
