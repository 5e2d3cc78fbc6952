"""A secured field across machines (issue 13): a router mesh over mutual TLS keeps the rules.

Three private hosts (network namespaces, ``tests/netns.py``), each team's
machine linked to the field's::

    namespace "blue"                    namespace "field"                         namespace "yellow"
    racbot router (router-blue)  --  racbot field, the router, on         --  racbot router (router-yellow)
      on tls/127.0.0.1:7447             tls/10.213.0.1 and tls/10.213.1.1         on tls/127.0.0.1:7447
    racbot send ... blue.json5          (and tls/127.0.0.1 for) the robots      racbot send ... yellow.json5
                                        blue/0 and yellow/0

Every link is TLS with both ends' certificates checked, signed by the
field's authority (``racbot secure init --router ... --team-router ...``).
Each team's strategy reaches the robots only through its own router and the
field's.  Blue commands blue/0 across both routers; yellow's commands to
blue/0 are refused at yellow's router, which says so; and a yellow router
that no longer checks anything (a team controls its own machine) is still
refused at the field's, which lets a team's router pass on only its team's
rights.  blue/0's state shows it never moved for yellow.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

from harness import TIMEOUT_S, Process
from netns import Lab, Namespace, NetnsError
from racbot.client.secure import init

ROBOTS = [("blue", 0), ("yellow", 0)]
PORT = 7447  # each namespace has ports of its own
LOCAL = f"tls/127.0.0.1:{PORT}"
SEND_TIMEOUT_S = 120.0  # a racbot send: start, join through two routers, answer (a loaded machine)


class Mesh:
    """The three hosts, their routers, the field and the robots; ``send`` runs ``racbot send`` on a team's host."""

    def __init__(self, lab: Lab, tmp_path) -> None:
        self.lab = lab
        self.field_ns, self.blue_ns, self.yellow_ns = (lab.namespace(tag) for tag in ("field", "blue", "yellow"))
        to_blue, to_yellow = lab.link(self.field_ns, self.blue_ns), lab.link(self.field_ns, self.yellow_ns)
        self.field_at = {"blue": f"tls/{to_blue.address(self.field_ns)}:{PORT}",
                         "yellow": f"tls/{to_yellow.address(self.field_ns)}:{PORT}"}
        self.files = init(tmp_path / "secrets", ROBOTS, routers=list(self.field_at.values()),
                          team_routers={"blue": LOCAL, "yellow": LOCAL})
        self.processes: list[Process] = []
        self.routers: dict[str, Process] = {}

    def start(self) -> None:
        self.field = self._start(self.field_ns, ["field", "--robots", "blue:0,yellow:0", "--zenoh-config",
                                                 str(self.files["router"]), "--listen", LOCAL,
                                                 *(arg for end in self.field_at.values() for arg in ("--listen", end)),
                                                 "--log-denials"], "listening on")
        for team, rid in ROBOTS:
            self._start(self.field_ns, ["robot", "--team", team, "--id", str(rid), "--connect", LOCAL,
                                        "--zenoh-config", str(self.files[f"robot-{team}-{rid}"])], "drive field")
        for team in ("blue", "yellow"):
            self.start_router(team, self.files[f"router-{team}"])
        for team in ("blue", "yellow"):  # each team's strategy reaches the robots through its router
            out = self.send(team, "wait", "blue/0", "yellow/0", "--timeout", str(TIMEOUT_S * 2))
            assert "blue/0: ready" in out and "yellow/0: ready" in out, out

    def start_router(self, team: str, config) -> Process:
        host = self.blue_ns if team == "blue" else self.yellow_ns
        router = self.routers[team] = self._start(host, ["router", "--zenoh-config", str(config), "--listen", LOCAL,
                                                         "--connect", self.field_at[team], "--log-denials"],
                                                  "listening on")
        return router

    def _start(self, host: Namespace, args: list[str], ready: str) -> Process:
        proc = Process(args, ready, prefix=host.exec_argv([]))
        self.processes.append(proc)
        proc.wait_ready()
        return proc

    def send(self, team: str, *args: str) -> str:
        """``racbot send ARGS`` on ``team``'s host with its strategy's credentials, through its router; the output."""
        host = self.blue_ns if team == "blue" else self.yellow_ns
        start = time.monotonic()
        done = subprocess.run(host.exec_argv([sys.executable, "-m", "racbot.client.cli", "send", *args,
                                              "--zenoh-config", str(self.files[team]), "--connect", LOCAL]),
                              capture_output=True, text=True, timeout=SEND_TIMEOUT_S)
        print(f"[{team}] racbot send {' '.join(args)}: {time.monotonic() - start:.1f} s", flush=True)
        return done.stdout + done.stderr

    def pose(self, robot: str) -> list[float]:
        """``robot``'s pose in its next state, asked from blue's host."""
        out = self.send("blue", robot, "state")
        return json.loads(out[out.index("{"):])["pose"]

    def close(self) -> list[str]:
        for proc in reversed(self.processes):
            proc.stop()
        return self.lab.close()


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    lab = Lab()
    built = None
    try:
        try:
            built = Mesh(lab, tmp_path_factory.mktemp("mesh"))
        except NetnsError as exc:
            pytest.skip(f"cannot build the three network namespaces and veth links this test needs "
                        f"(it needs root, or CAP_SYS_ADMIN and CAP_NET_ADMIN, and iproute2's ip): {exc}")
        built.start()
        yield built
    finally:
        problems = built.close() if built is not None else lab.close()
        assert not problems, problems


