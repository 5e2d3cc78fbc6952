"""Kinematic controllers: Kanayama tracking and the terminal posture regulator.

Inputs: the pose error ``q_e = (x_e, y_e, h_e)`` of the reference in the
robot's frame (``geometry.pose_error``, eq. 9 corrected) and the reference
velocities ``(v_r, ω_r)``.  Output: the desired body velocities
``(v_d, ω_d)`` in m/s and rad/s.  Parameters: ``config.KinematicGains``.

**Tracking** (errata eqs. 10-11, Kanayama 1990)::

    v_d = v_r cos h_e + k_x x_e
    ω_d = ω_r + v_r k_y y_e + (k_h |v_r| + k_h0) sin h_e

Linearised about the reference the lateral error obeys
``ÿ_e = −v_r² k_y y_e − (k_h |v_r| + k_h0) ẏ_e``: natural frequency
``|v_r| √k_y`` (gain-scheduled down to a cap at high speed), stable for either sign of ``v_r`` (the ``|v_r|`` keeps the
damping positive when driving backwards; ``k_h0`` keeps heading correction at
``v_r = 0``, the paper's variant).  Given the rate limit ω_d will meet
(``alpha_max``), the lateral term is bounded by ``alpha_max / ω_n``: a
rate-limited ω_d lagging a large lateral swing would otherwise feed a growing
oscillation; a large lateral error is closed at a bounded approach angle.

**Terminal regulator.**  With ``v_r = 0`` Kanayama's law stops correcting
``y_e`` (Brockett: no smooth time-invariant feedback stabilises a unicycle's
pose).  When the path has ended the controller hands over to a regulator that
never chases the lateral error itself.  With a goal heading it closes the error
along the robot's heading and in heading (``v = k_x x_e``, ``ω = k_hold h_e``);
a robot left more than ``approach_lateral_m`` beside the goal's line is given a
manoeuvre instead (the controller plans it: back up along the line, drive in
again, tracked by Kanayama's law while the reference moves), as a driver
parks.  The polar Lyapunov law of Aicardi, Casalino, Bicchi and Balestrino
(1995) with its heading term, tried first, turned a robot 12 mm beside its goal
by 155° and back on a plant with slip, motor lag and a camera bias, and never
settled.  Without a goal heading the polar law's bearing part remains: with
``e`` the distance to the goal and ``α`` its bearing from the heading,
``v = k_ρ e cos α``, ``ω = k_α α``, driving backwards when the goal is behind.
Inside a deadband around the goal (with hysteresis) the regulator stops chasing
measurement noise and only holds.  Its output is bounded
(``terminal_v_max_mps``, ``terminal_w_max_radps``).

**Output limits** (:class:`OutputLimiter`, like ros2 diff_drive's
``speed_limiter``), whatever the reference or the feedback ask:

- speed: ``|v_d| <= v_cap`` and ``|ω_d| <= ω_cap`` (the controller passes the
  active limits, or the reference's own speed while it brakes from above them);
- field boundary: along the direction of travel, with ``D`` the distance to
  the outer edge minus ``boundary_margin_m`` and ``τ = boundary_lag_s``,
  ``|v_d| <= −d τ + sqrt((d τ)² + 2 d D)``: the speed from which braking at
  ``d = d_max`` after ``τ`` of loop lag stops within ``D`` (``v τ + v²/2d = D``).
  Driving along or away from an edge is not slowed;
- rate: ``v_d`` gains speed at most at ``a_max`` and loses it at most at
  ``d_max``, ``ω_d`` changes at most at ``alpha_max`` (per elapsed second of
  real time, so a loop that ticks late still keeps up with its path and brakes
  at ``d_max``; the controller caps the step for gaining speed and turning).
  The controller raises ``τ`` (:meth:`OutputLimiter.lag`) while its ticks
  come late.
  The rate limit acts last: a cap that drops (a turn towards an edge, a lower
  speed limit) is reached braking at ``d_max``, never by a step.
"""

from __future__ import annotations

import math

from racbot.server.config import FieldParams, KinematicGains, Limits, SafetyParams
from racbot.server.geometry import Pose, pose_error, wrap_angle

