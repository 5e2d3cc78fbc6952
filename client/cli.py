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

    if args.rate is not None:
        why = _rate_refusal(args.name, args.rate)
        if why is not None:
            print(f"racbot: scenario {args.name}: {why}", file=sys.stderr)
            return 2

    def progress(message: str) -> None:
        print(f"[{args.name}] {message}", file=sys.stderr, flush=True)

    started = time.perf_counter()
    progress(f"running (seed {args.seed}, plant {args.plant}"
             f"{'' if args.rate is None else f', {args.rate:g} Hz control'}) ...")
    from racbot.sim.plant import PLANTS

    rate = {} if args.rate is None else {"rate_hz": args.rate}
    result = SCENARIOS[args.name](seed=args.seed, progress=progress, plant=PLANTS[args.plant], **rate)
    progress(f"done in {time.perf_counter() - started:.1f} s wall")
    for description, ok in result.checks:
        progress(f"{'PASS' if ok else 'FAIL'}  {description}")
    if args.plot:
        from racbot.sim.plots import plot_result

        path = plot_result(result, args.plot)
        progress(f"figure written to {path}")
    metrics = {k: jsonable(v) for k, v in result.metrics.items()}
    if args.json:
        print(json.dumps({"scenario": result.name, "seed": args.seed, "plant": args.plant, **rate, **metrics,
                          "checks_passed": result.passed}))
    else:
        for key, value in metrics.items():
            print(f"{key:40s} {value}")
    return 0 if result.passed else 1


def _rate_refusal(name: str, rate_hz: float) -> str | None:
    """Why ``racbot scenario NAME --rate HZ`` cannot run, or None."""
    from racbot.server.config import ConfigError
    from racbot.sim.lockstep import Lockstep
    from racbot.sim.scenarios import scenario_config

    if name == "rate-sweep":
        return "rate-sweep runs the battery at 100, 200, 500 and 1000 Hz; it takes no --rate"
    physics = Lockstep.physics_rate_hz
    steps = physics / rate_hz if rate_hz > 0 else 0.0
    if not (steps >= 1 and abs(steps - round(steps)) < 1e-9):
        return f"--rate {rate_hz:g}: the physics steps at {physics:g} Hz, so the rate must divide it (100, 200, 500, 1000 ...)"
    try:
        scenario_config(rate_hz)
    except ConfigError as exc:
        return f"--rate {rate_hz:g}: {exc}"
    return None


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


def _referee(args: argparse.Namespace) -> int:
    from racbot.client.referee import main as referee_main
    return referee_main(args)


def _strategy(args: argparse.Namespace) -> int:
    from racbot.client.strategy import main as strategy_main
    return strategy_main(args)


def _scrimmage(args: argparse.Namespace) -> int:
    from racbot.client.scrimmage import main as scrimmage_main
    return scrimmage_main(args)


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


_EXAMPLES = {
    "racbot": """examples:
  racbot demo                                    a field, a robot a team and the viewer; open the URL it prints
  racbot send blue/0 set-position 0.5 0.3 1.57   command a robot of a running field
  racbot scenario fig3a-setpoint --plot a.png    one of the paper's experiments, in lockstep
  racbot COMMAND --help                          each command's options and examples""",
    "field": """examples:
  racbot field --robots blue:0-2,yellow:0        4 robots on tcp/127.0.0.1:7447
  racbot field --robots blue:0 --listen tcp/127.0.0.1:7500 --vision-noise 0.005""",
    "robot": """examples:
  racbot robot --team blue --id 0                its control loop, wheels on the running field
  racbot robot --team blue --id 0-5              six robots in one process, on one loop
  racbot robot --team blue --id 0 --drive sim    self-contained: its own simulated body, no field""",
    "view": """examples:
  racbot view                                    the field on tcp/127.0.0.1:7447, page on http://127.0.0.1:8080
  racbot view --port 0 --connect tcp/127.0.0.1:7500""",
    "demo": """examples:
  racbot demo                                    blue/0 and yellow/0, viewer on http://127.0.0.1:8080
  racbot demo --robots blue:0-2,yellow:0-2 --port 8090""",
    "router": """examples:
  racbot router --listen tcp/0.0.0.0:7447        a router other machines can reach (you choose to expose it)""",
    "referee": """examples:
  racbot referee                                 start a game on tcp/127.0.0.1:7447: kickoff, goals, 600 s of play
  racbot referee --manual --duration 120         wait for a person's command: racbot send referee FORCE_START
  racbot send referee HALT                       every robot brakes and stays still until the next command""",
    "strategy": """examples:
  racbot strategy examples/strategy_team.py --team blue      one team's strategy on tcp/127.0.0.1:7447
  racbot strategy my_team.play --team yellow --connect tcp/192.168.1.5:7447""",
    "scrimmage": """examples:
  racbot scrimmage                               6 v 6, the example strategies, 120 s, then the summary
  racbot scrimmage --blue 2 --yellow 2 --duration 60 --view --json
  racbot scrimmage --strategy-blue my_team.py --strategy-yellow examples/strategy_trivial.py
  racbot scrimmage --lockstep --seed 3 --json    the same match in simulated time, as fast as the CPU allows""",
    "scenario": """examples:
  racbot scenario                                the list
  racbot scenario fig3b-velocity --plot fig3b.png --json""",
}


