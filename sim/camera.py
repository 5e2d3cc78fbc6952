"""The simulated overhead vision system (like SSL-Vision), for one or many robots.

State: the index of the next capture instant, the frames in flight (a heap
ordered by arrival time), the occlusion windows per robot, a seeded
``numpy.random.Generator`` and the counters of ``CameraStats``.

Inputs: ``step(now_s, true_poses)`` every physics step with the ground-truth
pose of every robot, keyed by any hashable (e.g. ``("blue", 0)``);
``occlude(key, t_start_s, t_end_s)`` to hide one robot for a window.

Outputs: ``arrived(now_s)`` pops the ``CameraFrame``s whose arrival time has
come, in arrival order; ``CameraFrame.pose_of(key)`` gives the
``VisionPose`` the controller consumes.

Model: frames are due at the instants ``t_k = k / rate_hz``,
``k = 0, 1, 2, ...``; each is taken at the first step whose ``now_s >= t_k``
with the pose passed then, and stamped with that step's time, so its
``t_capture_s`` is exact for its pose (a real camera's shutter time is).  A whole frame is lost with
``drop_probability``.  Each detection gets Gaussian noise (``sigma_m`` per
axis, ``sigma_rad`` on the heading, which is then wrapped to (-π, π]); with
``outlier_probability`` its position instead jumps to the true position plus
a vector of uniform direction and length in ``[outlier_min_m,
outlier_max_m]`` (its heading keeps the ordinary noise).  A frame arrives at
``t_capture + max(0, latency_s + jitter_s · N(0, 1))``, so jitter may reorder
frames but never makes one arrive before its capture.

Parameters: ``CameraParams``.  Units: metres, radians, seconds, hertz.

Every capture instant draws the same random numbers whether or not the frame
is dropped or a robot occluded, so changing those leaves the noise of the
other frames unchanged.  Nothing here reads a clock: time is passed in.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, fields

import numpy as np

from racbot.server.geometry import Pose, VisionPose, wrap_angle
from racbot.server.config import ConfigError

# The four cameras' quadrants, by the signs of x and y: camera, camera + 1, ... in this order.
_QUADRANTS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))
# Slack when comparing a capture instant with ``now_s``: a runner that
# accumulates ``now_s += 0.001`` still captures on the step it means.
_TIME_EPS_S = 1e-9


@dataclass(frozen=True, slots=True)
class CameraParams:
    """The vision system's rate, noise, delay and failure rates."""

    rate_hz: float = 60.0
    sigma_m: float = 0.002  # std of Gaussian position noise, per axis
    sigma_rad: float = 0.01  # std of Gaussian heading noise
    latency_s: float = 0.040  # capture -> arrival
    jitter_s: float = 0.003  # std of Gaussian arrival jitter
    drop_probability: float = 0.01  # a whole frame lost
    outlier_probability: float = 0.003  # per detection: a position jump
    outlier_min_m: float = 0.05
    outlier_max_m: float = 0.30
    camera: int = 0  # camera id stamped on every frame (of the first camera, with several)
    # SSL-Vision's fields are seen by several cameras: 1 (the whole field), or 4, one a quadrant
    # (x >= 0 / < 0, y >= 0 / < 0, ids camera .. camera + 3), each seeing this far past the centre
    # lines into its neighbours' quadrants (robots there appear in two or four frames).
    cameras: int = 1
    overlap_m: float = 0.3
    # What a real vision system adds (sim.plant; all off here, the filter's own model):
    bias_m: float = 0.0             # std of each camera's position bias per axis, varying slowly ...
    bias_time_s: float = 20.0       # ... with this correlation time (Ornstein-Uhlenbeck)
    stamp_jitter_s: float = 0.0     # std of the error in a frame's capture timestamp
    misid_probability: float = 0.0  # per robot and frame: another robot's pattern read as this one ...
    misid_distance_m: float = 0.3   # ... this far away (the pose reported is that one's) ...
    misid_duration_s: float = 0.5   # ... for this long

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name}.{f.name} must be a finite number, got {value!r}")
        if not self.rate_hz > 0:
            raise ConfigError(f"{name}.rate_hz must be > 0, got {self.rate_hz!r}")
        for field in ("sigma_m", "sigma_rad", "latency_s", "jitter_s", "outlier_min_m"):
            if getattr(self, field) < 0:
                raise ConfigError(f"{name}.{field} must be >= 0, got {getattr(self, field)!r}")
        for field in ("bias_m", "stamp_jitter_s", "misid_distance_m", "misid_duration_s"):
            if getattr(self, field) < 0:
                raise ConfigError(f"{name}.{field} must be >= 0, got {getattr(self, field)!r}")
        if not self.bias_time_s > 0:
            raise ConfigError(f"{name}.bias_time_s must be > 0, got {self.bias_time_s!r}")
        for field in ("drop_probability", "outlier_probability", "misid_probability"):
            if not 0.0 <= getattr(self, field) <= 1.0:
                raise ConfigError(f"{name}.{field} must be in [0, 1], got {getattr(self, field)!r}")
        if self.outlier_min_m > self.outlier_max_m:
            raise ConfigError(
                f"{name}.outlier_min_m ({self.outlier_min_m!r}) must be <= outlier_max_m ({self.outlier_max_m!r})"
            )
        if not isinstance(self.camera, int) or self.camera < 0:
            raise ConfigError(f"{name}.camera must be an integer >= 0, got {self.camera!r}")
        if self.cameras not in (1, 4):
            raise ConfigError(f"{name}.cameras must be 1 or 4, got {self.cameras!r}")
        if self.overlap_m < 0:
            raise ConfigError(f"{name}.overlap_m must be >= 0, got {self.overlap_m!r}")


