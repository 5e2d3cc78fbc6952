"""The MuJoCo contact physics against the ideal model: alike on free ground, different where contact acts.

The controller is the same and is not told which physics it drives.  Stated
tolerances: on free ground (no contact, grip to spare) the two plants' true
paths stay within 5 mm of each other and both arrive; where contact acts,
the ideal model (each robot alone on its ground, infinite sideways grip)
drives through walls and robots and never skids, the contact model does not.
"""

import math
import subprocess
import sys
import time

import mujoco
import pytest

from racbot.wire.commands import SetPosition
from racbot.server.config import default_config
from racbot.server.geometry import Pose, wrap_angle
from racbot.sim.contact import BallParams, ContactParams, field_mjcf, two_phase
from racbot.sim.disturbances import CableDrag, Push, Script
from racbot.sim.field import FieldSim
from racbot.sim.lockstep import Lockstep

CFG = default_config()
R_BODY = CFG.robot.body_radius_m
WALL_X = CFG.field.length_m / 2 + CFG.field.boundary_m
BLUE, YELLOW = ("blue", 0), ("yellow", 0)


def _run(sim: FieldSim, seconds: float, torques=None, each=None) -> None:
    """Advance ``sim`` in 10 ms steps (a field node's catch-up limit is 50 ms)."""
    start = sim.now_s
    for k in range(1, round(seconds / 0.01) + 1):
        if torques:
            for key, (left, right) in torques.items():
                sim.set_torque(key, left, right)
        sim.advance(start + k * 0.01)
        if each is not None:
            each(sim)


@pytest.mark.parametrize("start, target", [
    (Pose(0.0, 0.0, 0.0), (1.5, 0.5, 0.0)),            # a drive with a turn at each end
    (Pose(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)),    # turning in place
    (Pose(1.0, -1.0, 0.5), (-1.0, 1.0, math.pi)),      # a long diagonal
])
def test_the_controller_drives_both_physics_alike_on_free_ground(start, target):
    traces = {}
    for physics in ("ideal", "mujoco"):
        run = Lockstep(CFG, start, physics=physics, seed=3)
        run.schedule(0.5, SetPosition(*target, seq=1))
        traces[physics] = run.run(5.0)
    ideal, contact = traces["ideal"], traces["mujoco"]
    apart = max(math.hypot(a - b, c - d) for a, b, c, d in zip(ideal["x"], contact["x"], ideal["y"], contact["y"]))
    assert apart < 0.005
    for trace in traces.values():
        assert [e.seq for e in trace.events_of("arrived")] == [1]
        assert math.hypot(trace["x"][-1] - target[0], trace["y"][-1] - target[1]) < 0.005
        assert abs(wrap_angle(trace["h"][-1] - target[2])) < 0.02


@pytest.mark.parametrize("torques", [(0.1, 0.1), (-0.05, 0.05)], ids=["straight", "in place"])
def test_the_same_torques_give_the_same_motion_within_the_wheels_own_inertia(torques):
    # The contact model's wheels have inertia (ContactParams.wheel_inertia_kgm2) the ideal
    # model leaves out: 2 J / R^2 = 0.048 kg on 2.5 kg, so it is some 2-3 % slower to speed up.
    speeds = {}
    for physics in ("ideal", "mujoco"):
        sim = FieldSim([BLUE], {BLUE: Pose(-2.0, 0.0, 0.0)}, physics=physics)
        _run(sim, 0.5, {BLUE: torques})
        _, v, w = sim.truth(BLUE)
        speeds[physics] = (v, w)
    (v0, w0), (v1, w1) = speeds["ideal"], speeds["mujoco"]
    assert abs(v1 - v0) <= 0.04 * abs(v0) + 1e-3 and abs(w1 - w0) <= 0.04 * abs(w0) + 1e-3
    assert abs(v1) <= abs(v0) + 1e-3 and abs(w1) <= abs(w0) + 1e-3  # never faster: more inertia


def test_a_wall_stops_a_robot_the_ideal_model_drives_through():
    start = {BLUE: Pose(WALL_X - 1.0, 2.0, 0.0)}  # clear of the goal
    ends = {}
    for physics in ("ideal", "mujoco"):
        sim = FieldSim([BLUE], start, physics=physics)
        _run(sim, 2.0, {BLUE: (0.1, 0.1)})
        ends[physics] = sim.truth(BLUE)
    assert ends["ideal"][0].x > WALL_X + 0.5  # straight through
    pose, v, _ = ends["mujoco"]
    assert WALL_X - R_BODY - 0.01 < pose.x <= WALL_X - R_BODY + 0.002  # against the wall's face, not in it
    assert abs(v) < 0.05