def build_parser() -> argparse.ArgumentParser:
    from racbot.wire.net import add_net_args
    from racbot.server.node import add_robot_args
    from racbot.client.demo import add_demo_args
    from racbot.client.referee import add_referee_args
    from racbot.client.scrimmage import add_scrimmage_args
    from racbot.client.secure import add_secure_args
    from racbot.client.strategy import add_strategy_args
    from racbot.client.send import add_send_args
    from racbot.client.viewer import add_view_args
    from racbot.sim.field_node import add_field_args

    parser = argparse.ArgumentParser(prog="racbot", description="RACBOT-RT: control for differential-drive soccer robots",
                                     epilog=_EXAMPLES["racbot"], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"racbot {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    fd = sub.add_parser("field", help="run the simulated field: robots' physics, drives and the camera",
                        epilog=_EXAMPLES["field"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_field_args(fd)
    fd.set_defaults(func=_field)
    rb = sub.add_parser("robot", help="run robots' real-time control loops (one, or several in one process)",
                        epilog=_EXAMPLES["robot"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_robot_args(rb)
    rb.set_defaults(func=_robot)
    add_send_args(sub)
    vw = sub.add_parser("view", help="serve the live web viewer (viser) of a field, on 127.0.0.1 by default",
                        epilog=_EXAMPLES["view"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_view_args(vw)
    vw.set_defaults(func=_view)
    dm = sub.add_parser("demo", help="a simulated field, its robots and the viewer, all on this machine",
                        epilog=_EXAMPLES["demo"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_demo_args(dm)
    dm.set_defaults(func=_demo)
    rf = sub.add_parser("referee", help="run the game: its state for robots and strategies, goals, kickoffs",
                        epilog=_EXAMPLES["referee"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_referee_args(rf)
    rf.set_defaults(func=_referee)
    sg = sub.add_parser("strategy", help="run a team's strategy module (play(field, team, stop)) against a field",
                        epilog=_EXAMPLES["strategy"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_strategy_args(sg)
    sg.set_defaults(func=_strategy)
    sm = sub.add_parser("scrimmage", help="two teams, a ball and a referee on one simulated field, then a summary",
                        epilog=_EXAMPLES["scrimmage"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scrimmage_args(sm)
    sm.set_defaults(func=_scrimmage)
    rt = sub.add_parser("router", help="run a Zenoh router for deployments across machines",
                        epilog=_EXAMPLES["router"], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_net_args(rt, listen_default=True)
    rt.set_defaults(func=_router)
    add_secure_args(sub)
    sc = sub.add_parser("scenario", help="run one of the paper's experiments in lockstep simulation",
                        epilog=_EXAMPLES["scenario"], formatter_class=argparse.RawDescriptionHelpFormatter)
    sc.add_argument("name", nargs="?", help="scenario name (see --list)")
    sc.add_argument("--list", action="store_true", help="list the scenarios")
    sc.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sc.add_argument("--plant", choices=("ideal", "realistic"), default="ideal",
                    help="the simulated robot and camera: the controller's own model (ideal, the default), or "
                         "one with a real robot's errors, slip, delays and vision faults (realistic; sim/plant.py)")
    sc.add_argument("--rate", type=float, metavar="HZ",
                    help="control rate (default: the robot config's, 500 Hz); physics steps at 1 kHz, so "
                         "1000 / HZ must be whole (100, 200, 250, 500, 1000 ...)")
    sc.add_argument("--plot", metavar="FILE.png", help="write a figure like the paper's")
    sc.add_argument("--json", action="store_true", help="print one JSON object of metrics on stdout")
    sc.set_defaults(func=_scenario)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
