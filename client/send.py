"""``racbot send``: one command to a robot (or a team, or the field) from the shell, and its answer.

Built on :mod:`racbot.client.api`; :func:`add_send_args` adds the ``send``
sub-command to the ``racbot`` parser and :func:`send` runs it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import queue
import sys
import time
from typing import Any, Callable

from racbot.client.api import ANSWER_TIMEOUT_S, ConfigRefused, Field, Outcome, Robot, RobotRef
from racbot.client.values import jsonable
from racbot.wire import codec as wire
from racbot.wire.net import add_net_args, net_from_args

ROBOT_NAMES = tuple(f"{team}/{rid}" for team in wire.TEAMS for rid in range(wire.MAX_ROBOT_ID + 1))
DEFAULT_DRIVE_S = 1.0
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

_DESCRIPTION = """\
Send one command and print the answer.  TARGET is a robot (TEAM/ID: blue/0 ... yellow/15)
followed by an ACTION, or one of the field-wide actions `list` and `halt`:

  racbot send list                                   robots alive, one per line
  racbot send wait [TEAM/ID ...] [--timeout S]       until the field answers and each robot is localized
  racbot send halt --team blue | --all               halt a team or every robot
  racbot send referee COMMAND [--at X Y]             the referee's command (HALT, STOP, FORCE_START, ...)
  racbot send referee state                          the referee's game state, as JSON
  racbot send blue/0 set-position X Y [H] [--v-max V] [--wait] [--timeout S]
  racbot send blue/0 set-velocity V ANGLE [--for S] [--ttl S]
  racbot send blue/0 halt
  racbot send blue/0 kick SPEED [--ttl S]            arm the kicker (at most 6.5 m/s)
  racbot send blue/0 dribble on|off
  racbot send blue/0 state                           the next state, as JSON
  racbot send blue/0 config [KEY=VALUE ...]          get or set the running config, as JSON