def test_a_robot_driving_into_a_braked_robot_is_stopped_by_it():
    # Yellow's motor drivers hold its wheels (a hold on wheel speed: pushed, it creeps at a few
    # cm/s): blue's 8 N push stops at yellow and only shoves it slowly; it never drives through.
    sim = FieldSim([BLUE, YELLOW], {BLUE: Pose(-0.5, 0.0, 0.0), YELLOW: Pose(0.0, 0.0, math.pi)}, physics="mujoco")
    sim.brake(YELLOW)
    closest = []
    _run(sim, 2.0, {BLUE: (0.1, 0.1)},
         each=lambda s: closest.append(s.truth(YELLOW)[0].x - s.truth(BLUE)[0].x))
    assert min(closest) > 2 * R_BODY - 0.005
    assert 0.0 <= sim.truth(YELLOW)[0].x < 0.3
    assert sim.truth(BLUE)[0].x < 0.0 and abs(sim.truth(BLUE)[1]) < 0.15 and any(a[0] == "blue_0_body" or a[1] == "blue_0_body"
                                                   for a in sim.world.contacts())
    ideal = FieldSim([BLUE, YELLOW], {BLUE: Pose(-0.5, 0.0, 0.0), YELLOW: Pose(0.0, 0.0, math.pi)})
    _run(ideal, 2.0, {BLUE: (0.1, 0.1)})
    assert ideal.truth(BLUE)[0].x > 1.0  # the ideal model knows no other robot


def test_a_sideways_force_beyond_the_wheels_grip_skids_the_robot_and_below_it_does_not():
    grip = ContactParams().wheel_friction * CFG.robot.mass_kg * 9.81  # both wheels, N
    moved = {}
    for physics in ("ideal", "mujoco"):
        for force in (0.5 * grip, 1.5 * grip):
            # A cable pulling sideways (+y) from far away: a nearly constant sideways force.
            script = Script([CableDrag(force, 0.0, 1000.0, 0.0, 1.0)])
            sim = FieldSim([BLUE], {BLUE: Pose(0.0, 0.0, 0.0)}, scripts={BLUE: script}, physics=physics)
            sim.brake(BLUE)
            _run(sim, 1.0)
            moved[physics, force] = sim.truth(BLUE)[0].y
    assert abs(moved["mujoco", 0.5 * grip]) < 0.002  # the tyres hold
    # Beyond the grip the excess accelerates it: (1.5 - 1) grip / m over 1 s, about 0.5 * a * t^2.
    expected = 0.5 * (0.5 * grip / CFG.robot.mass_kg) * 1.0 ** 2
    assert 0.7 * expected < moved["mujoco", 1.5 * grip] < 1.2 * expected
    assert moved["ideal", 0.5 * grip] == moved["ideal", 1.5 * grip] == 0.0  # infinite sideways grip


def test_a_push_harder_than_the_grip_skids_the_robot_as_far_as_friction_allows():
    impulse = 2.0  # N·s sideways: 0.8 m/s on 2.5 kg
    sim = FieldSim([BLUE], {BLUE: Pose(0.0, 0.0, 0.0)}, scripts={BLUE: Script([Push(0.1, 0.0, impulse)])},
                   physics="mujoco")
    sim.brake(BLUE)
    _run(sim, 1.0)
    u0 = impulse / CFG.robot.mass_kg
    decel = ContactParams().wheel_friction * 9.81
    slide = u0 * u0 / (2 * decel)  # 4.1 cm
    assert 0.8 * slide < sim.truth(BLUE)[0].y < 1.3 * slide


def test_a_wheel_asked_for_more_than_friction_spins_and_the_encoder_shows_it():
    slippery = ContactParams(wheel_friction=0.2)
    sim = FieldSim([BLUE], {BLUE: Pose(-3.0, 0.0, 0.0)}, physics="mujoco", contact=slippery)
    _run(sim, 0.5, {BLUE: (CFG.robot.torque_max_nm, CFG.robot.torque_max_nm)})
    pose, v, _ = sim.truth(BLUE)
    rolled = (pose.x + 3.0)
    counted = sim.encoder(BLUE)[0] * CFG.robot.metres_per_count
    assert counted > 1.5 * rolled  # the wheels spun
    # The ground gives mu g at most (less the rolling losses, 0.6 v + 0.4 N: 0.13 m/s here).
    assert 0.8 * 0.2 * 9.81 * 0.5 < v < 0.2 * 9.81 * 0.5


