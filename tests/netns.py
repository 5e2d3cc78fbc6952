"""Private test hosts on this machine: Linux network namespaces joined by links that can be cut.

A :class:`Lab` is a set of network namespaces, each one a host with its own
loopback, ports and routes, and links between pairs of them; everything is
deleted when the lab closes.  Processes started with :meth:`Namespace.popen`
run inside a namespace and are ended (SIGTERM, then SIGKILL) when the lab
closes, before the namespaces go.  A link can be cut and restored while
everything runs, to make a network partition::

    from netns import Lab, NetnsError

    with Lab() as lab:                        # NetnsError where namespaces cannot be made
        a, b = lab.namespace("a"), lab.namespace("b")
        link = lab.link(a, b)                 # link.address(a) 10.213.0.1, link.address(b) 10.213.0.2
        router = a.popen([sys.executable, "-m", "racbot.client.cli", "router",
                          "--listen", f"tcp/{link.address(a)}:7447"], stderr=subprocess.PIPE, text=True)
        ...
        link.cut()                            # a silent partition: every frame lost in the middle
        link.restore()

What a link is.  Host ``a`` has an interface ``to-<b's tag>``, host ``b`` one
named ``to-<a's tag>``; each is one end of a veth pair whose other end is a
port of a bridge in a third, hidden namespace (named after ``a`` and ``b``):
the switch between the two hosts.  Each link has its own /24,
``10.213.<n>.0/24`` with n counting the lab's links from 0, ``a`` on .1 and
``b`` on .2, so a host on two links (the middle of ``a - b - c``: a router
mesh) has one address on each.  Nothing forwards between links: processes
talk to their neighbours' addresses.

Cutting, in the switch, so that neither host's kernel takes part:

- ``cut("drop")`` (the default) gives both switch ports a ``pfifo limit 0``
  qdisc, which drops every frame handed to it, both ways.  Each host keeps
  its carrier, addresses and routes, no RST or FIN is sent, sockets see no
  error, TCP retransmits into the void and backs off as it would across a
  real network: a dead switch, a radio out of range.  Zenoh hears nothing
  until its lease runs out.  (``tc ... netem loss 100%`` would do the same
  where the kernel has sch_netem.)
- ``cut("down")`` sets both switch ports down: the cables pulled out.  Both
  hosts lose their carrier (NO-CARRIER) and drop what they would send on it.

``restore()`` undoes either.

Names.  Namespaces are ``rbt<pid>.<lab>-<tag>`` (``<lab>`` counts the labs of
this process): unique per run, so a crashed run cannot collide with this one,
nor two labs open at once; the first :class:`Lab` of a process deletes the
``rbt<pid>.*`` namespaces left behind by processes that no longer exist.
Nothing is created in, or routed to, the machine's own network namespace.

Where the machine cannot do this (not root, no ``ip`` or ``tc``, no veth,
bridge or qdisc support, EPERM in a container), the call that failed raises
:class:`NetnsError` naming the command and the kernel's answer; tests turn
that into a skip.
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import subprocess
import threading
from typing import Any, Literal, Sequence

PREFIX = "rbt"
SUBNET = "10.213"
MAX_LINKS = 256
COMMAND_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 10.0
BRIDGE = "switch"

CutMode = Literal["drop", "down"]

_reaped = threading.Event()
_labs = itertools.count(1)


class NetnsError(RuntimeError):
    """An ``ip`` or ``tc`` command failed: ``command`` and the ``reason`` it gave."""

    def __init__(self, command: Sequence[str], reason: str) -> None:
        self.command = list(command)
        self.reason = reason.strip()
        super().__init__(f"`{' '.join(self.command)}` failed: {self.reason}")


def run(command: Sequence[str]) -> str:
    """Run a short ``ip``/``tc`` command; its stdout, or NetnsError with its stderr."""
    if shutil.which(command[0]) is None:
        raise NetnsError(command, f"{command[0]} is not installed (not on PATH)")
    try:
        done = subprocess.run(list(command), capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetnsError(command, repr(exc)) from exc
    if done.returncode != 0:
        raise NetnsError(command, done.stderr or f"exit status {done.returncode}")
    return done.stdout


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def reap_stale() -> list[str]:
    """Delete the ``rbt<pid>.*`` namespaces of processes that no longer exist; the names deleted."""
    try:
        listing = run(["ip", "netns", "list"])
    except NetnsError:
        return []
    gone = []
    for line in listing.splitlines():
        m = re.match(rf"^({PREFIX}(\d+)\.\d+-\S+)", line)
        if m and int(m.group(2)) != os.getpid() and not _pid_alive(int(m.group(2))):
            try:
                run(["ip", "netns", "delete", m.group(1)])
                gone.append(m.group(1))
            except NetnsError:
                pass
    return gone


class Namespace:
    """One network namespace of a :class:`Lab`: a host with its own loopback (up) and ports."""

    def __init__(self, lab: "Lab", tag: str) -> None:
        self.lab = lab
        self.tag = tag
        self.name = f"{PREFIX}{os.getpid()}.{lab.number}-{tag}"
        self.addresses: dict[Link, str] = {}

    def __repr__(self) -> str:
        return f"Namespace({self.name!r})"

    def ip(self, *args: str) -> str:
        """``ip -n <this namespace> ARGS``."""
        return run(["ip", "-n", self.name, *args])

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed to run inside this namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def run(self, argv: Sequence[str]) -> str:
        """Run a short command inside this namespace; its stdout, or NetnsError."""
        return run(self.exec_argv(argv))

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        """Start ``argv`` inside this namespace (``subprocess.Popen`` keywords pass through).

        ``ip netns exec`` enters the namespace and execs ``argv`` in place, so
        the Popen's pid is the program's own.  The lab ends it on close.
        """
        proc = subprocess.Popen(self.exec_argv(argv), **kwargs)
        self.lab._processes.append(proc)
        return proc

    def address(self, link: "Link") -> str:
        """This namespace's IPv4 address on ``link``."""
        return self.addresses[link]


