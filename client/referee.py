"""The referee (``racbot referee``): the game's state on the network, after the SSL game controller.

:class:`RefereeNode` runs a :class:`racbot.client.game.Game` (the rules, sans I/O):

    vision/* (balls) --> [Game, updated 40 times a second] --> referee        (GameState, 40 Hz)
    referee/cmd (a person, a page) --(query: answered)-->  |  --> sim/ball/place (the simulated hand)
                                                           `--> setPosition to every robot (kickoff places)

Robots obey the game state themselves (HALT, STOP, a silent referee: see
``wire.commands.game_rule``); strategies read it from the same key.  The
referee places the ball by teleporting it (``sim/ball/place``: the simulated
field) and the robots for a kickoff by setPosition through the client library.
Units: metres, seconds; the Game's clock is monotonic, stamps on the wire UNIX.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable

import zenoh

from racbot.client.api import Field
from racbot.client.game import KICKOFF_MAX_S, Action, Game, kickoff_places
from racbot.client.values import RobotRef, leave, log
from racbot.server.config import DIVISIONS
from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, add_net_args, command_publisher, net_from_args, stream_publisher

PUBLISH_HZ = 40.0  # the SSL game controller sends about 40 a second
PLACED_M = 0.10    # a robot within this of its kickoff place ...
PLACED_MPS = 0.05  # ... and slower than this is in place
BALL_SEEN_S = 0.5  # a ball not seen for this long is not judged
PLACE_AGAIN_S = 1.0  # during a kickoff's preparation, a robot neither in place nor on its way is sent again this often


def game_state(game: Game, wall_offset_s: float) -> wire.GameState:
    """The message of ``game`` now, its times moved onto UNIX seconds by ``wall_offset_s``."""
    return wire.GameState(game.last_s + wall_offset_s, game.stage, game.command, game.counter,
                          game.command_s + wall_offset_s, (game.score["blue"], game.score["yellow"]),
                          game.time_left, game.blue_on_positive_half, game.placement, game.next_command)


class Placer:
    """The referee's hands for a kickoff: the robots sent to their places, and whether all are there.

    It works through the client library's surface only (``field.robots()``,
    ``field.robot(team, id).state`` and ``.send_position``), so the same
    code places the robots on a network (:class:`RefereeNode`) and in a
    lockstep match (``racbot.client.match``).
    """

    def __init__(self, field: Any, game: Game, lock: threading.Lock | None = None) -> None:
        self.field, self.game = field, game
        self._lock = lock or threading.Lock()  # the game's, when another thread changes it
        self.places: dict[RobotRef, tuple[float, float, float]] = {}
        self._counter: int | None = None  # the game's counter of the command they were placed for

    def in_place(self) -> bool:
        places = self.places
        return bool(places) and all(self._placed(ref, x, y) for ref, (x, y, _h) in places.items())

    def _placed(self, ref: RobotRef, x: float, y: float) -> bool:
        st = self.field.robot(ref.team, ref.id).state
        return st is not None and math.hypot(st.pose[0] - x, st.pose[1] - y) <= PLACED_M and abs(st.vel[0]) <= PLACED_MPS

    def kickoff(self, kicking: str, stop: threading.Event | None = None) -> None:
        with self._lock:
            counter = self.game.counter
        places = self._places(self.field.robots(timeout=0.5), kicking)
        self.places, self._counter = places, counter
        for ref, (x, y, h) in places.items():  # not waiting for each answer: the states say when all are there
            if stop is not None and stop.is_set():
                return
            self.field.robot(ref.team, ref.id).send_position(x, y, h)

    def _places(self, robots: list[RobotRef], kicking: str) -> dict[RobotRef, tuple[float, float, float]]:
        """The kickoff places of ``robots``, shared out from where they are now (``kickoff_places``'s ``at``)."""
        at = {}
        for ref in robots:
            st = self.field.robot(ref.team, ref.id).state
            if st is not None:
                at[ref] = (st.pose[0], st.pose[1])
        return kickoff_places(self.game.field, robots, kicking, self.game.blue_on_positive_half, at)

    def place_again(self, stop: threading.Event | None = None) -> None:
        """While a kickoff is prepared, send again each robot neither in place nor on its way there.

        A send can be lost (the network drops under congestion), a robot can
        start late or miss the liveliness query, and a strategy can override
        the placement: the kickoff then waits for them all the same.  The places
        are shared out again from where the robots are: two that passed each
        other on the way, and so would block each other head on, swap places.
        """
        with self._lock:
            command, counter = self.game.command, self.game.counter
        if not command.startswith("PREPARE_KICKOFF") or (stop is not None and stop.is_set()):
            return
        kicking = command.removeprefix("PREPARE_KICKOFF_").lower()
        if counter != self._counter or not self.places:  # not placed for this command yet, or no robot seen
            self.kickoff(kicking, stop)
            return
        if not self.in_place():
            self.places = self._places(list(self.places), kicking)
        for ref, (x, y, h) in self.places.items():
            robot = self.field.robot(ref.team, ref.id)
            st = robot.state
            on_its_way = (st is not None and st.target is not None
                          and math.hypot(st.target[0] - x, st.target[1] - y) < 1e-3)
            if not on_its_way and not self._placed(ref, x, y):
                robot.send_position(x, y, h)


class RefereeNode:
    """A :class:`Game` on a field's network; :meth:`run` until ``stop`` is set."""

    def __init__(self, net: NetConfig, game: Game, *, auto_start: bool = True, rate_hz: float = PUBLISH_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.game = game
        self.field = Field(net)
        self.keys = self.field.keys
        self._clock = clock
        self._period_s = 1.0 / rate_hz
        self._lock = threading.Lock()  # the game: the loop and the query callback
        self._pub_lock = threading.Lock()
        self.stop = threading.Event()
        self._ball: tuple[float, float, float] | None = None  # (x, y, seen at) of the best ball
        self.placer = Placer(self.field, game, self._lock)
        self._actions: queue.SimpleQueue[Action | None] = queue.SimpleQueue()
        self.bad_messages = 0
        session = self.field.session
        self._pub = stream_publisher(session, self.keys.referee(), realtime=True)
        self._place_pub = command_publisher(session, self.keys.sim_ball_place())
        self._subs = [session.declare_subscriber(self.keys.vision("*"), self._on_vision)]
        self._queryable = session.declare_queryable(self.keys.referee_command(), self._on_command)
        self._worker = threading.Thread(target=self._act, name="racbot-referee-actions", daemon=True)
        self._worker.start()
        if auto_start:
            with self._lock:
                game.start(clock())

    # -- Zenoh callbacks -------------------------------------------------------------------

    def _on_vision(self, sample: zenoh.Sample) -> None:
        try:
            frame = wire.VisionFrame.decode(sample.payload.to_bytes())
        except wire.DecodeError:
            self.bad_messages += 1
            return
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"referee: vision callback failed: {exc!r}", file=sys.stderr)
            return
        if frame.balls:
            best = max(frame.balls, key=lambda b: b.conf)
            self._ball = (best.x, best.y, self._clock())

    def _on_command(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                command, placement = wire.decode_referee_command(payload)
                with self._lock:
                    actions = self.game.order(self._clock(), command, placement)
                    state = game_state(self.game, self._wall_offset())
                ok, reason = True, f"{command} given (counter {state.counter})"
            except (wire.DecodeError, ValueError) as exc:
                with self._lock:
                    state = game_state(self.game, self._wall_offset())
                ok, reason, actions = False, str(exc), []
            for action in actions:
                self._actions.put(action)
            query.reply(query.key_expr, wire.encode_referee_reply(ok, reason, state))
            self._publish(state)  # at once: a HALT need not wait for the next beat
        except Exception as exc:
            print(f"referee: command callback failed: {exc!r}", file=sys.stderr)

    # -- the loop ----------------------------------------------------------------------

    def _wall_offset(self) -> float:
        return time.time() - self._clock()

    def _publish(self, state: wire.GameState) -> None:
        with self._pub_lock:  # the loop and a command's answer publish from two threads
            self._pub.put(state.encode())

    def step(self) -> wire.GameState:
        now = self._clock()
        ball = self._ball
        seen = None if ball is None or now - ball[2] > BALL_SEEN_S else (ball[0], ball[1])
        in_place = self.placer.in_place()
        with self._lock:
            actions = self.game.update(now, seen, in_place)
            state = game_state(self.game, self._wall_offset())
        for action in actions:
            self._actions.put(action)
        self._publish(state)
        return state

    def run(self) -> None:
        next_s = time.monotonic()
        failures = 0
        while not self.stop.is_set():
            try:
                self.step()
            except Exception:  # a bug: said, counted, and the game goes on (robots fall back to STOP meanwhile)
                failures += 1
                if failures <= 3:
                    log.exception("referee: a step failed")
                    traceback.print_exc()
            next_s += self._period_s
            delay = next_s - time.monotonic()
            if delay < -self._period_s:
                next_s = time.monotonic()  # fell behind: start afresh, no burst
            self.stop.wait(max(0.0, delay))

    def _act(self) -> None:
        """Carry out the game's actions off the loop: a setPosition waits for its robot's answer."""
        while True:
            try:
                action = self._actions.get(timeout=PLACE_AGAIN_S)
            except queue.Empty:
                try:
                    self.placer.place_again(self.stop)
                except Exception:
                    log.exception("referee: placing the robots again failed")
                continue
            if action is None:
                return
            try:
                if action.kind == "place_ball" and action.at is not None:
                    self._ball = None  # the old sighting is not where the ball is now
                    self._place_pub.put(wire.PlaceBall(action.at).encode())
                elif action.kind == "kickoff" and action.team is not None:
                    self.placer.kickoff(action.team, self.stop)
            except Exception:
                log.exception("referee: %s failed", action)

    def close(self) -> None:
        """Stop taking commands and frames, finish the actions, then undeclare (after :meth:`run` returned)."""
        self.stop.set()
        self._queryable.undeclare()  # no callback publishes after this
        for sub in self._subs:
            sub.undeclare()
        self._actions.put(None)
        self._worker.join(timeout=5.0)
        with self._pub_lock:
            # A clean end: robots obey no referee again (a dead one leaves its last word).  Reliable and
            # blocking, unlike the state stream: this one sample must not be dropped under congestion.
            self.field.session.delete(self.keys.referee(), congestion_control=zenoh.CongestionControl.BLOCK,
                                      priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self._pub.undeclare()
        self._place_pub.undeclare()
        self.field.close()


# --- racbot referee -------------------------------------------------------------------------

def add_referee_args(p: argparse.ArgumentParser) -> None:
    add_net_args(p)
    p.add_argument("--duration", type=float, default=600.0, metavar="S",
                   help="the game's length in seconds of play (default 600; the clock stops during HALT)")
    p.add_argument("--division", choices=tuple(DIVISIONS), default="B",
                   help="the SSL field: A (12 x 9 m, goals 1.8 m) or B (9 x 6 m, goals 1 m; the default)")
    p.add_argument("--kickoff-wait", type=float, default=KICKOFF_MAX_S, metavar="S",
                   help=f"start a kickoff after S seconds even if robots are not in place (default {KICKOFF_MAX_S:g})")
    p.add_argument("--blue-positive", action="store_true", help="blue defends the goal at +x (default: yellow)")
    p.add_argument("--manual", action="store_true",
                   help="do not start the game: HALT until a person's command (racbot send referee ...)")
    p.add_argument("--json", action="store_true", help="print the summary at the end as one JSON object")
    p.add_argument("--hold-at-end", action="store_true",
                   help="when the game is over, keep its final HALT in force until this process is stopped "
                        "(by default the referee then ends, and robots obey no referee again)")


def main(args: argparse.Namespace) -> int:
    if not (args.duration > 0 and args.kickoff_wait > 0):
        print("racbot referee: --duration and --kickoff-wait must be > 0 s", file=sys.stderr)
        return 2
    game = Game(DIVISIONS[args.division], args.duration, time.monotonic(), blue_on_positive_half=args.blue_positive,
                kickoff_max_s=args.kickoff_wait)
    try:
        node = RefereeNode(net_from_args(args), game, auto_start=not args.manual)
    except ConnectionError as exc:
        print(f"referee: {exc}", file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, lambda *_: node.stop.set())
    print(f"referee: {'waiting for a command' if args.manual else 'the game starts'}; "
          f"{args.duration:g} s of play; commands on {node.keys.referee_command()}", file=sys.stderr, flush=True)
    thread = threading.Thread(target=node.run, name="racbot-referee", daemon=True)
    try:
        thread.start()
        while thread.is_alive() and not node.stop.is_set():
            if game.stage == "POST_GAME" and game.command == "HALT" and not args.hold_at_end:
                break
            thread.join(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        node.stop.set()
        thread.join(5.0)  # the loop's last publication done before its publisher goes
        node.close()
    summary = game.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        goals = ", ".join(f"{g['team']} {g['time']:.1f} s" for g in summary["goals"]) or "none"  # type: ignore
        print(f"referee: blue {game.score['blue']} : {game.score['yellow']} yellow; goals: {goals}; "
              f"kickoffs {game.kickoffs} ({game.kickoffs_reached} with every robot in place)")
    leave(0)
