"""Drawing the field and the robots in the viser scene (z up, metres, the field frame of protocol.md).

:class:`FieldGeometry` holds the markings (SSL division B by default) and
:func:`draw_field` draws them once: a dark green plane, white lines, goals in
the colour of the team defending them (blue at −x, yellow at +x).
:func:`top_view` is the initial camera: high above the centre, looking
straight down, +y up on the screen; :func:`configure_camera` makes it the
camera of new pages and puts every open page's camera back there ("reset view").

:class:`RobotGlyph` is one robot's nodes under ``/robots/<team>_<id>``:

- ``est``: the estimated pose (a cylinder r = 0.09 m in the team colour, a
  dark heading bar, the id as a label) and its 2σ position ellipse,
  magnified ``COV_MAGNIFICATION`` times;
- ``truth``: the simulated ground truth as a thin light outline;
- ``target``: the setPosition target, an orange ring with a heading tick;
- ``ref``: the planner's reference, a small cyan ring labelled with the mode;
- ``dots``: the vision detections (white points); ``track``: the recent path;
  ``replay_track``: the path of the last replay, kept until cleared (red).

Every ``update_*`` sends only what moved more than a visible amount; the
render thread calls them (never a Zenoh callback).

Line segments are what a browser without a GPU pays for: viser draws each one
as an instance of a world-width line, twice (core and antialiasing fringe),
and SwiftShader (headless Chromium, no GPU) spends tens of µs per instance and
pass, every frame, while the page's main thread waits for it.  So curves carry
only as many segments as the eye needs: the track is simplified to within
``TRACK_TOLERANCE_M`` (a 10 s track of 400 points becomes a few dozen
segments) and every ring is a polygon off its circle by at most
``RING_TOLERANCE_M``.  With 12 robots on 2 cores that cut a software-rendered
frame from about 0.5 s to about 0.2 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser

from racbot.wire import codec as wire

TEAM_RGB = {"blue": (40, 110, 255), "yellow": (250, 215, 40)}
TRACK_RGB = {"blue": (120, 170, 255), "yellow": (255, 235, 130)}
FIELD_RGB = (16, 92, 44)  # the plane; lines are white
LINE_RGB = (255, 255, 255)
TRUTH_RGB = (215, 215, 215)
TARGET_RGB = (255, 140, 30)
REF_RGB = (40, 230, 230)
COV_RGB = (255, 60, 200)
DOT_RGB = (255, 255, 255)
REPLAY_TRACK_RGB = (255, 70, 70)
BODY_RADIUS_M = 0.09
BODY_HEIGHT_M = 0.15
COV_MAGNIFICATION = 10.0  # the ellipse is drawn this many times its 2σ size
CAMERA_FOV_RAD = math.radians(50.0)
# Heights (m) that keep the flat layers from fighting: plane < lines < dots < tracks < marks < body.
_Z_LINES, _Z_DOTS, _Z_TRACK, _Z_REPLAY_TRACK, _Z_MARK = 0.002, 0.004, 0.006, 0.007, 0.008
_Z_TOP = BODY_HEIGHT_M + 0.004
# Below these changes a node is not re-sent (smaller than a pixel at the default zoom).
_MOVE_EPS_M, _TURN_EPS_RAD = 0.0005, math.radians(0.2)
# How far a drawn polyline may stray from the curve it stands for (a pixel is
# about 12 mm at the default zoom).
TRACK_TOLERANCE_M = 0.003
RING_TOLERANCE_M = 0.002


@dataclass(frozen=True, slots=True)
class FieldGeometry:
    """Field markings in metres (SSL division B by default)."""

    length_m: float = 9.0
    width_m: float = 6.0
    boundary_m: float = 0.3
    center_radius_m: float = 0.5
    defense_depth_m: float = 1.0
    defense_width_m: float = 2.0
    goal_width_m: float = 1.0
    goal_depth_m: float = 0.18
    line_m: float = 0.02  # drawn wider than the SSL's 0.01 m so it shows from above
    margin_m: float = 0.4  # dark green beyond the boundary strip

    def __post_init__(self) -> None:
        if not (self.length_m > 0 and self.width_m > 0 and self.boundary_m >= 0):
            raise ValueError(f"field: need length and width > 0 and boundary >= 0, got {self}")

    @property
    def half_extent_m(self) -> tuple[float, float]:
        """Half the size of the green plane (x, y)."""
        pad = self.boundary_m + self.margin_m
        return self.length_m / 2 + pad, self.width_m / 2 + pad


# The markings of the SSL's two divisions (A: 12 x 9 m, defense area 1.8 x 3.6 m, goals 1.8 m).
DIVISION_GEOMETRY = {
    "A": FieldGeometry(length_m=12.0, width_m=9.0, defense_depth_m=1.8, defense_width_m=3.6, goal_width_m=1.8),
    "B": FieldGeometry(),
}


def yaw_wxyz(h: float) -> tuple[float, float, float, float]:
    """The quaternion of a rotation by ``h`` rad about +z."""
    return (math.cos(h / 2), 0.0, 0.0, math.sin(h / 2))


def _segments(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """A polyline (N, 2) or (N, 3) to viser line segments (M, 2, 3)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    if closed:
        pts = np.vstack([pts, pts[:1]])
    return np.stack([pts[:-1], pts[1:]], axis=1)


