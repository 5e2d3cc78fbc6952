"""The paper's "2D path planner": commands in, a time-varying unicycle reference out.

State: a mode (``hold`` | ``position`` | ``velocity`` | ``halt``) and, for it,
either a precomputed plan (a chain of segments with start times) or the
virtual unicycle of velocity mode, integrated on a fixed 2 ms grid.

Inputs: the commands ``hold``, ``set_position``, ``set_velocity``, ``halt``
(from the reference's own motion, or from a given pose and velocities: the
robot's), ``replan`` (the running set_position again, from the robot) and
``limit_lead`` (robot pose), each with ``now_s``; ``sample(now_s)``.
Time is passed in; nothing here reads a clock.

Output: a ``Reference`` each tick: pose (x_m, y_m, h_rad wrapped to (-π, π]),
v (m/s, signed: < 0 drives backwards, h stays the body heading), w (rad/s),
a = v' (m/s²) and alpha = w' (rad/s²).  It is kinematically consistent:
x' = v cos h, y' = v sin h, h' = w.

Parameters: ``config.Limits`` -- |v| <= v_max_mps, speed gained at <= a_max_mps2
and lost at <= d_max_mps2, |w| <= w_max_radps, |alpha| <= alpha_max_radps2,
|v·w| <= a_lat_max_mps2.

Position paths start and end at rest.  The planner tries, for driving forwards
and backwards: rotate in place to the line direction, drive the straight line,
rotate in place to the final heading; and, when the final (or start) heading
is within 60° of the line direction, a cubic Bezier curve from the start
heading to the final heading, whose speed profile obeys v <= w_max/|κ|,
v <= sqrt(a_lat/|κ|), |κ' v² + κ a| <= alpha_max.  The fastest candidate wins.
A command that finds the reference moving first brakes it along its current
motion (v at d_max, w at alpha_max, as ``halt``) and plans from the stop pose;
the same target sent again keeps the running plan.  ``halt`` and ``replan``
given the robot's pose and measured (v, w) brake *that* motion instead, so a
robot lagging its reference stops, or sets off again, from where it is.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import NamedTuple

import numpy as np

from racbot.server.config import Limits
from racbot.server.geometry import Pose, wrap_angle

REST_EPS = 1e-9               # |v| (m/s) and |w| (rad/s) below this count as at rest
ZERO_DISTANCE_M = 1e-9        # targets closer than this only rotate in place
CURVE_MAX_OFFSET_RAD = math.radians(60.0)  # a curve end heading may differ this much from the chord
CURVE_MIN_LENGTH_M = 1e-4     # below this only straight lines are tried
CURVE_NODES = 200             # arc-length table intervals of a curve
CURVE_MARGIN = 0.95           # curves use this fraction of every limit (table interpolation)
BRAKE_PIECE_S = 0.01          # quadrature pieces of a braking manoeuvre
VELOCITY_STEP_S = 0.002       # velocity-mode integration grid
VELOCITY_HEADING_GAIN_PS = 50.0  # linear zone of the heading rate limiter (sqrt controller)

_GL_X = (0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6))  # Gauss-Legendre on [0, 1]
_GL_W = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)
_GL5_X, _GL5_W = np.polynomial.legendre.leggauss(5)


class Reference(NamedTuple):
    """The reference state at one instant (m, m, rad, m/s, rad/s, m/s², rad/s²).

    A NamedTuple rather than a frozen dataclass: one is built every tick and
    tuple construction is several times cheaper.
    """

    x: float
    y: float
    h: float
    v: float
    w: float
    a: float
    alpha: float

    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.h)


def _advance(x: float, y: float, h: float, v: float, w: float, a: float, alpha: float,
             tau: float) -> tuple[float, float, float, float, float]:
    """Unicycle state after ``tau`` seconds of constant ``a`` and ``alpha`` (h unwrapped)."""
    if w == 0.0 and alpha == 0.0:
        d = (v + 0.5 * a * tau) * tau
        return x + d * math.cos(h), y + d * math.sin(h), h, v + a * tau, w
    h1 = h + (w + 0.5 * alpha * tau) * tau
    if v == 0.0 and a == 0.0:
        return x, y, h1, v, w + alpha * tau
    sx = sy = 0.0
    for gx, gw in zip(_GL_X, _GL_W):
        t = gx * tau
        hh = h + (w + 0.5 * alpha * t) * t
        vv = gw * (v + a * t)
        sx += vv * math.cos(hh)
        sy += vv * math.sin(hh)
    return x + sx * tau, y + sy * tau, h1, v + a * tau, w + alpha * tau


def _sqrt_rate(error: float, gain: float, accel: float, rate_max: float) -> float:
    """Rate that closes ``error`` without overshoot under ``accel`` (linear near 0, sqrt beyond)."""
    e = abs(error)
    linear = accel / (gain * gain)
    rate = gain * e if e <= linear else math.sqrt(2.0 * accel * (e - 0.5 * linear))
    return math.copysign(min(rate, rate_max), error)


class _Pieces:
    """A chain of constant-(a, alpha) pieces of the unicycle: rotations, lines, braking."""

    __slots__ = ("starts", "states", "ctrls", "start_s", "end_s", "end")

    def __init__(self, t0: float, x: float, y: float, h: float, v: float = 0.0, w: float = 0.0):
        self.starts: list[float] = []                 # piece start times
        self.states: list[tuple[float, ...]] = []     # (x, y, h, v, w) at each start
        self.ctrls: list[tuple[float, float]] = []    # (a, alpha) of each piece
        self.start_s = self.end_s = t0
        self.end = (x, y, h, v, w)

    def add(self, dur: float, a: float, alpha: float) -> None:
        if dur <= 0.0:
            return
        self.starts.append(self.end_s)
        self.states.append(self.end)
        self.ctrls.append((a, alpha))
        self.end = _advance(*self.end, a, alpha, dur)
        self.end_s += dur

    def rotate(self, dh: float, lim: Limits) -> None:
        """Turn in place by ``dh`` from rest to rest: trapezoidal w under w_max, alpha_max."""
        if dh == 0.0:
            return
        s = math.copysign(1.0, dh)
        w_peak = min(lim.w_max_radps, math.sqrt(abs(dh) * lim.alpha_max_radps2))
        t1 = w_peak / lim.alpha_max_radps2
        x, y, h, _, _ = self.end
        self.add(t1, 0.0, s * lim.alpha_max_radps2)
        self.add(abs(dh) / w_peak - t1, 0.0, 0.0)
        self.add(t1, 0.0, -s * lim.alpha_max_radps2)
        self.end = (x, y, h + dh, 0.0, 0.0)

    def line(self, length: float, sgn: float, v_cap: float, lim: Limits, tx: float, ty: float) -> None:
        """Drive ``length`` along the heading (sgn = -1: backwards), rest to rest, ending on (tx, ty)."""
        acc, dec = lim.a_max_mps2, lim.d_max_mps2
        v_peak = min(v_cap, math.sqrt(2.0 * length * acc * dec / (acc + dec)))
        cruise = length - v_peak * v_peak * (0.5 / acc + 0.5 / dec)
        self.add(v_peak / acc, sgn * acc, 0.0)
        self.add(cruise / v_peak, 0.0, 0.0)
        self.add(v_peak / dec, -sgn * dec, 0.0)
        self.end = (tx, ty, self.end[2], 0.0, 0.0)

    def brake(self, lim: Limits) -> None:
        """Bring v to 0 at d_max and w to 0 at alpha_max along the current motion."""
        v, w = self.end[3], self.end[4]
        t_v, t_w = abs(v) / lim.d_max_mps2, abs(w) / lim.alpha_max_radps2
        a_v, a_w = -math.copysign(lim.d_max_mps2, v), -math.copysign(lim.alpha_max_radps2, w)
        t = 0.0
        for t_break in sorted((t_v, t_w)):
            if t_break > t:
                n = math.ceil((t_break - t) / BRAKE_PIECE_S)
                a, alpha = (a_v if t_break <= t_v else 0.0), (a_w if t_break <= t_w else 0.0)
                for _ in range(n):
                    self.add((t_break - t) / n, a, alpha)
                t = t_break
        self.end = (*self.end[:3], 0.0, 0.0)

    def eval(self, t: float) -> Reference:
        i = max(bisect_right(self.starts, t) - 1, 0)
        a, alpha = self.ctrls[i]
        x, y, h, v, w = _advance(*self.states[i], a, alpha, t - self.starts[i])
        return Reference(x, y, wrap_angle(h), v, w, a, alpha)


class _Curve:
    """A cubic Bezier from rest to rest, timed along its arc length (forward/backward passes)."""

    __slots__ = ("start_s", "end_s", "sgn", "coef", "times", "u", "du", "ds", "speed", "acc")

    @classmethod
    def build(cls, t0: float, p0: tuple[float, float], th0: float, p3: tuple[float, float], th3: float,
              sgn: float, v_cap: float, lim: Limits) -> "_Curve | None":
        """Curve leaving p0 along travel angle th0 and reaching p3 along th3; None if degenerate."""
        c = cls()
        c.start_s, c.sgn, n, m = t0, sgn, CURVE_NODES, CURVE_MARGIN
        (x0, y0), (x3, y3) = p0, p3
        k = math.hypot(x3 - x0, y3 - y0) / 3.0            # handle length: a third of the chord
        x1, y1 = x0 + k * math.cos(th0), y0 + k * math.sin(th0)
        x2, y2 = x3 - k * math.cos(th3), y3 - k * math.sin(th3)
        c.coef = cx, cy = ((x0, 3 * (x1 - x0), 3 * (x0 - 2 * x1 + x2), x3 - x0 + 3 * (x1 - x2)),
                           (y0, 3 * (y1 - y0), 3 * (y0 - 2 * y1 + y2), y3 - y0 + 3 * (y1 - y2)))
        u = np.linspace(0.0, 1.0, n + 1)
        g = (u[:-1, None] + (0.5 / n) * (_GL5_X + 1.0)).ravel()     # Gauss points for the arc length
        ds = (np.hypot(cx[1] + g * (2 * cx[2] + 3 * cx[3] * g), cy[1] + g * (2 * cy[2] + 3 * cy[3] * g))
              .reshape(n, 5) @ _GL5_W) * (0.5 / n)
        d1x, d1y = cx[1] + u * (2 * cx[2] + 3 * cx[3] * u), cy[1] + u * (2 * cy[2] + 3 * cy[3] * u)
        d2x, d2y = 2 * cx[2] + 6 * cx[3] * u, 2 * cy[2] + 6 * cy[3] * u
        speed = np.hypot(d1x, d1y)
        if speed.min() < 1e-6 * k:
            return None
        cross12 = d1x * d2y - d1y * d2x
        kappa = np.maximum(np.abs(cross12) / speed**3, 1e-300)
        dkappa = np.maximum(np.abs((6 * (d1x * cy[3] - d1y * cx[3]) - 3 * cross12 * (d1x * d2x + d1y * d2y)
                                    / speed**2) / speed**4), 1e-300)      # |dκ/ds|
        v_lim = np.minimum(np.minimum(m * lim.w_max_radps / kappa, np.sqrt(m * lim.a_lat_max_mps2 / kappa)),
                           np.minimum(np.sqrt(0.5 * m * lim.alpha_max_radps2 / dkappa), m * v_cap))
        # Half of alpha_max for κ'v², half for κa: a and d shrink where the path is tight.
        turn_acc = 0.5 * m * lim.alpha_max_radps2 / np.maximum(kappa[:-1], kappa[1:])
        # Speed squared E = v²: forward pass E[i+1] = min(cap[i+1], E[i] + 2 a ds), backward pass
        # likewise with d from the end.  Each min-plus recursion is a cumulative minimum.
        cap = v_lim**2
        cap[0] = cap[-1] = 0.0
        gain = np.concatenate([[0.0], np.cumsum(2 * np.minimum(m * lim.a_max_mps2, turn_acc) * ds)])
        e_fwd = gain + np.minimum.accumulate(cap - gain)
        brake = 2 * np.minimum(m * lim.d_max_mps2, turn_acc) * ds
        loss = np.concatenate([np.cumsum(brake[::-1])[::-1], [0.0]])
        e = loss + np.minimum.accumulate((e_fwd - loss)[::-1])[::-1]
        va = np.sqrt(np.maximum(e, 0.0))
        va[0] = va[-1] = 0.0
        vsum = va[:-1] + va[1:]
        if vsum.min() <= 0.0:
            return None
        c.times = np.concatenate([[0.0], np.cumsum(2 * ds / vsum)]).tolist()
        c.acc = ((va[1:] ** 2 - va[:-1] ** 2) / (2 * ds)).tolist()
        c.u, c.du, c.ds, c.speed = u.tolist(), (1.0 / speed).tolist(), ds.tolist(), va.tolist()
        c.end_s = t0 + c.times[-1]
        return c

    def eval(self, t: float) -> Reference:
        tl = t - self.start_s
        i = min(max(bisect_right(self.times, tl) - 1, 0), len(self.ds) - 1)
        tau = tl - self.times[i]                       # s(t) is quadratic on each table interval
        acc, ds = self.acc[i], self.ds[i]
        sp = max(self.speed[i] + acc * tau, 0.0)
        sig = min(max((self.speed[i] + 0.5 * acc * tau) * tau / ds, 0.0), 1.0)
        s2, s3 = sig * sig, sig * sig * sig           # cubic Hermite u(s), du/ds = 1/|B'(u)|
        u = ((2 * s3 - 3 * s2 + 1) * self.u[i] + (s3 - 2 * s2 + sig) * ds * self.du[i]
             + (3 * s2 - 2 * s3) * self.u[i + 1] + (s3 - s2) * ds * self.du[i + 1])
        (c0x, c1x, c2x, c3x), (c0y, c1y, c2y, c3y) = self.coef
        x = c0x + u * (c1x + u * (c2x + u * c3x))
        y = c0y + u * (c1y + u * (c2y + u * c3y))
        d1x, d1y = c1x + u * (2 * c2x + 3 * u * c3x), c1y + u * (2 * c2y + 3 * u * c3y)
        d2x, d2y = 2 * c2x + 6 * u * c3x, 2 * c2y + 6 * u * c3y
        n2 = d1x * d1x + d1y * d1y
        n3, cr = n2 * math.sqrt(n2), d1x * d2y - d1y * d2x
        kappa = cr / n3                                # signed curvature and its arc-length rate
        dkappa = (6 * (d1x * c3y - d1y * c3x) - 3 * cr * (d1x * d2x + d1y * d2y) / n2) / (n3 * math.sqrt(n2))
        h = math.atan2(d1y, d1x) + (0.0 if self.sgn > 0 else math.pi)
        return Reference(x, y, wrap_angle(h), self.sgn * sp, kappa * sp, self.sgn * acc,
                         dkappa * sp * sp + kappa * acc)


class _VirtualUnicycle:
    """Velocity mode: a unicycle steered toward (v_cmd, h_goal), integrated on a fixed grid."""

    __slots__ = ("lim", "t0", "k", "node", "ctrl", "v_cmd", "h_goal", "steady", "gain")

    def __init__(self, t0: float, state: tuple[float, float, float, float, float],
                 v_cmd: float, h_goal: float, lim: Limits):
        self.lim, self.t0, self.k, self.node = lim, t0, 0, state
        self.v_cmd, self.h_goal = _clamp(v_cmd, lim.v_max_mps), h_goal
        self.gain = min(VELOCITY_HEADING_GAIN_PS, 0.25 / VELOCITY_STEP_S)
        self.steady = False
        self.ctrl = self._controls()

    def _controls(self) -> tuple[float, float]:
        lim, dt = self.lim, VELOCITY_STEP_S
        _, _, h, v, w = self.node
        e = wrap_angle(self.h_goal - h)
        # Aim w at the error left at the end of this step, so the grid does not overshoot.
        w_goal = _sqrt_rate(e - w * dt, self.gain, lim.alpha_max_radps2, lim.w_max_radps)
        if v != 0.0:                                   # lateral acceleration |v w| <= a_lat
            w_goal = _clamp(w_goal, lim.a_lat_max_mps2 / abs(v))
        alpha = _clamp((w_goal - w) / dt, lim.alpha_max_radps2)
        w1 = w + alpha * dt
        v_goal = self.v_cmd * max(math.cos(e), 0.0)    # slow down while turning, turn on the spot
        if w1 != 0.0:
            v_goal = _clamp(v_goal, lim.a_lat_max_mps2 / abs(w1))
        if v * v_goal < 0.0:
            v_goal = 0.0                               # stop before reversing
        a_lim = lim.a_max_mps2 if abs(v_goal) > abs(v) else lim.d_max_mps2
        return _clamp((v_goal - v) / dt, a_lim), alpha

    def _step(self) -> None:
        self.node = _advance(*self.node, *self.ctrl, VELOCITY_STEP_S)
        self.k += 1
        x, y, h, v, w = self.node
        e = wrap_angle(self.h_goal - h)
        if abs(e) < 1e-10 and abs(w) < 1e-8 and abs(v - self.v_cmd) < 1e-9:
            self.node, self.ctrl, self.steady = (x, y, h + e, self.v_cmd, 0.0), (0.0, 0.0), True
        else:
            self.ctrl = self._controls()

    def sample(self, now_s: float) -> Reference:
        k_now = int((now_s - self.t0) / VELOCITY_STEP_S)
        if self.steady and k_now > self.k:
            self.node = _advance(*self.node, 0.0, 0.0, (k_now - self.k) * VELOCITY_STEP_S)
            self.k = k_now
        while self.k < k_now:
            self._step()
        tau = max(now_s - (self.t0 + self.k * VELOCITY_STEP_S), 0.0)
        x, y, h, v, w = _advance(*self.node, *self.ctrl, tau)
        return Reference(x, y, wrap_angle(h), v, w, *self.ctrl)


class Planner:
    """Turns motion commands into a reference trajectory; call ``sample(now_s)`` every tick."""

    def __init__(self, limits: Limits):
        self.limits = limits
        self.target: Pose | None = None               # position mode: where the path ends
        self._vel: _VirtualUnicycle | None = None     # velocity mode, else a plan of segments
        self._cmd: tuple | None = None                # the set_position the plan answers
        self._set_plan("hold", [], Pose(0.0, 0.0, 0.0))
        self._last = self._rest

    @property
    def mode(self) -> str:
        """``"hold"``, ``"position"``, ``"velocity"`` or ``"halt"``."""
        return self._mode

    def _set_plan(self, mode: str, segs: list[_Pieces | _Curve], final: Pose,
                  target: Pose | None = None, cmd: tuple | None = None) -> None:
        self._mode, self._vel, self.target, self._cmd = mode, None, target, cmd
        self._segs = [s for s in segs if s.end_s > s.start_s]
        self._seg_starts = [s.start_s for s in self._segs]
        self._end_s = self._segs[-1].end_s if self._segs else -math.inf
        self._rest = Reference(final.x, final.y, wrap_angle(final.h), 0.0, 0.0, 0.0, 0.0)

    def _eval(self, now_s: float) -> Reference:
        now_s = float(now_s)
        if self._vel is not None:
            return self._vel.sample(now_s)
        if now_s >= self._end_s:
            return self._rest
        return self._segs[max(bisect_right(self._seg_starts, now_s) - 1, 0)].eval(now_s)

    def sample(self, now_s: float) -> Reference:
        """The reference at ``now_s`` (call with non-decreasing times)."""
        self._last = self._eval(now_s)
        return self._last

    def finished(self, now_s: float) -> bool:
        """Whether the reference has come to rest for good (path ended, halt stopped, holding)."""
        return self._vel is None and now_s >= self._end_s

    def hold(self, now_s: float, pose: Pose) -> None:
        """Let the reference sit still at ``pose``."""
        self._set_plan("hold", [], _pose(pose))

    def halt(self, now_s: float, start: Pose | None = None, v_mps: float = 0.0, w_radps: float = 0.0) -> None:
        """Brake at d_max / alpha_max, then hold where the brake ends.

        Without ``start`` the reference brakes along its own current motion.
        With it, the brake starts at ``start`` moving at ``(v_mps, w_radps)``:
        the robot's estimated pose and measured velocities, so the hold is
        anchored where the robot can actually stop, not where a reference it
        lags would.
        """
        now_s = float(now_s)
        if start is None:
            p = self._brake(now_s)
        else:
            _check_finite(v_mps, w_radps)
            start = _pose(start)
            p = _Pieces(now_s, start.x, start.y, start.h, float(v_mps), float(w_radps))
            p.brake(self.limits)
        self._set_plan("halt", [p], Pose(*p.end[:3]))

    def _brake(self, now_s: float) -> _Pieces:
        cur = self._eval(now_s)
        p = _Pieces(now_s, cur.x, cur.y, cur.h, cur.v, cur.w)
        p.brake(self.limits)
        return p

    def set_velocity(self, now_s: float, start: Pose, v_mps: float, angle_rad: float) -> None:
        """Drive in world direction ``angle_rad`` at ``v_mps`` (< 0: backwards) until told otherwise.

        Continues from the current reference if it is in velocity mode or moving;
        otherwise starts at rest from ``start``.
        """
        _check_finite(now_s, v_mps, angle_rad)
        now_s, start = float(now_s), _pose(start)
        cur = self._eval(now_s)
        if self._vel is None and _at_rest(cur):
            state = (start.x, start.y, start.h, 0.0, 0.0)
        else:
            state = (cur.x, cur.y, cur.h, cur.v, cur.w)
        h_goal = wrap_angle(angle_rad if v_mps >= 0.0 else angle_rad + math.pi)
        self._set_plan("velocity", [], Pose(*state[:3]))
        self._vel = _VirtualUnicycle(now_s, state, v_mps, h_goal, self.limits)
        self._last = self._vel.sample(now_s)           # what limit_lead acts on until the next sample

    def set_position(self, now_s: float, start: Pose, target_x: float, target_y: float,
                     target_h: float | None, v_max_mps: float | None = None) -> None:
        """Plan a path from ``start`` (or from where the moving reference stops) to the target.

        Arrives at rest on (target_x, target_y) with heading ``target_h`` or, when
        None, the direction of travel; ``v_max_mps`` caps the cruise speed.
        """
        _check_finite(now_s, target_x, target_y, target_h or 0.0, v_max_mps or 1.0)
        now_s, start, target_x, target_y = float(now_s), _pose(start), float(target_x), float(target_y)
        lim = self.limits
        v_cap = lim.v_max_mps if v_max_mps is None else min(lim.v_max_mps, v_max_mps)
        if v_cap <= 0.0:
            raise ValueError(f"v_max_mps must be > 0, got {v_max_mps!r}")
        th = None if target_h is None else wrap_angle(target_h)
        cmd = (target_x, target_y, th, v_cap)
        if self._mode == "position" and self._cmd == cmd:
            return
        brake = [] if _at_rest(self._eval(now_s)) else [self._brake(now_s)]
        self._plan(now_s, start, brake, cmd)

    def replan(self, now_s: float, start: Pose, v_mps: float = 0.0, w_radps: float = 0.0) -> bool:
        """Plan the running set_position again from the robot: ``start`` moving at ``(v_mps, w_radps)``.

        A moving robot is braked first (v at d_max, w at alpha_max) and the
        path starts where that brake ends.  For a reference the robot cannot
        follow (blocked wheels, a push, an estimate corrected by vision).
        Returns False, changing nothing, unless a set_position is running.
        """
        if self._mode != "position" or self._cmd is None:
            return False
        _check_finite(now_s, v_mps, w_radps)
        now_s, start = float(now_s), _pose(start)
        self._plan(now_s, start, self._robot_brake(now_s, start, v_mps, w_radps), self._cmd)
        return True

    def _robot_brake(self, now_s: float, start: Pose, v_mps: float, w_radps: float) -> list[_Pieces]:
        """The brake of a robot at ``start`` moving at ``(v_mps, w_radps)`` (none at rest), as a plan's head."""
        if abs(v_mps) <= REST_EPS and abs(w_radps) <= REST_EPS:
            return []
        p = _Pieces(now_s, start.x, start.y, start.h, float(v_mps), float(w_radps))
        p.brake(self.limits)
        return [p]

    def approach(self, now_s: float, start: Pose, via: Pose, v_mps: float = 0.0, w_radps: float = 0.0) -> bool:
        """Plan the running set_position again through ``via``: a manoeuvre, as a driver parks.

        For a robot that ended beside its target: the path runs from ``start`` (moving at
        ``(v_mps, w_radps)``, braked first) to ``via``, a pose on the target's line (its
        heading, some way behind or ahead), then straight along that line to the target,
        so the tracking law closes the lateral error while the path moves, with no turn
        in place towards a goal a few millimetres to the side.  The running command stays
        the one answered (sending it again keeps this plan; ``replan`` plans it directly).
        Returns False, changing nothing, unless a set_position with a heading is running.
        """
        if self._mode != "position" or self._cmd is None or self._cmd[2] is None:
            return False
        _check_finite(now_s, v_mps, w_radps)
        now_s, start, via = float(now_s), _pose(start), _pose(via)
        brake = self._robot_brake(now_s, start, v_mps, w_radps)
        t0, origin = _after(now_s, start, brake)
        first, mid = _fastest(t0, origin, (via.x, via.y, via.h, self._cmd[3]), self.limits)
        second, final = _fastest(max(s.end_s for s in first), mid, self._cmd, self.limits)
        self._set_plan("position", brake + first + second, final, final, self._cmd)
        return True

    def _plan(self, now_s: float, start: Pose, brake: list[_Pieces], cmd: tuple) -> None:
        """The fastest candidate path to ``cmd`` from ``start``, or from where ``brake`` ends."""
        segs, final = _fastest(*_after(now_s, start, brake), cmd, self.limits)
        self._set_plan("position", brake + segs, final, final, cmd)

    def limit_lead(self, robot: Pose, lead_max_m: float) -> None:
        """Velocity mode: pull the reference back to at most ``lead_max_m`` ahead of the robot.

        "Ahead" is measured along the reference's direction of travel (its
        heading, reversed when driving backwards); the lateral offset is kept.
        Acts on the reference of the last ``sample`` (or ``set_velocity``) and
        on everything after it; call once a tick, before or after ``sample``.
        """
        vel, ref = self._vel, self._last
        travel = ref.v if abs(ref.v) > REST_EPS else (0.0 if vel is None else vel.v_cmd)
        if vel is None or travel == 0.0:
            return
        sgn = math.copysign(1.0, travel)
        ux, uy = sgn * math.cos(ref.h), sgn * math.sin(ref.h)
        excess = ux * (ref.x - robot.x) + uy * (ref.y - robot.y) - lead_max_m
        if excess > 0.0:
            dx, dy = -excess * ux, -excess * uy
            x, y, h, v, w = vel.node
            vel.node = (x + dx, y + dy, h, v, w)
            self._last = Reference(ref.x + dx, ref.y + dy, ref.h, ref.v, ref.w, ref.a, ref.alpha)


