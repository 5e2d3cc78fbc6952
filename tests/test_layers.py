"""The layers run one way: each checked in a fresh interpreter, by what importing it loads."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _loaded(*modules: str) -> set[str]:
    """Every module a fresh interpreter has loaded after importing ``modules``."""
    code = "import json, sys\n" + "".join(f"import {m}\n" for m in modules) + "print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout))


def _of(loaded: set[str], *roots: str) -> list[str]:
    return sorted(m for m in loaded if m in roots or any(m.startswith(r + ".") for r in roots))


def test_the_wire_contract_stands_on_nothing_of_ours_and_no_network():
    loaded = _loaded("racbot.wire.codec", "racbot.wire.keys", "racbot.wire.commands")
    assert not _of(loaded, "racbot.server", "racbot.sim", "racbot.client", "zenoh", "viser")
    assert "msgpack" in loaded  # the codec's one dependency


def test_the_command_values_load_no_codec():
    assert not _of(_loaded("racbot.wire.commands", "racbot.wire.keys"), "msgpack", "zenoh", "racbot.wire.codec")


@pytest.mark.parametrize("module", ["racbot.server.controller", "racbot.sim.lockstep", "racbot.sim.scenarios",
                                    "racbot.sim.field"])
def test_the_core_and_the_simulator_load_no_network_codec_or_viewer(module):
    loaded = _loaded(module)
    assert not _of(loaded, "zenoh", "viser", "msgpack", "racbot.wire.codec", "racbot.wire.net", "racbot.client")


def test_the_robot_and_field_edges_do_not_stand_on_the_client_library():
    loaded = _loaded("racbot.server.node", "racbot.sim.field_node")
    assert not _of(loaded, "racbot.client", "viser")
    assert "zenoh" in loaded


CORE = ["server/adaptive.py", "server/allocation.py", "server/config.py", "server/controller.py",
        "server/estimator.py", "server/geometry.py", "server/kinematic.py", "server/planner.py", "server/drive.py",
        "sim/body.py", "sim/camera.py", "sim/disturbances.py", "sim/field.py", "sim/lockstep.py", "sim/scenarios.py",
        "wire/commands.py", "wire/keys.py", "wire/codec.py"]


@pytest.mark.parametrize("path", CORE)
def test_the_sans_io_modules_read_no_clock(path):
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).resolve().parents[1] / path).read_text())
    imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert not imported & {"time", "datetime", "threading", "asyncio", "socket", "zenoh", "viser"}
