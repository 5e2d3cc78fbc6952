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
import os
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import TextIO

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
    log_denials: bool = False  # a router tells each access-control refusal on stderr (report_denials)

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


_reporting: list[DenialLog] = []  # Zenoh's log is set up once a process


def open_session(net: NetConfig) -> zenoh.Session:
    if net.log_denials and not _reporting:
        _reporting.append(report_denials("router"))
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
    if listen_default:
        g.add_argument("--log-denials", action="store_true",
                       help="as a router with access_control (racbot secure init), print each message it refuses")


def net_from_args(args: argparse.Namespace, listen_default: bool = False, mode: str | None = None) -> NetConfig:
    """``listen_default``: the process listens on the default endpoint (the field) instead of connecting.

    A ``--zenoh-config`` file's own ``connect``/``listen`` endpoints are kept when the command line
    gives none (``racbot secure init`` writes them: ``tls/...``); the defaults fill in only when
    neither names any.  An unreadable or invalid file ends the command with one line saying why.
    """
    connect = tuple(args.connect or ())
    listen = tuple(args.listen or ())
    if args.zenoh_config and not connect and not listen:
        connect, listen = file_endpoints(args.zenoh_config)
    if not connect and not listen:
        if listen_default:
            listen = (DEFAULT_ENDPOINT,)
        else:
            connect = (DEFAULT_ENDPOINT,)
    chosen = getattr(args, "mode", None) or mode or ("router" if listen and not connect else
                                                     "peer" if listen else "client")
    return NetConfig(connect=connect, listen=listen, mode=chosen, zenoh_config=args.zenoh_config, prefix=args.prefix,
                     log_denials=getattr(args, "log_denials", False))


def file_endpoints(path: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(connect, listen) endpoints a Zenoh config file names as plain lists; SystemExit if it cannot be used."""
    try:
        conf = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh.ZError: missing, unreadable, not JSON5, an unknown key
        raise SystemExit(f"racbot: --zenoh-config {path}: {str(exc).split(' at /')[0]}") from None
    found = []
    for end in ("connect", "listen"):
        endpoints = json.loads(conf.get_json(f"{end}/endpoints") or "[]")
        found.append(tuple(endpoints) if isinstance(endpoints, list) else ())  # per-mode maps: the file's own
    return found[0], found[1]


# --- what a router refuses ----------------------------------------------------------

_ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_DECISION = re.compile(r"(?P<zid>[0-9a-f]{8,}) (?:on (?P<who>\S+) )?is (?P<verdict>unauthorized|authorized) to "
                       r"(?P<what>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")
_UNMATCHED = re.compile(r"(?P<zid>[0-9a-f]{8,}) did not match any configured ACL subject")
_CACHING = re.compile(r"caching permissions for `(?P<key>[^`]*)`")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_PASSED_ON = re.compile(r"\s(WARN|ERROR)\s")
REPEAT_REPORT_S = 5.0


class DenialLog:
    """Zenoh's access-control decisions, read from its log, told as one line a refusal.

    Zenoh logs each decision at TRACE, allowed and refused alike, and when it first meets a key
    expression it works out (and logs) every kind of message on it for the cache: those are not
    refusals of anything sent.  The decisions on a message are the cached ones and the uncached
    ones made outside that working-out.  This keeps their refusals:
    ``router: denied yellow (cert yellow) put on racbot/robot/blue/0/cmd/setPosition``.  A
    refusal repeated (a flood of torques) is told once, then counted every REPEAT_REPORT_S.
    Zenoh's own warnings and errors pass through.  ``feed`` takes one log line.
    """

    def __init__(self, name: str, out: TextIO) -> None:
        self.name, self.out = name, out
        self.denied = 0
        self._who: dict[str, str] = {}
        self._repeats: dict[tuple[str, str, str], list[float]] = {}  # (who, what, key) → [count since told, told at]
        self._caching: dict[str, str] = {}  # thread → the key expression whose permissions it works out

    def feed(self, line: str, now: float | None = None) -> None:
        line = _ANSI.sub("", line).rstrip("\n")
        now = time.monotonic() if now is None else now
        thread = (t := _THREAD.search(line)) and t[1] or ""
        if (c := _CACHING.search(line)) is not None:
            self._caching[thread] = c["key"]
        elif (d := _DECISION.search(line)) is not None:
            if d["who"]:
                self._who[d["zid"]] = _describe(d["who"], d["zid"])
            if "Using cached result" not in line and self._caching.get(thread) == d["key"]:
                return  # the cache being filled, not a message decided
            self._caching.pop(thread, None)
            if d["verdict"] == "unauthorized":
                self._refused(self._who.get(d["zid"], f"session {d['zid'][:8]}"), d["what"].lower(), d["key"],
                              d["flow"], now)
        elif (m := _UNMATCHED.search(line)) is not None:
            self._say(f"session {m['zid'][:8]} is no role (its certificate and user do not name the same one): "
                      "every message it sends is refused")
        elif _PASSED_ON.search(line):
            self._say("zenoh: " + line.split(": ", 1)[-1][:300])

    def _refused(self, who: str, what: str, key: str, flow: str, now: float) -> None:
        self.denied += 1
        seen = self._repeats.get((who, what, key))
        if seen is None:
            self._repeats[(who, what, key)] = [0, now]
            self._say(f"denied {who} {what} on {key} ({flow})")
            return
        seen[0] += 1
        if now - seen[1] >= REPEAT_REPORT_S:
            self._say(f"denied {who} {what} on {key} {seen[0]} more times in {now - seen[1]:.0f} s")
            seen[0], seen[1] = 0, now

    def _say(self, text: str) -> None:
        print(f"{self.name}: {text}", file=self.out, flush=True)


def _describe(who: str, zid: str) -> str:
    parts = dict(re.findall(r"(Username|CertCommonName)\(([^)]*)\)", who))
    user, cert = parts.get("Username"), parts.get("CertCommonName")
    if user and cert:
        return user if user == cert else f"user {user} with {cert}'s certificate"
    return f"user {user}" if user else f"{cert}'s certificate" if cert else f"session {zid[:8]}"


def report_denials(name: str, out: TextIO | None = None) -> DenialLog:
    """Tell every access-control refusal this process's router makes on ``out`` (stderr); call before opening.

    Zenoh writes its log to file descriptor 1: that becomes a pipe read here, and Python's
    ``sys.stdout`` keeps the real one.  Costs the router a formatted log line a message
    routed (Zenoh logs the allowed ones too), so it is for a field where refusals matter.
    """
    log = DenialLog(name, out or sys.stderr)
    read_fd, write_fd = os.pipe()
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(write_fd, 1)
    os.close(write_fd)
    sys.stdout = os.fdopen(saved, "w", buffering=1)

    def pump() -> None:
        with os.fdopen(read_fd, "r", errors="replace") as lines:
            for line in lines:
                log.feed(line)
    threading.Thread(target=pump, name="zenoh-denials", daemon=True).start()
    zenoh.init_log_from_env_or(f"{_ACL_TARGET}=trace,warn")
    return log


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