Exit status: 0 success, 1 rejected or no answer, 2 usage error.
"""


def _options_anywhere() -> argparse.ArgumentParser:
    """The network and timeout options again, for the leaf parsers, so they may also follow the action.

    Their defaults are SUPPRESS: a leaf parser then only sets what was typed
    after the action and never overwrites what was typed before it.
    """
    parent = argparse.ArgumentParser(add_help=False)
    add_net_args(parent)
    _add_answer_timeout(parent)
    for action in parent._actions:  # argparse has no public way to change a group's defaults
        action.default = argparse.SUPPRESS
    return parent


def _add_answer_timeout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--answer-timeout", type=_seconds, default=ANSWER_TIMEOUT_S, metavar="S",
                        help=f"how long to wait for the robot's accepted/rejected answer (default {ANSWER_TIMEOUT_S} s)")


def _seconds(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def add_send_args(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``send`` to the ``racbot`` sub-commands; every leaf sets ``func`` to :func:`send`."""
    parser = subparsers.add_parser("send", help="send a robot a command and print its answer",
                                   description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_net_args(parser)
    _add_answer_timeout(parser)
    anywhere = [_options_anywhere()]
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True)

    lst = targets.add_parser("list", parents=anywhere, help="the robots alive, one per line")
    lst.add_argument("--timeout", type=_seconds, default=1.0, metavar="S", help="liveliness query timeout (default 1 s)")
    lst.set_defaults(func=send, send_action="list")

    wait = targets.add_parser("wait", parents=anywhere,
                              help="wait until the network answers and each robot named is up and localized",
                              description="Wait until the network answers (retrying while it does not), then "
                                          "until each robot named is alive and localized: ready for commands.  "
                                          "e.g. racbot send wait blue/0 yellow/0 --timeout 30")
    wait.add_argument("robots", nargs="*", metavar="TEAM/ID", help="robots to wait for (none: the network only)")
    wait.add_argument("--timeout", type=_seconds, default=30.0, metavar="S", help="give up after S seconds (default 30)")
    wait.set_defaults(func=send, send_action="wait")

    halt = targets.add_parser("halt", parents=anywhere, help="halt a team (--team) or every robot (--all)")
    which = halt.add_mutually_exclusive_group(required=True)
    which.add_argument("--team", choices=wire.TEAMS, help="halt this team's robots")
    which.add_argument("--all", action="store_true", help="halt every robot on the field")
    halt.set_defaults(func=send, send_action="group-halt")

    ref = targets.add_parser("referee", parents=anywhere, help="give the referee a command, or print its game state",
                             description="Give the referee (racbot referee) a command, the SSL game "
                                         "controller's names: " + ", ".join(wire.REFEREE_COMMANDS)
                                         + "; or 'state': print the game state as JSON.  "
                                         "e.g. racbot send referee HALT; racbot send referee BALL_PLACEMENT_BLUE --at 1 0")
    ref.add_argument("command", choices=wire.REFEREE_COMMANDS + ("state",), metavar="COMMAND",
                     help="a referee command, or 'state'")
    ref.add_argument("--at", type=_finite, nargs=2, metavar=("X", "Y"), help="BALL_PLACEMENT_*: where [m]")
    ref.add_argument("--timeout", type=_seconds, default=2.0, metavar="S", help="give up after S seconds (default 2)")
    ref.set_defaults(func=send, send_action="referee")

    # One parser answers to every robot name; it is left out of the help's list of choices.
    robot = targets.add_parser(ROBOT_NAMES[0], aliases=list(ROBOT_NAMES[1:]), prog=f"{parser.prog} TEAM/ID",
                               description="a robot's action")
    actions = robot.add_subparsers(dest="send_action", metavar="ACTION", required=True)

    sp = actions.add_parser("set-position", parents=anywhere, help="drive to (X, Y) [m], heading H [rad]")
    sp.add_argument("x", type=_finite, metavar="X")
    sp.add_argument("y", type=_finite, metavar="Y")
    sp.add_argument("h", type=_finite, nargs="?", metavar="H")
    sp.add_argument("--v-max", type=_seconds, metavar="V", help="speed limit [m/s]")
    sp.add_argument("--wait", action="store_true", help="also wait for the robot to arrive")
    sp.add_argument("--timeout", type=_seconds, default=15.0, metavar="S",
                    help="with --wait: give up after S seconds (default 15)")

    sv = actions.add_parser("set-velocity", parents=anywhere,
                            help="drive at V [m/s] along ANGLE [rad] for a while, then let it time out")
    sv.add_argument("v", type=_finite, metavar="V")
    sv.add_argument("angle", type=_finite, metavar="ANGLE")
    sv.add_argument("--for", dest="for_s", type=_seconds, default=DEFAULT_DRIVE_S, metavar="S",
                    help=f"renew the command for S seconds (default {DEFAULT_DRIVE_S:g}), then stop renewing")
    sv.add_argument("--ttl", type=_seconds, default=wire.DEFAULT_TTL_S, metavar="S",
                    help=f"the command's time to live (default {wire.DEFAULT_TTL_S} s, at most {wire.MAX_TTL_S})")

    hl = actions.add_parser("halt", parents=anywhere, help="brake and hold")

    kk = actions.add_parser("kick", parents=anywhere,
                            help=f"arm the kicker at SPEED [m/s] (at most {wire.KICK_MAX_MPS}): it fires when "
                                 "the ball is at the kicker face")
    kk.add_argument("speed", type=_finite, metavar="SPEED")
    kk.add_argument("--ttl", type=_seconds, default=wire.DEFAULT_KICK_TTL_S, metavar="S",
                    help=f"stay armed at most S seconds (default {wire.DEFAULT_KICK_TTL_S}, at most {wire.MAX_TTL_S})")

    db = actions.add_parser("dribble", parents=anywhere, help="switch the dribbler on or off")
    db.add_argument("on", choices=("on", "off"))

    st = actions.add_parser("state", parents=anywhere, help="print the next state as JSON")
    st.add_argument("--timeout", type=_seconds, default=2.0, metavar="S", help="give up after S seconds (default 2)")

    cf = actions.add_parser("config", parents=anywhere, help="print (or set, then print) the running config as JSON")
    cf.add_argument("changes", nargs="*", metavar="KEY=VALUE", help="e.g. kinematic.k_x_ps=5.0")
    cf.add_argument("--timeout", type=_seconds, default=2.0, metavar="S", help="give up after S seconds (default 2)")

    for leaf in (sp, sv, hl, kk, db, st, cf):
        leaf.set_defaults(func=send)
    return parser


# --- the handler ---------------------------------------------------------------------

class _UsageError(ValueError):
    pass


