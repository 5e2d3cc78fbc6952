"""The simulated field: robot lists, formation, physics, disturbances, vision, and one real-Zenoh run."""

from __future__ import annotations

import argparse
import math
import threading
import time

import pytest

from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, command_publisher, free_port, open_session
from racbot.server.config import default_config
from racbot.sim.camera import CameraParams
from racbot.sim.field import FieldSim, formation
from racbot.wire.keys import parse_robots
from racbot.sim.field_node import FieldNode, add_field_args

# A camera that sees exactly: no noise, drops, outliers or jitter.
EXACT = CameraParams(sigma_m=0.0, sigma_rad=0.0, jitter_s=0.0, drop_probability=0.0, outlier_probability=0.0)
B0, B1, Y0 = ("blue", 0), ("blue", 1), ("yellow", 0)
TORQUE_NM = 0.05
WAIT_S = 10.0


def field(robots=(B0, B1, ("blue", 2), Y0), **kwargs) -> FieldSim:
    return FieldSim(robots, camera_params=EXACT, **kwargs)


def run(sim: FieldSim, until_s: float) -> list:
    """Advance in 2 ms wakes like the node does, collecting the frames that arrive."""
    frames = []
    now = sim.now_s
    while now < until_s - 1e-9:
        now = min(until_s, now + 0.002)
        sim.advance(now)
        frames.extend(sim.arrived_frames(now))
    return frames


# --- robot lists and formation ----------------------------------------------------

def test_parse_robots_expands_ranges_in_order():
    assert parse_robots("blue:0-2,yellow:0") == [B0, B1, ("blue", 2), Y0]
    assert parse_robots(" yellow:15 , blue:3-3 ") == [("yellow", 15), ("blue", 3)]


@pytest.mark.parametrize("spec, words", [
    ("", "empty"),
    ("red:0", "unknown team"),
    ("blue:16", "outside 0-15"),
    ("blue:0-16", "outside 0-15"),
    ("blue:3-1", "backwards"),
    ("blue:a", "bad id"),
    ("blue:-1", "bad id"),
    ("blue:1-", "bad id"),
    ("blue", "TEAM:ID"),
    ("blue:0,blue:0", "twice"),
])
def test_parse_robots_rejects_bad_specs_with_a_reason(spec, words):
    with pytest.raises(ValueError, match=words):
        parse_robots(spec)


def test_formation_is_inside_the_field_distinct_and_faces_the_other_team():
    robots = [(team, i) for team in ("blue", "yellow") for i in range(16)]
    poses = formation(robots)
    field_params = default_config().field
    assert set(poses) == set(robots)
    for (team, _), pose in poses.items():
        assert abs(pose.x) <= field_params.length_m / 2 and abs(pose.y) <= field_params.width_m / 2
        assert (pose.x < 0 and pose.h == 0.0) if team == "blue" else (pose.x > 0 and pose.h == math.pi)
    spots = list(poses.values())
    gaps = [a.distance_to(b) for i, a in enumerate(spots) for b in spots[i + 1:]]
    assert min(gaps) >= 0.5 - 1e-9  # neighbours 0.5 m apart, never on top of each other


# --- physics --------------------------------------------------------------------------

@pytest.mark.parametrize("key", [B0, Y0])
def test_equal_torques_drive_straight_along_the_heading(key):
    # Equal wheel forces: no moment, so w stays 0 and both wheels roll the same distance.
    sim = field()
    start, _, _ = sim.truth(key)
    sim.set_torque(key, TORQUE_NM, TORQUE_NM)
    run(sim, 1.0)
    left, right = sim.encoder(key)
    pose, v, w = sim.truth(key)
    assert left == right > 0
    dx, dy = pose.x - start.x, pose.y - start.y
    along = dx * math.cos(start.h) + dy * math.sin(start.h)
    across = -dx * math.sin(start.h) + dy * math.cos(start.h)
    assert along > 0.05 and abs(across) < 1e-9 and pose.h == start.h
    assert v > 0 and w == 0.0
    # Rolled distance and counts agree: counts = distance / metres_per_count (floored).
    assert abs(left * default_config().robot.metres_per_count - along) < 1e-4
    # The others got no torque and did not move.
    assert sim.encoder(B1) == (0, 0)


