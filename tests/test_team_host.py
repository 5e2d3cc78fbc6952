"""One host, several robots, in process: one robot's failing ticks stop no other robot of its process.

In a module of its own: run beside another module's network (a field and
four robots at a favoured niceness, and a Watch in this process), a loaded
machine starved the in-process host so its robot did not arrive (CI).
"""

from __future__ import annotations

import math
import threading
import time

from harness import TIMEOUT_S, free_port
from racbot.client import Field
from racbot.server.config import default_config
from racbot.server.geometry import Pose
from racbot.server.node import RobotHost, RobotNode
from racbot.sim.field import SimDrive
from racbot.wire.net import NetConfig, open_session


def test_one_robots_failing_ticks_stop_no_other_robot_of_its_process():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(NetConfig(listen=(endpoint,), connect=(), mode="router"))
    config = default_config()
    host = RobotHost(NetConfig(connect=(endpoint,)), config.control_rate_hz, name="test")
    runner = threading.Thread(target=host.run, daemon=True)
    try:
        nodes = [RobotNode(NetConfig(connect=(endpoint,)), "blue", rid, config, host=host,
                         drive_factory=lambda s, k: SimDrive(config.robot, Pose(0.0, 0.0, 0.0), time.monotonic(), seed=1))
                 for rid in (0, 1)]

        def broken(*args, **kwargs):
            raise ZeroDivisionError("injected")
        runner.start()
        with Field(connect=endpoint) as field:
            end = time.monotonic() + TIMEOUT_S
            for rid in (0, 1):
                while not field.robot("blue", rid).wait_state().localized:
                    assert time.monotonic() < end, f"blue/{rid} never localized"
            nodes[0].controller.tick = broken  # type: ignore[method-assign]  # every tick of blue/0 raises from now
            outcome = field.robot("blue", 1).set_position(0.4, 0.2, 0.0, wait=True, timeout=2 * TIMEOUT_S)
            assert outcome.arrived, outcome
            pose = nodes[1].drive.field.truth(SimDrive.KEY)[0]
            assert math.hypot(pose.x - 0.4, pose.y - 0.2) < 0.02, pose
            state = field.robot("blue", 0).wait_state()
            assert state.mode == "fault" and "ZeroDivisionError" in (state.fault_reason or "")
            assert SimDrive.KEY in nodes[0].drive.field.braking  # its wheels held
    finally:
        host.stop.set()
        host.loop.wake.set()
        runner.join(TIMEOUT_S)
        host.close()
        router.close()
    assert not runner.is_alive()