def _clamp(value: float, bound: float) -> float:
    return max(-bound, min(bound, value))


def _at_rest(ref: Reference) -> bool:
    return abs(ref.v) <= REST_EPS and abs(ref.w) <= REST_EPS


def _check_finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"planner inputs must be finite, got {values!r}")


def _pose(pose: Pose) -> Pose:
    _check_finite(*pose)
    return Pose(float(pose.x), float(pose.y), wrap_angle(float(pose.h)))


def _after(now_s: float, start: Pose, brake: list[_Pieces]) -> tuple[float, Pose]:
    """Where and when a plan starts: at ``start`` now, or where ``brake`` (if any) ends."""
    return (brake[0].end_s, Pose(*brake[0].end[:3])) if brake else (now_s, start)


def _fastest(t0: float, start: Pose, cmd: tuple, lim: Limits) -> tuple[list, Pose]:
    """(segments, final pose) of the candidate path to ``cmd`` = (x, y, h | None, v_cap) that ends first."""
    target_x, target_y, th, v_cap = cmd
    best: tuple[float, list, Pose] | None = None
    for segs, final in _candidates(t0, start, target_x, target_y, th, v_cap, lim):
        end_s = max(s.end_s for s in segs)
        if best is None or end_s < best[0] - 1e-9:
            best = (end_s, segs, final)
    assert best is not None
    return best[1], best[2]


