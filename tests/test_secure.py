"""A secured field (``racbot secure init``): teams cannot touch each other's robots.

``racbot field`` runs as the router with the written ``router.json5``
(usrpwd dictionary, access_control); each robot joins with its own
credentials.  Blue's strategy, yellow's and a viewer join with theirs
through the client library and raw Zenoh sessions; what yellow tries on
blue/0 is what an unsecured field obeyed (issue 13's table).  Each check is
in blue/0's ground truth, its state, or what the viewer's session receives.
"""

from __future__ import annotations

import math
import os
import stat
import time

import pytest
import zenoh

from harness import TIMEOUT_S, Network, Watch
from racbot.client.api import Field
from racbot.client.secure import init, roles
from racbot.wire import codec as wire
from racbot.wire.net import NetConfig

ROBOTS = [("blue", 0), ("yellow", 0)]


def test_init_writes_one_private_config_a_role_and_never_overwrites_credentials(tmp_path):
    files = init(tmp_path / "secrets", ROBOTS)
    assert set(files) == set(roles(ROBOTS)) and {"blue", "yellow", "referee", "viewer", "robot-blue-0"} <= set(files)
    for path in [*files.values(), tmp_path / "secrets" / "passwords.txt"]:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600, path
    assert stat.S_IMODE(os.stat(tmp_path / "secrets").st_mode) == 0o700
    before = (tmp_path / "secrets" / "passwords.txt").read_text()
    with pytest.raises(FileExistsError, match="--force"):
        init(tmp_path / "secrets", ROBOTS)
    assert (tmp_path / "secrets" / "passwords.txt").read_text() == before
    assert len(set(line.split(":")[1] for line in before.split())) == len(files)  # a password each


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    files = init(tmp_path_factory.mktemp("secrets"), ROBOTS)
    network = Network(ROBOTS, extra_field_args=["--zenoh-config", str(files["router"])],
                      extra_robot_args={(team, rid): ["--zenoh-config", str(files[f"robot-{team}-{rid}"])]
                                        for team, rid in ROBOTS})
    try:
        yield network, files
    finally:
        network.close()


@pytest.fixture(scope="module")
def viewer(secured):
    net, files = secured
    w = Watch(net.endpoint, zenoh_config=str(files["viewer"]))
    try:
        w.wait(lambda: all((s := w.states.get(f"{t}/{i}")) is not None and s["localized"] for t, i in ROBOTS)
               and len(w.truth) == 2, what="both robots' states and truths seen by the viewer")
        yield w
    finally:
        w.close()


def _field(secured, role: str) -> Field:
    net, files = secured
    return Field(NetConfig(connect=(net.endpoint,), zenoh_config=str(files[role])))


def _session(secured, role: str) -> zenoh.Session:
    net, files = secured
    conf = zenoh.Config.from_file(str(files[role]))
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{net.endpoint}"]')
    return zenoh.open(conf)


def _still(viewer: Watch, robot: str = "blue/0") -> tuple[float, float]:
    viewer.wait(lambda: abs(viewer.truth[robot]["vel"][0]) < 0.01 and abs(viewer.truth[robot]["vel"][1]) < 0.02,
                what=f"{robot} still")
    return tuple(viewer.truth[robot]["pose"][:2])


def _moved_since(viewer: Watch, robot: str, t0: float) -> float:
    samples = viewer.truth_since(robot, t0)
    return max((math.dist(samples[0]["pose"][:2], s["pose"][:2]) for s in samples), default=0.0)


def test_nobody_unauthenticated_connects(secured):
    net, _ = secured
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{net.endpoint}"]')
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)


def test_blue_commands_its_robot_and_yellows_commands_halts_and_config_writes_to_it_do_nothing(secured, viewer):
    with _field(secured, "blue") as blue, _field(secured, "yellow") as yellow:
        outcome = blue.robot("blue", 0).set_position(-0.6, 0.4, 0.0, wait=True, timeout=TIMEOUT_S)
        assert outcome.accepted and outcome.arrived, outcome
        start = _still(viewer)
        t0 = time.monotonic()
        # Yellow sends blue/0 across the field, halts it, halts blue's team and writes its config.
        denied = yellow.robot("blue", 0).set_position(1.5, -1.0, 0.0)
        assert not denied.accepted and "no answer" in denied.reason, denied
        refused = yellow.robot("blue", 0).set_config({"limits.v_max_mps": 0.1})
        assert not refused.accepted and "no answer" in refused.reason, refused
        assert _moved_since(viewer, "blue/0", t0) < 0.005
        assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005
        # Blue's own config is unchanged, and yellow's halts do not stop a blue robot that drives.
        assert blue.robot("blue", 0).get_config()["limits.v_max_mps"] == 2.0
        driving = blue.robot("blue", 0).set_velocity(0.3, 0.0, ttl=3.0)
        assert driving.accepted, driving
        viewer.wait(lambda: viewer.truth["blue/0"]["vel"][0] > 0.2, what="blue/0 driving at 0.3 m/s")
        yellow.robot("blue", 0).halt()
        yellow.team("blue").halt()
        t1 = time.monotonic()
        viewer.wait(lambda: len(viewer.truth_since("blue/0", t1)) >= 25, what="half a second of blue/0's truth")
        assert min(s["vel"][0] for s in viewer.truth_since("blue/0", t1)) > 0.2  # still driving: no halt came
        assert viewer.states["blue/0"]["mode"] == "velocity"
        halted = blue.robot("blue", 0).halt()
        assert halted.accepted, halted
    _still(viewer)


def test_yellow_cannot_push_blue_with_torques_or_forge_its_events_and_liveliness(secured, viewer):
    start = _still(viewer)
    yellow = _session(secured, "yellow")
    try:
        t0 = time.monotonic()
        forged = wire.Event(t=time.time(), kind=wire.EventKind("arrived"), seq=4242, reason="forged by yellow")
        yellow.put("racbot/robot/blue/0/event", forged.encode())
        token = yellow.liveliness().declare_token("racbot/robot/blue/9/alive")
        torque = wire.Torque(t=time.time(), left=0.25, right=0.25, hold=0.5).encode()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:  # full torque on both wheels for a second, at 100 Hz
            yellow.put("racbot/sim/blue/0/torque", torque)
            time.sleep(0.01)
        # What yellow may do still works, and its answer comes after everything above: yellow halts its
        # own team and yellow/0 answers, on its event key the viewer has watched from the start.
        before = len(viewer.events)
        yellow.put("racbot/team/yellow/cmd/halt", wire.encode_halt(77))
        viewer.wait(lambda: any(r == "yellow/0" and e.get("seq") == 77 for r, e in viewer.events[before:]),
                    what="yellow/0's answer to its own team's halt")
        # Who is alive, asked now: a token yellow declared for blue/9 would be among the answers.
        alive = [str(reply.ok.key_expr) for reply in viewer.session.liveliness().get("racbot/robot/**", timeout=10.0)
                 if reply.ok is not None]
        token.undeclare()
    finally:
        yellow.close()
    assert "racbot/robot/blue/0/alive" in alive and "racbot/robot/blue/9/alive" not in alive, alive
    assert _moved_since(viewer, "blue/0", t0) < 0.005
    assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005
    assert not [e for r, e in viewer.events if r == "blue/0" and e.get("seq") == 4242]
