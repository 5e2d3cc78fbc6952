"""Connect to a field, list the robots alive, drive one to a point and wait until it arrives.

    python examples/00_drive_one_robot.py --connect tcp/127.0.0.1:7447 --robot blue/0
"""

from __future__ import annotations

import argparse
import sys

from racbot.client.api import Field, RobotRef


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the field's Zenoh endpoint")
    parser.add_argument("--robot", type=RobotRef.parse, default=RobotRef("blue", 0), help="TEAM/ID")
    args = parser.parse_args()

    with Field(connect=args.connect) as field:
        print("robots alive:", ", ".join(map(str, field.robots())) or "none")
        robot = field.robot(args.robot.team, args.robot.id)
        outcome = robot.set_position(0.5, 0.0, 0.0, wait=True, timeout=15.0)  # metres, radians, seconds
        print(f"{robot.ref}: {outcome}")
        return 0 if outcome.accepted and outcome.arrived else 1


if __name__ == "__main__":
    sys.exit(main())
