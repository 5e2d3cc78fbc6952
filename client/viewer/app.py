"""``racbot view``: the viser server, its Zenoh wiring and the render thread.

::

    Zenoh threads ──store──> Telemetry <──read── render thread (≤ render_hz) ──> viser scene + GUI
      (robots' states/events via racbot.client.api.Field, vision/*, sim/*/truth, sim/alive)
    GUI callbacks ──> command pool ──> Field / Robot (Outcome) ──> Telemetry.answer ──> "last answer"
                  └─> ReplayRunner thread ──> Field / Robot, sim/disturb

Zenoh callbacks only store; only the render thread draws, and it re-sends
only what changed: robot poses at ``render_hz`` (default 20 Hz), dots at
``DOTS_HZ``, tracks (the recent ones and the replays') at ``TRACK_HZ``,
panels and plots a few times a second.
What the controls do (every command through :mod:`racbot.client.api`,
disturbances as ``wire.Disturb`` on ``sim/disturb``, steering by clicking)
is :mod:`racbot.client.viewer.commands`.

:class:`Viewer` starts everything (``Viewer(net, port=0)`` for a free port,
``.url``, ``.close()``); :func:`main` runs it until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable

import viser
import zenoh

from racbot.wire import codec as wire
from racbot.client.api import Field, RobotRef
from racbot.wire.net import NetConfig, command_publisher, net_from_args, open_session
from racbot.client.viewer.options import DEFAULT_PORT, DEFAULT_RENDER_HZ, claim_port, exposure_warning
from racbot.client.viewer.commands import Commands
from racbot.client.viewer.model import Telemetry
from racbot.client.viewer.panels import Panels, field_table, robot_status
from racbot.client.viewer.scene import (DIVISION_GEOMETRY, BallGlyph, FieldGeometry, RobotGlyph, configure_camera,
                                        draw_coverage, draw_field)

log = logging.getLogger("racbot.viewer")

DOTS_HZ = 10.0
TRACK_HZ = 5.0
PANEL_HZ = 4.0
PLOT_HZ = 5.0
# After each render the render thread waits at least this many periods, so viser's sender gets
# to send what the render changed (it sends nothing while the render's atomic block is open).
SEND_GAP_PERIODS = 0.5
# A render that has not finished for this long is logged with the render thread's stack (s).
RENDER_STALL_WARN_S = 10.0


def render_loop(server: viser.ViserServer, period_s: float, stop: threading.Event,
                scene: Callable[[float], None], panels: Callable[[float], None],
                done: list[float] | None = None) -> None:
    """Render every ``period_s`` until ``stop``: ``scene(now)`` in one atomic block, then ``panels(now)``.

    viser sends a page nothing while an atomic block is open, so after each render the loop
    waits at least ``SEND_GAP_PERIODS`` of a period, tells viser to send at once and wakes its
    senders (:func:`wake_senders`).  Renders back to back (each longer than a period on a
    loaded machine) starved every page of every update for as long as the load lasted: the
    page froze, connected and without an error.
    A render that falls behind skips frames rather than bursting.  ``done[0]``: when the render
    under way started, set after the previous one and its wait (for :func:`watch_render`).
    """
    deadline = time.monotonic()
    while not stop.is_set():
        if done is not None:
            done[0] = time.monotonic()
        try:
            now = time.monotonic()
            with server.atomic():  # the scene's changes reach a page together
                scene(now)
            server.flush()
            panels(now)
        except Exception:
            log.exception("rendering failed")
        wake_senders(server)
        deadline += period_s
        now = time.monotonic()
        if now - deadline > period_s:
            deadline = now
        stop.wait(max(period_s * SEND_GAP_PERIODS, deadline - now))


def wake_senders(server: Any) -> None:
    """Wake viser's senders from their own event loop: a lost wake-up then costs a page one render.

    viser (1.1.1) wakes a page's sender by setting an ``asyncio.Event`` from whichever thread
    queues a message, and ``asyncio.Event`` is not thread-safe.  A ``set()`` that lands between
    the sender's check and its wait leaves the event set and the sender asleep; every later
    ``set()`` is then a no-op, and every page (the broadcast buffer is shared) gets nothing more,
    connected and without an error, until another page connects.  Beside a 3 v 3 demo: not one
    byte in 20 s while the render thread ran.  Here each set event is cleared and set again on
    the loop's own thread, which wakes whoever waits on it.  Without the viser internals this
    reaches for (another viser), it does nothing.
    """
    loop = getattr(server, "get_event_loop", lambda: None)()
    websock = getattr(server, "_websock_server", None)
    if loop is None or websock is None:
        return

    def rewake() -> None:
        clients = getattr(websock, "_client_state_from_id", {}).values()
        buffers = [getattr(websock, "_broadcast_buffer", None), *(getattr(c, "message_buffer", None) for c in clients)]
        for event in (getattr(b, "message_event", None) for b in buffers):
            if event is not None and event.is_set():
                event.clear()
                event.set()

    try:
        loop.call_soon_threadsafe(rewake)
    except RuntimeError:  # the server has stopped: nothing left to wake
        pass


def watch_render(thread: threading.Thread, done: list[float], stop: threading.Event,
                 stall_s: float = RENDER_STALL_WARN_S) -> None:
    """Until ``stop``: warn, with the render thread's stack, once a render has not finished for ``stall_s``.

    A stuck render freezes every page without an error; the warning says where it is stuck
    (once a stall; again after a render has finished).
    """
    warned = False
    while not stop.wait(stall_s / 4):
        late = time.monotonic() - done[0]
        if late < stall_s:
            warned = False
        elif not warned:
            warned = True
            frame = sys._current_frames().get(thread.ident or -1)
            where = "".join(traceback.format_stack(frame)) if frame is not None else "(the thread has ended)\n"
            log.warning("render stuck for %.0f s (the pages show nothing new meanwhile); the render thread is at:\n%s",
                        late, where.rstrip())


class Viewer:
    """The web viewer of one field's network, serving ``http://host:port`` until :meth:`close`.

    ``net``: where to join (as every ``racbot`` process); ``port`` 0 picks a
    free one; ``geometry``: the field drawn; ``render_hz``: scene updates per
    second at most.  Raises ConnectionError when the network cannot be joined.
    ``telemetry`` holds what was received, ``commands`` what the controls do.
    """

    def __init__(self, net: NetConfig, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 geometry: FieldGeometry | None = None, render_hz: float = DEFAULT_RENDER_HZ,
                 port_fallback: bool = False) -> None:
        if not render_hz > 0:
            raise ValueError(f"render rate must be > 0 Hz, got {render_hz!r}")
        port = claim_port(host, port, port_fallback)  # before anything starts: a taken port fails at once
        self.geometry = geometry or FieldGeometry()
        self.telemetry = Telemetry()
        self._period_s = 1.0 / render_hz
        self._stop = threading.Event()
        self._closed = False
        self._zenoh_entities: list[Any] = []
        self.field = Field(net)
        self.keys = self.field.keys
        try:
            # A second session for what the client library does not carry:
            # vision frames, ground truth, the field's liveliness, disturbances.
            self.session = open_session(net)
        except BaseException:
            self.field.close()
            raise
        try:
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
            if self.server.get_port() != port:  # taken in between: viser moved on by itself
                self.server.stop()
                raise OSError(f"cannot serve on {host}:{port}: it was taken while the viewer started")
        except BaseException:
            self.session.close()
            self.field.close()
            raise
        self._glyphs: dict[RobotRef, RobotGlyph] = {}
        self._attached: set[RobotRef] = set()
        self._alive_n = -1
        self._ball: BallGlyph | None = None
        self._ball_n = 0
        self._coverage_n = 0
        self._answer_n = 0
        self._replay_n = -1
        self._due = {"dots": 0.0, "track": 0.0, "panel": 0.0, "plot": 0.0}
        self._disturb_pub = command_publisher(self.session, self.keys.sim_disturb())
        self._zenoh_entities.append(self._disturb_pub)
        self.panels = self._build_page()
        self.commands = Commands(self.field, self.telemetry, self.panels, self.geometry,
                                 lambda msg: self._disturb_pub.put(msg.encode()))
        self.commands.connect(self.server)
        self._subscribe()
        self._render_done = [time.monotonic()]
        self._thread = threading.Thread(target=self._render_loop, name="racbot-viewer-render", daemon=True)
        self._thread.start()
        self._watchdog = threading.Thread(target=watch_render, args=(self._thread, self._render_done, self._stop),
                                          name="racbot-viewer-render-watch", daemon=True)
        self._watchdog.start()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop replays, renewals, the render thread, the web server and both sessions (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.commands.close()
        self._stop.set()
        self._thread.join(5.0)
        for entity in self._zenoh_entities:
            try:
                entity.undeclare()
            except Exception:  # already gone with its session
                pass
        self.session.close()
        self.field.close()
        self.server.stop()

    # --- page and wiring ----------------------------------------------------------------

    def _build_page(self) -> Panels:
        scene = self.server.scene
        scene.set_up_direction("+z")
        # A view from above needs no image-based lighting; the environment map
        # costs a software-rendered browser (headless, no GPU) seconds a frame.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        draw_field(scene, self.geometry)
        configure_camera(self.server, self.geometry)
        return Panels(self.server)

    def _subscribe(self) -> None:
        tel, keys, s = self.telemetry, self.keys, self.session

        def guarded(decode: Callable[[bytes], Any], store: Callable[[Any], None]) -> Callable[[zenoh.Sample], None]:
            def callback(sample: zenoh.Sample) -> None:  # a Zenoh thread: store and return
                try:
                    store(decode(sample.payload.to_bytes()))
                except Exception as exc:
                    log.debug("dropped a sample on %s: %s", sample.key_expr, exc)
            return callback

        def on_sim_alive(sample: zenoh.Sample) -> None:
            tel.set_sim_alive(sample.kind == zenoh.SampleKind.PUT)

        def on_game(sample: zenoh.Sample) -> None:  # a Zenoh thread: store and return
            try:
                tel.game = None if sample.kind == zenoh.SampleKind.DELETE else wire.GameState.decode(
                    sample.payload.to_bytes())
            except Exception as exc:
                log.debug("dropped a game state: %s", exc)

        self._zenoh_entities += [
            s.declare_subscriber(keys.vision("*"), guarded(wire.VisionFrame.decode, tel.add_frame)),
            s.declare_subscriber(keys.all_truth(), guarded(wire.Truth.decode, tel.add_truth)),
            s.declare_subscriber(keys.sim_ball_truth(), guarded(wire.BallTruth.decode, tel.add_ball)),
            s.declare_subscriber(keys.referee(), on_game),
            s.liveliness().declare_subscriber(keys.sim_alive(), on_sim_alive, history=True),
        ]
        self.field.on_robots(tel.set_alive)

    def _attach(self, ref: RobotRef) -> None:
        """Subscribe to a newly seen robot's states and events (once per robot, from the render thread)."""
        if ref in self._attached:
            return
        robot = self.field.robot(ref.team, ref.id)
        robot.on_state(self.telemetry.add_state)
        robot.on_event(lambda event, ref=ref: self.telemetry.add_event(ref, event))
        self._attached.add(ref)

    # --- the render thread --------------------------------------------------------------------

    def _render_loop(self) -> None:
        render_loop(self.server, self._period_s, self._stop, self._render_scene, self._render_panels,
                    self._render_done)

    def _due_now(self, what: str, now: float, rate_hz: float) -> bool:
        if now < self._due[what]:
            return False
        self._due[what] = now + 1.0 / rate_hz
        return True

    def _render_scene(self, now: float) -> None:
        tel = self.telemetry
        if tel.alive_n != self._alive_n:
            self._alive_n = tel.alive_n
            self._sync_robots(tel.alive_refs())
        dots_due, track_due = self._due_now("dots", now, DOTS_HZ), self._due_now("track", now, TRACK_HZ)
        for ref, glyph in self._glyphs.items():
            data = tel.get(ref)
            if data is None:
                continue
            seen = glyph.seen
            if data.state_n != seen["state"] and data.state is not None:
                seen["state"] = data.state_n
                glyph.update_state(data.state)
            if data.truth_n != seen["truth"] and data.truth is not None:
                seen["truth"] = data.truth_n
                glyph.update_truth(data.truth)
            if dots_due and data.dots_n != seen["dots"]:
                seen["dots"] = data.dots_n
                glyph.update_dots(tel.dots(ref))
            if track_due and data.track_n != seen["track"]:
                seen["track"] = data.track_n
                glyph.update_track(tel.track(ref))
            if track_due and data.replay_track_n != seen["replay_track"]:
                seen["replay_track"] = data.replay_track_n
                glyph.update_replay_track(tel.replay_track(ref))
        if track_due and tel.coverage_n != self._coverage_n:
            self._coverage_n = tel.coverage_n
            with tel.lock:
                coverage = dict(tel.coverage)
            draw_coverage(self.server.scene, coverage)
        if tel.ball_n != self._ball_n and tel.ball is not None:
            self._ball_n = tel.ball_n
            if self._ball is None:
                self._ball = BallGlyph(self.server.scene)
            self._ball.update(tel.ball)

    def _render_panels(self, now: float) -> None:
        tel, p = self.telemetry, self.panels
        tel.flush_rejections()
        answers = tel.answers_since(self._answer_n)
        if answers:
            self._answer_n = answers[-1].n
            p.show_answers(answers)
            for answer in answers:
                if not answer.ok:
                    for client in self.server.get_clients().values():
                        client.add_notification("rejected", answer.text, color="red", auto_close_seconds=8.0)
        if tel.replay_n != self._replay_n:
            self._replay_n = tel.replay_n
            p.show_replay(tel.replay)
        self.commands.watch_drive()
        selected = self.commands.selected()
        if self._due_now("panel", now, PANEL_HZ):
            rows = []
            for ref in self._glyphs:
                data = tel.get(ref)
                rows.append((str(ref), data.state if data is not None else None))
            p.show_table(field_table(rows))
            p.show_sim(tel.sim_alive)
            p.show_game(tel.game)
            data = tel.get(selected) if selected is not None else None
            p.show_status(robot_status(data.state, data.truth, tel.events(selected)) if data is not None
                          else "no robot selected")
        if selected is not None and self._due_now("plot", now, PLOT_HZ):
            p.show_plots(tel.history(selected))

    def _sync_robots(self, alive: list[RobotRef]) -> None:
        for ref in alive:
            self._attach(ref)
            if ref not in self._glyphs:
                self._glyphs[ref] = RobotGlyph(self.server.scene, ref.team, ref.id)
        for ref in [r for r in self._glyphs if r not in alive]:
            self._glyphs.pop(ref).remove()
        self.panels.set_robots(alive)

