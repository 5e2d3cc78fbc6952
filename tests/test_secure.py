"""A secured field (``racbot secure init``): teams cannot touch each other's robots.

``racbot field`` runs as the router with the written ``router.json5``
(mutual TLS, usrpwd dictionary, access_control) on a ``tls/`` endpoint;
each robot joins with its own credentials.  Blue's strategy, yellow's and a viewer join with theirs
through the client library and raw Zenoh sessions; what yellow tries on
blue/0 is what an unsecured field obeyed (issue 13's table).  Each check is
in blue/0's ground truth, its state, or what the viewer's session receives.
"""

from __future__ import annotations

import base64
import json
import math
import os
import stat
import time
from pathlib import Path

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
    network = Network(ROBOTS, extra_field_args=["--zenoh-config", str(files["router"]), "--log-denials"],
                      extra_robot_args={(team, rid): ["--zenoh-config", str(files[f"robot-{team}-{rid}"])]
                                        for team, rid in ROBOTS}, scheme="tls")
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


def _session(secured, role: str | os.PathLike) -> zenoh.Session:
    """A raw session with a role's credentials (or a config file's)."""
    net, files = secured
    conf = zenoh.Config.from_file(str(files.get(role, role)))
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{net.endpoint}"]')
    return zenoh.open(conf)


def _mixed(files, tmp_path, user: str, cert_of: str):
    """A config file with ``user``'s password and ``cert_of``'s certificate and key."""
    conf = json.loads(files[user].read_text())
    conf["transport"]["link"]["tls"] = json.loads(files[cert_of].read_text())["transport"]["link"]["tls"]
    path = tmp_path / f"{user}-with-{cert_of}-cert.json5"
    path.write_text(json.dumps(conf))
    return path


def _still(viewer: Watch, robot: str = "blue/0") -> tuple[float, float]:
    viewer.wait(lambda: abs(viewer.truth[robot]["vel"][0]) < 0.01 and abs(viewer.truth[robot]["vel"][1]) < 0.02,
                what=f"{robot} still")
    return tuple(viewer.truth[robot]["pose"][:2])


def _moved_since(viewer: Watch, robot: str, t0: float) -> float:
    samples = viewer.truth_since(robot, t0)
    return max((math.dist(samples[0]["pose"][:2], s["pose"][:2]) for s in samples), default=0.0)


def test_nobody_unauthenticated_connects(secured, tmp_path):
    net, files = secured
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{net.endpoint}"]')
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)  # no certificate, no password
    blue = json.loads(files["blue"].read_text())
    del blue["transport"]["link"]["tls"]["connect_certificate_base64"], blue["transport"]["link"]["tls"][
        "connect_private_key_base64"]
    (tmp_path / "no-cert.json5").write_text(json.dumps(blue))
    with pytest.raises(zenoh.ZError):
        _session(secured, tmp_path / "no-cert.json5")  # blue's password, but no certificate
    other = init(tmp_path / "another-field", ROBOTS)
    with pytest.raises(zenoh.ZError):
        _session(secured, other["blue"])  # another field's blue: a certificate this field's authority never signed
    wrong = json.loads(files["blue"].read_text())
    wrong["transport"]["auth"]["usrpwd"]["password"] = "guessed"
    (tmp_path / "wrong-password.json5").write_text(json.dumps(wrong))
    with pytest.raises(zenoh.ZError):
        _session(secured, tmp_path / "wrong-password.json5")  # blue's certificate, a wrong password