def send(args: argparse.Namespace) -> int:
    """Run ``racbot send``; returns the exit status.

    Shape: ``racbot send [OPTIONS] TARGET [ACTION] [ARGS] [OPTIONS]``.
    TARGET is a robot name ``TEAM/ID`` followed by its ACTION
    (``set-position``, ``set-velocity``, ``halt``, ``kick``, ``dribble``, ``state``,
    ``config``), or
    a field-wide action on its own: ``list``, ``halt --team T`` / ``halt --all``.
    The network options (``--connect``, ``--prefix``, ...) and
    ``--answer-timeout`` may come before TARGET or after the action.

    Output: commands print the answer on one line (``accepted seq=N: ...``,
    ``rejected seq=N: reason``, ``not accepted seq=N: no answer ...``); a
    group halt prints one such line per robot alive, prefixed by its name;
    ``set-velocity`` also prints the robot's ``timeout`` event once renewing
    stopped; ``state`` and ``config`` print JSON; ``list`` one robot a line.
    Exit status: 0 success, 1 rejected / no answer / nothing alive, 2 usage.
    """
    if getattr(args, "send_action", "") == "wait":
        return _wait(args)
    handler = _HANDLERS.get(getattr(args, "send_action", ""))
    if handler is None:
        print("racbot send: error: TARGET needs an ACTION (see racbot send --help)", file=sys.stderr)
        return EXIT_USAGE
    try:
        with Field(net_from_args(args), answer_timeout=args.answer_timeout) as field:
            return handler(field, args)
    except _UsageError as exc:
        print(f"racbot send: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ConnectionError as exc:
        print(f"racbot send: {exc}", file=sys.stderr)
        return EXIT_FAILED


def _wait(args: argparse.Namespace) -> int:
    """``racbot send wait``: join the network (retrying), then wait for each robot to be localized."""
    deadline = time.monotonic() + args.timeout
    try:
        refs = [RobotRef.parse(name) for name in args.robots]
    except ValueError as exc:
        print(f"racbot send: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    net = net_from_args(args)
    while True:
        try:
            field = Field(net, answer_timeout=args.answer_timeout)
            break
        except ConnectionError as exc:
            if time.monotonic() >= deadline:
                print(f"racbot send: nothing answered within {args.timeout:g} s: {exc}", file=sys.stderr)
                return EXIT_FAILED
            time.sleep(0.2)  # the field is still starting
    with field:
        print(f"network: answers at {', '.join(net.connect or net.listen)}", flush=True)
        for ref in refs:
            robot, last = field.robot(ref.team, ref.id), "no state yet (is its `racbot robot` running?)"
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    print(f"racbot send: {ref} not ready after {args.timeout:g} s: {last}", file=sys.stderr)
                    return EXIT_FAILED
                try:
                    state = robot.wait_state(min(remaining, 1.0))
                except TimeoutError:
                    continue
                if state.localized:
                    print(f"{ref}: ready ({state.mode}, localized)", flush=True)
                    break
                last = "alive but not localized yet (no vision of it)"
    return EXIT_OK


def _robot(field: Field, args: argparse.Namespace) -> Robot:
    ref = RobotRef.parse(args.target)
    return field.robot(ref.team, ref.id)


def _print_outcome(outcome: Outcome, prefix: str = "") -> int:
    print(f"{prefix}{outcome}", flush=True)
    return EXIT_OK if outcome.accepted and outcome.arrived is not False else EXIT_FAILED


def _list(field: Field, args: argparse.Namespace) -> int:
    refs = field.robots(args.timeout)
    for ref in refs:
        print(ref)
    if not refs:
        print("no robot alive", file=sys.stderr)
    return EXIT_OK if refs else EXIT_FAILED


def _referee(field: Field, args: argparse.Namespace) -> int:
    if args.command == "state":
        state = field.game(timeout=args.timeout)
        if state is None:
            print(f"no game state within {args.timeout:g} s (is racbot referee running?)", file=sys.stderr)
            return EXIT_FAILED
        print(json.dumps(wire.unpack(state.encode(), wire.MAX_COMMAND_BYTES)))  # as on the wire
        return EXIT_OK
    placement = tuple(args.at) if args.at is not None else None
    return _print_outcome(field.referee(args.command, placement, timeout=args.timeout))  # type: ignore[arg-type]


def _group_halt(field: Field, args: argparse.Namespace) -> int:
    refs = [ref for ref in field.robots() if args.all or ref.team == args.team]
    inbox: queue.SimpleQueue[tuple[RobotRef, wire.Event]] = queue.SimpleQueue()
    for ref in refs:  # listen before sending, so no answer slips past
        field.robot(ref.team, ref.id).on_event(_tagged(inbox, ref))
    seq = field.next_seq()
    if args.all:
        field.halt_all(seq)
    else:
        field.team(args.team).halt(seq)
    answers: dict[RobotRef, wire.Event] = {}
    deadline = time.monotonic() + field.answer_timeout
    while len(answers) < len(refs) and (remaining := deadline - time.monotonic()) > 0:
        try:
            ref, event = inbox.get(timeout=remaining)
        except queue.Empty:
            break
        if event.seq == seq and event.kind in ("accepted", "rejected"):
            answers.setdefault(ref, event)
    if not refs:
        print(f"sent halt seq={seq}; no robot alive to answer", flush=True)
        return EXIT_FAILED
    status = EXIT_OK
    for ref in refs:
        event = answers.get(ref)
        outcome = (Outcome(event.kind == "accepted", event.reason, seq, None, event) if event is not None else
                   Outcome(False, f"no answer from {ref} within {field.answer_timeout:.1f} s", seq))
        status = max(status, _print_outcome(outcome, prefix=f"{ref} "))
    return status


def _tagged(inbox: queue.SimpleQueue[tuple[RobotRef, wire.Event]], ref: RobotRef) -> Callable[[wire.Event], None]:
    return lambda event: inbox.put((ref, event))


def _set_position(field: Field, args: argparse.Namespace) -> int:
    outcome = _robot(field, args).set_position(args.x, args.y, args.h, v_max=args.v_max, wait=args.wait,
                                               timeout=args.timeout)
    return _print_outcome(outcome)


def _set_velocity(field: Field, args: argparse.Namespace) -> int:
    if args.ttl > wire.MAX_TTL_S:
        raise _UsageError(f"--ttl must be at most {wire.MAX_TTL_S} s")
    robot = _robot(field, args)
    events: queue.SimpleQueue[wire.Event] = queue.SimpleQueue()
    robot.on_event(events.put)
    outcome = robot.set_velocity(args.v, args.angle, ttl=args.ttl, renew=True)
    if _print_outcome(outcome) != EXIT_OK:
        return EXIT_FAILED
    # Drive for --for seconds, watching the events: the robot may turn to another sender's command.
    stop_at = time.monotonic() + args.for_s
    while (remaining := stop_at - time.monotonic()) > 0:
        try:
            event = events.get(timeout=remaining)
        except queue.Empty:
            break
        if not robot.renewing:
            print(f"renewing stopped early by {event.kind} seq={event.seq}: {event.reason}", flush=True)
            return EXIT_FAILED
    robot.cancel_velocity()
    deadline = time.monotonic() + args.ttl + field.answer_timeout
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            event = events.get(timeout=remaining)
        except queue.Empty:
            break
        if event.kind == "timeout":
            print(f"timeout: {event.reason}" if event.reason else "timeout", flush=True)
            return EXIT_OK
    print(f"no timeout event from {robot.ref} within {args.ttl + field.answer_timeout:.1f} s of the last renewal",
          flush=True)
    return EXIT_FAILED


def _halt(field: Field, args: argparse.Namespace) -> int:
    return _print_outcome(_robot(field, args).halt())


def _kick(field: Field, args: argparse.Namespace) -> int:
    return _print_outcome(_robot(field, args).kick(args.speed, ttl=args.ttl))


def _dribble(field: Field, args: argparse.Namespace) -> int:
    return _print_outcome(_robot(field, args).dribble(args.on == "on"))


def _state(field: Field, args: argparse.Namespace) -> int:
    robot = _robot(field, args)
    try:
        state = robot.wait_state(args.timeout)
    except TimeoutError as exc:
        print(exc, file=sys.stderr)
        return EXIT_FAILED
    print(json.dumps(jsonable(dataclasses.asdict(state))), flush=True)
    return EXIT_OK


def parse_config_value(text: str) -> float | int | bool:
    """``true``/``false``, an integer or a finite float, as typed after ``KEY=``."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return int(lowered)
    except ValueError:
        pass
    try:
        value = float(lowered)
    except ValueError:
        raise _UsageError(f"config value must be a number, true or false, got {text!r}") from None
    if not math.isfinite(value):
        raise _UsageError(f"config value must be finite, got {text!r}")
    return value


def _parse_changes(items: list[str]) -> dict[str, float | int | bool]:
    changes: dict[str, float | int | bool] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or "." not in key or not text:
            raise _UsageError(f"config changes are written section.key=value, got {item!r}")
        changes[key.strip()] = parse_config_value(text)
    return changes


def _config(field: Field, args: argparse.Namespace) -> int:
    changes = _parse_changes(args.changes)
    robot = _robot(field, args)
    try:
        if not changes:
            print(json.dumps(jsonable(robot.get_config(args.timeout)), sort_keys=True, indent=2), flush=True)
            return EXIT_OK
        outcome = robot.set_config(changes, args.timeout)
        reply: dict[str, Any] = {"ok": outcome.accepted, "reason": outcome.reason}
        if outcome.accepted:
            reply["config"] = jsonable(robot.get_config(args.timeout))
    except (TimeoutError, ConfigRefused) as exc:
        print(exc, file=sys.stderr)
        return EXIT_FAILED
    print(json.dumps(reply, sort_keys=True, indent=2), flush=True)
    return EXIT_OK if outcome.accepted else EXIT_FAILED


_HANDLERS: dict[str, Callable[[Field, argparse.Namespace], int]] = {
    "list": _list,
    "referee": _referee,
    "group-halt": _group_halt,
    "set-position": _set_position,
    "set-velocity": _set_velocity,
    "halt": _halt,
    "kick": _kick,
    "dribble": _dribble,
    "state": _state,
    "config": _config,
}