def test_brake_stops_a_driven_robot_fast_holds_it_and_releases_on_the_next_torque():
    # What the node does when a robot's torques stop (its process died): the
    # motor drivers brake.  Without it the last torque would drive on forever.
    sim = field()
    sim.set_torque(B0, TORQUE_NM, 0.8 * TORQUE_NM)  # a curve, so both v and w must be stopped
    run(sim, 1.0)
    start, v0, w0 = sim.truth(B0)
    assert v0 > 1.0 and abs(w0) > 1.0
    sim.brake(B0)
    run(sim, 1.5)
    pose, v, w = sim.truth(B0)
    assert abs(v) < 1e-3 and abs(w) < 1e-3
    r = default_config().robot
    decel = 2 * r.torque_max_nm / r.wheel_radius_m / r.mass_kg  # both wheels at the limit
    assert pose.distance_to(start) <= v0 ** 2 / (2 * 0.75 * decel) + 0.01
    # Braked, it resists a push instead of coasting away.
    sim.disturb(wire.Disturb("push", "blue", 0, ix=1.0, iy=0.0), sim.now_s)
    run(sim, 2.0)
    pushed, v, _ = sim.truth(B0)
    assert abs(v) < 1e-3 and pushed.distance_to(pose) < 0.05
    # A torque releases the brake.
    sim.set_torque(B0, TORQUE_NM, TORQUE_NM)
    run(sim, 2.5)
    assert sim.truth(B0)[1] > 0.1


def test_advance_catches_up_at_most_the_cap_and_counts_the_rest():
    sim = field(max_catch_up_s=0.05)
    sim.set_torque(B0, TORQUE_NM, TORQUE_NM)
    sim.advance(1.0)
    assert sim.now_s == pytest.approx(1.0)
    assert sim.skipped_s == pytest.approx(0.95)
    sim.advance(0.5)  # time going backwards changes nothing
    assert sim.now_s == pytest.approx(1.0)
    # Frames 0-2 (t < 0.05 s) were in flight when the skip came; nothing of the
    # skipped time is sent, and the restarted camera goes on from t = 1 s (frame 60).
    assert sim.frames_lost == 3
    assert [f.frame for f in sim.arrived_frames(1.0)] == []
    frames = run(sim, 1.5)
    assert [f.frame for f in frames] == list(range(60, 88))  # arrived by 1.5 s: captured by 1.46 s
    assert [d.key for d in frames[0].detections] == list(sim.keys)


# --- disturbances ---------------------------------------------------------------------

def test_block_wheel_stops_that_wheel_for_the_duration_only():
    sim = field()
    sim.set_torque(B0, TORQUE_NM, TORQUE_NM)
    run(sim, 0.5)
    sim.disturb(wire.Disturb("block_wheel", "blue", 0, side="left", duration=0.3), sim.now_s)
    left_at_block, right_at_block = sim.encoder(B0)
    run(sim, 0.79)
    assert sim.encoder(B0)[0] == left_at_block  # held: not a single count
    assert sim.encoder(B0)[1] > right_at_block  # the free wheel keeps turning: the robot pivots
    run(sim, 1.0)
    assert sim.encoder(B0)[0] > left_at_block


def test_hide_removes_the_robot_from_frames_captured_for_the_duration():
    sim = field()
    frames = run(sim, 0.5)
    sim.disturb(wire.Disturb("hide", "blue", 0, duration=0.3), 0.5)
    frames += run(sim, 1.2)
    assert frames
    for f in frames:
        seen = {d.key for d in f.detections}
        hidden = 0.5 < f.t_capture_s < 0.8  # the frame of t = 0.5 was taken before the hide came
        assert (B0 not in seen) == hidden, f.t_capture_s
        assert {B1, ("blue", 2), Y0} <= seen