def test_a_password_with_another_roles_certificate_is_nobody(secured, viewer, tmp_path):
    net, files = secured
    start = _still(viewer)
    t0 = time.monotonic()
    with Field(NetConfig(connect=(net.endpoint,), zenoh_config=str(_mixed(files, tmp_path, "blue", "viewer")))) as f:
        outcome = f.robot("blue", 0).set_position(1.0, -0.8, 0.0)
    assert not outcome.accepted and "no answer" in outcome.reason, outcome
    assert _moved_since(viewer, "blue/0", t0) < 0.005
    assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005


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
        # The router refused both, and said so: who, what and where.
        field = secured[0].field
        field.wait_line("denied yellow put on racbot/robot/blue/0/cmd/setPosition (ingress)")
        field.wait_line("denied yellow query on racbot/robot/blue/0/config (ingress)")
        assert not [line for line in field.lines if "denied blue " in line], field.lines
        assert _moved_since(viewer, "blue/0", t0) < 0.005
        assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005
        # Only blue may ask blue/0's config: not even the referee may write it.
        with _field(secured, "referee") as referee:
            refused = referee.robot("blue", 0).set_config({"limits.v_max_mps": 0.1})
        assert not refused.accepted and "no answer" in refused.reason, refused
        field.wait_line("denied referee query on racbot/robot/blue/0/config (ingress)")
        # Blue's own config is unchanged, and yellow's halts do not stop a blue robot that drives.
        assert blue.robot("blue", 0).get_config()["limits.v_max_mps"] == 2.0
        driving = blue.robot("blue", 0).set_velocity(0.3, 0.0, ttl=3.0)
        assert driving.accepted, driving
        viewer.wait(lambda: viewer.truth["blue/0"]["vel"][0] > 0.2, what="blue/0 driving at 0.3 m/s")
        yellow.robot("blue", 0).halt()
        yellow.team("blue").halt()
        t1 = time.monotonic()
        field.wait_line("denied yellow put on racbot/robot/blue/0/cmd/halt (ingress)")
        field.wait_line("denied yellow put on racbot/team/blue/cmd/halt (ingress)")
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
    field = secured[0].field  # the router refused each, and said so
    for refused in ("put on racbot/robot/blue/0/event", "liveliness token on racbot/robot/blue/9/alive",
                    "put on racbot/sim/blue/0/torque"):
        field.wait_line(f"router: denied yellow {refused} (ingress)")
    assert _moved_since(viewer, "blue/0", t0) < 0.005
    assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005
    assert not [e for r, e in viewer.events if r == "blue/0" and e.get("seq") == 4242]


def test_a_viewer_with_its_own_credentials_shows_both_robots_and_cannot_steer_them(secured, viewer):
    from racbot.client.viewer import Viewer

    net, files = secured
    start = _still(viewer)
    t0 = time.monotonic()
    with Viewer(NetConfig(connect=(net.endpoint,), zenoh_config=str(files["viewer"])), port=0) as page:
        viewer.wait(lambda: all((d := page.telemetry.robots.get(ref)) is not None and d.alive and d.state_n > 0
                                and d.truth_n > 0 for ref in page.telemetry.robots) and len(page.telemetry.robots) == 2,
                    what="the secured viewer's page data: both robots alive, with states and truth")
        outcome = page.field.robot("blue", 0).set_position(1.0, 0.8, 0.0)  # what its Go button sends
    assert not outcome.accepted and "no answer" in outcome.reason, outcome
    assert _moved_since(viewer, "blue/0", t0) < 0.005
    assert math.dist(start, viewer.truth["blue/0"]["pose"][:2]) < 0.005


