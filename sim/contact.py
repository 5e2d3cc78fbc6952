"""Contact physics: every robot of the field in one MuJoCo world.

The robots drive on the floor plane, so the world is planar: each robot is a
rigid cylinder on three joints (slide x, slide y, hinge z), and MuJoCo
resolves what the ideal model cannot, robots pushing robots and robots
against the walls.  What the floor does to each robot is the wheel model
here, per wheel, in the body frame (left wheel 1, right 2, half base L):

- the motor follows its command with a first-order lag, saturated at
  ``torque_max_nm``; the wheel turns with its own inertia ``J``;
- the tyre's longitudinal force ``F_i`` is the one that keeps the wheel
  rolling without slip this step (solved for both wheels at once, implicit,
  so it is stable at any step), limited by friction, ``|F_i| <= mu N_i``
  with ``N_i`` half the robot's weight: a wheel asked for more spins;
- the lateral grip is the force that keeps the robot from sliding sideways,
  limited by what friction each wheel has left, ``sqrt((mu N_i)^2 - F_i^2)``:
  a push harder than that skids the robot;
- rolling and gear losses act on the body as in the ideal model (viscous
  ``c v`` and Coulomb ``F_c sgn v``, and their angular twins).

Encoders count the wheel's turns, so a spinning or skidding wheel shows in
them the way it does on a real robot.

Each robot has a flat kicker and a dribbler at its front (heading +x in its
frame).  The ball is at the kicker face when its centre is within
``kicker_reach_m`` of touching the robot's front and within half the
kicker's width of its centre line.  An armed kick fires there once: the ball
leaves at the robot's own velocity plus the kick speed along the heading.
The dribbler, running, pulls a ball at the face onto the centre line of the
face with a spring and damper (at most ``dribbler_force_n``): the ball
follows the robot as it drives and turns, and the robot feels the
reaction.  Inputs, outputs and disturbances are
those of :class:`~racbot.sim.body.RobotBody`; nothing here reads a clock or
touches the network.  ``field_mjcf`` writes the model as MJCF text a user
can read and edit (``racbot field --physics mujoco --write-model PATH``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from racbot.server.config import FieldParams, RobotParams
from racbot.server.geometry import Pose, wrap_angle
from racbot.sim.body import HOLD_TIME_S, NO_EFFECTS, Effects

GRAVITY_MPS2 = 9.81
GOAL_WALL_M = 0.02    # SSL goal walls: 20 mm thick,
GOAL_HEIGHT_M = 0.16  # 160 mm high
BOUNCE_MPS = 0.02     # a change in the ball's velocity beyond its own deceleration: it hit something


@dataclass(frozen=True, slots=True)
class ContactParams:
    """What the contact model adds to the robot config (SI units)."""

    wheel_friction: float = 0.8          # tyre on carpet: rubber on SSL felt is 0.7-0.9
    wheel_inertia_kgm2: float = 1.5e-5   # one 50 mm wheel with its hub (30 g), the rotor not reflected
    body_height_m: float = 0.15          # SSL robots are at most 0.15 m tall
    body_friction: float = 0.3           # robot against robot or wall
    wall_height_m: float = 0.1           # SSL field walls
    wall_thickness_m: float = 0.05
    contact_time_constant_s: float = 0.004  # MuJoCo solref: stiff, but at least 2 physics steps
    kicker_width_m: float = 0.07         # the flat kicker face (SSL robots: 60-80 mm)
    kicker_reach_m: float = 0.01         # the ball this close to touching the face is at it
    dribbler_force_n: float = 0.5        # the most the dribbler pulls the ball with
    dribbler_stiffness_npm: float = 40.0  # its spring: ~30 rad/s with the 46 g ball
    dribbler_damping_nspm: float = 2.8    # and damper: about critical

    def __post_init__(self) -> None:
        for name in ("wheel_friction", "wheel_inertia_kgm2", "body_height_m", "wall_height_m",
                     "wall_thickness_m", "contact_time_constant_s", "kicker_width_m", "kicker_reach_m",
                     "dribbler_force_n", "dribbler_stiffness_npm", "dribbler_damping_nspm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ContactParams.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.body_friction) and self.body_friction >= 0):
            raise ValueError(f"ContactParams.body_friction must be finite and >= 0, got {self.body_friction!r}")


@dataclass(frozen=True, slots=True)
class BallParams:
    """The SSL ball (an orange golf ball) and how it slows down on the carpet.

    Deceleration follows SSL-Vision's ``straight_two_phase`` model: after a
    kick or a bounce at speed ``v0`` the ball slides at ``acc_slide_mps2``
    until its speed is ``k_switch * v0``, then rolls at ``acc_roll_mps2``
    (both negative).  Defaults: the values a real SSL field's vision
    publishes (-3.0 m/s², -0.26 m/s², 0.64).  ``restitution``: the speed
    kept, normal to the surface, bouncing off a wall or a robot.
    """

    radius_m: float = 0.0215
    mass_kg: float = 0.046
    acc_slide_mps2: float = -3.0
    acc_roll_mps2: float = -0.26
    k_switch: float = 0.64
    restitution: float = 0.5

    def __post_init__(self) -> None:
        for name in ("radius_m", "mass_kg"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"BallParams.{name} must be finite and > 0, got {getattr(self, name)!r}")
        for name in ("acc_slide_mps2", "acc_roll_mps2"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) < 0):
                raise ValueError(f"BallParams.{name} must be finite and < 0 (a deceleration), "
                                 f"got {getattr(self, name)!r}")
        if not 0 < self.k_switch < 1:
            raise ValueError(f"BallParams.k_switch must lie in (0, 1), got {self.k_switch!r}")
        if not 0 < self.restitution < 1:
            raise ValueError(f"BallParams.restitution must lie in (0, 1), got {self.restitution!r}")

    @property
    def damping_ratio(self) -> float:
        """MuJoCo's contact damping ratio that keeps ``restitution`` of the normal speed."""
        log_e = math.log(self.restitution)
        return -log_e / math.sqrt(math.pi ** 2 + log_e ** 2)


