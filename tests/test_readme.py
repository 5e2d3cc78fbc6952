"""The README's network block, pasted as is into a shell (on a free port), works from its first line."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from racbot.wire.net import free_port

README = Path(__file__).resolve().parents[1] / "README.md"


def _network_block() -> str:
    text = README.read_text()
    section = text[text.index("## The networked system"):]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


def _on_port(block: str, endpoint: str) -> str:
    """The block with every racbot process on ``endpoint`` instead of the default 7447."""
    racbot = str(Path(sys.executable).with_name("racbot"))
    block = block.replace(".venv/bin/racbot", racbot)
    block = block.replace(f"{racbot} field ", f"{racbot} field --listen {endpoint} ")
    block = block.replace(f"{racbot} robot ", f"{racbot} robot --connect {endpoint} ")
    return block.replace(f"{racbot} send ", f"{racbot} send --connect {endpoint} ")


def test_the_readme_network_block_works_pasted_at_once():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    script = "set -e\ntrap 'kill $(jobs -p) 2>/dev/null; wait' EXIT\n" + _on_port(_network_block(), endpoint)
    assert script.count(endpoint) >= 8  # every command was moved to the test's port
    proc = subprocess.Popen(["bash", "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out[-3000:]
    assert "blue/0: ready" in out and "yellow/0: ready" in out
    assert "accepted" in out and "rejected" not in out and "Traceback" not in out, out[-3000:]
