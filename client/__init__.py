"""RACBOT-RT client side: the library strategy software uses, the wire contract, the CLI.

::

    from racbot.client import Field

    with Field(connect="tcp/127.0.0.1:7447") as field:
        robot = field.robot("blue", 0)
        print(robot.set_position(0.5, 0.0, h=0.0, wait=True))

``racbot.client.wire`` is the wire contract (keys, messages, codec) that the
robot server, the simulated field and the viewer share; ``protocol.md``
documents it for clients in other languages.
"""

from racbot.client.api import ConfigError, Field, Outcome, Robot, RobotRef, Team
from racbot.client.net import NetConfig

__all__ = ["ConfigError", "Field", "NetConfig", "Outcome", "Robot", "RobotRef", "Team"]