# A rate-limited output still this many steps short of the demand keeps ramping: its
# rate is fed forward exactly.  Closer, it is a step of noise (a vision frame moving
# the estimate by a few mm) and the filtered rate is used: no torque spike for it.
_RAMP_TICKS = 4


def kanayama(error: Pose, v_r: float, w_r: float, gains: KinematicGains,
             alpha_max_radps2: float | None = None) -> tuple[float, float]:
    """Desired (v, ω) that track a reference moving at (v_r, ω_r).

    With ``alpha_max_radps2`` (the rate limit ω_d will meet), the lateral term
    ``v_r k_y y_e`` is bounded by ``alpha_max / ω_n``: in the linear loop it swings
    at ω_n, so its rate then stays within the limit.  A larger lateral error is
    closed at a bounded approach angle instead; unbounded, a rate-limited ω_d
    would lag the loop into a growing oscillation.
    """
    speed = abs(v_r)
    k_y, k_h = gains.k_y_pm2, gains.k_h_pm
    bandwidth = speed * math.sqrt(k_y)
    if bandwidth > gains.lateral_bandwidth_max_radps:
        # Keep ω_n at the cap and ζ unchanged: k_y ∝ scale², k_h ∝ scale.
        scale = gains.lateral_bandwidth_max_radps / bandwidth
        k_y, k_h = k_y * scale * scale, k_h * scale
        bandwidth = gains.lateral_bandwidth_max_radps
    v_d = v_r * math.cos(error.h) + gains.k_x_ps * error.x
    lateral = v_r * k_y * error.y
    if alpha_max_radps2 is not None and bandwidth > 0.0:
        bound = alpha_max_radps2 / bandwidth
        lateral = bound if lateral > bound else (-bound if lateral < -bound else lateral)
    w_d = w_r + lateral + (k_h * speed + gains.k_h0_radps) * math.sin(error.h)
    return v_d, w_d


class TerminalRegulator:
    """Drives the last centimetres to a fixed pose without chattering.

    State: whether it is holding (inside the deadband) and whether it drives
    backwards.  Call :meth:`reset` when a new goal is set.

    With a heading given it never turns towards the goal: it closes the error
    along the goal's line and in heading only (the hold law), and says when the
    robot stands too far beside that line (:meth:`wants_approach`): the
    controller then plans a manoeuvre (back up along the line, drive in again),
    which the tracking law follows while the lateral error is closed.  Driven
    by the polar law instead, a robot 12 mm beside its goal on a plant with
    slip, motor lag and vision bias turned 155° and back and never settled.
    Without a heading the polar law (α only) turns towards the goal and drives.
    """

    def __init__(self, gains: KinematicGains) -> None:
        self.gains = gains
        self.holding = False
        self.reverse: bool | None = None

    def reset(self) -> None:
        self.holding = False
        self.reverse = None

    @staticmethod
    def offsets(robot: Pose, goal: Pose) -> tuple[float, float]:
        """The robot's (along, beside) offsets from the goal, in the goal's frame (m)."""
        c, s = math.cos(goal.h), math.sin(goal.h)
        dx, dy = robot.x - goal.x, robot.y - goal.y
        return c * dx + s * dy, c * dy - s * dx

    def wants_approach(self, robot: Pose, goal: Pose) -> bool:
        """Heading given: whether the robot, not holding, stands beyond ``approach_lateral_m`` beside the goal's line."""
        return not self.holding and abs(self.offsets(robot, goal)[1]) > self.gains.approach_lateral_m

    def command(self, robot: Pose, goal: Pose, heading_given: bool) -> tuple[float, float]:
        g = self.gains
        err = pose_error(robot, goal)
        dist = math.hypot(err.x, err.y)

        if heading_given:
            heading_err = abs(err.h)
            if self.holding:
                if dist > g.resume_position_m or heading_err > g.resume_heading_rad:
                    self.holding = False
            else:
                along, beside = self.offsets(robot, goal)
                if (abs(along) < g.hold_position_m and abs(beside) <= g.approach_lateral_m
                        and heading_err < g.hold_heading_rad):
                    self.holding = True
            v = g.k_x_ps * err.x
            w = g.k_hold_h_radps * err.h
        else:
            if self.holding:
                if dist > g.resume_position_m:
                    self.holding = False
            elif dist < g.hold_position_m:
                self.holding = True
            if self.holding or dist < g.hold_position_m:
                return g.k_x_ps * err.x, 0.0
            # Choose the driving direction once per approach, with hysteresis.
            bearing = math.atan2(err.y, err.x)
            if self.reverse is None:
                self.reverse = abs(bearing) > math.pi / 2
            elif self.reverse and abs(bearing) < math.pi / 2 - 0.4:
                self.reverse = False
            elif not self.reverse and abs(bearing) > math.pi / 2 + 0.4:
                self.reverse = True
            sign = -1.0 if self.reverse else 1.0
            alpha = wrap_angle(bearing + (math.pi if self.reverse else 0.0))
            v = sign * g.k_rho_ps * dist * math.cos(alpha)
            w = g.k_alpha_ps * alpha
        v = min(max(v, -g.terminal_v_max_mps), g.terminal_v_max_mps)
        w = min(max(w, -g.terminal_w_max_radps), g.terminal_w_max_radps)
        return v, w


