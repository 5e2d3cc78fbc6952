"""``racbot view``: a web page drawing a RACBOT-RT field live, and steering its robots.

A viser server shows the field from above (SSL division B markings by
default), every robot alive with its estimate, covariance, ground truth
(simulated field), vision detections, track, target and reference, a panel
for the selected robot (status, live plots, steering, halts) and one for the
field (the robots' table, disturbances of the simulated field, replays of the
paper's Fig. 3).  Commands go through :mod:`racbot.client.api`.

::

    from racbot.client import NetConfig
    from racbot.client.viewer import Viewer

    with Viewer(NetConfig(connect=("tcp/127.0.0.1:7447",)), port=8080) as viewer:
        print(viewer.url)   # open it in a browser
        ...

Modules: ``app`` (the viser server, Zenoh wiring, render thread, ``main``),
``commands`` (what the controls do), ``model`` (the telemetry store the
Zenoh callbacks write), ``scene`` (drawing), ``panels`` (GUI), ``text``
(numbers with their units), ``replay`` (Fig. 3 on the live field),
``options`` (``add_view_args``).  Importing the
package does not import viser (``Viewer`` loads it on first use); the robot
server never imports this package.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from racbot.client.viewer.options import add_view_args

if TYPE_CHECKING:
    from racbot.client.viewer.app import Viewer
    from racbot.client.viewer.scene import FieldGeometry

__all__ = ["FieldGeometry", "Viewer", "add_view_args", "main"]


def main(args: argparse.Namespace) -> int:
    """Serve the viewer until SIGINT or SIGTERM (``racbot view``); 2 on bad arguments, 1 without a network."""
    from racbot.client.viewer.app import main as app_main
    return app_main(args)


def __getattr__(name: str) -> Any:
    # viser is imported on first use, not when ``racbot robot`` builds its parser.
    if name == "Viewer":
        from racbot.client.viewer.app import Viewer
        return Viewer
    if name == "FieldGeometry":
        from racbot.client.viewer.scene import FieldGeometry
        return FieldGeometry
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