class Link:
    """Two hosts on one switch of their own (a bridge in a hidden namespace), on a /24 of their own."""

    def __init__(self, switch: Namespace, a: Namespace, b: Namespace, index: int) -> None:
        self.a, self.b, self.switch = a, b, switch
        self.subnet = f"{SUBNET}.{index}.0/24"
        self.ports = (f"to-{a.tag}", f"to-{b.tag}")  # in the switch, facing a and b
        self._cut: CutMode | None = None
        switch.ip("link", "add", BRIDGE, "type", "bridge")
        switch.ip("link", "set", BRIDGE, "up")
        for host, other, port, octet in ((a, b, self.ports[0], 1), (b, a, self.ports[1], 2)):
            end = f"to-{other.tag}"
            host.ip("link", "add", end, "type", "veth", "peer", "name", port, "netns", switch.name)
            switch.ip("link", "set", port, "master", BRIDGE)
            switch.ip("link", "set", port, "up")
            address = f"{SUBNET}.{index}.{octet}"
            host.ip("addr", "add", f"{address}/24", "dev", end)
            host.ip("link", "set", end, "up")
            host.addresses[self] = address

    def __repr__(self) -> str:
        return f"Link({self.a.name} {self.address(self.a)} <-> {self.b.name} {self.address(self.b)})"

    def address(self, host: Namespace) -> str:
        """``host``'s address on this link."""
        return host.address(self)

    @property
    def is_cut(self) -> bool:
        return self._cut is not None

    def cut(self, how: CutMode = "drop") -> None:
        """Partition the two hosts: ``drop`` loses every frame silently, ``down`` pulls both cables."""
        if how not in ("drop", "down"):
            raise ValueError(f"cut: how must be 'drop' or 'down', got {how!r}")
        if self._cut is not None:
            raise RuntimeError(f"{self} is already cut ({self._cut})")
        for port in self.ports:
            if how == "drop":
                self.switch.run(["tc", "qdisc", "replace", "dev", port, "root", "pfifo", "limit", "0"])
            else:
                self.switch.ip("link", "set", port, "down")
            self._cut = how  # from the first port on: restore() undoes what was done

    def restore(self) -> None:
        """Undo :meth:`cut` on both ports (idempotent; both are tried even when one fails)."""
        how, self._cut = self._cut, None
        failed: list[NetnsError] = []
        for port in self.ports:
            try:
                if how == "drop":
                    self.switch.run(["tc", "qdisc", "delete", "dev", port, "root"])
                elif how == "down":
                    self.switch.ip("link", "set", port, "up")
            except NetnsError as exc:
                failed.append(exc)
        if failed:
            raise failed[0]


class Lab:
    """Namespaces, the links between them and the processes inside: all gone on :meth:`close`."""

    def __init__(self) -> None:
        self.number = next(_labs)
        self.namespaces: list[Namespace] = []
        self.links: list[Link] = []
        self._processes: list[subprocess.Popen] = []
        if not _reaped.is_set():
            _reaped.set()
            reap_stale()

    def __enter__(self) -> "Lab":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _add(self, tag: str) -> Namespace:
        host = Namespace(self, tag)
        run(["ip", "netns", "add", host.name])
        self.namespaces.append(host)
        host.ip("link", "set", "lo", "up")
        return host

    def namespace(self, tag: str) -> Namespace:
        """A new host: namespace ``rbt<pid>.<lab>-<tag>`` with its loopback up."""
        if not re.fullmatch(r"[a-z0-9]{1,8}", tag):
            raise ValueError(f"namespace tag must be 1-8 lower-case letters or digits, got {tag!r}")
        if any(h.tag == tag for h in self.namespaces):
            raise ValueError(f"this lab already has a namespace {tag!r}")
        return self._add(tag)

    def link(self, a: Namespace, b: Namespace) -> Link:
        """Join ``a`` (address .1) and ``b`` (.2) through a switch of their own; up."""
        if len(self.links) >= MAX_LINKS:
            raise ValueError(f"a lab has at most {MAX_LINKS} links")
        if a is b or any({link.a, link.b} == {a, b} for link in self.links):
            raise ValueError(f"{a.tag} and {b.tag} cannot be linked (the same host, or already linked)")
        link = Link(self._add(f"{a.tag}-{b.tag}"), a, b, len(self.links))
        self.links.append(link)
        return link

    def close(self) -> list[str]:
        """End every process (TERM, then KILL), delete every namespace; the problems met (idempotent)."""
        problems: list[str] = []
        for proc in reversed(self._processes):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    problems.append(f"pid {proc.pid} ignored SIGTERM for {STOP_TIMEOUT_S} s: killed")
                    proc.kill()
                    proc.wait(STOP_TIMEOUT_S)
        self._processes.clear()
        self.links.clear()
        # Deleting a namespace with no process left in it destroys its interfaces, and with a
        # veth end the other end too: the hosts' interfaces go with the switches.
        for host in reversed(self.namespaces):
            try:
                run(["ip", "netns", "delete", host.name])
            except NetnsError as exc:
                problems.append(str(exc))
        self.namespaces.clear()
        return problems