def test_the_written_model_loads_and_an_edited_one_is_simulated(tmp_path):
    path = tmp_path / "field.xml"
    done = subprocess.run([sys.executable, "-m", "racbot.client.cli", "field", "--robots", "blue:0-1,yellow:0",
                           "--physics", "mujoco", "--write-model", str(path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    text = path.read_text()
    model = mujoco.MjModel.from_xml_path(str(path))
    assert {model.body(i).name for i in range(model.nbody)} >= {"blue_0", "blue_1", "yellow_0"}
    # A user moves the east wall 1 m in: the robot stops there.
    edited = text.replace(f'pos="{WALL_X + 0.025:g} 0 0.05"', f'pos="{WALL_X - 1 + 0.025:g} 0 0.05"')
    assert edited != text
    keys = [("blue", 0), ("blue", 1), ("yellow", 0)]
    poses = {("blue", 0): Pose(WALL_X - 2.0, 0.0, 0.0), ("blue", 1): Pose(0.0, 2.0, 0.0),
             ("yellow", 0): Pose(0.0, -2.0, 0.0)}
    sim = FieldSim(keys, poses, physics="mujoco", mjcf=edited)
    _run(sim, 2.0, {("blue", 0): (0.1, 0.1)})
    assert sim.truth(("blue", 0))[0].x == pytest.approx(WALL_X - 1 - R_BODY, abs=0.01)
    with pytest.raises(ValueError, match="no joints yellow_1_x"):
        FieldSim(keys + [("yellow", 1)], {**poses, ("yellow", 1): Pose(1, 1, 0)}, physics="mujoco", mjcf=edited)


def test_the_field_refuses_a_model_without_mujoco_physics(tmp_path):
    path = tmp_path / "m.xml"
    path.write_text(field_mjcf([BLUE], CFG.robot, CFG.field))
    done = subprocess.run([sys.executable, "-m", "racbot.client.cli", "field", "--robots", "blue:0",
                           "--model", str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "add --physics mujoco" in done.stderr
    done = subprocess.run([sys.executable, "-m", "racbot.client.cli", "field", "--robots", "blue:0", "--ball"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "--ball needs contact physics" in done.stderr
    with pytest.raises(ValueError, match="physics must be one of ideal, mujoco"):
        FieldSim([BLUE], physics="bullet")


def test_racbot_field_on_mujoco_serves_robots_that_arrive_and_cannot_pass_each_other():
    # The robot process is the same as on the ideal field: it is not told which physics it drives.
    from harness import Network, Watch
    from racbot.client import Field

    net = Network([("blue", 0), ("yellow", 0)], extra_field_args=["--physics", "mujoco"])
    try:
        watch = Watch(net.endpoint)
        try:
            watch.wait(lambda: all(watch.states.get(n, {}).get("localized") for n in ("blue/0", "yellow/0")),
                       what="both robots localized")
            with Field(connect=net.endpoint) as field:
                outcome = field.robot("blue", 0).set_position(-0.5, 0.0, h=0.0, wait=True, timeout=30.0)
                assert outcome.accepted and outcome.arrived, outcome
                x, y, _ = watch.truth["blue/0"]["pose"]
                assert math.hypot(x + 0.5, y) < 0.01
                # Yellow holds at (1.5, 0) (the formation); blue is sent through it to (2.5, 0).
                field.robot("yellow", 0).halt()
                blue = field.robot("blue", 0)
                blue.set_position(2.5, 0.0, v_max=0.5)
                watch.wait(lambda: watch.truth["blue/0"]["pose"][0] > 1.0, what="blue/0 at yellow/0")
                closest = []
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline:  # watch the contact for 3 s
                    blue_t, yellow_t = watch.truth["blue/0"], watch.truth["yellow/0"]
                    if blue_t["t"] == yellow_t["t"]:  # the same field tick: a loaded machine delivers them apart
                        # Centre to centre (a push can slide blue off the line: the x gap alone then shrinks
                        # below two radii while the bodies still only touch), and on which side blue is.
                        closest.append((math.dist(yellow_t["pose"][:2], blue_t["pose"][:2]),
                                        yellow_t["pose"][0] - blue_t["pose"][0]))
                    watch.wait(lambda n=len(watch.state_log): len(watch.state_log) > n, what="a new state")
                assert closest, "no field tick seen with both robots' truth"
                blue.halt()
            gap, ahead = min(closest)
            assert gap > 2 * R_BODY - 0.01, closest  # never into it
            assert min(dx for _, dx in closest) > 0, closest  # nor past it
        finally:
            watch.close()
    finally:
        net.close()


# --- the ball ------------------------------------------------------------------------------------

def _ball_field(**kwargs) -> FieldSim:
    return FieldSim([BLUE], {BLUE: Pose(-4.0, -2.5, 0.0)}, physics="mujoco", ball=BallParams(), **kwargs)


@pytest.mark.parametrize("v0, seconds", [(1.0, 2.8), (4.0, 2.0), (6.5, 1.0)])
def test_a_rolled_ball_follows_the_two_phase_curve(v0, seconds):
    # From the west wall along the field (the faster balls are watched until they near the east one).
    sim = _ball_field()
    sim.place_ball(-4.0, 1.0, v0, 0.0)
    worst, stopped_at = 0.0, None
    for k in range(1, round(seconds / 0.01) + 1):
        sim.advance(k * 0.01)
        x, y, vx, vy = sim.ball()
        distance, speed = two_phase(v0, k * 0.01)
        worst = max(worst, abs(x + 4.0 - distance), abs(vx - speed))
        if stopped_at is None and vx == 0.0:
            stopped_at = k * 0.01
        assert y == pytest.approx(1.0, abs=1e-9) and vy == pytest.approx(0.0, abs=1e-9)
    assert worst < 0.005  # m and m/s
    ball = BallParams()
    assert two_phase(v0, seconds)[1] < ball.k_switch * v0  # the watch saw both phases
    if v0 == 1.0:  # slides to 0.64 m/s at 3 m/s², then rolls out at 0.26 m/s²
        assert stopped_at == pytest.approx((1 - ball.k_switch) / 3.0 + ball.k_switch / 0.26, abs=0.02)


def test_a_ball_bounces_off_a_wall_keeping_about_half_its_speed():
    sim = _ball_field()
    sim.place_ball(WALL_X - 0.5, 2.0, 3.0, 0.0)
    speeds = []
    for k in range(1, 61):
        sim.advance(k * 0.01)
        speeds.append(sim.ball()[2])
    before = max(speeds)
    after = -min(speeds)
    assert sim.ball()[0] < WALL_X - BallParams().radius_m  # it came back
    assert 0.35 * before < after < 0.65 * before


def test_a_robot_drives_the_ball_ahead_of_it_and_a_goal_keeps_it():
    sim = FieldSim([BLUE], {BLUE: Pose(3.5, 0.0, 0.0)}, physics="mujoco", ball=BallParams())
    sim.place_ball(3.7, 0.0)
    _run(sim, 1.5, {BLUE: (0.1, 0.1)})
    x, y, _, _ = sim.ball()
    goal_line = CFG.field.length_m / 2
    assert goal_line < x < goal_line + CFG.field.goal_depth_m  # pushed into the goal, stopped by its back wall
    assert abs(y) < CFG.field.goal_width_m / 2
    with pytest.raises(ValueError, match="off the field"):
        sim.place_ball(9.0, 0.0)
    with pytest.raises(ValueError, match="needs physics='mujoco'"):
        FieldSim([BLUE], ball=BallParams())


def test_racbot_field_with_a_ball_publishes_it_sees_it_and_places_it_on_request():
    import msgpack

    from harness import Network, Watch
    from racbot.wire import codec as wire

    net = Network([("blue", 0)], extra_field_args=["--physics", "mujoco", "--ball"])
    try:
        watch = Watch(net.endpoint)
        balls, seen = [], []
        subs = [watch.session.declare_subscriber("racbot/sim/ball/truth",
                                                 lambda s: balls.append(wire.BallTruth.decode(s.payload.to_bytes()))),
                watch.session.declare_subscriber("racbot/vision/*",
                                                 lambda s: seen.append(wire.VisionFrame.decode(s.payload.to_bytes())))]
        try:
            watch.wait(lambda: balls and any(f.balls for f in seen), what="ball truth and a frame with the ball")
            assert balls[-1].pos == pytest.approx((0.0, 0.0), abs=1e-6)  # the centre spot
            # Off the field: dropped (and counted), the ball stays put.
            watch.put("racbot/sim/ball/place", wire.PlaceBall((7.0, 0.0)).encode())
            watch.put("racbot/sim/ball/place", msgpack.packb({"pos": [1.0, 1.0], "vel": [2.0, 0.0]}))
            watch.wait(lambda: balls[-1].pos[0] > 1.2, what="the placed ball rolling")
            speeds = []
            watch.wait(lambda: (speeds.append(balls[-1].vel[0]) or True) and balls[-1].vel[0] < 1.0,
                       what="the ball slowing on the carpet")
            assert all(abs(b.pos[0]) < 5.0 for b in balls)
            frame = seen[-1]
            truth = balls[-1]
            assert frame.balls and math.hypot(frame.balls[0].x - truth.pos[0], frame.balls[0].y - truth.pos[1]) < 0.2
            assert max(speeds) <= 2.0 + 1e-6
        finally:
            for sub in subs:
                sub.undeclare()
            watch.close()
    finally:
        net.close()
