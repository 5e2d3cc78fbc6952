"""Opening Zenoh sessions the RACBOT-RT way: loopback by default, nothing else unless asked.

Defaults: multicast scouting off, shared memory off (no ``/dev/shm`` files
left behind), the field listening on ``tcp/127.0.0.1:7447`` as a Zenoh
router and every other process connecting there as a Zenoh client (clients
listen on nothing).  ``--connect``, ``--listen``, ``--zenoh-config``,
``--prefix`` and ``--mode`` change that wherever a process joins the network;
a process given ``--listen`` without ``--connect`` becomes a router.
QoS is chosen here, once, for each kind of traffic (see protocol.md).
"""

from __future__ import annotations

import argparse
import json
import socket
from dataclasses import dataclass, field

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True, slots=True)
class NetConfig:
    """Where a process joins the network."""

    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    mode: str = "client"
    zenoh_config: str | None = None
    prefix: str = "racbot"
    extra: dict[str, str] = field(default_factory=dict)

    def zenoh(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.zenoh_config) if self.zenoh_config else zenoh.Config()
        if not self.zenoh_config:
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("transport/shared_memory/enabled", "false")
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        listen = self.listen
        if not listen and not self.zenoh_config and self.mode != "client":
            # Zenoh's own default for peers and routers is every interface: stay on loopback.
            listen = ("tcp/127.0.0.1:0",)
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        for key, value in self.extra.items():
            conf.insert_json5(key, value)
        return conf


def open_session(net: NetConfig) -> zenoh.Session:
    return zenoh.open(net.zenoh())


def add_net_args(parser: argparse.ArgumentParser, listen_default: bool = False) -> None:
    """The Zenoh options every networked ``racbot`` command takes."""
    g = parser.add_argument_group("network")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT}"
                        + (", unless --listen is given)" if listen_default else ")"))
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on" + (f" (default {DEFAULT_ENDPOINT})" if listen_default else ""))
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file (replaces the loopback defaults)")
    g.add_argument("--prefix", default="racbot", help="key prefix, to run several fields on one network (default racbot)")
    g.add_argument("--mode", choices=("client", "peer", "router"),
                   help="Zenoh mode (default: router when only listening, else client)")


def net_from_args(args: argparse.Namespace, listen_default: bool = False, mode: str | None = None) -> NetConfig:
    """``listen_default``: the process listens on the default endpoint (the field) instead of connecting."""
    connect = tuple(args.connect or ())
    listen = tuple(args.listen or ())
    if not connect and not listen:
        if listen_default:
            listen = (DEFAULT_ENDPOINT,)
        else:
            connect = (DEFAULT_ENDPOINT,)
    chosen = getattr(args, "mode", None) or mode or ("router" if listen and not connect else
                                                     "peer" if listen else "client")
    return NetConfig(connect=connect, listen=listen, mode=chosen, zenoh_config=args.zenoh_config, prefix=args.prefix)


# --- QoS, chosen once --------------------------------------------------------

def command_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Commands and halts: reliable, blocking rather than dropped, express, above the streams."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                                     reliability=zenoh.Reliability.RELIABLE)


def event_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Events: every one matters to its sender (accept, reject, arrival): reliable and blocking.

    Not express: a robot under a flood answers thousands of commands a second,
    and a batched put costs ~8 µs against ~40 µs for an express one (measured
    on loopback); an idle link still sends each at once.
    """
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     priority=zenoh.Priority.INTERACTIVE_LOW, express=False,
                                     reliability=zenoh.Reliability.RELIABLE)


def stream_publisher(session: zenoh.Session, key: str, realtime: bool = False) -> zenoh.Publisher:
    """Vision, state, truth: only the newest matters, so stale samples may drop."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                     priority=zenoh.Priority.REAL_TIME if realtime else zenoh.Priority.DATA,
                                     express=realtime)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for tests, benches and examples)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