@dataclass(frozen=True, slots=True)
class Sighting:
    """One robot seen in one frame.  ``outlier`` is ground truth, for metrics only."""

    key: Hashable
    x: float
    y: float
    h: float  # wrapped to (-π, π]
    outlier: bool = False


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """Every detection of one capture.  ``frame`` is the capture index k: drops leave gaps."""

    frame: int
    camera: int
    t_capture_s: float
    t_arrival_s: float
    detections: tuple[Sighting, ...]
    balls: tuple[tuple[float, float], ...] = ()  # the ball's (x, y), when the field has one and it was seen

    def pose_of(self, key: Hashable) -> VisionPose | None:
        """The detection of robot ``key`` as the controller's input, or None if unseen."""
        for d in self.detections:
            if d.key == key:
                return VisionPose(self.t_capture_s, d.x, d.y, d.h)
        return None


@dataclass(frozen=True, slots=True)
class CameraStats:
    """Counters since construction.

    ``frames_captured`` counts capture instants, dropped ones included;
    ``detections``, ``outliers`` and ``occluded`` (robots hidden by an
    occlusion window) count only in frames that were not dropped.
    """

    frames_captured: int = 0
    frames_dropped: int = 0
    detections: int = 0
    outliers: int = 0
    occluded: int = 0


