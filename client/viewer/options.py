"""The options of ``racbot view`` (no viser import: every ``racbot`` command builds this parser)."""

from __future__ import annotations

import argparse
import ipaddress
import socket

from racbot.wire.net import add_net_args

DEFAULT_RENDER_HZ = 20.0
DEFAULT_PORT = 8080


def port_number(text: str) -> int:
    """An argparse type: a TCP port, 0-65535 (0: any free one)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 0-65535 (0 picks a free one), got {port}")
    return port


def add_view_args(p: argparse.ArgumentParser) -> None:
    """Add ``racbot view``'s options to ``p``: where to serve, the field's size, the render rate, the network."""
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument("--port", type=port_number, default=None,
                   help=f"HTTP port; an explicit port that is taken is an error (default {DEFAULT_PORT}, "
                        "or the next free one if that is taken; 0 picks a free one)")
    p.add_argument("--field-length", type=float, default=9.0, metavar="M",
                   help="playing area length (default 9, SSL division B)")
    p.add_argument("--field-width", type=float, default=6.0, metavar="M",
                   help="playing area width (default 6, SSL division B)")
    p.add_argument("--division", choices=("A", "B"), default=None,
                   help="draw the SSL field of division A (12 x 9 m) or B (9 x 6 m); replaces --field-length/-width")
    p.add_argument("--render-rate", type=float, default=DEFAULT_RENDER_HZ, metavar="HZ",
                   help=f"scene updates per second at most (default {DEFAULT_RENDER_HZ:g})")
    add_net_args(p)


def exposure_warning(host: str) -> str | None:
    """What to tell the user when the page is served beyond this machine (None on loopback)."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve anywhere
        loopback = False
    if loopback:
        return None
    return (f"serving on {host}, not only to this machine: anyone who reaches it can steer the robots "
            f"from the page (the default is 127.0.0.1; on a secured field join with viewer credentials, "
            f"--zenoh-config DIR/viewer.json5)")


def claim_port(host: str, port: int, fallback: bool = False) -> int:
    """The port to serve on: ``port`` if it is free now (0: any free one).

    A taken ``port`` raises OSError saying so, unless ``fallback``: then the
    next free one of the following 20 (the default port, taken by another viewer).
    """
    if not 0 <= port <= 65535:
        raise ValueError(f"port must be 0-65535 (0 picks a free one), got {port}")
    tries = range(port, min(port + 21, 65536)) if fallback and port else (port,)
    error: OSError | None = None
    for candidate in tries:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the web server binds
            try:
                s.bind((host, candidate))
            except OSError as exc:
                error = error or exc
                continue
            return int(s.getsockname()[1])
    raise OSError(f"cannot serve on {host}:{port}: {error.strerror if error else 'taken'} "
                  "(another viewer or program uses it): give --port with a free one, or --port 0")