def _candidates(t0: float, start: Pose, tx: float, ty: float, th: float | None, v_cap: float,
                lim: Limits):
    """Yield (segments, final pose) for every path shape worth comparing."""
    dx, dy = tx - start.x, ty - start.y
    length = math.hypot(dx, dy)
    if length <= ZERO_DISTANCE_M:                               # turn on the spot only
        p, hf = _Pieces(t0, tx, ty, start.h), start.h if th is None else th
        p.rotate(wrap_angle(hf - start.h), lim)
        yield [p], Pose(tx, ty, hf)
        return
    phi = math.atan2(dy, dx)
    for sgn in (1.0, -1.0):
        hb = phi if sgn > 0 else wrap_angle(phi + math.pi)     # body heading on the line
        hf = hb if th is None else th
        p = _Pieces(t0, start.x, start.y, start.h)             # rotate, line, rotate
        p.rotate(wrap_angle(hb - start.h), lim)
        p.line(length, sgn, v_cap, lim, tx, ty)
        p.rotate(wrap_angle(hf - hb), lim)
        yield [p], Pose(tx, ty, hf)
        if th is None or length < CURVE_MIN_LENGTH_M:
            continue
        hs = start.h if abs(wrap_angle(start.h - hb)) <= CURVE_MAX_OFFSET_RAD else hb
        he = th if abs(wrap_angle(th - hb)) <= CURVE_MAX_OFFSET_RAD else hb
        if hs == hb and he == hb:
            continue
        p1 = _Pieces(t0, start.x, start.y, start.h)             # [rotate], curve, [rotate]
        p1.rotate(wrap_angle(hs - start.h), lim)
        back = 0.0 if sgn > 0 else math.pi
        curve = _Curve.build(p1.end_s, (start.x, start.y), hs + back, (tx, ty), he + back, sgn, v_cap, lim)
        if curve is None:
            continue
        p2 = _Pieces(curve.end_s, tx, ty, he)
        p2.rotate(wrap_angle(th - he), lim)
        yield [p1, curve, p2], Pose(tx, ty, th)
