"""Start and end real ``racbot`` processes on 127.0.0.1 for the system tests.

Every wait is on an event (a line printed once a process is ready, a
received message), bounded by a timeout; every process started is ended.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from typing import Sequence

TIMEOUT_S = 15.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Process:
    """A ``racbot`` subcommand whose stderr is read on a thread, line by line."""

    def __init__(self, args: Sequence[str], ready: str | None = None) -> None:
        self.args = list(args)
        self.proc = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", *args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._ready_text = ready
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            if self._ready_text is not None and self._ready_text in line:
                self.ready.set()

    def wait_ready(self, timeout: float = TIMEOUT_S) -> None:
        if not self.ready.wait(timeout):
            raise TimeoutError(f"{self.args[0]} not ready after {timeout} s: {self.lines[-5:]}")

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        self._reader.join(timeout)
        return self.proc.returncode


class Network:
    """``racbot field`` listening on a free loopback port, and one ``racbot robot`` per robot."""

    def __init__(self, robots: Sequence[tuple[str, int]], extra_field_args: Sequence[str] = ()) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        spec = ",".join(f"{team}:{rid}" for team, rid in robots)
        self.processes: list[Process] = []
        try:
            self.field = self._start(["field", "--robots", spec, "--listen", self.endpoint, *extra_field_args],
                                     "listening on")
            self.field.wait_ready()
            self.robots = {(team, rid): self._start(["robot", "--team", team, "--id", str(rid),
                                                     "--connect", self.endpoint], "drive field")
                           for team, rid in robots}
            for proc in self.robots.values():
                proc.wait_ready()
        except BaseException:
            self.close()
            raise

    def _start(self, args: list[str], ready: str) -> Process:
        proc = Process(args, ready)
        self.processes.append(proc)
        return proc

    def close(self) -> None:
        for proc in reversed(self.processes):
            proc.stop()
