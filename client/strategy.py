"""``racbot strategy``: run a team's strategy module against a field, until told to stop.

A strategy is a Python module (a dotted name on the path, or a ``.py`` file)
with one function::

    def play(field: racbot.client.api.Field, team: str, stop: threading.Event) -> None

``play`` commands its team's robots through the client library (``field.world()``
each frame, ``Robot.send_velocity`` / ``send_position`` / ``send_kick`` /
``send_dribble`` / ``send_halt``) and returns once ``stop`` is set.  ``racbot scrimmage`` runs
one a team; ``examples/strategy_team.py`` and ``examples/strategy_trivial.py``
are two.

A strategy that also runs in simulated time (``racbot scrimmage --lockstep``)
decides in steps: the module has a class ``Strategy(field, team)`` with a
``rate_hz`` and a ``step(world)`` that makes one decision from a
:class:`~racbot.client.api.World` and returns at once (it sends, never waits:
the ``send_*`` calls; ``get_config`` and ``robots`` are answered at once in
simulated time).  Its ``play`` is then :func:`run`'s loop::

    def play(field, team, stop):
        run(Strategy(field, team), field, stop)
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import signal
import sys
import threading
from pathlib import Path
from types import ModuleType
from typing import Any

from racbot.client.api import Field
from racbot.client.values import leave
from racbot.wire import codec as wire
from racbot.wire.net import add_net_args, net_from_args


def load_strategy(name: str) -> ModuleType:
    """The strategy module ``name`` (a dotted module name or a path to a .py file); ValueError if unusable."""
    path = Path(name)
    if name.endswith(".py"):
        if not path.is_file():
            raise ValueError(f"strategy {name}: no such file")
        spec = importlib.util.spec_from_file_location(path.stem, path)
        if spec is None or spec.loader is None:
            raise ValueError(f"strategy {name}: cannot be loaded")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            raise ValueError(f"strategy {name}: {exc}") from None
    if not callable(getattr(module, "play", None)):
        raise ValueError(f"strategy {name}: it has no play(field, team, stop) function")
    return module


def run(strategy: Any, field: Field, stop: threading.Event) -> None:
    """Call ``strategy.step(field.world())`` ``strategy.rate_hz`` times a second until ``stop`` is set."""
    period = 1.0 / float(strategy.rate_hz)
    while not stop.wait(period):
        strategy.step(field.world())


def stepper(module: ModuleType, name: str) -> type:
    """The module's ``Strategy`` class (for a match in simulated time); ValueError if it has none."""
    cls = getattr(module, "Strategy", None)
    if not isinstance(cls, type) or not callable(getattr(cls, "step", None)) or not hasattr(cls, "rate_hz"):
        raise ValueError(f"strategy {name}: a lockstep match needs a class Strategy(field, team) with rate_hz and "
                         "step(world) (see racbot.client.strategy); it has only play(), which runs in real time")
    return cls


def add_strategy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("module", metavar="MODULE", help="the strategy: a module name or a .py file with play(field, team, stop)")
    p.add_argument("--team", required=True, choices=wire.TEAMS, help="the team it plays")
    add_net_args(p)


def main(args: argparse.Namespace) -> int:
    try:
        module = load_strategy(args.module)
    except ValueError as exc:
        print(f"racbot strategy: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        field = Field(net_from_args(args))
    except ConnectionError as exc:
        print(f"racbot strategy: {exc}", file=sys.stderr)
        return 1
    print(f"strategy: {args.module} plays {args.team}", file=sys.stderr, flush=True)
    try:
        module.play(field, args.team, stop)
    finally:
        field.close()
    leave(0)
