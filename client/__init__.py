"""RACBOT-RT client side: the library strategy software uses, the CLI, the viewer.

::

    from racbot.client import Field

    with Field(connect="tcp/127.0.0.1:7447") as field:
        robot = field.robot("blue", 0)
        print(robot.set_position(0.5, 0.0, h=0.0, wait=True))

It stands on the wire contract, :mod:`racbot.wire` (keys, messages, codec),
which the robot server, the simulated field and the viewer share too;
``protocol.md`` documents it for clients in other languages.
"""

from racbot.client.api import ConfigRefused, Field, Outcome, Robot, RobotRef, Team
from racbot.wire.codec import EventKind, FieldPose, RobotMode
from racbot.wire.net import NetConfig

__all__ = ["ConfigRefused", "EventKind", "Field", "FieldPose", "NetConfig", "Outcome", "Robot", "RobotMode",
           "RobotRef", "Team"]