def two_phase(v0_mps: float, t_s: float, ball: BallParams = BallParams()) -> tuple[float, float]:
    """Distance (m) and speed (m/s) ``t_s`` after a ball left at ``v0_mps``: the analytic two-phase curve."""
    a1, a2 = ball.acc_slide_mps2, ball.acc_roll_mps2
    v_switch = ball.k_switch * v0_mps
    t_switch = (v_switch - v0_mps) / a1
    if t_s <= t_switch:
        return v0_mps * t_s + 0.5 * a1 * t_s * t_s, v0_mps + a1 * t_s
    d_switch = v0_mps * t_switch + 0.5 * a1 * t_switch * t_switch
    t = min(t_s - t_switch, -v_switch / a2)
    return d_switch + v_switch * t + 0.5 * a2 * t * t, v_switch + a2 * t


def robot_name(key: tuple[str, int]) -> str:
    return f"{key[0]}_{key[1]}"


def field_mjcf(keys: Sequence[tuple[str, int]], robot: RobotParams, field: FieldParams,
               params: ContactParams = ContactParams(), dt_s: float = 0.001,
               ball: BallParams | None = None) -> str:
    """The MJCF model of the field's walls and goals, ``keys``' robots and (given ``ball``) the ball.

    Every body sits at the origin: poses are joint positions."""
    half_x = field.length_m / 2 + field.boundary_m
    half_y = field.width_m / 2 + field.boundary_m
    t, hw = params.wall_thickness_m / 2, params.wall_height_m / 2
    solref = f"{params.contact_time_constant_s:g} 1"
    walls = [("wall_east", half_x + t, 0.0, t, half_y + 2 * t), ("wall_west", -half_x - t, 0.0, t, half_y + 2 * t),
             ("wall_north", 0.0, half_y + t, half_x + 2 * t, t), ("wall_south", 0.0, -half_y - t, half_x + 2 * t, t)]
    lines = [
        '<mujoco model="racbot field">',
        "  <!-- Written by racbot.sim.contact.field_mjcf from the robot config and the field geometry.",
        "       Planar: each robot slides in x, y and turns about z; the wheel and tyre model acts",
        "       through qfrc_applied (see racbot/sim/contact.py).  SI units. -->",
        f'  <option timestep="{dt_s:g}" gravity="0 0 0" integrator="implicitfast"/>',
        f'  <default><geom solref="{solref}" friction="{params.body_friction:g} 0.005 0.0001"/></default>',
        "  <worldbody>",
        f'    <geom name="floor" type="plane" size="{half_x + 1:g} {half_y + 1:g} 0.1" contype="0" conaffinity="0"/>',
    ]
    # Goals: two side walls and a back wall behind each goal line, 0.02 m thick, 0.16 m high.
    gt, gh = GOAL_WALL_M / 2, GOAL_HEIGHT_M / 2
    line, depth, half_w = field.length_m / 2, field.goal_depth_m, field.goal_width_m / 2
    for side, sign in (("east", 1.0), ("west", -1.0)):
        walls += [(f"goal_{side}_back", sign * (line + depth + gt), 0.0, gt, half_w + 2 * gt, gh),
                  (f"goal_{side}_north", sign * (line + depth / 2), half_w + gt, depth / 2, gt, gh),
                  (f"goal_{side}_south", sign * (line + depth / 2), -half_w - gt, depth / 2, gt, gh)]
    for wall in walls:
        name, x, y, sx, sy = wall[:5]
        h = wall[5] if len(wall) > 5 else hw
        lines.append(f'    <geom name="{name}" type="box" pos="{x:g} {y:g} {h:g}" size="{sx:g} {sy:g} {h:g}"/>')
    if ball is not None:
        lines += [
            f'    <body name="ball" pos="0 0 {ball.radius_m:g}">',
            '      <joint name="ball_x" type="slide" axis="1 0 0"/>',
            '      <joint name="ball_y" type="slide" axis="0 1 0"/>',
            f'      <geom name="ball" type="sphere" size="{ball.radius_m:g}" mass="{ball.mass_kg:g}" priority="1" '
            f'solref="{params.contact_time_constant_s:g} {ball.damping_ratio:.4f}" friction="0.1 0.005 0.0001"/>',
            "    </body>",
        ]
    r, hh = robot.body_radius_m, params.body_height_m / 2
    for key in keys:
        n = robot_name(key)
        lines += [
            f'    <body name="{n}" pos="0 0 {hh:g}">',
            f'      <joint name="{n}_x" type="slide" axis="1 0 0"/>',
            f'      <joint name="{n}_y" type="slide" axis="0 1 0"/>',
            f'      <joint name="{n}_h" type="hinge" axis="0 0 1"/>',
            f'      <inertial pos="0 0 0" mass="{robot.mass_kg:g}" '
            f'diaginertia="{robot.inertia_kgm2:g} {robot.inertia_kgm2:g} {robot.inertia_kgm2:g}"/>',
            f'      <geom name="{n}_body" type="cylinder" size="{r:g} {hh:g}" mass="0"/>',
            "    </body>",
        ]
    lines += ["  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)


class ContactPhysics:
    """Every robot in one MuJoCo world, stepped together.

    ``step(dt, commands, effects)``: ``commands[i]`` is robot ``i``'s (left,
    right) torque command (N·m) or None to hold its wheels (the motor
    driver's brake); ``effects[i]`` its disturbances this step.  Robots are
    indexed in ``keys`` order; ``index[key]`` maps.
    """

    def __init__(self, keys: Sequence[tuple[str, int]], poses: Mapping[tuple[str, int], Pose],
                 robot: RobotParams, field: FieldParams, params: ContactParams = ContactParams(),
                 dt_s: float = 0.001, odometry_noise_m2pm: float = 0.0, seed: int = 0,
                 mjcf: str | None = None, ball: BallParams | None = None,
                 ball_at: tuple[float, float] = (0.0, 0.0)) -> None:
        import mujoco  # only the contact physics needs it

        self._mj = mujoco
        self.keys = tuple(keys)
        self.index = {key: i for i, key in enumerate(self.keys)}
        self.robot, self.params, self.dt_s, self.ball_params = robot, params, dt_s, ball
        self.mjcf = field_mjcf(self.keys, robot, field, params, dt_s, ball) if mjcf is None else mjcf
        try:
            self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        except ValueError as exc:  # MuJoCo's XML and model errors
            raise ValueError(f"the MuJoCo model does not load: {exc}") from None
        if not math.isclose(self.model.opt.timestep, dt_s):
            raise ValueError(f"the MuJoCo model's timestep is {self.model.opt.timestep:g} s; "
                             f"the field steps at {dt_s:g} s")
        self.data = mujoco.MjData(self.model)
        n = len(self.keys)
        self._qpos, self._dof = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
        for i, key in enumerate(self.keys):
            name = robot_name(key)
            try:
                ids = [self.model.joint(f"{name}_{axis}").id for axis in "xyh"]
            except KeyError:
                raise ValueError(f"the MuJoCo model has no joints {name}_x, {name}_y, {name}_h for robot "
                                 f"{key[0]}/{key[1]} (write a model for these robots with --write-model)") from None
            adr = [self.model.jnt_dofadr[j] for j in ids]
            if adr != [adr[0], adr[0] + 1, adr[0] + 2] or [self.model.jnt_qposadr[j] for j in ids] != [
                    self.model.jnt_qposadr[ids[0]] + k for k in range(3)]:
                raise ValueError(f"the MuJoCo model's joints of {name} must be slide x, slide y, hinge z, in order")
            self._qpos[i], self._dof[i] = self.model.jnt_qposadr[ids[0]], adr[0]
        self._ball_qpos = self._ball_dof = -1
        if ball is not None:
            try:
                jx, jy = self.model.joint("ball_x").id, self.model.joint("ball_y").id
            except KeyError:
                raise ValueError("the MuJoCo model has no ball (joints ball_x, ball_y)") from None
            self._ball_qpos, self._ball_dof = self.model.jnt_qposadr[jx], self.model.jnt_dofadr[jx]
            if self.model.jnt_dofadr[jy] != self._ball_dof + 1:
                raise ValueError("the MuJoCo model's ball joints must be slide x then slide y")
        self._ball_switch = 0.0   # the speed at which the sliding ball starts to roll
        self._ball_rolling = True
        for i, key in enumerate(self.keys):
            p = poses[key]
            self.data.qpos[self._qpos[i]:self._qpos[i] + 3] = (p.x, p.y, p.h)
        if ball is not None:
            self.data.qpos[self._ball_qpos:self._ball_qpos + 2] = ball_at
        mujoco.mj_forward(self.model, self.data)
        # Rows: left wheels, right wheels; a column a robot.
        self.torque = np.zeros((2, n))       # motor torques after the lag, N·m
        self.wheel_speed = np.zeros((2, n))  # rad/s
        self.wheel_angle = np.zeros((2, n))  # rad, as the encoders see it
        self._cmd: tuple[np.ndarray, np.ndarray | None] = (np.zeros((2, n)), None)  # rows as torque's; the holds
        # The kickers: each robot's armed kick (id, speed) or None, its dribbler, the last kick id fired.
        self._kicks: list[tuple[int, float] | None] = [None] * n
        self._dribbling = np.zeros(n, dtype=bool)
        self.kicked = [0] * n
        self.kicks = 0  # kicks fired on this field
        self._kickers_on = False  # some kick armed or dribbler on: the step looks at the faces
        self._noise = odometry_noise_m2pm
        self._rng = np.random.default_rng(seed)
        tau = robot.motor_time_constant_s
        self._lag = 1.0 if tau == 0 else 1.0 - math.exp(-dt_s / tau)
        self._grip = params.wheel_friction * robot.mass_kg * GRAVITY_MPS2 / 2  # mu N per wheel
        R, L, J = robot.wheel_radius_m, robot.half_base_m, params.wheel_inertia_kgm2
        m, inertia = robot.mass_kg, robot.inertia_kgm2
        # How a wheel's slip speed answers its own force (the wheel and the body both give way)
        # and the other wheel's (through the body's turn): the 2x2 no-slip system, per unit force.
        self._a = R * R / J + 1.0 / m + L * L / inertia
        self._b = 1.0 / m - L * L / inertia
        self._side = np.array([[-L], [L]])  # each wheel's contact point's lever, rows as torque's
        # Each robot's joints in qpos and qvel: a strided slice (a view, no copy) when the robots' joints
        # lie evenly spaced, as field_mjcf writes them; index arrays for a model that does not.
        def place(first: np.ndarray, k: int) -> slice | np.ndarray:
            stride = int(first[1] - first[0]) if n > 1 else 1
            if n == 0 or stride <= 0 or np.any(np.diff(first) != stride):
                return first + k
            return slice(int(first[0]) + k, int(first[0]) + k + stride * (n - 1) + 1, stride)
        self._x, self._y, self._h = (place(self._qpos, k) for k in range(3))
        self._dx, self._dy, self._dw = (place(self._dof, k) for k in range(3))

    # -- what the field reads ------------------------------------------------------------

    def state(self, i: int) -> tuple[Pose, float, float, float]:
        """Robot ``i``'s true pose, forward speed, yaw rate and sideways (skid) speed."""
        a, d = self._qpos[i], self._dof[i]
        x, y, h = self.data.qpos[a:a + 3]
        vx, vy, w = self.data.qvel[d:d + 3]
        c, s = math.cos(h), math.sin(h)
        return Pose(float(x), float(y), wrap_angle(float(h))), float(vx * c + vy * s), float(w), float(-vx * s + vy * c)

    def ball(self) -> tuple[float, float, float, float]:
        """The ball's true position and velocity: x, y (m), vx, vy (m/s)."""
        if self.ball_params is None:
            raise ValueError("this field has no ball")
        a, d = self._ball_qpos, self._ball_dof
        return (float(self.data.qpos[a]), float(self.data.qpos[a + 1]),
                float(self.data.qvel[d]), float(self.data.qvel[d + 1]))

    def place_ball(self, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Put the ball at (x, y) moving at (vx, vy), as a hand or a kick would: it slides from there."""
        if self.ball_params is None:
            raise ValueError("this field has no ball")
        a, d = self._ball_qpos, self._ball_dof
        self.data.qpos[a:a + 2] = (x, y)
        self.data.qvel[d:d + 2] = (vx, vy)
        self._mj.mj_forward(self.model, self.data)
        self._ball_leaves(math.hypot(vx, vy))

    def _ball_leaves(self, speed: float) -> None:
        """A kick or a bounce: the ball slides again from ``speed``."""
        self._ball_switch = self.ball_params.k_switch * speed
        self._ball_rolling = speed == 0.0

    def kicker(self, i: int, kick: tuple[int, float] | None, dribble: bool) -> None:
        """Robot ``i``'s armed kick ``(id, speed m/s)`` (None: disarmed) and dribbler, from now on.

        A kick id fires at most once; ``kicked[i]`` is the last one robot ``i`` fired."""
        if kick is not None and not (math.isfinite(kick[1]) and kick[1] > 0):
            raise ValueError(f"kicker: the kick speed must be finite and > 0, got {kick[1]!r}")
        self._kicks[i] = None if kick is None or kick[0] == self.kicked[i] else kick
        self._dribbling[i] = dribble
        self._kickers_on = bool(self._dribbling.any()) or any(k is not None for k in self._kicks)

    def encoder_counts(self, i: int) -> tuple[int, int]:
        scale = self.robot.encoder_counts_per_rev / (2 * math.pi)
        left, right = self.wheel_angle[0, i], self.wheel_angle[1, i]
        return math.floor(left * scale), math.floor(right * scale)

    def contacts(self) -> list[tuple[str, str]]:
        """The pairs of geoms touching now (names), e.g. ``("blue_0_body", "wall_east")``."""
        m, d = self.model, self.data
        return [(m.geom(d.contact[k].geom1).name, m.geom(d.contact[k].geom2).name) for k in range(d.ncon)]

    # -- one step ------------------------------------------------------------------------

    def command(self, commands: Sequence[tuple[float, float] | None]) -> None:
        """Robot ``i``'s (left, right) torque command (N·m) from now on, or None: its driver holds the wheels."""
        n = len(self.keys)
        cmd, hold = np.zeros((2, n)), np.zeros(n)
        for i, command in enumerate(commands):
            if command is None:
                hold[i] = 1.0
            else:
                cmd[0, i], cmd[1, i] = command
        self._cmd = (cmd, hold if hold.any() else None)

    def step(self, commands: Sequence[tuple[float, float] | None] | None = None,
             effects: Sequence[Effects] | None = None) -> None:
        """One physics step; ``commands`` as for :meth:`command` (None: the last ones)."""
        if commands is not None:
            self.command(commands)
        robot, dt = self.robot, self.dt_s
        R, L, J, lim = robot.wheel_radius_m, robot.half_base_m, self.params.wheel_inertia_kgm2, robot.torque_max_nm
        m, inertia = robot.mass_kg, robot.inertia_kgm2
        qpos, qvel = self.data.qpos, self.data.qvel
        h = qpos[self._h]
        dx, dy, dw = self._dx, self._dy, self._dw
        vx, vy, w = qvel[dx], qvel[dy], qvel[dw]
        c, s = np.cos(h), np.sin(h)
        v = vx * c + vy * s
        u = vy * c - vx * s
        # Rows: left wheels, right wheels (as torque's); a column a robot.  Each line is one numpy
        # operation for both wheels of every robot: the step's cost is its count of operations.
        ground = v + self._side * w  # each wheel's contact point, forward speed
        torque, speed = self.torque, self.wheel_speed

        # Motors: the command (or the driver's hold on the wheel speed), lagged and saturated.
        cmd, hold = self._cmd
        if hold is not None:
            hold_gain = R * R * 0.5 * m / HOLD_TIME_S
            cmd = cmd + hold * (-hold_gain * speed - cmd)
        torque += (np.minimum(np.maximum(cmd, -lim), lim) - torque) * self._lag

        grip = self._grip
        blocked = None
        fx = fy = mz = 0.0
        if effects is not None:
            n = len(self.keys)
            blocked, slip = np.zeros((2, n), dtype=bool), np.zeros((2, n))
            fx, fy, mz = np.zeros(n), np.zeros(n), np.zeros(n)
            for i, e in enumerate(effects):
                if e is NO_EFFECTS:
                    continue
                blocked[0, i], blocked[1, i] = e.blocked_left, e.blocked_right
                slip[0, i], slip[1, i] = e.slip_left, e.slip_right
                fx[i] = e.force_world_n[0] + e.impulse_world_ns[0] / dt
                fy[i] = e.force_world_n[1] + e.impulse_world_ns[1] / dt
                mz[i] = e.angular_impulse_nms / dt
            grip = self._grip * (1.0 - slip)

        # Tyres: the forces that stop both wheels slipping this step, solved together,
        # then limited by friction.  A blocked wheel does not turn: its force is the
        # ground's drag on a locked wheel, which gives no way itself.
        rhs = (R * speed - ground) / dt + R * torque / J
        a = self._a
        if blocked is not None:
            rhs = np.where(blocked, -ground / dt, rhs)
            a = np.where(blocked, self._a - R * R / J, self._a)
        b = self._b
        other = a[::-1] if blocked is not None else a  # the other wheel's own coefficient
        det = a * other - b * b
        f = (rhs * other - b * rhs[::-1]) / det
        limited = np.minimum(np.maximum(f, -grip), grip)
        # One wheel at its limit: the other's no-slip force given that one (then its own limit).
        at = limited != f
        alone = at[::-1] & ~at  # the other wheel at its limit, this one not
        if alone.any():
            redo = np.minimum(np.maximum((rhs - b * limited[::-1]) / a, -grip), grip)
            limited = np.where(alone, redo, limited)
        f = limited

        # Wheels turn with what the motor gives and the ground takes.
        spin = speed + dt * (torque - f * R) / J
        if blocked is not None:
            spin = np.where(blocked, 0.0, spin)
        speed[...] = spin
        angle = self.wheel_angle
        angle += spin * dt
        if self._noise > 0.0:
            travel = self.wheel_speed * dt
            angle += (math.sqrt(self._noise) * np.sqrt(np.abs(travel * R))
                      * self._rng.standard_normal(travel.shape) / R)

        # Sideways: the grip that keeps the robot on its wheels' line (u' = F/m - v w), limited
        # by the friction the wheels have left after driving.
        need = m * (v * w - u / dt) - (fy * c - fx * s)
        spare = np.sqrt(np.maximum(grip * grip - f * f, 0.0))
        left_over = spare[0] + spare[1]
        lateral = np.minimum(np.maximum(need, -left_over), left_over)

        # Rolling and gear losses, as in the ideal model (Coulomb friction never reverses motion).
        f_l, f_r = f[0], f[1]
        longitudinal = (f_l + f_r - robot.viscous_linear_nspm * v
                        - np.sign(v) * np.minimum(robot.coulomb_force_n, np.abs(v) * (m / dt)))
        moment = (L * (f_r - f_l) - robot.viscous_angular_nmsprad * w
                  - np.sign(w) * np.minimum(robot.coulomb_moment_nm, np.abs(w) * (inertia / dt)))

        applied = self.data.qfrc_applied
        applied[dx] = longitudinal * c - lateral * s + fx
        applied[dy] = longitudinal * s + lateral * c + fy
        applied[dw] = moment + mz
        if self._ball_dof < 0:
            self._mj.mj_step(self.model, self.data)
            return
        ball, d = self.ball_params, self._ball_dof
        dribble = (0.0, 0.0)
        if self._kickers_on:
            dribble = self._kickers(qpos, qvel, c, s)
        # The ball: the carpet's two-phase deceleration, never reversing it.
        bvx, bvy = float(qvel[d]), float(qvel[d + 1])
        speed = math.hypot(bvx, bvy)
        if not self._ball_rolling and speed <= self._ball_switch:
            self._ball_rolling = True
        decel = -(ball.acc_roll_mps2 if self._ball_rolling else ball.acc_slide_mps2)
        slowed = max(0.0, speed - decel * dt)
        if speed > 0.0:
            push = ball.mass_kg * (slowed - speed) / dt / speed
            applied[d], applied[d + 1] = push * bvx + dribble[0], push * bvy + dribble[1]
        else:
            applied[d], applied[d + 1] = dribble
        self._mj.mj_step(self.model, self.data)
        after_x, after_y = float(self.data.qvel[d]), float(self.data.qvel[d + 1])
        expected = (bvx * slowed / speed, bvy * slowed / speed) if speed > 0.0 else (0.0, 0.0)
        if dribble != (0.0, 0.0):
            expected = (expected[0] + dribble[0] * dt / ball.mass_kg, expected[1] + dribble[1] * dt / ball.mass_kg)
        if math.hypot(after_x - expected[0], after_y - expected[1]) > BOUNCE_MPS:
            self._ball_leaves(math.hypot(after_x, after_y))  # hit (or was hit by) something

    def _kickers(self, qpos: np.ndarray, qvel: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[float, float]:
        """Fire the armed kicks that have the ball at their face; the dribblers' pull on the ball (N).

        Sets the ball's velocity if a kick fires, and the dribbling robots' reaction forces."""
        p, ball, d = self.params, self.ball_params, self._ball_dof
        bx, by = float(qpos[self._ball_qpos]), float(qpos[self._ball_qpos + 1])
        x, y = qpos[self._x], qpos[self._y]
        ahead = (bx - x) * c + (by - y) * s   # the ball in each robot's frame
        side = (by - y) * c - (bx - x) * s
        touch = self.robot.body_radius_m + ball.radius_m
        at_face = (ahead >= self.robot.body_radius_m) & (ahead <= touch + p.kicker_reach_m) \
            & (np.abs(side) <= p.kicker_width_m / 2)
        if not at_face.any():
            return 0.0, 0.0
        dx, dy, dw = self._dof, self._dof + 1, self._dof + 2  # (index arrays: a robot at a time below)
        for i in np.flatnonzero(at_face):
            kick = self._kicks[i]
            if kick is None:
                continue
            self._kicks[i] = None
            self._kickers_on = bool(self._dribbling.any()) or any(k is not None for k in self._kicks)
            self.kicked[i] = kick[0]
            self.kicks += 1
            vx = float(qvel[dx[i]]) + kick[1] * float(c[i])
            vy = float(qvel[dy[i]]) + kick[1] * float(s[i])
            qvel[d], qvel[d + 1] = vx, vy
            self._ball_leaves(math.hypot(vx, vy))
            return 0.0, 0.0  # the ball has left every face
        fx = fy = 0.0
        applied = self.data.qfrc_applied
        for i in np.flatnonzero(at_face & self._dribbling):
            # Where the face holds the ball, and how fast that point moves (v + w x r).
            ci, si, w = float(c[i]), float(s[i]), float(qvel[dw[i]])
            hx, hy = float(x[i]) + touch * ci, float(y[i]) + touch * si
            hvx, hvy = float(qvel[dx[i]]) - w * touch * si, float(qvel[dy[i]]) + w * touch * ci
            gx = p.dribbler_stiffness_npm * (hx - bx) + p.dribbler_damping_nspm * (hvx - float(qvel[d]))
            gy = p.dribbler_stiffness_npm * (hy - by) + p.dribbler_damping_nspm * (hvy - float(qvel[d + 1]))
            norm = math.hypot(gx, gy)
            if norm > p.dribbler_force_n:
                gx, gy = gx * p.dribbler_force_n / norm, gy * p.dribbler_force_n / norm
            applied[dx[i]] -= gx
            applied[dy[i]] -= gy
            fx, fy = fx + gx, fy + gy
        return fx, fy
