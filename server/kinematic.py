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
``v_r = 0``, the paper's variant).

**Terminal posture regulator.**  With ``v_r = 0`` Kanayama's law stops
correcting ``y_e`` (Brockett: no smooth time-invariant feedback stabilises a
unicycle's pose).  Near the goal the controller hands over to the polar
Lyapunov law of Aicardi, Casalino, Bicchi and Balestrino (1995): with ``e``
the distance to the goal, ``α`` the goal's bearing from the heading and ``θ``
the bearing from the goal heading::

    v = k_ρ e cos α
    ω = k_α α + k_ρ (cos α sin α / α)(α + k_θ θ)

``V = ½(e² + α² + k_θ θ²)`` has ``V̇ = −k_ρ cos²α e² − k_α α² ≤ 0``.  The
law drives backwards when the goal is behind (the same law for the robot
turned by π).  Inside a deadband around the goal (with hysteresis) it stops
chasing measurement noise and only holds: ``v = k_x x_e``, ``ω = k_hold h_e``.
Its output is bounded (``terminal_v_max_mps``, ``terminal_w_max_radps``) so
the turn towards a goal a few millimetres to the side never overshoots.
"""

from __future__ import annotations

import math

from racbot.server.config import KinematicGains
from racbot.server.geometry import Pose, pose_error, wrap_angle


def kanayama(error: Pose, v_r: float, w_r: float, gains: KinematicGains) -> tuple[float, float]:
    """Desired (v, ω) that track a reference moving at (v_r, ω_r)."""
    speed = abs(v_r)
    k_y, k_h = gains.k_y_pm2, gains.k_h_pm
    bandwidth = speed * math.sqrt(k_y)
    if bandwidth > gains.lateral_bandwidth_max_radps:
        # Keep ω_n at the cap and ζ unchanged: k_y ∝ scale², k_h ∝ scale.
        scale = gains.lateral_bandwidth_max_radps / bandwidth
        k_y, k_h = k_y * scale * scale, k_h * scale
    v_d = v_r * math.cos(error.h) + gains.k_x_ps * error.x
    w_d = w_r + v_r * k_y * error.y + (k_h * speed + gains.k_h0_radps) * math.sin(error.h)
    return v_d, w_d


def _sinc_cos(alpha: float) -> float:
    """cos α · sin α / α, continuous at α = 0."""
    if abs(alpha) < 1e-6:
        return 1.0
    return math.cos(alpha) * math.sin(alpha) / alpha


class TerminalRegulator:
    """Drives the last centimetres to a fixed pose without chattering.

    State: whether it is holding (inside the deadband) and whether it drives
    backwards.  Call :meth:`reset` when a new goal is set.
    """

    def __init__(self, gains: KinematicGains) -> None:
        self.gains = gains
        self.holding = False
        self.reverse: bool | None = None

    def reset(self) -> None:
        self.holding = False
        self.reverse = None

    def command(self, robot: Pose, goal: Pose, heading_given: bool) -> tuple[float, float]:
        g = self.gains
        err = pose_error(robot, goal)
        dist = math.hypot(err.x, err.y)
        heading_err = abs(err.h) if heading_given else 0.0

        if self.holding:
            if dist > g.resume_position_m or heading_err > g.resume_heading_rad:
                self.holding = False
        elif dist < g.hold_position_m and heading_err < g.hold_heading_rad:
            self.holding = True
        if self.holding or dist < g.hold_position_m:
            # Hold: longitudinal and heading only; the lateral error is inside the deadband.
            return g.k_x_ps * err.x, (g.k_hold_h_radps * err.h if heading_given else 0.0)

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
        if heading_given:
            # θ: the line to the goal seen from the goal's heading (flipped when reversing).
            theta = wrap_angle(alpha - err.h)
            w = g.k_alpha_ps * alpha + g.k_rho_ps * _sinc_cos(alpha) * (alpha + g.k_theta * theta)
        else:
            w = g.k_alpha_ps * alpha
        v = min(max(v, -g.terminal_v_max_mps), g.terminal_v_max_mps)
        w = min(max(w, -g.terminal_w_max_radps), g.terminal_w_max_radps)
        return v, w