def test_push_changes_the_velocity_at_once():
    # Impulse 1 N·s along the heading of a 2.5 kg robot at rest: Δv = 1 / 2.5 = 0.4 m/s.
    sim = field()
    sim.disturb(wire.Disturb("push", "blue", 0, ix=1.0, iy=0.0), sim.now_s)
    sim.advance(0.001)
    _, v, _ = sim.truth(B0)
    assert v == pytest.approx(1.0 / default_config().robot.mass_kg, abs=0.01)
    assert sim.truth(B1)[1] == 0.0


def test_drag_pulls_towards_the_anchor_and_slip_turns_the_robot():
    sim = field()
    # B0 faces +x; an anchor straight ahead, 5 N (well over the 0.4 N Coulomb friction).
    start = sim.truth(B0)[0]
    sim.disturb(wire.Disturb("drag", "blue", 0, force=5.0, anchor=(start.x + 1.0, start.y), duration=1.0), 0.0)
    sim.disturb(wire.Disturb("slip", "blue", 1, side="left", ratio=0.5, duration=1.0), 0.0)
    sim.set_torque(B1, TORQUE_NM, TORQUE_NM)
    run(sim, 0.5)
    assert sim.truth(B0)[0].x > start.x + 0.01
    # The slipping left wheel pushes half as hard: the right one wins, the robot turns left.
    pose, _, w = sim.truth(B1)
    assert pose.h > 0.01 and w > 0
    with pytest.raises(ValueError, match="force"):
        sim.disturb(wire.Disturb("drag", "blue", 0, force=-1.0), sim.now_s)
    with pytest.raises(ValueError, match="no robot"):
        sim.disturb(wire.Disturb("push", "yellow", 9, ix=1.0), sim.now_s)


def test_a_hide_survives_a_skip_and_clear_still_ends_it():
    sim = field()
    sim.disturb(wire.Disturb("hide", "blue", 0, duration=5.0), 0.0)
    sim.advance(1.0)  # a 0.95 s skip restarts the camera
    frames = run(sim, 1.5)
    assert frames and all(B0 not in {d.key for d in f.detections} for f in frames)
    sim.disturb(wire.Disturb("clear", "blue", 0), sim.now_s)
    frames = [f for f in run(sim, 2.0) if f.t_capture_s > 1.5]
    assert frames and all(B0 in {d.key for d in f.detections} for f in frames)


def test_clear_ends_a_block_and_a_hide():
    sim = field()
    sim.set_torque(B0, TORQUE_NM, TORQUE_NM)
    sim.disturb(wire.Disturb("block_wheel", "blue", 0, side="left", duration=100.0), 0.0)
    sim.disturb(wire.Disturb("hide", "blue", 0, duration=100.0), 0.0)
    frames = run(sim, 0.3)
    assert sim.encoder(B0)[0] == 0 and all(B0 not in {d.key for d in f.detections} for f in frames)
    sim.disturb(wire.Disturb("clear", "blue", 0), sim.now_s)
    frames = run(sim, 0.6)
    assert sim.encoder(B0)[0] > 0
    late = [f for f in frames if f.t_capture_s > 0.3]  # the frame of t = 0.3 was taken before the clear
    assert late and all(B0 in {d.key for d in f.detections} for f in late)


def test_frames_carry_every_visible_robot_where_it_is():
    sim = field()
    frames = run(sim, 1.0)
    assert len(frames) >= 55  # 60 Hz, 40 ms latency
    for f in frames:
        assert [d.key for d in f.detections] == list(sim.keys)
        for d in f.detections:  # nobody moves: exact camera, exact poses
            pose = sim.truth(d.key)[0]
            assert (d.x, d.y, d.h) == (pose.x, pose.y, pose.h)


# --- the CLI arguments ------------------------------------------------------------------

def test_field_args_parse():
    p = argparse.ArgumentParser()
    add_field_args(p)
    args = p.parse_args(["--robots", "blue:0-2,yellow:0", "--seed", "3", "--vision-rate", "30",
                         "--vision-latency", "0.02", "--vision-noise", "0.001", "--prefix", "lab"])
    assert (args.robots, args.seed, args.vision_rate, args.vision_latency, args.vision_noise, args.prefix) == \
        ("blue:0-2,yellow:0", 3, 30.0, 0.02, 0.001, "lab")


