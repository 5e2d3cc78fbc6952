"""Pose estimator: a latency-compensated extended Kalman filter (paper section 5.4).

State    ``[x, y, h]`` indexed by ``StateIndex``: field-frame position (m) and
         heading (rad, wrapped to (-π, π]); covariance ``P`` (m², m·rad, rad²).
Inputs   ``predict(now_s, d_left_m, d_right_m)``: wheel travel (m) since the
         previous predict, once per control tick.
         ``add_vision(now_s, VisionPose)``: a pose captured at ``t_capture_s``
         (s, the caller's clock), arriving some tens of ms late.
Outputs  ``pose`` (at the last tick), ``covariance`` (3x3 copy), ``stats``,
         and a ``VisionOutcome`` per frame.
Params   ``EstimatorParams``: odometry noise ``odo_k_d``, ``odo_k_h``,
         ``odo_k_dh_radpm`` (rad/m), ``odo_wheel_var_m2pm`` (m²/m),
         ``odo_floor_m``, ``odo_floor_rad``; vision
         noise ``vision_sigma_m``, ``vision_sigma_rad``; ``initial_sigma_*`` for
         a pose given by the caller; ``gate_chi2``, the chain of re-localisation,
         ``history_s`` (s), ``latency_compensation``.  ``RobotParams.wheel_base_m`` (b).

Prediction (errata eqs. 14-21)::

    Δd = (d_l + d_r)/2,  Δh = (d_r − d_l)/b,  θ = h + Δh/2
    x += Δd cos θ,  y += Δd sin θ,  h = wrap(h + Δh)
    P = F P Fᵀ + G M Gᵀ,  F = ∂a/∂x,  G = ∂a/∂(Δd, Δh),  M = diag(σ_Δd², σ_Δh²)
    σ_Δd = k_d |Δd| + floor_m,  σ_Δh = k_h |Δh| + k_dh |Δd| + floor_rad
    plus a per-wheel random walk of variance ``odo_wheel_var_m2pm`` a metre
    rolled: Var Δd += (v_l + v_r)/4, Var Δh += (v_l + v_r)/b²

Update (eqs. 22-23): the EKF update of filterpy's ``ExtendedKalmanFilter.update``
with ``z = (x, y, h)``, ``H = I``, the heading residual wrapped and
``R = diag(σ_m², σ_m², σ_rad²)`` (Joseph form), written out in plain floats for
H = I (``_vision_update``: S = P + R, K = P S⁻¹, x += K ν,
P = (I − K) P (I − K)ᵀ + K R Kᵀ; the tests check it against filterpy's).  A new frame is gated on its
innovation: ``d² = νᵀ (P + R)⁻¹ ν > gate_chi2`` rejects it and leaves the state
untouched.  Rejected frames that agree with each other (a chain: each the pose
the previous one implies after the same odometry) re-localise the filter: a
chain of ``relocalize_frames`` within ``relocalize_near_m`` of the estimate at
once (no other robot comes that close: the estimate had drifted), a farther one
only after ``reset_after_rejections`` frames over ``reseed_after_s`` (another
robot read as this one for less never takes the estimate: the identity swap).
The frame that completes a chain re-seeds the filter (``RESET``).

Latency: every tick is kept for ``history_s`` with its wheel travel, the
posterior at its time and the accepted frames captured before the next tick.
A frame is applied at its capture time: from the last tick at or before it the
filter re-runs, splitting a tick's travel in proportion to time (wheel speeds
constant within a tick), re-applying earlier frames without gating them again.
Frames therefore commute: given the same gate decisions, any arrival order
gives the same estimate.  Ticks are recorded before initialisation too (travel
only, no pose), so the first frame, though late, is carried to the present.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import islice

import numpy as np

from racbot.server.geometry import Pose, VisionPose, wrap_angle
from racbot.server.config import EstimatorParams, RobotParams

# A filter state as plain floats, for speed at 500 Hz:
# (x, y, h, P_xx, P_xy, P_xh, P_yy, P_yh, P_hh).
_State = tuple[float, float, float, float, float, float, float, float, float]
# An accepted vision frame: (t_capture_s as applied, x, y, h).
_Frame = tuple[float, float, float, float]


class VisionOutcome(enum.Enum):
    """What ``add_vision`` did with a frame."""

    APPLIED = "applied"
    OUTLIER = "outlier"          # failed the Mahalanobis gate; state untouched
    TOO_LATE = "too_late"        # captured before the history (or the initialisation)
    INITIALIZED = "initialized"  # first frame: the state was seeded from it
    RESET = "reset"              # rejected once too often: the state was re-seeded from it


@dataclass(frozen=True, slots=True)
class EstimatorStats:
    """Counters since construction.

    ``frames_applied`` counts every frame that entered the state (APPLIED,
    INITIALIZED and RESET); ``resets`` counts only the gate's automatic
    re-seeding, not calls to ``reset()``; ``out_of_order`` counts frames (not
    too late) captured before the newest applied capture, which is
    ``last_vision_capture_s``.
    """

    frames_applied: int
    outliers_rejected: int
    too_late: int
    out_of_order: int
    resets: int
    last_vision_capture_s: float | None


class _Tick:
    """Wheel travel over (t0_s, t_s], the posterior at t_s, frames captured in [t_s, next tick)."""

    __slots__ = ("t0_s", "t_s", "dd_m", "dh_rad", "var_d", "var_h", "state", "frames")

    def __init__(self, t0_s: float, t_s: float, dd_m: float, dh_rad: float, var: tuple[float, float],
                 state: _State | None) -> None:
        self.t0_s = t0_s
        self.t_s = t_s
        self.dd_m = dd_m
        self.dh_rad = dh_rad
        self.var_d, self.var_h = var  # the travel's noise M, computed once
        self.state = state  # None before initialisation
        self.frames: list[_Frame] = []


def _tick_time(tick: _Tick) -> float:
    return tick.t_s


def _frame_time(frame: _Frame) -> float:
    return frame[0]


def _travel_noise(dd: float, dh: float, noise: tuple[float, ...]) -> tuple[float, float]:
    """M = diag(Var Δd, Var Δh) of a travel u = (Δd, Δh): it depends on u alone, not on the state."""
    k_d, floor_m, k_h, k_dh, floor_rad, wheel_var, b, b2 = noise
    add = dd if dd >= 0.0 else -dd
    adh = dh if dh >= 0.0 else -dh
    sigma_d = k_d * add + floor_m
    sigma_h = k_h * adh + k_dh * add + floor_rad
    # Each wheel's travel is also a random walk of variance wheel_var per metre;
    # |d_l| + |d_r| = max(2|Δd|, b|Δh|).  Var Δd = (v_l + v_r)/4, Var Δh = (v_l + v_r)/b².
    rolled = wheel_var * (2.0 * add if 2.0 * add >= b * adh else b * adh)
    return sigma_d * sigma_d + 0.25 * rolled, sigma_h * sigma_h + rolled / b2


def _odometry_step(s: _State, dd: float, dh: float, md: float, mh: float) -> _State:
    """One prediction a(x, u) with u = (Δd, Δh) and P = F P Fᵀ + G M Gᵀ, M = diag(md, mh), in plain floats."""
    x, y, h, pxx, pxy, pxh, pyy, pyh, phh = s
    theta = h + 0.5 * dh  # midpoint heading of the tick
    c = math.cos(theta)
    sn = math.sin(theta)
    fx = -dd * sn  # F = I except F[X, H] = ∂x'/∂h and F[Y, H] = ∂y'/∂h
    fy = dd * c
    gx = -0.5 * dd * sn  # G = [[c, gx], [sn, gy], [0, 1]]
    gy = 0.5 * dd * c
    nxh = pxh + fx * phh
    nyh = pyh + fy * phh
    h_new = h + dh
    if not -math.pi < h_new <= math.pi:
        h_new = wrap_angle(h_new)
    return (
        x + fy,
        y - fx,
        h_new,
        pxx + fx * (pxh + nxh) + c * c * md + gx * gx * mh,
        pxy + fx * pyh + fy * nxh + c * sn * md + gx * gy * mh,
        nxh + gx * mh,
        pyy + fy * (pyh + nyh) + sn * sn * md + gy * gy * mh,
        nyh + gy * mh,
        phh + mh,
    )


def _vision_update(s: _State, zx: float, zy: float, zh: float, r: tuple[float, float, float]
                   ) -> tuple[_State, float, tuple[float, ...]]:
    """The EKF update by a full-pose measurement z (H = I, R = diag(r)), in plain floats.

    Returns the posterior, the innovation's d² = νᵀ S⁻¹ ν and S⁻¹ (six entries,
    upper triangle row by row).  The heading residual is wrapped to (-π, π].
    """
    x, y, h, pxx, pxy, pxh, pyy, pyh, phh = s
    # S = P + R and its inverse by cofactors (symmetric).
    s00, s11, s22 = pxx + r[0], pyy + r[1], phh + r[2]
    c00 = s11 * s22 - pyh * pyh
    c01 = pxh * pyh - pxy * s22
    c02 = pxy * pyh - pxh * s11
    c11 = s00 * s22 - pxh * pxh
    c12 = pxy * pxh - s00 * pyh
    c22 = s00 * s11 - pxy * pxy
    inv = 1.0 / (s00 * c00 + pxy * c01 + pxh * c02)
    i00, i01, i02, i11, i12, i22 = c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv
    nx, ny = zx - x, zy - y
    nh = zh - h
    if not -math.pi < nh <= math.pi:
        nh = wrap_angle(nh)
    # S⁻¹ν, then d² and K = P S⁻¹ (rows).
    ux = i00 * nx + i01 * ny + i02 * nh
    uy = i01 * nx + i11 * ny + i12 * nh
    uh = i02 * nx + i12 * ny + i22 * nh
    d2 = nx * ux + ny * uy + nh * uh
    k00 = pxx * i00 + pxy * i01 + pxh * i02
    k01 = pxx * i01 + pxy * i11 + pxh * i12
    k02 = pxx * i02 + pxy * i12 + pxh * i22
    k10 = pxy * i00 + pyy * i01 + pyh * i02
    k11 = pxy * i01 + pyy * i11 + pyh * i12
    k12 = pxy * i02 + pyy * i12 + pyh * i22
    k20 = pxh * i00 + pyh * i01 + phh * i02
    k21 = pxh * i01 + pyh * i11 + phh * i12
    k22 = pxh * i02 + pyh * i12 + phh * i22
    # Joseph form: A = I − K, P' = A P Aᵀ + K R Kᵀ.
    a00, a01, a02 = 1.0 - k00, -k01, -k02
    a10, a11, a12 = -k10, 1.0 - k11, -k12
    a20, a21, a22 = -k20, -k21, 1.0 - k22
    b00 = a00 * pxx + a01 * pxy + a02 * pxh  # B = A P
    b01 = a00 * pxy + a01 * pyy + a02 * pyh
    b02 = a00 * pxh + a01 * pyh + a02 * phh
    b10 = a10 * pxx + a11 * pxy + a12 * pxh
    b11 = a10 * pxy + a11 * pyy + a12 * pyh
    b12 = a10 * pxh + a11 * pyh + a12 * phh
    b20 = a20 * pxx + a21 * pxy + a22 * pxh
    b21 = a20 * pxy + a21 * pyy + a22 * pyh
    b22 = a20 * pxh + a21 * pyh + a22 * phh
    r0, r1, r2 = r
    h_new = h + k20 * nx + k21 * ny + k22 * nh
    post = (
        x + k00 * nx + k01 * ny + k02 * nh,
        y + k10 * nx + k11 * ny + k12 * nh,
        h_new if -math.pi < h_new <= math.pi else wrap_angle(h_new),
        b00 * a00 + b01 * a01 + b02 * a02 + k00 * k00 * r0 + k01 * k01 * r1 + k02 * k02 * r2,
        b00 * a10 + b01 * a11 + b02 * a12 + k00 * k10 * r0 + k01 * k11 * r1 + k02 * k12 * r2,
        b00 * a20 + b01 * a21 + b02 * a22 + k00 * k20 * r0 + k01 * k21 * r1 + k02 * k22 * r2,
        b10 * a10 + b11 * a11 + b12 * a12 + k10 * k10 * r0 + k11 * k11 * r1 + k12 * k12 * r2,
        b10 * a20 + b11 * a21 + b12 * a22 + k10 * k20 * r0 + k11 * k21 * r1 + k12 * k22 * r2,
        b20 * a20 + b21 * a21 + b22 * a22 + k20 * k20 * r0 + k21 * k21 * r1 + k22 * k22 * r2,
    )
    return post, d2, (i00, i01, i02, i11, i12, i22)


class PoseEstimator:
    """EKF on [x, y, h] with odometry prediction and latency-compensated vision updates."""

    def __init__(self, params: EstimatorParams, robot: RobotParams, initial: Pose | None = None,
                 now_s: float = 0.0) -> None:
        self._p = params
        self._b = robot.wheel_base_m
        self._noise = (params.odo_k_d, params.odo_floor_m, params.odo_k_h,
                       params.odo_k_dh_radpm, params.odo_floor_rad,
                       params.odo_wheel_var_m2pm, robot.wheel_base_m, robot.wheel_base_m ** 2)
        self._R = (params.vision_sigma_m ** 2, params.vision_sigma_m ** 2, params.vision_sigma_rad ** 2)
        self._history: deque[_Tick] = deque()
        self._last_tick_s = now_s
        self._initialized = False
        self._live: _State | None = None
        # Rejected frames that agree with each other (``_chained``): (first, last capture,
        # the world-frame transform (θ, tx, ty) from the prior to the last one, the
        # innovations (dx, dy, dh) of the chain's newest frames).
        self._chain: tuple[float, float, tuple[float, float, float], deque] | None = None
        self._rejected_prior = (0.0, 0.0, 0.0)  # the pose the last frame the gate refused was tested against
        self._rejected_si = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)  # ... and its innovation's S⁻¹ (upper triangle)
        self._applied = self._outliers = self._too_late = self._out_of_order = self._resets = 0
        self._newest_capture_s: float | None = None
        self._stats: EstimatorStats | None = None
        self._stats_key: tuple[object, ...] = ()
        if initial is not None:
            self.reset(initial, now_s)

    # --- outputs -------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """False until an initial pose, ``reset()`` or the first vision frame."""
        return self._initialized

    @property
    def pose(self) -> Pose:
        """The estimate at the last tick.  Raises RuntimeError before initialisation."""
        s = self._require_state()
        return Pose(s[0], s[1], s[2])

    @property
    def covariance(self) -> np.ndarray:
        """P at the last tick, a fresh 3x3 array.  Raises RuntimeError before initialisation."""
        s = self._require_state()
        return np.array([[s[3], s[4], s[5]], [s[4], s[6], s[7]], [s[5], s[7], s[8]]])

    @property
    def covariance_entries(self) -> tuple[float, ...]:
        """P at the last tick, row-major as nine floats (cheaper than ``covariance``)."""
        s = self._require_state()
        return (s[3], s[4], s[5], s[4], s[6], s[7], s[5], s[7], s[8])

    @property
    def stats(self) -> EstimatorStats:
        counts = (self._applied, self._outliers, self._too_late, self._out_of_order,
                  self._resets, self._newest_capture_s)
        if self._stats is None or self._stats_key != counts:  # rebuilt only when a counter moved
            self._stats_key, self._stats = counts, EstimatorStats(*counts)
        return self._stats

    # --- inputs --------------------------------------------------------------
    def predict(self, now_s: float, d_left_m: float, d_right_m: float) -> None:
        """Dead-reckon the wheel travel since the previous predict (a ``now_s`` earlier than it is clamped)."""
        if not (math.isfinite(now_s) and math.isfinite(d_left_m) and math.isfinite(d_right_m)):
            raise ValueError(f"predict: non-finite input ({now_s!r}, {d_left_m!r}, {d_right_m!r})")
        hist = self._history
        t = now_s if now_s > self._last_tick_s else self._last_tick_s
        if hist and hist[-1].t_s > t:
            t = hist[-1].t_s
        dd, dh = 0.5 * (d_left_m + d_right_m), (d_right_m - d_left_m) / self._b
        tick = _Tick(self._last_tick_s, t, dd, dh, _travel_noise(dd, dh, self._noise), None)
        self._last_tick_s = t
        if self._initialized:
            prev = hist[-1]
            if prev.frames or prev.t_s != tick.t0_s:
                tick.state = self._live = self._advance(prev.state, prev.t_s, prev.frames, tick)  # type: ignore[arg-type]
            else:  # the common case: a whole tick of travel, no frame inside it
                tick.state = self._live = _odometry_step(prev.state, dd, dh, tick.var_d, tick.var_h)  # type: ignore[arg-type]
        hist.append(tick)
        horizon = t - self._p.history_s
        while len(hist) > 1 and hist[1].t_s <= horizon:
            hist.popleft()

    def add_vision(self, now_s: float, meas: VisionPose) -> VisionOutcome:
        """Fuse one vision frame at its capture time (or at ``now_s`` without latency compensation)."""
        outcome, pending = self._add(now_s, meas, None)
        if pending is not None:
            self._live = self._carry(*pending, len(self._history))
        return outcome

    def add_visions(self, now_s: float, frames: Sequence[VisionPose]) -> list[VisionOutcome]:
        """Fuse the frames of one tick (several cameras see a robot at once), in capture order.

        Each is gated and fused as :meth:`add_vision` would, after the ones captured before it;
        the ticks after them are re-predicted once for all, not once a frame.  Outcomes in the
        order of ``frames``.
        """
        if len(frames) == 1:
            return [self.add_vision(now_s, frames[0])]
        order = sorted(range(len(frames)), key=lambda i: frames[i].t_capture_s)
        outcomes: list[VisionOutcome | None] = [None] * len(frames)
        pending: tuple[int, _State] | None = None
        for i in order:
            outcomes[i], pending = self._add(now_s, frames[i], pending)
        if pending is not None:
            self._live = self._carry(*pending, len(self._history))
        return outcomes  # type: ignore[return-value]

    def _add(self, now_s: float, meas: VisionPose, pending: tuple[int, _State] | None
             ) -> tuple[VisionOutcome, tuple[int, _State] | None]:
        """Gate and fuse one frame; ``pending`` (k, s): the ticks from k on are still to be re-predicted
        from s, the state at tick k.  Returns the outcome and what is pending after it."""
        if self._p.latency_compensation:
            t_c = min(meas.t_capture_s, now_s)  # a frame from the future (clock skew) counts as now
        else:
            t_c = now_s
        frame: _Frame = (t_c, meas.x, meas.y, wrap_angle(meas.h))
        hist = self._history
        if t_c < self._earliest_s():
            self._too_late += 1
            return VisionOutcome.TOO_LATE, pending
        if not self._initialized:
            self._seed(t_c, self._frame_state(frame))  # every later tick predicted afresh: nothing pending
            self._accept(t_c)
            return VisionOutcome.INITIALIZED, None
        if self._newest_capture_s is not None and t_c < self._newest_capture_s:
            self._out_of_order += 1
        j = bisect.bisect_right(hist, t_c, key=_tick_time) - 1
        if pending is not None and j >= pending[0]:  # the frame's tick is among those still to re-predict
            hist[j].state = self._carry(*pending, j)
            pending = (j, hist[j].state)  # type: ignore[assignment]
        entry = hist[j]
        nxt = hist[j + 1] if j + 1 < len(hist) else None
        s = self._advance(entry.state, entry.t_s, entry.frames, nxt, new=frame)  # type: ignore[arg-type]
        if s is None:
            seed = self._chained(t_c, frame)
            if seed is None:
                self._outliers += 1
                return VisionOutcome.OUTLIER, pending
            self._seed(t_c, seed)
            self._resets += 1
            self._accept(t_c)
            return VisionOutcome.RESET, None
        bisect.insort_right(entry.frames, frame, key=_frame_time)
        self._accept(t_c)
        return VisionOutcome.APPLIED, (j + 1, s)

    def _carry(self, k: int, s: _State, end: int) -> _State:
        """Re-predict ticks k .. end - 1 from s (the state at tick k): their states; returns tick end's (the
        live state when ``end`` is past the newest tick)."""
        hist = self._history
        n = len(hist)
        for i in range(k, end):  # re-predict every later tick from the corrected state
            tick = hist[i]
            tick.state = s
            nxt = hist[i + 1] if i + 1 < n else None
            if nxt is not None and not tick.frames and nxt.t0_s == tick.t_s:
                s = _odometry_step(s, nxt.dd_m, nxt.dh_rad, nxt.var_d, nxt.var_h)  # fast path: a whole tick, no frame
            else:
                s = self._advance(s, tick.t_s, tick.frames, nxt)  # type: ignore[assignment]
        return s

    def reset(self, pose: Pose, now_s: float) -> None:
        """Re-seed at ``pose`` (held at ``now_s``) with the ``initial_sigma_*`` covariance."""
        vm = self._p.initial_sigma_m ** 2
        self._seed(now_s, (pose.x, pose.y, wrap_angle(pose.h), vm, 0.0, 0.0, vm, 0.0,
                           self._p.initial_sigma_rad ** 2))

    def forget_history(self, now_s: float, sigma_m: float, sigma_rad: float) -> None:
        """Keep the pose and its covariance, grown by ``sigma_*``, but start the history at ``now_s``.

        After a gap (a frozen loop) frames captured in it cannot be placed: they
        are now too late.  Fresh ones are still gated against the dead-reckoned
        pose, so one stray frame cannot take the estimate with it (a re-seed
        from :meth:`reset` would take the first frame as it comes).
        """
        x, y, h, pxx, pxy, pxh, pyy, pyh, phh = self._require_state()
        vm, vr = sigma_m ** 2, sigma_rad ** 2
        self._seed(now_s, (x, y, h, pxx + vm, pxy, pxh, pyy + vm, pyh, phh + vr))

    # --- internals -----------------------------------------------------------
    def _require_state(self) -> _State:
        if self._live is None:
            raise RuntimeError("PoseEstimator: not initialised (no initial pose and no vision frame yet)")
        return self._live

    def _earliest_s(self) -> float:
        """The oldest capture time the history can still replay from."""
        hist = self._history
        if self._initialized:
            return hist[0].t_s
        return hist[0].t0_s if hist else self._last_tick_s

    def _frame_state(self, frame: _Frame) -> _State:
        r = self._R
        return (frame[1], frame[2], frame[3], r[0], 0.0, 0.0, r[1], 0.0, r[2])

    def _accept(self, t_c: float) -> None:
        self._applied += 1
        if self._newest_capture_s is None or t_c > self._newest_capture_s:
            self._newest_capture_s = t_c

    def _chained(self, t_c: float, frame: _Frame) -> _State | None:
        """The state to re-seed at if the rejected ``frame`` completes a chain that re-localises, else None.

        A chain links rejected frames that agree with each other: each is the pose the last
        one implies, carried by the same odometry (the world-frame transform from the filter's
        prior to the frame stays put while both roll on the same wheels), within
        ``chain_sigmas`` of the vision noise of two frames, at most ``chain_gap_s`` apart.
        Frames the gate accepts in between leave a chain alone (a biased estimate still
        accepts the luckiest frames).  A chain re-localises only when its mean innovation
        fails the gate too: frames rejected for noise alone scatter around the estimate and
        their mean does not (a vision noise above the filter's R rejects a few per cent of
        frames at rest).  Random outliers never chain; another robot read as this one does,
        so only a chain near the estimate is taken at once.
        """
        p = self._p
        px, py, ph = self._rejected_prior
        _, fx, fy, fh = frame
        theta = wrap_angle(fh - ph)
        c, sn = math.cos(theta), math.sin(theta)
        transform = (theta, fx - (c * px - sn * py), fy - (sn * px + c * py))
        chain = self._chain
        if chain is not None and abs(t_c - chain[1]) > p.chain_gap_s:
            chain = None
        if chain is not None:
            ct, tx, ty = chain[2]
            c, sn = math.cos(ct), math.sin(ct)
            ex, ey = c * px - sn * py + tx - fx, sn * px + c * py + ty - fy
            eh = wrap_angle(ph + ct - fh)
            reach_m = p.chain_sigmas * math.sqrt(2.0) * p.vision_sigma_m
            reach_rad = p.chain_sigmas * math.sqrt(2.0) * p.vision_sigma_rad
            if ex * ex + ey * ey > reach_m * reach_m or abs(eh) > reach_rad:
                chain = None
        if chain is None:
            chain = (t_c, t_c, transform, deque(maxlen=max(p.reset_after_rejections, p.relocalize_frames)))
        innovations = chain[3]
        innovations.append((fx - px, fy - py, theta))
        self._chain = chain = (min(chain[0], t_c), max(chain[1], t_c), transform, innovations)
        n = len(innovations)
        if n >= p.relocalize_frames:
            mean = self._mean_innovation(innovations, p.relocalize_frames)
            if mean[0] ** 2 + mean[1] ** 2 <= p.relocalize_near_m ** 2 and self._fails_gate(mean):
                r = self._R
                return (px + mean[0], py + mean[1], wrap_angle(ph + mean[2]), r[0], 0.0, 0.0, r[1], 0.0, r[2])
        if n >= p.reset_after_rejections and chain[1] - chain[0] >= p.reseed_after_s \
                and self._fails_gate(self._mean_innovation(innovations, n)):
            return self._frame_state(frame)
        return None

    @staticmethod
    def _mean_innovation(innovations: deque, k: int) -> tuple[float, float, float]:
        """The mean of the last ``k`` innovations (heading on the circle)."""
        last = list(islice(innovations, len(innovations) - k, None))
        return (sum(v[0] for v in last) / k, sum(v[1] for v in last) / k,
                math.atan2(sum(math.sin(v[2]) for v in last), sum(math.cos(v[2]) for v in last)))

    def _fails_gate(self, nu: tuple[float, float, float]) -> bool:
        """Whether an innovation ν fails the gate of the last frame refused: νᵀ S⁻¹ ν > gate_chi2."""
        i00, i01, i02, i11, i12, i22 = self._rejected_si
        x, y, h = nu
        d2 = (i00 * x * x + i11 * y * y + i22 * h * h + 2.0 * (i01 * x * y + i02 * x * h + i12 * y * h))
        return d2 > self._p.gate_chi2

    def _seed(self, t_s: float, state: _State) -> None:
        """Start the filter at ``state`` at time ``t_s``; carry it through the recorded later ticks."""
        hist = self._history
        later = list(islice(hist, bisect.bisect_right(hist, t_s, key=_tick_time), None))
        base = _Tick(t_s, t_s, 0.0, 0.0, _travel_noise(0.0, 0.0, self._noise), state)
        hist.clear()
        hist.append(base)
        prev, s = base, state
        for tick in later:  # frames accepted under the old hypothesis are dropped
            s = self._advance(s, prev.t_s, prev.frames, tick)  # type: ignore[assignment]
            tick.state, tick.frames = s, []
            hist.append(tick)
            prev = tick
        self._live = s
        self._initialized = True
        self._chain = None

    def _advance(self, s: _State, t_a: float, frames: list[_Frame], tick: _Tick | None,
                 new: _Frame | None = None) -> _State | None:
        """Carry ``s`` from ``t_a`` to ``tick.t_s``, fusing ``frames`` (and ``new``) at their capture times.

        The tick's travel covers (t0_s, t_s] at a constant rate; each frame gets
        the share of it up to its capture time.  With ``tick`` None (``t_a`` is
        the newest tick) the frames are fused at ``t_a``.  Returns None when
        ``new`` fails the gate.
        """
        if new is not None:
            frames = frames.copy()
            bisect.insort_right(frames, new, key=_frame_time)
        if tick is None:
            for f in frames:
                s = self._fuse(s, f, gate=f is new)  # type: ignore[assignment]
                if s is None:
                    return None
            return s
        span = tick.t_s - tick.t0_s
        cursor = t_a
        for f in frames:
            if span > 0.0 and f[0] > cursor:
                share = (f[0] - cursor) / span
                s = self._part_of(s, tick, share)
                cursor = f[0]
            s = self._fuse(s, f, gate=f is new)  # type: ignore[assignment]
            if s is None:
                return None
        share = (tick.t_s - cursor) / span if span > 0.0 else 1.0
        return self._part_of(s, tick, share)

    def _part_of(self, s: _State, tick: _Tick, share: float) -> _State:
        """Predict over ``share`` of the tick's travel (wheel speeds constant within a tick)."""
        if share == 1.0:
            return _odometry_step(s, tick.dd_m, tick.dh_rad, tick.var_d, tick.var_h)
        dd, dh = tick.dd_m * share, tick.dh_rad * share
        return _odometry_step(s, dd, dh, *_travel_noise(dd, dh, self._noise))

    def _fuse(self, s: _State, frame: _Frame, gate: bool) -> _State | None:
        """The vision update; with ``gate``, None if d² = νᵀ S⁻¹ ν exceeds gate_chi2."""
        post, d2, si = _vision_update(s, frame[1], frame[2], frame[3], self._R)
        if gate and d2 > self._p.gate_chi2:
            self._rejected_prior = (s[0], s[1], s[2])
            self._rejected_si = si
            return None
        return post