def circle(radius_m: float, n: int = 48, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([cx + radius_m * np.cos(a), cy + radius_m * np.sin(a)])


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def marking_segments(g: FieldGeometry) -> np.ndarray:
    """Every white line of the field as segments (M, 2, 3) at z = 0."""
    hl, hw = g.length_m / 2, g.width_m / 2
    parts = [
        _segments(rect(-hl, -hw, hl, hw), closed=True),  # touch lines and goal lines
        _segments(np.array([[0.0, -hw], [0.0, hw]])),  # halfway (centre) line
        _segments(circle(g.center_radius_m, ring_segments(g.center_radius_m)), closed=True),
    ]
    for side in (-1.0, 1.0):
        d, w = g.defense_depth_m, g.defense_width_m / 2
        parts.append(_segments(np.array([[side * hl, -w], [side * (hl - d), -w], [side * (hl - d), w],
                                         [side * hl, w]])))
    return np.concatenate(parts)


def goal_segments(g: FieldGeometry, side: float) -> np.ndarray:
    """The goal behind the goal line at x = side·length/2, as segments."""
    hl, w, d = g.length_m / 2, g.goal_width_m / 2, g.goal_depth_m
    return _segments(np.array([[side * hl, -w], [side * (hl + d), -w], [side * (hl + d), w], [side * hl, w]]))


def draw_field(scene: viser.SceneApi, g: FieldGeometry) -> None:
    """The plane, the markings and both goals (drawn once)."""
    ex, ey = g.half_extent_m
    vertices = np.array([[-ex, -ey, 0.0], [ex, -ey, 0.0], [ex, ey, 0.0], [-ex, ey, 0.0]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    # Toon shading: the cheapest lit material viser offers (a software-rendered
    # browser pays for every lit pixel of this plane each frame).
    scene.add_mesh_simple("/field/plane", vertices, faces, color=FIELD_RGB, material="toon3", side="double",
                          cast_shadow=False, receive_shadow=False)
    scene.add_line_segments("/field/lines", marking_segments(g), LINE_RGB, thickness=g.line_m,
                            position=(0.0, 0.0, _Z_LINES))
    hl, hw, b = g.length_m / 2, g.width_m / 2, g.boundary_m
    scene.add_line_segments("/field/boundary", _segments(rect(-hl - b, -hw - b, hl + b, hw + b), closed=True),
                            (60, 130, 80), thickness=g.line_m / 2, position=(0.0, 0.0, _Z_LINES))
    for team, side in (("blue", -1.0), ("yellow", 1.0)):
        scene.add_line_segments(f"/field/goal_{team}", goal_segments(g, side), TEAM_RGB[team],
                                thickness=2 * g.line_m, position=(0.0, 0.0, _Z_LINES))


def top_view(g: FieldGeometry, fov_rad: float = CAMERA_FOV_RAD, aspect: float = 1.0) -> tuple[float, float, float]:
    """Camera position straight above the centre that shows the whole plane in a view of ``aspect`` (w/h)."""
    ex, ey = g.half_extent_m
    half_h = max(ey, ex / aspect)
    return (0.0, 0.0, 1.05 * half_h / math.tan(fov_rad / 2))


def configure_camera(server: viser.ViserServer, g: FieldGeometry) -> None:
    """The top view: the camera every new page starts with, and now the camera of every page open."""
    position, look_at, up = top_view(g), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    initial = server.initial_camera
    initial.fov, initial.position, initial.look_at, initial.up = CAMERA_FOV_RAD, position, look_at, up
    for client in server.get_clients().values():
        cam = client.camera
        if cam.update_timestamp == 0.0:
            continue  # its page has not reported a camera yet: it starts at the initial one
        cam.fov, cam.position, cam.look_at, cam.up_direction = CAMERA_FOV_RAD, position, look_at, up


def ring_segments(radius_m: float, tolerance_m: float = RING_TOLERANCE_M, lo: int = 12, hi: int = 96) -> int:
    """How many segments (a multiple of 4, in [lo, hi]) keep a polygon within ``tolerance_m`` of its circle."""
    if radius_m <= tolerance_m:
        return lo
    n = math.ceil(math.pi / math.acos(1.0 - tolerance_m / radius_m))
    return int(min(hi, max(lo, 4 * math.ceil(n / 4))))


def simplify_polyline(points: np.ndarray, tolerance_m: float, max_stride: int = 64) -> np.ndarray:
    """Some of the points (N, 2) of a polyline, ends kept: the polyline through them stays within ``tolerance_m``.

    Chunks of ``max_stride`` points are replaced by their chord where every
    point inside lies within ``tolerance_m`` of it, else halved, and so on
    (vectorised: a 400-point track takes about half a millisecond).
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return pts
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stride = min(max_stride, 1 << (n - 2).bit_length())
    starts = np.arange(0, n - 1, stride)
    while stride > 1 and len(starts):
        ends = np.minimum(starts + stride, n - 1)
        idx = starts[:, None] + np.arange(1, stride)[None, :]  # the points inside each chunk
        inside = idx < ends[:, None]
        rel = pts[np.minimum(idx, n - 1)] - pts[starts][:, None, :]
        chord = pts[ends] - pts[starts]
        length2 = np.einsum("ij,ij->i", chord, chord)
        # Distance to the chord (to its ends beyond them), not to its line:
        # a track that turns back on itself keeps its far end.
        u = np.clip(np.einsum("ikj,ij->ik", rel, chord) / np.where(length2 > 0.0, length2, 1.0)[:, None], 0.0, 1.0)
        dev = np.hypot(rel[..., 0] - u * chord[:, None, 0], rel[..., 1] - u * chord[:, None, 1])
        bad = np.any((dev > tolerance_m) & inside, axis=1)
        keep[starts[~bad]] = True
        keep[ends[~bad]] = True
        stride //= 2
        starts = np.concatenate([starts[bad], starts[bad] + stride])
        starts = np.sort(starts[starts < n - 1])
    keep[starts] = True  # chunks still too curved at stride 1 keep every point
    return pts[keep]


def cov_ellipse(cov: tuple[float, ...], magnification: float = COV_MAGNIFICATION, n: int = 40) -> np.ndarray | None:
    """The 2σ ellipse of the position covariance (row-major 3×3), magnified, centred at 0; (n, 2).

    ``n`` 0: as many points as keep it within ``RING_TOLERANCE_M`` (:func:`ring_segments`).
    """
    if len(cov) != 9:
        return None
    p = np.array([[cov[0], cov[1]], [cov[3], cov[4]]], dtype=np.float64)
    if not np.all(np.isfinite(p)):
        return None
    eigval, eigvec = np.linalg.eigh(0.5 * (p + p.T))
    axes = 2.0 * np.sqrt(np.clip(eigval, 0.0, None)) * magnification
    unit = circle(1.0, n or ring_segments(float(axes.max())))
    return (unit * axes) @ eigvec.T


def _pose_moved(a: tuple[float, float, float] | None, b: tuple[float, float, float]) -> bool:
    return (a is None or math.hypot(a[0] - b[0], a[1] - b[1]) > _MOVE_EPS_M
            or abs(math.remainder(a[2] - b[2], 2 * math.pi)) > _TURN_EPS_RAD)


BALL_RADIUS_M = 0.0215
BALL_RGB = (255, 120, 0)  # an orange golf ball


CAMERA_RGB = ((255, 212, 59), (116, 192, 252), (255, 135, 135), (140, 233, 154))  # a colour a camera id, cycled


def draw_coverage(scene: viser.SceneApi, coverage: dict[int, tuple[float, float, float, float]]) -> None:
    """Each camera's coverage as seen (the bounds of what it reported), once the field has two or more."""
    if len(coverage) < 2:
        return
    for camera, (x0, y0, x1, y1) in sorted(coverage.items()):
        inset = 0.01 * (camera % 4)  # overlapping outlines stay apart
        scene.add_line_segments(f"/cameras/{camera}", _segments(rect(x0 - inset, y0 - inset, x1 + inset, y1 + inset),
                                                                 closed=True),
                                CAMERA_RGB[camera % len(CAMERA_RGB)], thickness=0.01, position=(0.0, 0.0, _Z_LINES))


class BallGlyph:
    """The simulated ball (its ground truth): shown from its first sample on."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.node = scene.add_icosphere("/ball", radius=BALL_RADIUS_M, color=BALL_RGB, subdivisions=2,
                                        cast_shadow=False, receive_shadow=False,
                                        position=(0.0, 0.0, BALL_RADIUS_M), visible=False)
        self._pos: tuple[float, float] | None = None

    def update(self, ball: wire.BallTruth) -> None:
        x, y = ball.pos
        if self._pos is None or math.hypot(x - self._pos[0], y - self._pos[1]) > 0.001:
            self.node.position = (x, y, BALL_RADIUS_M)
            self._pos = (x, y)
        if not self.node.visible:
            self.node.visible = True


class RobotGlyph:
    """One robot's scene nodes; created when its liveliness token appears, removed when it vanishes."""

    def __init__(self, scene: viser.SceneApi, team: str, robot_id: int) -> None:
        self.scene = scene
        root = self.root = f"/robots/{team}_{robot_id}"
        self._group = scene.add_frame(root, show_axes=False)
        self.est = scene.add_frame(f"{root}/est", show_axes=False, visible=False)
        scene.add_cylinder(f"{root}/est/body", radius=BODY_RADIUS_M, height=BODY_HEIGHT_M, color=TEAM_RGB[team],
                           radial_segments=32, material="toon3", cast_shadow=False, receive_shadow=False,
                           position=(0.0, 0.0, BODY_HEIGHT_M / 2))
        scene.add_line_segments(f"{root}/est/heading", _segments(np.array([[0.0, 0.0], [BODY_RADIUS_M, 0.0]])),
                                (20, 20, 20), thickness=0.03, position=(0.0, 0.0, _Z_TOP))
        scene.add_label(f"{root}/est/label", str(robot_id), position=(0.0, 0.0, _Z_TOP + 0.01),
                        anchor="bottom-center", font_screen_scale=1.2)
        self.cov = scene.add_line_segments(f"{root}/cov", np.zeros((1, 2, 3)), COV_RGB, thickness=0.008,
                                           visible=False)
        self.truth = scene.add_frame(f"{root}/truth", show_axes=False, visible=False)
        outline = np.concatenate([_segments(circle(BODY_RADIUS_M + 0.01, ring_segments(BODY_RADIUS_M + 0.01)), closed=True),
                                  _segments(np.array([[0.0, 0.0], [BODY_RADIUS_M + 0.03, 0.0]]))])
        scene.add_line_segments(f"{root}/truth/outline", outline, TRUTH_RGB, thickness=0.006,
                                position=(0.0, 0.0, _Z_TOP + 0.002))
        self.target = scene.add_frame(f"{root}/target", show_axes=False, visible=False)
        marker = np.concatenate([_segments(circle(0.06, ring_segments(0.06)), closed=True),
                                 _segments(np.array([[0.0, 0.0], [0.14, 0.0]]))])
        scene.add_line_segments(f"{root}/target/marker", marker, TARGET_RGB, thickness=0.015,
                                position=(0.0, 0.0, _Z_MARK))
        self.ref = scene.add_frame(f"{root}/ref", show_axes=False, visible=False)
        small = np.concatenate([_segments(circle(0.03, ring_segments(0.03)), closed=True),
                                _segments(np.array([[0.0, 0.0], [0.07, 0.0]]))])
        scene.add_line_segments(f"{root}/ref/marker", small, REF_RGB, thickness=0.01, position=(0.0, 0.0, _Z_MARK))
        self.ref_label = scene.add_label(f"{root}/ref/mode", "", position=(0.0, -0.05, _Z_MARK),
                                         anchor="top-center", font_screen_scale=0.8)
        self.dots = scene.add_point_cloud(f"{root}/dots", np.zeros((1, 3), dtype=np.float32), DOT_RGB,
                                          point_size=0.015, point_shape="circle", precision="float32",
                                          point_shading="flat", position=(0.0, 0.0, _Z_DOTS), visible=False)
        self.track = scene.add_line_segments(f"{root}/track", np.zeros((1, 2, 3)), TRACK_RGB[team],
                                             thickness=0.012, position=(0.0, 0.0, _Z_TRACK), visible=False)
        self.replay_track = scene.add_line_segments(f"{root}/replay_track", np.zeros((1, 2, 3)), REPLAY_TRACK_RGB,
                                                    thickness=0.012, position=(0.0, 0.0, _Z_REPLAY_TRACK),
                                                    visible=False)
        self._est_pose: tuple[float, float, float] | None = None
        self._truth_pose: tuple[float, float, float] | None = None
        self._target: tuple[float, float, float] | None = None
        self._ref_pose: tuple[float, float, float] | None = None
        self._mode = ""
        self._cov_key: tuple[float, ...] | None = None
        self.seen = {"state": 0, "truth": 0, "dots": 0, "track": 0, "replay_track": 0}

    def remove(self) -> None:
        self._group.remove()

    def update_state(self, state: wire.State) -> None:
        pose = state.pose
        if state.localized and _pose_moved(self._est_pose, pose):
            self.est.position = (pose[0], pose[1], 0.0)
            self.est.wxyz = yaw_wxyz(pose[2])
            self.cov.position = (pose[0], pose[1], _Z_TOP + 0.004)
            self._est_pose = pose
        if self.est.visible != state.localized:
            self.est.visible = state.localized
        self._update_cov(state)
        self._update_target(state.target)
        ref = (state.ref[0], state.ref[1], state.ref[2])
        show_ref = state.localized and state.mode not in ("idle", "fault")
        if show_ref and _pose_moved(self._ref_pose, ref):
            self.ref.position = (ref[0], ref[1], 0.0)
            self.ref.wxyz = yaw_wxyz(ref[2])
            self._ref_pose = ref
        if self.ref.visible != show_ref:
            self.ref.visible = show_ref
        if state.mode != self._mode:
            self.ref_label.text = f"ref · {state.mode}"
            self._mode = state.mode

    def _update_cov(self, state: wire.State) -> None:
        if not state.localized or len(state.cov) != 9:
            if self.cov.visible:
                self.cov.visible = False
            return
        key = (state.cov[0], state.cov[1], state.cov[4])
        if self._cov_key is not None and all(abs(a - b) <= 0.05 * max(abs(b), 1e-12)
                                             for a, b in zip(key, self._cov_key)):
            return  # the ellipse changes slowly: re-send it when it grew or shrank by 5 %
        ring = cov_ellipse(state.cov, n=0)
        if ring is None:
            return
        self.cov.points = _segments(ring, closed=True).astype(np.float32)
        self._cov_key = key
        if not self.cov.visible:
            self.cov.visible = True

    def _update_target(self, target: tuple[float, float, float] | None) -> None:
        if target is None:
            if self.target.visible:
                self.target.visible = False
            self._target = None
            return
        if _pose_moved(self._target, target):
            self.target.position = (target[0], target[1], 0.0)
            self.target.wxyz = yaw_wxyz(target[2])
            self._target = target
        if not self.target.visible:
            self.target.visible = True

    def update_truth(self, truth: wire.Truth) -> None:
        if _pose_moved(self._truth_pose, truth.pose):
            self.truth.position = (truth.pose[0], truth.pose[1], 0.0)
            self.truth.wxyz = yaw_wxyz(truth.pose[2])
            self._truth_pose = truth.pose
        if not self.truth.visible:
            self.truth.visible = True

    def update_dots(self, dots: np.ndarray) -> None:
        if len(dots) == 0:
            self.dots.visible = False
            return
        self.dots.points = np.column_stack([dots, np.zeros(len(dots))]).astype(np.float32)
        if not self.dots.visible:
            self.dots.visible = True

    def update_track(self, track: np.ndarray) -> None:
        _draw_track(self.track, track)

    def update_replay_track(self, track: np.ndarray) -> None:
        _draw_track(self.replay_track, track)


def _draw_track(node: viser.LineSegmentsHandle, track: np.ndarray) -> None:
    """Show the polyline ``track`` (N, 2), simplified, in ``node``; hide the node with fewer than 2 points."""
    if len(track) < 2:
        node.visible = False
        return
    node.points = _segments(simplify_polyline(track, TRACK_TOLERANCE_M)).astype(np.float32)
    if not node.visible:
        node.visible = True