# --- one real Zenoh run on 127.0.0.1 ---------------------------------------------------------

def test_field_node_over_zenoh():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = wire.Keys("fieldtest")
    node = FieldNode(NetConfig(listen=(endpoint,), connect=(), mode="router", prefix=keys.prefix), [B0, Y0],
                     camera_params=EXACT, seed=1)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    client = open_session(NetConfig(connect=(endpoint,), prefix=keys.prefix))
    entities = []
    try:
        got_encoder, got_frame, got_truth, moved, still = (threading.Event() for _ in range(5))
        seen: dict[str, object] = {}
        start: list[float] = []

        echoes: set[float | None] = set()

        def on_encoder(sample) -> None:
            seen["encoder"] = enc = wire.Encoder.decode(sample.payload.to_bytes())
            echoes.add(enc.torque_t)
            got_encoder.set()

        def on_frame(sample) -> None:
            seen["frame"] = wire.VisionFrame.decode(sample.payload.to_bytes())
            got_frame.set()

        def on_truth(sample) -> None:
            truth = wire.Truth.decode(sample.payload.to_bytes())
            seen["truth"] = truth
            got_truth.set()
            if not start:
                start.append(truth.pose[0])
            elif truth.pose[0] > start[0] + 0.001:  # B0 faces +x
                if moved.is_set() and abs(truth.vel[0]) < 1e-3:
                    still.set()
                moved.set()

        entities += [client.declare_subscriber(keys.sim_encoder(*B0), on_encoder),
                     client.declare_subscriber(keys.vision(0), on_frame),
                     client.declare_subscriber(keys.sim_truth(*B0), on_truth)]
        for event in (got_encoder, got_frame, got_truth):
            assert event.wait(WAIT_S)
        t0 = node.t0_unix
        enc, frame, truth = seen["encoder"], seen["frame"], seen["truth"]
        assert abs(enc.t - t0) < 1e9 and enc.t > 1e9  # UNIX seconds
        assert {(d.team, d.id) for d in frame.robots} == {B0, Y0}
        assert frame.t_capture < frame.t_sent and frame.t_capture > t0 - 1e-6
        assert all(d.conf == 1.0 for d in frame.robots)
        assert (truth.team, truth.id) == B0 and truth.pose[0] < 0

        # Drive B0 forwards; a garbage payload on the same key is counted and ignored.
        torque = command_publisher(client, keys.sim_torque(*B0))
        entities.append(torque)
        deadline = time.monotonic() + WAIT_S
        while True:  # re-sent until seen: a put racing the route set-up may be lost
            torque.put(b"\xc1 not msgpack")
            torque.put(wire.Torque(4321.0, TORQUE_NM, TORQUE_NM).encode())
            if moved.wait(0.05):
                break
            assert time.monotonic() < deadline, "truth never moved"
        assert node.stats().bad_payloads >= 1
        # The encoders echo the stamp of the torque driving the wheels (none before it came).
        assert None in echoes
        deadline = time.monotonic() + WAIT_S
        while 4321.0 not in echoes:
            assert time.monotonic() < deadline, f"no encoder echoed the torque's stamp: {echoes}"
            moved.wait(0.01)
        # The torques stop, as when the robot's process dies: the field's motor
        # drivers brake B0 to a stop instead of applying the last torque forever.
        assert still.wait(WAIT_S), "B0 kept moving after its torques stopped"
        assert node.stats().watchdog_trips >= 1
        alive = [r.ok.key_expr for r in client.liveliness().get(keys.sim_alive(), timeout=WAIT_S) if r.ok]
        assert [str(k) for k in alive] == [keys.sim_alive()]
    finally:
        for entity in entities:
            entity.undeclare()
        client.close()
        stop.set()
        thread.join(timeout=WAIT_S)
        node.close()
    assert not thread.is_alive()


# --- a torque's hold: a starved robot cannot keep accelerating on its last torque ------------------