def test_each_team_commands_its_own_robot_through_its_router_and_the_fields(mesh):
    out = mesh.send("blue", "blue/0", "set-position", "-1.0", "0.3", "0", "--wait", "--timeout", "60")
    assert "accepted" in out and "arrived" in out, out
    out = mesh.send("yellow", "yellow/0", "set-position", "1.0", "-0.3", "3.1416", "--wait", "--timeout", "60")
    assert "accepted" in out and "arrived" in out, out


def test_yellows_commands_to_blue_are_refused_at_yellows_router(mesh):
    before = mesh.pose("blue/0")
    since = len(mesh.routers["yellow"].lines)
    out = mesh.send("yellow", "blue/0", "set-position", "0.5", "0.5", "0")
    assert "no answer from blue/0" in out, out
    mesh.routers["yellow"].wait_line("router: denied yellow put on racbot/robot/blue/0/cmd/setPosition (ingress)",
                                     since)
    out = mesh.send("yellow", "blue/0", "config", "limits.v_max_mps=1")
    assert "no answer" in out, out
    mesh.routers["yellow"].wait_line("router: denied yellow query on racbot/robot/blue/0/config (ingress)", since)
    out = mesh.send("yellow", "halt", "--team", "blue")
    mesh.routers["yellow"].wait_line("router: denied yellow put on racbot/team/blue/cmd/halt (ingress)", since)
    assert math.dist(before[:2], mesh.pose("blue/0")[:2]) < 0.005


def test_a_yellow_router_that_checks_nothing_is_still_refused_blues_keys_at_the_field(mesh, tmp_path):
    # Yellow runs its own machine: it may turn its router's rules off.  The field's router lets
    # router-yellow pass on yellow's rights only.
    conf = json.loads(mesh.files["router-yellow"].read_text())
    conf["access_control"]["enabled"] = False
    (tmp_path / "open-router.json5").write_text(json.dumps(conf))
    mesh.routers["yellow"].stop()
    mesh.start_router("yellow", tmp_path / "open-router.json5")
    out = mesh.send("yellow", "wait", "yellow/0", "--timeout", str(TIMEOUT_S * 2))
    assert "yellow/0: ready" in out, out  # the mesh is back, yellow's own robot in reach
    before = mesh.pose("blue/0")
    since = len(mesh.field.lines)
    out = mesh.send("yellow", "blue/0", "set-position", "0.5", "-0.5", "0")
    assert "no answer from blue/0" in out, out
    mesh.field.wait_line("router: denied router-yellow put on racbot/robot/blue/0/cmd/setPosition (ingress)", since)
    out = mesh.send("yellow", "yellow/0", "set-position", "1.2", "0.0", "--wait", "--timeout", "60")
    assert "arrived" in out, out  # yellow's own rights still pass
    assert math.dist(before[:2], mesh.pose("blue/0")[:2]) < 0.005
