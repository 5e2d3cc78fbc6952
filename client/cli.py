"""The ``racbot`` command.

- ``racbot scenario NAME [--seed N] [--plot FILE.png] [--json]`` runs one of
  the paper's experiments in lockstep simulation (``--list`` lists them);
  progress goes to stderr, ``--json`` prints one JSON object on stdout.
- ``racbot field``, ``racbot robot``, ``racbot send``, ``racbot router``: the
  networked system (see protocol.md and README.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Sequence


def _scenario(args: argparse.Namespace) -> int:
    from racbot.client.values import jsonable
    from racbot.sim.scenarios import SCENARIOS

    if args.list or args.name is None:
        for name, fn in SCENARIOS.items():
            doc = (fn.__doc__ or "").strip().splitlines()[0]
            print(f"{name:18s} {doc}")
        return 0
    if args.name not in SCENARIOS:
        print(f"racbot: unknown scenario {args.name!r}; known: {', '.join(SCENARIOS)}", file=sys.stderr)
        return 2

    def progress(message: str) -> None:
        print(f"[{args.name}] {message}", file=sys.stderr, flush=True)

    started = time.perf_counter()
    progress(f"running (seed {args.seed}) ...")
    result = SCENARIOS[args.name](seed=args.seed, progress=progress)
    progress(f"done in {time.perf_counter() - started:.1f} s wall")
    for description, ok in result.checks:
        progress(f"{'PASS' if ok else 'FAIL'}  {description}")
    if args.plot:
        from racbot.sim.plots import plot_result

        path = plot_result(result, args.plot)
        progress(f"figure written to {path}")
    metrics = {k: jsonable(v) for k, v in result.metrics.items()}
    if args.json:
        print(json.dumps({"scenario": result.name, "seed": args.seed, **metrics,
                          "checks_passed": result.passed}))
    else:
        for key, value in metrics.items():
            print(f"{key:40s} {value}")
    return 0 if result.passed else 1


def _robot(args: argparse.Namespace) -> int:
    from racbot.server.node import main as robot_main
    return robot_main(args)


def _field(args: argparse.Namespace) -> int:
    from racbot.sim.field_node import main as field_main
    return field_main(args)


def _view(args: argparse.Namespace) -> int:
    from racbot.client.viewer import main as view_main
    return view_main(args)


def _demo(args: argparse.Namespace) -> int:
    from racbot.client.demo import main as demo_main
    return demo_main(args)


def _router(args: argparse.Namespace) -> int:
    import signal
    import threading

    from racbot.wire.net import net_from_args, open_session
    net = net_from_args(args, listen_default=True, mode="router")
    session = open_session(net)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"router: listening on {', '.join(net.listen) or '(config file)'}", file=sys.stderr, flush=True)
    stop.wait()
    session.close()
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("racbot-rt")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    from racbot.wire.net import add_net_args
    from racbot.server.node import add_robot_args
    from racbot.client.demo import add_demo_args
    from racbot.client.send import add_send_args
    from racbot.client.viewer import add_view_args
    from racbot.sim.field_node import add_field_args

    parser = argparse.ArgumentParser(prog="racbot", description="RACBOT-RT: control for differential-drive soccer robots")
    parser.add_argument("--version", action="version", version=f"racbot {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    fd = sub.add_parser("field", help="run the simulated field: robots' physics, drives and the camera")
    add_field_args(fd)
    fd.set_defaults(func=_field)
    rb = sub.add_parser("robot", help="run one robot's real-time control loop")
    add_robot_args(rb)
    rb.set_defaults(func=_robot)
    add_send_args(sub)
    vw = sub.add_parser("view", help="serve the live web viewer (viser) of a field, on 127.0.0.1 by default")
    add_view_args(vw)
    vw.set_defaults(func=_view)
    dm = sub.add_parser("demo", help="a simulated field, its robots and the viewer, all on this machine")
    add_demo_args(dm)
    dm.set_defaults(func=_demo)
    rt = sub.add_parser("router", help="run a Zenoh router for deployments across machines")
    add_net_args(rt, listen_default=True)
    rt.set_defaults(func=_router)
    sc = sub.add_parser("scenario", help="run one of the paper's experiments in lockstep simulation")
    sc.add_argument("name", nargs="?", help="scenario name (see --list)")
    sc.add_argument("--list", action="store_true", help="list the scenarios")
    sc.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sc.add_argument("--plot", metavar="FILE.png", help="write a figure like the paper's")
    sc.add_argument("--json", action="store_true", help="print one JSON object of metrics on stdout")
    sc.set_defaults(func=_scenario)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