def test_a_sim_drives_torque_drives_for_its_hold_then_the_wheels_coast():
    from racbot.server.geometry import Pose
    from racbot.sim.field import SimDrive

    robot = default_config().robot
    speeds = {}
    for hold in (None, 0.02):
        drive = SimDrive(robot, Pose(-2.0, 0.0, 0.0), 100.0, hold_s=hold, max_catch_up_s=1.0)
        drive.read(100.0)
        drive.write(100.0, robot.torque_max_nm, robot.torque_max_nm)  # full torque, then the loop stalls
        drive.read(100.5)
        speeds[hold] = drive.body.state.v
    # Without a hold the last torque accelerates the robot for the whole stall; with one, only for 20 ms.
    assert speeds[None] > 1.0
    assert 0.0 <= speeds[0.02] < 0.25


def test_the_field_applies_a_torque_for_its_hold_then_coasts_then_brakes():
    node = FieldNode(NetConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=(), mode="router",
                               prefix="holdtest"), [B0], camera_params=EXACT, seed=1)
    try:
        node._apply_torques(10.0)  # no torque has ever come: held still, and that is no watchdog trip
        assert B0 in node.sim.braking and node.stats().watchdog_trips == 0
        # Arrived at t = 50 s, to hold 20 ms, stamped 1234.5 by the robot.
        node._torques[B0] = (0.1, 0.1, 50.0, False, 0.02, None, False, 1234.5)
        node._apply_torques(50.01)
        assert node.sim.torques[B0] == (0.1, 0.1) and B0 not in node.sim.braking  # driving
        assert node._driving[B0] == 1234.5  # the encoders echo the torque driving the wheels
        node._apply_torques(50.03)
        assert node.sim.torques[B0] == (0.0, 0.0) and B0 not in node.sim.braking  # past its hold: coasting
        assert node._driving[B0] is None
        node._apply_torques(50.0 + node._torque_timeout_s + 0.01)
        assert B0 in node.sim.braking  # no torque for the watchdog's timeout: braked
        assert node.stats().watchdog_trips == 1
        node._torques[B0] = (0.1, 0.1, 60.0, False, math.inf, None, False, 1240.0)  # no hold: until replaced
        node._apply_torques(60.2)
        assert node.sim.torques[B0] == (0.1, 0.1) and B0 not in node.sim.braking
        assert node._driving[B0] == 1240.0
    finally:
        node.close()


def test_a_field_with_four_cameras_publishes_each_on_its_key_and_its_robots_drive_on_them():
    import msgpack

    from harness import Network, Watch

    net = Network([("blue", 0)], extra_field_args=["--cameras", "4"])
    watch = Watch(net.endpoint)
    seen: dict[int, set[str]] = {}
    mislabelled: list[tuple[str, int]] = []  # a frame whose camera field is not its key's
    cond = threading.Condition()

    def on_frame(sample) -> None:
        frame = msgpack.unpackb(sample.payload.to_bytes())
        camera = int(str(sample.key_expr).rsplit("/", 1)[1])
        with cond:
            seen.setdefault(camera, set()).update(f"{d['team']}/{d['id']}" for d in frame["robots"])
            if frame["camera"] != camera:
                mislabelled.append((str(sample.key_expr), frame["camera"]))
            cond.notify_all()
    sub = watch.session.declare_subscriber("racbot/vision/*", on_frame)
    try:
        watch.wait(lambda: watch.states.get("blue/0", {}).get("localized"), what="blue/0 localized")
        # blue/0 starts at (-1.5, 0): on the y = 0 line, in the -x cameras' overlap (ids 1 and 2).
        with cond:
            assert cond.wait_for(lambda: {1, 2} <= {c for c, robots in seen.items() if "blue/0" in robots}, 30.0), seen
        watch.put("racbot/robot/blue/0/cmd/setPosition", msgpack.packb({"x": 1.5, "y": 1.0, "seq": 5}))
        watch.event("blue/0", "arrived", seq=5, timeout=60.0)  # across the centre, seen by all four on the way
        with cond:
            assert cond.wait_for(lambda: 0 in seen and "blue/0" in seen[0], 30.0), seen
            assert set(seen) == {0, 1, 2, 3}
        watch.wait(lambda: watch.at_rest_at("blue/0", 1.5, 1.0), what="blue/0 at rest at its goal")
        assert not mislabelled, mislabelled[:3]
    finally:
        sub.undeclare()
        watch.close()
        net.close()


