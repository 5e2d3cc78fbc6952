"""The racbot command line, in process: what a newcomer types first."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys

import pytest

from harness import TIMEOUT_S, Process
from racbot.wire.net import free_port


def test_racbot_version_and_the_scenario_list_exit_0(capsys):
    from importlib.metadata import version

    from racbot.client.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"racbot {version('racbot-rt')}"
    assert main(["scenario"]) == 0  # no name: the list, as --list
    assert "fig3a-setpoint" in capsys.readouterr().out


def _run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "racbot.client.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def taken_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_a_port_out_of_range_is_refused_by_view_and_demo():
    for command in ("view", "demo"):
        out = _run(command, "--port", "99999")
        assert out.returncode == 2 and "port must be 0-65535" in out.stderr, out.stderr


def test_an_explicit_port_that_is_taken_is_an_error_at_once(taken_port):
    out = _run("view", "--port", str(taken_port), "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 1 and f"cannot serve on 127.0.0.1:{taken_port}" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    demo = _run("demo", "--port", str(taken_port), "--endpoint", f"tcp/127.0.0.1:{free_port()}")
    assert demo.returncode == 1 and f"cannot serve on 127.0.0.1:{taken_port}" in demo.stderr, demo.stderr
    assert "open http" not in demo.stdout  # nothing was started


def test_the_default_viewer_port_moves_on_when_taken_and_says_so(taken_port):
    from racbot.client.viewer.options import claim_port

    assert claim_port("127.0.0.1", taken_port, fallback=True) != taken_port
    with pytest.raises(OSError, match="cannot serve"):
        claim_port("127.0.0.1", taken_port)


def test_a_second_field_or_demo_on_one_endpoint_says_a_field_already_runs_there():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    field = Process(["field", "--robots", "blue:0", "--listen", endpoint], ready="field: ")
    try:
        field.wait_ready()
        second = _run("field", "--robots", "blue:0", "--listen", endpoint)
        assert second.returncode == 1 and f"a field already runs at {endpoint}" in second.stderr, second.stderr
        demo = _run("demo", "--robots", "blue:0", "--endpoint", endpoint, "--port", "0")
        assert demo.returncode == 1 and "field failed" in demo.stderr and "already runs" in demo.stderr
        assert "open http" not in demo.stdout  # no URL of a demo that is not running
    finally:
        field.stop()


def test_the_demo_serves_the_viewer_and_ctrl_c_ends_every_process_it_started():
    import threading
    import urllib.request

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    demo = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", "demo", "--robots", "blue:0,yellow:0",
                             "--endpoint", endpoint, "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in demo.stdout:
            lines.append(line)
            if "open http" in line:
                ready.set()
    threading.Thread(target=read, daemon=True).start()
    try:
        assert ready.wait(TIMEOUT_S * 2), f"demo never ready: {lines} {demo.poll()}"
        url = re.search(r"open (http://\S+)", "".join(lines)).group(1)
        with urllib.request.urlopen(url, timeout=TIMEOUT_S) as page:
            assert page.status == 200
        children = _processes_using(endpoint)
        assert len(children) == 4, children  # the field, two robots, the viewer
        demo.send_signal(signal.SIGINT)
        assert demo.wait(TIMEOUT_S) == 0
        assert not _processes_using(endpoint)  # every one of them ended
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        for pid in _processes_using(endpoint):
            os.kill(pid, signal.SIGKILL)


def _processes_using(endpoint: str) -> list[int]:
    """The pids of the racbot processes whose command line names ``endpoint`` (the demo's children)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                args = open(f"/proc/{entry}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if endpoint.encode() in args and b"racbot.client.cli" in args and b"demo" not in args:
                pids.append(int(entry))
    return pids


def test_every_command_s_help_shows_examples_that_parse():
    from racbot.client.cli import _EXAMPLES, build_parser

    parser = build_parser()
    for command, text in _EXAMPLES.items():
        examples = [line.split("   ")[0].strip() for line in text.splitlines()[1:]]
        assert examples, command
        for example in examples:
            words = example.split()[1:]
            if "COMMAND" in words:
                continue
            parser.parse_args(words)  # a stale example would raise SystemExit here
    for command in ("field", "robot", "view", "demo", "router", "scenario"):
        out = _run(command, "--help").stdout
        assert "examples:" in out and f"racbot {command}" in out.split("examples:")[1], command
