"""The README's network blocks, pasted as is into a shell (on a free port), work from their first line."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from racbot.wire.net import free_port

README = Path(__file__).resolve().parents[1] / "README.md"


def _block(heading: str = "## The networked system") -> str:
    """The first bash block after ``heading``."""
    text = README.read_text()
    section = text[text.index(heading):]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


def _paste(script: str, cwd: str | None = None) -> tuple[int, str]:
    """Run ``script`` as one pasted shell session; (exit code, output). Every process it starts is ended."""
    script = "set -e\ntrap 'kill $(jobs -p) 2>/dev/null; wait' EXIT\n" + script
    proc = subprocess.Popen(["bash", "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, cwd=cwd)
    try:
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, out


def _on_port(block: str, endpoint: str) -> str:
    """The block with every racbot process on ``endpoint`` instead of the default 7447."""
    racbot = str(Path(sys.executable).with_name("racbot"))
    block = block.replace(".venv/bin/racbot", racbot)
    block = block.replace(f"{racbot} field ", f"{racbot} field --listen {endpoint} ")
    block = block.replace(f"{racbot} robot ", f"{racbot} robot --connect {endpoint} ")
    return block.replace(f"{racbot} send ", f"{racbot} send --connect {endpoint} ")


def test_the_readme_network_block_works_pasted_at_once():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    script = _on_port(_block(), endpoint)
    assert script.count(endpoint) >= 8  # every command was moved to the test's port
    rc, out = _paste(script)
    assert rc == 0, out[-3000:]
    assert "blue/0: ready" in out and "yellow/0: ready" in out
    assert "accepted" in out and "rejected" not in out and "Traceback" not in out, out[-3000:]


def test_the_readme_secure_block_lets_blue_command_its_robot_and_drops_yellows_commands(tmp_path):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    racbot = str(Path(sys.executable).with_name("racbot"))
    # The credentials name the field's endpoint; every role's file then carries it, so only init changes.
    script = _block("### A secured field").replace(".venv/bin/racbot", racbot)
    script = script.replace(f"{racbot} secure init secrets ", f"{racbot} secure init secrets --router {endpoint} ")
    assert script.count(endpoint) == 1
    rc, out = _paste(script, cwd=str(tmp_path))
    said = "\n".join(line for line in out.splitlines() if "torque" not in line)  # not the field's watchdog lines
    assert rc == 0, said[-3000:]
    assert f"listening on {endpoint}" in out, said[-3000:]
    assert "blue/0: ready" in out and "yellow/0: ready" in out, said[-3000:]
    assert "accepted" in out and "arrived" in out, said[-3000:]  # blue's
    assert out.count("no answer from blue/0") == 2, said[-3000:]  # yellow's setPosition and config write
    # ... and the field said so, as the README shows:
    for line in ("router: denied yellow put on racbot/robot/blue/0/cmd/setPosition (ingress)",
                 "router: denied yellow query on racbot/robot/blue/0/config (ingress)"):
        assert line in out, said[-3000:]
    assert "Traceback" not in out, said[-3000:]