def test_a_teams_torques_bundle_drives_each_robot_in_it_and_the_field_brakes_one_left_out():
    """One Torques drives every robot it names; a robot no longer in the bundles is braked after the
    timeout like a silent one, while the others drive on; a bundle naming a robot not on the field is
    dropped whole and counted.  The team's Encoders carry each of its robots, not the other team's."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = wire.Keys("bundletest")
    node = FieldNode(NetConfig(listen=(endpoint,), connect=(), mode="router", prefix=keys.prefix), [B0, B1, Y0],
                     camera_params=EXACT, seed=1, torque_timeout_s=0.1)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    client = open_session(NetConfig(connect=(endpoint,), prefix=keys.prefix))
    cond = threading.Condition()
    bundles: list[wire.Encoders] = []
    speeds: dict[tuple[str, int], float] = {}

    def on_encoders(sample) -> None:
        with cond:
            bundles.append(wire.Encoders.decode(sample.payload.to_bytes()))
            cond.notify_all()

    def on_truth(sample) -> None:
        truth = wire.Truth.decode(sample.payload.to_bytes())
        with cond:
            speeds[(truth.team, truth.id)] = truth.vel[0]
            cond.notify_all()
    entities = [client.declare_subscriber(keys.sim_encoders("blue"), on_encoders),
                client.declare_subscriber(keys.all_truth(), on_truth)]
    torques = command_publisher(client, keys.sim_torques("blue"))
    entities.append(torques)

    def send(*ids: int) -> None:
        torques.put(wire.Torques(tuple((i, wire.Torque(time.time(), TORQUE_NM, TORQUE_NM)) for i in ids)).encode())

    def drive_until(ids: tuple[int, ...], done, what: str) -> None:
        deadline = time.monotonic() + WAIT_S
        while True:  # sent every 20 ms, as a robot process would (well inside the 0.1 s timeout)
            send(*ids)
            with cond:
                if cond.wait_for(done, 0.02):
                    return
            assert time.monotonic() < deadline, f"{what}: {speeds}"
    try:
        with cond:
            assert cond.wait_for(lambda: bundles, WAIT_S), "no Encoders bundle for blue"
            assert [rid for rid, _ in bundles[-1].robots] == [0, 1]
            assert all(enc.t == bundles[-1].t for _, enc in bundles[-1].robots)
        drive_until((0, 1), lambda: speeds.get(B0, 0.0) > 0.05 and speeds.get(B1, 0.0) > 0.05, "both driven")
        assert abs(speeds.get(Y0, 0.0)) < 1e-6  # the other team's robot: not in blue's bundle
        bad = node.stats().bad_payloads
        torques.put(wire.pack({"robots": [{"id": 1, "t": 1.0, "tau": [1.0, 1.0]}, {"id": 5, "t": 1.0, "tau": [1.0, 1.0]}]}))
        # Only blue/1 from now on: blue/0 is braked to a stop by the watchdog, blue/1 keeps driving.
        drive_until((1,), lambda: abs(speeds.get(B0, 1.0)) < 1e-3 and speeds.get(B1, 0.0) > 0.05, "blue/0 braked")
        assert node.stats().watchdog_trips >= 1 and B0 in node.sim.braking and B1 not in node.sim.braking
        assert node.stats().bad_payloads == bad + 1  # the bundle naming blue/5, dropped whole
        with cond:
            driving = {rid: enc.torque_t for rid, enc in bundles[-1].robots}
        assert driving[0] is None and driving[1] is not None  # blue/1's echo: the torque driving it
    finally:
        for entity in entities:
            entity.undeclare()
        client.close()
        stop.set()
        thread.join(timeout=WAIT_S)
        node.close()
    assert not thread.is_alive()
