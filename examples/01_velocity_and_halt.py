"""Drive one robot by velocity for 1.5 s (the library renews the command), then halt it.

    python examples/01_velocity_and_halt.py --connect tcp/127.0.0.1:7447 --robot blue/0
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from racbot.client.api import Field, RobotRef

DRIVE_S = 1.5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the field's Zenoh endpoint")
    parser.add_argument("--robot", type=RobotRef.parse, default=RobotRef("blue", 0), help="TEAM/ID")
    args = parser.parse_args()

    with Field(connect=args.connect) as field:
        robot = field.robot(args.robot.team, args.robot.id)
        # 0.3 m/s towards +y; re-sent every ttl/3 until the halt below (or until this process dies).
        drive = robot.set_velocity(0.3, math.pi / 2, ttl=0.5)
        print(f"{robot.ref} set_velocity: {drive}")
        if not drive.accepted:
            return 1
        time.sleep(DRIVE_S)  # the strategy's own work would go here
        halt = robot.halt()  # stops the renewal, then brakes
        print(f"{robot.ref} halt: {halt}")
        return 0 if halt.accepted else 1


if __name__ == "__main__":
    sys.exit(main())