class OutputLimiter:
    """Speed, boundary and rate limits on the desired velocities (see the module docstring).

    State: the last output ``(v, ω)`` (m/s, rad/s) and the active speed limit
    ``v_limit``.  :meth:`reset` restarts the output (at 0 after idle; at the
    measured velocities when a brake or a re-plan starts from the robot).
    ``target`` widens the boundary so a setPosition target on the edge itself
    stays reachable.
    """

    __slots__ = ("v", "w", "v_rate", "w_rate", "v_limit", "w_limit", "_a", "_d", "_alpha", "_dtau", "_dtau2",
                 "_two_d", "_tau", "_tau_cfg", "_x_edge", "_y_edge", "_x_max", "_y_max")

    def __init__(self, limits: Limits, field: FieldParams, safety: SafetyParams) -> None:
        self.v = self.w = 0.0
        self.v_limit = limits.v_max_mps  # the active speed limit: a setPosition's v_max, else v_max
        # The output's rate when a limit fixes it (m/s², rad/s²), else None: 0 at a speed cap;
        # the rate limit's own rate while it is far from meeting the demand (a ramp that
        # goes on).  Otherwise the controller feeds forward the rate it measures.
        self.v_rate: float | None = None
        self.w_rate: float | None = None
        self.configure(limits, field, safety)

    def configure(self, limits: Limits, field: FieldParams, safety: SafetyParams) -> None:
        self.w_limit = limits.w_max_radps
        self._a, self._d, self._alpha = limits.a_max_mps2, limits.d_max_mps2, limits.alpha_max_radps2
        self._tau_cfg = self._tau = safety.boundary_lag_s
        self._dtau = self._d * self._tau
        self._dtau2 = self._dtau * self._dtau
        self._two_d = 2.0 * self._d
        self._x_edge = field.length_m / 2 + field.boundary_m - safety.boundary_margin_m
        self._y_edge = field.width_m / 2 + field.boundary_m - safety.boundary_margin_m
        self._x_max, self._y_max = self._x_edge, self._y_edge

    def reset(self, v_mps: float, w_radps: float) -> None:
        self.v, self.w = v_mps, w_radps
        self.v_rate = self.w_rate = None

    def lag(self, tau_s: float) -> None:
        """Plan the boundary for ``tau_s`` of loop lag (never less than ``boundary_lag_s``)."""
        tau = tau_s if tau_s > self._tau_cfg else self._tau_cfg
        if tau != self._tau:
            self._tau = tau
            self._dtau = self._d * tau
            self._dtau2 = self._dtau * self._dtau

    def target(self, x_m: float | None, y_m: float | None) -> None:
        """Let the robot reach (x, y) even inside the margin (None: the plain edge)."""
        if x_m is None or y_m is None:
            self._x_max, self._y_max = self._x_edge, self._y_edge
        else:
            self._x_max, self._y_max = max(self._x_edge, abs(x_m)), max(self._y_edge, abs(y_m))

    def boundary_speed(self, pose: Pose, sign: float) -> float:
        """The largest speed driving along ``sign`` × the heading from which the robot stops inside."""
        c, s = math.cos(pose.h), math.sin(pose.h)
        if sign < 0.0:
            c, s = -c, -s
        dist = math.inf
        if c > 1e-9:
            dist = (self._x_max - pose.x) / c
        elif c < -1e-9:
            dist = (self._x_max + pose.x) / -c
        if s > 1e-9:
            dist = min(dist, (self._y_max - pose.y) / s)
        elif s < -1e-9:
            dist = min(dist, (self._y_max + pose.y) / -s)
        if dist <= 0.0:
            return 0.0
        if dist == math.inf:
            return math.inf
        return math.sqrt(self._dtau2 + self._two_d * dist) - self._dtau

    def limit(self, v: float, w: float, v_ref: float, w_ref: float, pose: Pose, step_s: float,
              brake_s: float | None = None) -> tuple[float, float]:
        """Bound ``(v, w)``, desired ``step_s`` after the last output, and remember the result.

        ``brake_s``: the real time since the last output, if longer (speed is lost at ``d_max``
        over it).

        The speed caps are the active limits ``v_limit``, ``w_limit``, or the reference's own
        ``|v_ref|``, ``|w_ref|`` while it brakes from above them (a halt from a pushed robot).
        """
        v_cap, w_cap = self.v_limit, self.w_limit
        if v_ref > v_cap:
            v_cap = v_ref
        elif -v_ref > v_cap:
            v_cap = -v_ref
        if w_ref > w_cap:
            w_cap = w_ref
        elif -w_ref > w_cap:
            w_cap = -w_ref
        v_rate = w_rate = None
        if v > v_cap:
            v, v_rate = v_cap, 0.0
        elif v < -v_cap:
            v, v_rate = -v_cap, 0.0
        if w > w_cap:
            w, w_rate = w_cap, 0.0
        elif w < -w_cap:
            w, w_rate = -w_cap, 0.0
        if v != 0.0:
            speed = v if v > 0.0 else -v
            # Fast path: stopping from ``speed`` (τ of lag, then d) fits well inside the field
            # when it fits in the distance to the nearest edge along any direction.
            x, y = pose.x, pose.y
            room = self._x_max - (x if x >= 0.0 else -x)
            room_y = self._y_max - (y if y >= 0.0 else -y)
            if room_y < room:
                room = room_y
            if speed * (self._tau + speed / self._two_d) > room:
                cap = self.boundary_speed(pose, v)
                if speed > cap:
                    v = cap if v > 0.0 else -cap
        v0, a, d = self.v, self._a * step_s, self._d * (step_s if brake_s is None or brake_s < step_s else brake_s)
        if v > v0:
            if v0 >= 0.0:
                hi = v0 + a
            else:                       # slowing down towards 0 at d, then speeding up at a
                hi = v0 + d
                if hi > 0.0:
                    hi = a * (step_s + v0 / self._d)
            if v > hi:
                if step_s > 0.0 and v - hi > _RAMP_TICKS * (hi - v0):
                    v_rate = (hi - v0) / step_s  # a ramp that goes on: its rate is known
                v = hi
        elif v < v0:
            if v0 <= 0.0:
                lo = v0 - a
            else:
                lo = v0 - d
                if lo < 0.0:
                    lo = -a * (step_s - v0 / self._d)
            if v < lo:
                if step_s > 0.0 and lo - v > _RAMP_TICKS * (v0 - lo):
                    v_rate = (lo - v0) / step_s
                v = lo
        w0, dw = self.w, self._alpha * step_s
        if w > w0 + dw:
            w, w_rate = w0 + dw, (self._alpha if w - w0 > (_RAMP_TICKS + 1) * dw else None)
        elif w < w0 - dw:
            w, w_rate = w0 - dw, (-self._alpha if w0 - w > (_RAMP_TICKS + 1) * dw else None)
        self.v, self.w, self.v_rate, self.w_rate = v, w, v_rate, w_rate
        return v, w
