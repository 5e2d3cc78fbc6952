"""The options of ``racbot view`` (no viser import: every ``racbot`` command builds this parser)."""

from __future__ import annotations

import argparse

from racbot.wire.net import add_net_args

DEFAULT_RENDER_HZ = 20.0


def add_view_args(p: argparse.ArgumentParser) -> None:
    """Add ``racbot view``'s options to ``p``: where to serve, the field's size, the render rate, the network."""
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080; 0 picks a free one)")
    p.add_argument("--field-length", type=float, default=9.0, metavar="M",
                   help="playing area length (default 9, SSL division B)")
    p.add_argument("--field-width", type=float, default=6.0, metavar="M",
                   help="playing area width (default 6, SSL division B)")
    p.add_argument("--render-rate", type=float, default=DEFAULT_RENDER_HZ, metavar="HZ",
                   help=f"scene updates per second at most (default {DEFAULT_RENDER_HZ:g})")
    add_net_args(p)
