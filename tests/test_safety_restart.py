"""SAFETY.md's promises when the drive goes quiet or the field restarts, with real processes on 127.0.0.1.

Each test starts its own router, field and robot (``Routed``), so the field
can die while the network lives.  They are a module of their own so that no
other network's processes run beside them (``test_safety_system.py``'s
module-wide network is closed before they start): on a slow 2-core machine
the two networks together starved the loops (36 % overruns) until a robot
could not settle its heading at its target.
"""

from __future__ import annotations

import signal

from harness import Process, Watch, free_port
from test_safety_system import _command, _goto, _still_for, _travel


# --- the drive: quiet, and restarted -------------------------------------------------------------------

class Routed:
    """A `racbot router` with a field and one robot behind it, so the field can die while the network lives."""

    def __init__(self, team: str, rid: int) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.robot, self.spec = f"{team}/{rid}", f"{team}:{rid}"
        self.procs: list[Process] = []
        self.watch: Watch | None = None
        try:
            self._start(["router", "--listen", self.endpoint], "router: listening")
            self.field = self.start_field()
            self._start(["robot", "--team", team, "--id", str(rid), "--connect", self.endpoint], "drive field")
            self.watch = Watch(self.endpoint)
            self.watch.wait(lambda: self.watch.states.get(self.robot, {}).get("localized"), what="localized")
        except BaseException:
            self.close()
            raise

    def _start(self, args: list[str], ready: str) -> Process:
        proc = Process(args, ready)
        self.procs.append(proc)
        proc.wait_ready()
        return proc

    def start_field(self) -> Process:
        return self._start(["field", "--robots", self.spec, "--connect", self.endpoint], "field: 1 robot")

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()
        for proc in reversed(self.procs):
            proc.stop()


def test_a_quiet_drive_faults_the_robot_and_its_return_leaves_it_holding():
    """Promise: a drive that goes quiet faults the robot within the drive timeout; recovery when it answers."""
    net = Routed("blue", 2)
    try:
        watch, robot = net.watch, net.robot
        _goto(watch, robot, 0.5, 0.5, 1.0)
        start = len(watch.events)
        net.field.proc.send_signal(signal.SIGSTOP)  # a frozen motor board: no encoder data
        try:
            fault = watch.event(robot, "fault", since=start)
            assert "drive quiet" in fault["reason"]
            watch.wait(lambda: watch.states[robot]["mode"] == "fault" and watch.states[robot]["fault_reason"],
                       what="the state says why")
        finally:
            net.field.proc.send_signal(signal.SIGCONT)
        back = watch.event(robot, "halted", since=start)
        assert "drive answers again" in back["reason"]
        watch.wait(lambda: watch.states[robot]["mode"] == "halted", what="holding")
        after = _still_for(watch, robot, 1.0)
        assert _travel(after) < 0.02
        _goto(watch, robot, 0.0, 0.0)  # and it obeys new commands
    finally:
        net.close()


def test_a_field_restart_is_reported_and_robots_hold_until_a_new_command():
    """Field killed and started again behind a router: robots fault, hold, and obey only new commands."""
    net = Routed("blue", 3)
    try:
        watch, robot = net.watch, net.robot
        _goto(watch, robot, 1.0, 1.0, 0.0)
        start = len(watch.events)
        seq = _command(watch, robot, "setPosition", x=-1.0, y=1.0)  # a target it must not resume
        watch.event(robot, "accepted", seq, since=start)
        net.field.proc.kill()
        net.field.proc.wait(10)
        fault = watch.event(robot, "fault", since=start)
        assert "drive quiet" in fault["reason"]
        net.field = net.start_field()
        back = watch.event(robot, "halted", since=start, timeout=30.0)
        assert "drive answers again" in back["reason"]
        watch.wait(lambda: watch.states[robot]["mode"] == "halted", what="holding after the restart")
        after = _still_for(watch, robot, 1.5)
        assert _travel(after) < 0.02, "the robot resumed its old target"
        _goto(watch, robot, 0.5, -0.5)  # new commands work
    finally:
        net.close()
