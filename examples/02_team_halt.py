"""Halt a whole team at once and show each of its robots' answers.

    python examples/02_team_halt.py --connect tcp/127.0.0.1:7447 --robot blue/0
"""

from __future__ import annotations

import argparse
import queue
import sys
import time

from racbot.wire import codec as wire
from racbot.client.api import Field, RobotRef

ANSWER_S = 2.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the field's Zenoh endpoint")
    parser.add_argument("--robot", type=RobotRef.parse, default=RobotRef("blue", 0),
                        help="TEAM/ID: its team is halted, and its answer awaited")
    args = parser.parse_args()

    with Field(connect=args.connect) as field:
        robot = field.robot(args.robot.team, args.robot.id)
        answers: queue.SimpleQueue[wire.Event] = queue.SimpleQueue()
        robot.on_event(answers.put)  # listen before sending, so the answer cannot slip past
        seq = field.next_seq()
        field.team(args.robot.team).halt(seq)
        print(f"halt seq={seq} sent to team {args.robot.team}")
        deadline = time.monotonic() + ANSWER_S
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                event = answers.get(timeout=remaining)
            except queue.Empty:
                break
            if event.seq == seq:
                print(f"{robot.ref}: {event.kind} {event.reason}".rstrip())
                return 0 if event.kind == "accepted" else 1
        print(f"{robot.ref}: no answer within {ANSWER_S} s")
        return 1


if __name__ == "__main__":
    sys.exit(main())