def test_every_role_holds_a_certificate_for_itself_signed_by_this_fields_authority_alone(tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    files = init(tmp_path / "secrets", ROBOTS, routers=["tls/10.213.0.1:7447", "tls/field.example:7448"])
    ca = x509.load_pem_x509_certificate((tmp_path / "secrets" / "ca.pem").read_bytes())
    assert b"PRIVATE KEY" not in (tmp_path / "secrets" / "ca.pem").read_bytes()
    for role, path in files.items():
        conf = json.loads(path.read_text())
        tls = conf["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True
        cert = x509.load_pem_x509_certificate(base64.b64decode(tls["connect_certificate_base64"]))
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        assert conf["transport"]["auth"]["usrpwd"]["user"] == role
        if role == "router":
            names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            assert {"10.213.0.1", "127.0.0.1"} <= {str(ip) for ip in names.get_values_for_type(x509.IPAddress)}
            assert "field.example" in names.get_values_for_type(x509.DNSName)
            assert conf["listen"]["endpoints"] == ["tls/10.213.0.1:7447"]
        else:
            assert conf["connect"]["endpoints"] == ["tls/10.213.0.1:7447", "tls/field.example:7448"]
    with pytest.raises(ValueError, match="TLS"):
        init(tmp_path / "plain", ROBOTS, routers=["tcp/127.0.0.1:7447"])


def test_a_teams_router_holds_only_its_teams_passwords_and_its_team_connects_to_it(tmp_path):
    field, blue_router = "tls/10.213.0.1:7447", "tls/192.168.1.20:7447"
    files = init(tmp_path / "secrets", ROBOTS, routers=[field], team_routers={"blue": blue_router})
    assert "router-blue" in files and "router-yellow" not in files
    conf = json.loads(files["router-blue"].read_text())
    assert conf["listen"]["endpoints"] == [blue_router] and conf["connect"]["endpoints"] == [field]
    dictionary = Path(conf["transport"]["auth"]["usrpwd"]["dictionary_file"])
    assert sorted(line.split(":")[0] for line in dictionary.read_text().split()) == ["blue", "robot-blue-0",
                                                                                      "robots-blue"]
    assert dictionary != tmp_path / "secrets" / "passwords.txt"
    for role in ("blue", "robots-blue", "robot-blue-0"):
        assert json.loads(files[role].read_text())["connect"]["endpoints"] == [blue_router], role
    for role in ("yellow", "referee", "viewer", "robot-yellow-0"):
        assert json.loads(files[role].read_text())["connect"]["endpoints"] == [field], role
    # The field lets blue's router pass on blue's rights and nothing else.
    acl = json.loads(files["router"].read_text())["access_control"]
    granted = {r for p in acl["policies"] if "router-blue" in p["subjects"] for r in p["rules"]}
    rules = {r["id"]: r for r in acl["rules"]}
    keys = {k for r in granted for k in rules[r]["key_exprs"] if rules[r]["flows"] == ["ingress"]
            and set(rules[r]["messages"]) - {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}}
    assert keys and all("/blue/" in k for k in keys), keys
    with pytest.raises(ValueError, match="team"):
        init(tmp_path / "red", ROBOTS, routers=[field], team_routers={"red": blue_router})


def test_protocol_md_and_security_md_name_every_role():
    from racbot.client.secure import team_roles

    docs = {name: (Path(__file__).resolve().parents[1] / name).read_text() for name in ("protocol.md", "SECURITY.md")}
    every = roles(ROBOTS, ["blue", "yellow"])
    generic = {r.replace("blue", "<team>").replace("yellow", "<team>").replace("-0", "-<id>") for r in every
               if r not in ("blue", "yellow")} | {"blue", "yellow"}
    assert len(generic) == 9 and set(team_roles("blue", ROBOTS)) < set(every)
    for name, text in docs.items():
        missing = sorted(role for role in generic if f"`{role}`" not in text)
        assert not missing, f"{name} does not name the roles {missing}"


def test_the_denial_log_tells_each_refused_message_once_then_counts_repeats_and_ignores_the_cache_being_filled():
    import io

    from racbot.wire.net import REPEAT_REPORT_S, DenialLog

    out = io.StringIO()
    log = DenialLog("router", out)
    acl = "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m:"
    zid = "4a0e4af62eb2b53a6a180cab12edf5d3"
    who = f"on Interface(lo)+CertCommonName(yellow)+Username(yellow)+Transport(Tls)+{zid}"
    # Zenoh meets blue/0's torque key: it works out every kind of message for its cache, then decides the put.
    log.feed(f"T TRACE rx-1 ThreadId(10) {acl} ACL (ingress): caching permissions for `racbot/sim/blue/0/torque` ...")
    for kind in ("Query", "Reply", "Put", "Delete"):
        log.feed(f"T TRACE rx-1 ThreadId(10) {acl} {zid} {who} is unauthorized to {kind} (ingress) on "
                 "racbot/sim/blue/0/torque")
    assert out.getvalue() == ""
    for n in range(100):  # a second of torques at 100 Hz
        log.feed(f"T TRACE rx-1 ThreadId(10) {acl} Using cached result: {zid} is unauthorized to Put (ingress) on "
                 "racbot/sim/blue/0/torque", now=n / 100)
    log.feed(f"T TRACE rx-1 ThreadId(10) {acl} Using cached result: {zid} is unauthorized to Put (ingress) on "
             "racbot/sim/blue/0/torque", now=REPEAT_REPORT_S + 1)
    # A put on a key never declared is decided at once, uncached; an allowed one is not told.
    log.feed(f"T TRACE rx-0 ThreadId(9) {acl} {zid} {who} is unauthorized to Put (ingress) on racbot/cmd/halt")
    log.feed(f"T TRACE rx-0 ThreadId(9) {acl} {zid} {who} is authorized to Put (ingress) on racbot/team/yellow/cmd/halt")
    log.feed(f"T  INFO acc-0 ThreadId(05) {acl} 8941f743f1880986d9645a79dd49422a did not match any configured ACL "
             "subject. Default permission `Deny` will be applied on all messages")
    assert out.getvalue().splitlines() == [
        "router: denied yellow put on racbot/sim/blue/0/torque (ingress)",
        f"router: denied yellow put on racbot/sim/blue/0/torque 100 more times in {REPEAT_REPORT_S + 1:.0f} s",
        "router: denied yellow put on racbot/cmd/halt (ingress)",
        "router: session 8941f743 is no role (its certificate and user do not name the same one): every message it "
        "sends is refused"]
    assert log.denied == 102