class Camera:
    """Captures noisy frames of the ground truth and delivers them late."""

    def __init__(self, params: CameraParams, seed: int = 0) -> None:
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._next_k: int | None = None  # None until the first step
        self._last_now_s = -math.inf
        self._in_flight: list[tuple[float, int, int, CameraFrame]] = []  # (arrival, k, camera, frame)
        self._occlusions: dict[Hashable, list[tuple[float, float]]] = {}
        self._captured = self._dropped = self._detections = self._outliers = self._occluded = 0
        # A real camera's errors draw from a generator of their own: with them off, every frame is
        # what it always was for a seed.
        p = params
        self._real = p.bias_m > 0 or p.stamp_jitter_s > 0 or p.misid_probability > 0
        self._real_rng = np.random.default_rng([seed, 12])
        self._bias: dict[int, tuple[float, float, float]] = {}  # camera -> (bx, by, at time)
        self._misid: dict[Hashable, tuple[float, float, float, float]] = {}  # key -> (until, dx, dy, dh)
        self._swaps: dict[Hashable, list[tuple[float, float, float, float, float]]] = {}  # misidentify()

    @property
    def stats(self) -> CameraStats:
        return CameraStats(self._captured, self._dropped, self._detections, self._outliers, self._occluded)

    def occlude(self, key: Hashable, t_start_s: float, t_end_s: float) -> None:
        """Hide robot ``key`` from every frame captured in ``[t_start_s, t_end_s)``."""
        if not (math.isfinite(t_start_s) and math.isfinite(t_end_s)):
            raise ValueError(f"occlude: window must be finite, got [{t_start_s!r}, {t_end_s!r})")
        if t_end_s < t_start_s:
            raise ValueError(f"occlude: t_end_s ({t_end_s!r}) must be >= t_start_s ({t_start_s!r})")
        self._occlusions.setdefault(key, []).append((t_start_s, t_end_s))

    def misidentify(self, key: Hashable, t_start_s: float, t_end_s: float, dx_m: float, dy_m: float,
                    dh_rad: float = 0.0) -> None:
        """Report another robot as ``key`` in every frame captured in ``[t_start_s, t_end_s)``: the one
        ``(dx_m, dy_m)`` from it (field frame) and turned ``dh_rad``, moving with it (issue 12's identity
        swap, at its hardest: the wrong frames agree with the robot's own odometry)."""
        values = (t_start_s, t_end_s, dx_m, dy_m, dh_rad)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"misidentify: values must be finite, got {values!r}")
        if t_end_s < t_start_s:
            raise ValueError(f"misidentify: t_end_s ({t_end_s!r}) must be >= t_start_s ({t_start_s!r})")
        self._swaps.setdefault(key, []).append(values)

    def _swapped(self, key: Hashable, t_s: float) -> tuple[float, float, float] | None:
        for start, end, dx, dy, dh in self._swaps.get(key, ()):
            if start <= t_s < end:
                return dx, dy, dh
        return None

    def _is_occluded(self, key: Hashable, t_s: float) -> bool:
        return any(start <= t_s < end for start, end in self._occlusions.get(key, ()))

    @property
    def next_capture_s(self) -> float:
        """When the next frame is due (-inf before the first ``step``); a runner may skip steps before it."""
        if self._next_k is None:
            return -math.inf
        return self._next_k / self.params.rate_hz - _TIME_EPS_S

    def step(self, now_s: float, true_poses: Mapping[Hashable, Pose],
             ball: tuple[float, float] | None = None) -> None:
        """Capture every instant ``k / rate_hz`` in (previous ``now_s``, ``now_s``].

        The first call captures only an instant equal to ``now_s``.  Every
        capture uses the poses (and the ball's position) given here;
        detections follow the mapping's order.
        """
        if not math.isfinite(now_s):
            raise ValueError(f"step: now_s must be finite, got {now_s!r}")
        if now_s < self._last_now_s:
            raise ValueError(f"step: time went backwards, {now_s!r} < {self._last_now_s!r}")
        self._last_now_s = now_s
        rate = self.params.rate_hz
        if self._next_k is None:
            k = max(0, math.ceil(now_s * rate) - 1)
            while k / rate < now_s - _TIME_EPS_S:
                k += 1
            self._next_k = k
        while self._next_k / rate <= now_s + _TIME_EPS_S:
            self._capture(self._next_k, now_s, true_poses, ball)
            self._next_k += 1

    def _capture(self, k: int, t_capture_s: float, true_poses: Mapping[Hashable, Pose],
                 ball: tuple[float, float] | None = None) -> None:
        if self.params.cameras == 1:
            self._capture_one(k, t_capture_s, true_poses, ball, self.params.camera)
            return
        # Four cameras, one a quadrant and a margin: the first's draws come first, as a lone camera's do.
        margin = self.params.overlap_m
        for i, (sx, sy) in enumerate(_QUADRANTS):
            def seen(x: float, y: float) -> bool:
                return x * sx >= -margin and y * sy >= -margin
            poses = {key: pose for key, pose in true_poses.items() if seen(pose.x, pose.y)}
            self._capture_one(k, t_capture_s, poses, ball if ball is not None and seen(*ball) else None,
                              self.params.camera + i, count=i == 0)

    def _capture_one(self, k: int, t_capture_s: float, true_poses: Mapping[Hashable, Pose],
                     ball: tuple[float, float] | None, camera_id: int, count: bool = True) -> None:
        p = self.params
        n = len(true_poses)
        # Fixed draw order per capture, whatever is dropped or occluded:
        # [drop, jitter], then per robot normals (x, y, h) and uniforms
        # (is-outlier, jump length, jump direction).
        drop_u = self._rng.random()
        jitter_n = self._rng.standard_normal()
        normals = self._rng.standard_normal((n, 3)).tolist()
        uniforms = self._rng.random((n, 3)).tolist()
        self._captured += count  # capture instants, not frames
        if drop_u < p.drop_probability:
            self._dropped += 1
            return
        detections: list[Sighting] = []
        occlusions = self._occlusions
        for (key, pose), nrm, uni in zip(true_poses.items(), normals, uniforms):
            if occlusions and self._is_occluded(key, t_capture_s):
                self._occluded += 1
                continue
            h = pose.h + p.sigma_rad * nrm[2]
            if not -math.pi < h <= math.pi:
                h = wrap_angle(h)
            outlier = bool(uni[0] < p.outlier_probability)
            swap = self._swapped(key, t_capture_s) if self._swaps else None
            if swap is None and self._real and p.misid_probability > 0:
                swap = self._misidentified(key, t_capture_s)
            if swap is not None:
                x, y = pose.x + swap[0] + p.sigma_m * nrm[0], pose.y + swap[1] + p.sigma_m * nrm[1]
                detections.append(Sighting(key, x, y, wrap_angle(h + swap[2]), True))
                self._outliers += 1
                continue
            if outlier:
                length = p.outlier_min_m + (p.outlier_max_m - p.outlier_min_m) * uni[1]
                angle = 2.0 * math.pi * uni[2]
                x = pose.x + length * math.cos(angle)
                y = pose.y + length * math.sin(angle)
                self._outliers += 1
            else:
                x = pose.x + p.sigma_m * nrm[0]
                y = pose.y + p.sigma_m * nrm[1]
            detections.append(Sighting(key, x, y, h, outlier))
        self._detections += len(detections)
        delay_s = max(0.0, p.latency_s + p.jitter_s * jitter_n)
        stamp_s = t_capture_s
        if self._real:
            detections, stamp_s = self._realize(camera_id, t_capture_s, detections)
        balls: tuple[tuple[float, float], ...] = ()
        if ball is not None:  # drawn after the robots': a field without a ball sees what it always did
            bx, by = self._rng.standard_normal(2).tolist()
            balls = ((ball[0] + p.sigma_m * bx, ball[1] + p.sigma_m * by),)
        frame = CameraFrame(k, camera_id, stamp_s, t_capture_s + delay_s, tuple(detections), balls)
        heapq.heappush(self._in_flight, (frame.t_arrival_s, k, camera_id, frame))

    def _misidentified(self, key: Hashable, t_s: float) -> tuple[float, float, float] | None:
        """The offset (dx, dy, dh) of the other robot reported as ``key`` at ``t_s``, if one is."""
        p = self.params
        until, dx, dy, dh = self._misid.get(key, (-math.inf, 0.0, 0.0, 0.0))
        if t_s < until:
            return dx, dy, dh
        u, angle, turn = self._real_rng.random(3).tolist()
        if u >= p.misid_probability:
            return None
        angle *= 2.0 * math.pi
        swap = (p.misid_distance_m * math.cos(angle), p.misid_distance_m * math.sin(angle),
                (2.0 * turn - 1.0) * math.pi)
        self._misid[key] = (t_s + p.misid_duration_s, *swap)
        return swap

    def _realize(self, camera_id: int, t_s: float, detections: list[Sighting]) -> tuple[list[Sighting], float]:
        """A real camera's frame: every detection moved by its slowly varying bias; the stamp, jittered."""
        p, rng = self.params, self._real_rng
        if p.bias_m > 0:
            bx, by, at = self._bias.get(camera_id, (None, None, t_s))
            if bx is None:  # the first frame: a bias drawn from its stationary spread
                bx, by = (p.bias_m * rng.standard_normal(2)).tolist()
            else:  # Ornstein-Uhlenbeck over the time since this camera's last frame
                keep = math.exp(-(t_s - at) / p.bias_time_s)
                spread = p.bias_m * math.sqrt(max(0.0, 1.0 - keep * keep))
                nx, ny = rng.standard_normal(2).tolist()
                bx, by = bx * keep + spread * nx, by * keep + spread * ny
            self._bias[camera_id] = (bx, by, t_s)
            detections = [Sighting(d.key, d.x + bx, d.y + by, d.h, d.outlier) for d in detections]
        stamp_s = t_s + p.stamp_jitter_s * float(rng.standard_normal()) if p.stamp_jitter_s > 0 else t_s
        return detections, stamp_s

    def arrived(self, now_s: float) -> list[CameraFrame]:
        """Pop every frame with ``t_arrival_s <= now_s``, earliest arrival first."""
        out: list[CameraFrame] = []
        while self._in_flight and self._in_flight[0][0] <= now_s:
            out.append(heapq.heappop(self._in_flight)[3])
        return out

    def in_flight(self) -> int:
        """How many captured frames have not arrived yet."""
        return len(self._in_flight)