# --- racbot view ------------------------------------------------------------------------------------

def main(args: argparse.Namespace) -> int:
    """Serve the viewer until SIGINT or SIGTERM; 2 on bad arguments, 1 if the network cannot be joined."""
    try:
        geometry = (DIVISION_GEOMETRY[args.division] if getattr(args, "division", None)
                    else FieldGeometry(length_m=args.field_length, width_m=args.field_width))
        net = net_from_args(args)
        if not args.render_rate > 0:
            raise ValueError(f"--render-rate must be > 0, got {args.render_rate}")
    except ValueError as exc:
        print(f"racbot view: {exc}", file=sys.stderr)
        return 2
    try:
        port = DEFAULT_PORT if args.port is None else args.port
        viewer = Viewer(net, host=args.host, port=port, geometry=geometry, render_hz=args.render_rate,
                        port_fallback=args.port is None)
    except (ConnectionError, zenoh.ZError, OSError) as exc:
        print(f"racbot view: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.port is None and viewer.server.get_port() != DEFAULT_PORT:
            print(f"racbot view: port {DEFAULT_PORT} is taken; serving on {viewer.server.get_port()}",
                  file=sys.stderr, flush=True)
        if (warning := exposure_warning(args.host)) is not None:
            print(f"racbot view: warning: {warning}", file=sys.stderr, flush=True)
        print(f"viewer: {viewer.url}", file=sys.stderr, flush=True)
        stop.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        viewer.close()
    return 0
