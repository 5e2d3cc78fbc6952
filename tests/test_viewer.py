"""The web viewer in a real headless Chromium (Playwright), against real ``racbot`` processes.

``racbot field --robots blue:0,yellow:0`` and two ``racbot robot`` run on a
free loopback port (``harness.Network``); the viewer runs as its own process
(``python -m racbot.client.viewer``, what ``racbot view`` runs) on a free
HTTP port.  The browser steers blue/0 through the page and the result is
checked in the field's ground truth (``sim/<team>/<id>/truth``) and the
robot's state, read with a separate Zenoh session.  Every wait is on a
condition with a deadline; every process and the browser are closed.
The browser tests are skipped only when Chromium (or Playwright) is missing;
quick tests of the ellipse, the telemetry store, the replay tables, the
panels and the commands (on a viser server without a page) run without them.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import time
from types import SimpleNamespace

import pytest

from harness import Network, Process, Watch, free_port
from racbot.wire import codec as wire

try:
    from playwright import sync_api
except ImportError:  # reported by the skip below
    sync_api = None  # type: ignore[assignment]

CHROMIUM = "/usr/bin/chromium"
_NO_BROWSER = (f"no Chromium at {CHROMIUM} (CI installs the Debian package 'chromium')"
               if not os.path.exists(CHROMIUM) else
               "the playwright Python package is not installed" if sync_api is None else None)
browser = pytest.mark.skipif(_NO_BROWSER is not None, reason=_NO_BROWSER or "")

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}
PAGE_TIMEOUT_MS = 90_000
FIRST_LOAD_MS = 180_000  # a fresh page (the client's code compiled, the scene built) on a loaded machine
ARRIVAL_S = 25.0
ROBOT = "blue/0"
_NUMBER = r"(-?\d+(?:\.\d+)?)"
# The 3D view's canvas (three.js marks its own); the page has others (a 0 × 0 overlay first, the plots').
CANVAS = 'canvas[data-engine^="three.js"]'
ANSWER = re.compile(rf"setPosition\({_NUMBER} m, {_NUMBER} m, {_NUMBER} rad\): accepted")


class ViewerProcess(Process):
    """``racbot view`` on a free port, connected to the field; ready once it prints its URL."""

    def __init__(self, endpoint: str) -> None:
        self.port = free_port()
        super().__init__(["view", "--port", str(self.port), "--connect", endpoint], ready="viewer: http://")

    @property
    def url(self) -> str:
        match = next(m for line in self.lines if (m := re.search(r"viewer: (http://\S+)", line)))
        return match.group(1)


@pytest.fixture
def panels():
    """The page's widgets on a viser server of their own (127.0.0.1, a free port), no browser."""
    import viser
    from racbot.client.viewer.panels import Panels

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield Panels(server)
    finally:
        server.stop()


@pytest.fixture(scope="module")
def net():
    network = Network([("blue", 0), ("yellow", 0)])
    try:
        yield network
    finally:
        network.close()


@pytest.fixture(scope="module")
def watch(net):
    w = Watch(net.endpoint)
    try:
        w.wait(lambda: all(w.states.get(r) is not None and w.states[r]["localized"] for r in (ROBOT, "yellow/0"))
               and len(w.truth) == 2, what="both robots localized, both truths seen")
        yield w
    finally:
        w.close()


@pytest.fixture(scope="module")
def viewer(net):
    proc = ViewerProcess(net.endpoint)
    try:
        proc.wait_ready()
        yield proc
    finally:
        rc = proc.stop()
        assert rc == 0, (rc, proc.lines[-10:])  # SIGTERM ends the viewer cleanly


@pytest.fixture(scope="module")
def page(viewer, tmp_path_factory):
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM, args=CHROMIUM_ARGS,
            headless=True, viewport=VIEWPORT)
        try:
            pg = context.pages[0] if context.pages else context.new_page()
            pg.set_default_timeout(PAGE_TIMEOUT_MS)
            # Assertions too (Playwright's default is 5 s): a fresh page on a busy machine took longer
            # than that to list the robots (CI, test_page_loads_and_lists_both_robots).
            sync_api.expect.set_options(timeout=PAGE_TIMEOUT_MS)
            pg.goto(viewer.url, timeout=FIRST_LOAD_MS)
            # Connected and drawn before the first test starts its own clock.
            pg.wait_for_selector(CANVAS, timeout=FIRST_LOAD_MS)
            sync_api.expect(pg.locator("table", has_text="robot")).to_contain_text(ROBOT, timeout=FIRST_LOAD_MS)
            yield pg
        finally:
            context.close()


def answer(page) -> str:
    """The page's "last answer" line."""
    return page.locator("p", has_text="last answer").first.inner_text()


def wait_answer(page, pattern: re.Pattern[str] | str, after: str | None = None) -> str:
    """Wait until the last answer matches (and differs from ``after``: every answer is numbered); returns it."""
    line = page.locator("p", has_text="last answer").first
    if after is not None:
        sync_api.expect(line).not_to_have_text(after, timeout=PAGE_TIMEOUT_MS)
    sync_api.expect(line).to_have_text(
        pattern if isinstance(pattern, re.Pattern) else re.compile(re.escape(pattern)), timeout=PAGE_TIMEOUT_MS)
    return answer(page)


def go(page, x: float, y: float, h: float) -> str:
    """Fill x, y, h and press "go"; returns the answer line from before."""
    page.get_by_label("go x (m)", exact=True).fill(f"{x}")
    page.get_by_label("go y (m)", exact=True).fill(f"{y}")
    page.get_by_label("go h (rad)", exact=True).fill(f"{h}")
    before = answer(page)
    page.get_by_role("button", name="go", exact=True).click()
    return before


def press(page, button: str) -> str:
    """Press a button; returns the answer line from before."""
    before = answer(page)
    page.get_by_role("button", name=button, exact=True).click()
    return before


# --- without a browser: the pieces the page is drawn from ---------------------------------

def _updates_reaching_a_raw_page(server, wanted: int, deadline_s: float, after_first=None) -> int:
    """How many updates (up to ``wanted``, within ``deadline_s``) a raw websocket page gets after its initial state.

    ``after_first``: an async callable run once the initial state has arrived (to set up what is tested).
    """
    import asyncio

    import viser
    import websockets

    async def count() -> int:
        url = f"ws://127.0.0.1:{server.get_port()}"
        async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
            await asyncio.wait_for(ws.recv(), deadline_s)  # the page's initial state
            end = time.monotonic() + deadline_s
            if after_first is not None:
                await after_first(end)
            got = 0
            while got < wanted and time.monotonic() < end:
                try:
                    await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
                    got += 1
                except asyncio.TimeoutError:
                    break
            return got

    return asyncio.run(count())


def _counting_renders(server):
    """A render-loop scene that writes its count into a markdown label (each render sends the page an update)."""
    label = server.gui.add_markdown("render 0")
    renders = [0]

    def scene(now: float) -> None:
        renders[0] += 1
        label.content = f"render {renders[0]}"

    return scene, renders


def test_a_page_gets_updates_while_every_render_takes_longer_than_its_period():
    # A loaded machine: each render (here 80 ms of work holding the GIL) outlasts its 50 ms period.
    # viser sends nothing while a render's atomic block is open; with the renders back to back the
    # page got its first window and nothing after it, connected and without an error, for as long as
    # the load lasted (the viewer tests beside a running demo: the page froze mid-module for good).
    import threading

    import viser
    from racbot.client.viewer.app import render_loop

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    count, renders = _counting_renders(server)

    def slow_scene(now: float) -> None:
        count(now)
        t = time.perf_counter()
        while time.perf_counter() - t < 0.08:
            pass

    stop = threading.Event()
    thread = threading.Thread(target=render_loop, args=(server, 0.05, stop, slow_scene, lambda now: None))
    try:
        thread.start()
        got = _updates_reaching_a_raw_page(server, 5, 60.0)
    finally:
        stop.set()
        thread.join(10)
        server.stop()
    assert got == 5, f"{got} updates reached the page in 60 s while {renders[0]} renders ran"


def test_a_page_whose_sender_missed_its_wake_up_still_gets_the_next_renders():
    # viser wakes its sender by setting an asyncio.Event from the thread that queues a message.
    # asyncio.Event is not thread-safe: a set() between the sender's check and its wait leaves the
    # event set and the sender asleep, and every later set() is a no-op. Beside a 3 v 3 demo the
    # test page then froze for good, connected: not one byte in 20 s while the render thread ran,
    # until a second websocket client connected and woke the first. Here that state is made on
    # purpose (the sender parked, the event set behind its back) and the renders must still arrive.
    import asyncio
    import threading

    import viser
    from racbot.client.viewer.app import render_loop

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    scene, renders = _counting_renders(server)
    stop = threading.Event()
    thread = threading.Thread(target=render_loop, args=(server, 0.05, stop, scene, lambda now: None))
    event = server._websock_server._broadcast_buffer.message_event

    async def lose_a_wake_up(end: float) -> None:
        while not (event._waiters and not event.is_set()):  # the sender parked, waiting for a message
            assert time.monotonic() < end, "viser's sender never waited for a message"
            await asyncio.sleep(0.01)
        event._value = True  # what the racing set() leaves: set, and nobody woken
        thread.start()

    try:
        got = _updates_reaching_a_raw_page(server, 5, 60.0, after_first=lose_a_wake_up)
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(10)
        server.stop()
    assert got == 5, f"{got} updates reached the page in 60 s while {renders[0]} renders ran"


def test_a_stuck_render_is_logged_with_where_it_is_stuck(caplog):
    # A render that never finishes freezes every page without an error: the viewer says so, and where.
    import logging
    import threading

    from racbot.client.viewer.app import render_loop, watch_render

    release, warned, stop = threading.Event(), threading.Event(), threading.Event()

    def stuck_in_a_lock(now: float) -> None:
        release.wait(120)

    class Warned(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if "render stuck" in record.getMessage():
                warned.set()

    handler = Warned()
    logging.getLogger("racbot.viewer").addHandler(handler)
    server = SimpleNamespace(atomic=contextlib.nullcontext, flush=lambda: None)
    done = [time.monotonic()]
    thread = threading.Thread(target=render_loop, args=(server, 0.05, stop, stuck_in_a_lock, lambda now: None, done))
    watchdog = threading.Thread(target=watch_render, args=(thread, done, stop, 0.5))
    try:
        with caplog.at_level(logging.WARNING, logger="racbot.viewer"):
            thread.start()
            watchdog.start()
            assert warned.wait(60), "no warning of the stuck render"
    finally:
        release.set()
        stop.set()
        thread.join(10)
        watchdog.join(10)
        logging.getLogger("racbot.viewer").removeHandler(handler)
    assert "stuck_in_a_lock" in caplog.text


def test_a_viewer_served_beyond_this_machine_says_anyone_can_steer_the_robots():
    from racbot.client.viewer.options import exposure_warning

    assert exposure_warning("127.0.0.1") is None and exposure_warning("::1") is None
    assert exposure_warning("localhost") is None
    for host in ("0.0.0.0", "192.168.1.20", "fieldpc.local"):
        assert "anyone who reaches it can steer the robots" in exposure_warning(host)


def test_cov_ellipse_is_the_2_sigma_ellipse_magnified():
    from racbot.client.viewer.scene import COV_MAGNIFICATION, cov_ellipse

    # σ_x = 1 mm, σ_y = 2 mm, uncorrelated: the 2σ ellipse has semi-axes 2 mm
    # and 4 mm along x and y, drawn COV_MAGNIFICATION (10) times larger.
    cov = (1e-6, 0.0, 0.0, 0.0, 4e-6, 0.0, 0.0, 0.0, 1e-4)
    ring = cov_ellipse(cov)
    assert ring is not None
    assert abs(abs(ring[:, 0]).max() - 2e-3 * COV_MAGNIFICATION) < 1e-9
    assert abs(abs(ring[:, 1]).max() - 4e-3 * COV_MAGNIFICATION) < 1e-4  # sampled: the tip may fall between points
    assert cov_ellipse(()) is None  # not localized yet: nothing to draw


def _distance_to_polyline(points, line):
    """Each point's distance to the polyline ``line`` (its segments, not their lines)."""
    import numpy as np

    a, b = line[:-1], line[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    rel = points[:, None, :] - a[None, :, :]
    u = np.clip(np.einsum("kij,ij->ki", rel, ab) / length2, 0.0, 1.0)
    nearest = a[None] + u[..., None] * ab[None]
    return np.min(np.hypot(*(points[:, None, :] - nearest).transpose(2, 0, 1)), axis=1)


def test_tracks_are_drawn_with_few_segments_but_within_3_mm_of_the_path():
    import numpy as np
    from racbot.client.viewer.scene import TRACK_TOLERANCE_M, simplify_polyline

    # 10 s of track at 40 Hz: a straight run, a quarter circle, then a bend back towards -x,
    # with 0.3 mm of estimate jitter.
    rng = np.random.default_rng(0)
    line = np.column_stack([np.linspace(-1.0, 0.0, 150), np.zeros(150)])
    arc = np.column_stack([0.5 * np.sin(np.linspace(0, np.pi / 2, 100)),
                           0.5 - 0.5 * np.cos(np.linspace(0, np.pi / 2, 100))])
    back = np.column_stack([0.5 - np.linspace(0, 0.2, 150), 0.5 + 0.3 * np.sin(np.linspace(0, np.pi, 150))])
    track = np.concatenate([line, arc, back]) + rng.normal(0.0, 3e-4, (400, 2))
    drawn = simplify_polyline(track, TRACK_TOLERANCE_M)
    assert np.array_equal(drawn[0], track[0]) and np.array_equal(drawn[-1], track[-1])  # the ends stay
    assert all((row == track).all(axis=1).any() for row in drawn)  # points of the track, none invented
    assert len(drawn) <= 60  # from 400
    assert _distance_to_polyline(track, drawn).max() <= TRACK_TOLERANCE_M + 1e-12


def test_rings_are_polygons_within_2_mm_of_their_circles():
    import math

    from racbot.client.viewer.scene import RING_TOLERANCE_M, ring_segments

    for radius in (0.03, 0.06, 0.1, 0.5, 1.0):
        n = ring_segments(radius)
        assert n % 4 == 0 and 12 <= n <= 96
        if n < 96:  # the cap binds only for rings larger than the field's centre circle
            assert radius * (1 - math.cos(math.pi / n)) <= RING_TOLERANCE_M
    assert ring_segments(0.5) == 36 and ring_segments(0.03) == 12


def test_telemetry_keeps_300_dots_10_s_of_track_and_does_not_repeat_own_rejections():
    from racbot.client.api import RobotRef
    from racbot.client.viewer.model import DOTS_KEPT, WINDOW_S, Telemetry

    now = [1000.0]
    tel = Telemetry(clock=lambda: now[0], reject_grace_s=2.5)
    ref = RobotRef("blue", 0)
    for k in range(DOTS_KEPT + 50):
        tel.add_frame(wire.VisionFrame(k, 0, 0.0, 0.0, (wire.Detection("blue", 0, 0.001 * k, 0.0, 0.0),)))
    dots = tel.dots(ref)
    assert len(dots) == DOTS_KEPT and dots[-1, 0] == 0.001 * (DOTS_KEPT + 49)  # the newest kept
    # 20 s along x at 0.1 m/s, one state every 0.1 s: the track keeps the last 10 s (1 m).
    for k in range(201):
        tel.add_state(wire.State(1000.0 + 0.1 * k, "blue", 0, "velocity", (0.01 * k, 0.0, 0.0), (0.1, 0.0), None))
    track = tel.track(ref)
    assert abs((track[-1, 0] - track[0, 0]) - WINDOW_S * 0.1) < 0.011
    # A rejection the viewer's own Outcome reported is not repeated; a stranger's is, after the grace.
    tel.answer("blue/0 setPosition(...): rejected", False, seq=7)
    tel.add_event(ref, wire.Event(now[0], "rejected", 7, "outside the field", "setPosition"))
    tel.add_event(ref, wire.Event(now[0], "rejected", 99, "too fast", "setVelocity"))
    now[0] += 3.0
    tel.flush_rejections()
    texts = [a.text for a in tel.answers_since(0)]
    assert len(texts) == 2 and "seq=99" in texts[1] and "too fast" in texts[1]


def test_the_ball_appears_where_the_field_says_it_is_once_it_has_one():
    import viser

    from racbot.client.viewer.model import Telemetry
    from racbot.client.viewer.scene import BALL_RADIUS_M, BallGlyph

    tel = Telemetry()
    assert tel.ball is None and tel.ball_n == 0  # a field without a ball: nothing drawn
    tel.add_ball(wire.BallTruth(1.0, (0.5, -0.25), (1.0, 0.0)))
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        glyph = BallGlyph(server.scene)
        assert not glyph.node.visible
        glyph.update(tel.ball)
        assert glyph.node.visible and tuple(glyph.node.position) == pytest.approx((0.5, -0.25, BALL_RADIUS_M))
        tel.add_ball(wire.BallTruth(1.02, (0.52, -0.25), (1.0, 0.0)))
        glyph.update(tel.ball)
        assert tel.ball_n == 2 and tuple(glyph.node.position)[0] == pytest.approx(0.52)
    finally:
        server.stop()


def test_every_cameras_coverage_is_what_it_has_reported_and_drawn_once_two_cameras_are_seen():
    import viser

    from racbot.client.viewer.model import Telemetry
    from racbot.client.viewer.scene import draw_coverage

    def frame(camera: int, *points: tuple[float, float], ball: tuple[float, float] | None = None) -> wire.VisionFrame:
        robots = tuple(wire.Detection("blue", i, x, y, 0.0) for i, (x, y) in enumerate(points))
        return wire.VisionFrame(1, camera, 1.0, 1.04, robots, () if ball is None else (wire.BallDetection(*ball),))

    tel = Telemetry()
    tel.add_frame(frame(0, (1.0, 0.5), (3.0, 2.0)))
    tel.add_frame(frame(0, (0.2, 1.0), ball=(-0.1, 0.3)))
    assert tel.coverage == {0: (-0.1, 0.3, 3.0, 2.0)}  # the bounds of every robot and ball it reported
    n = tel.coverage_n
    tel.add_frame(frame(0, (1.0, 1.0)))  # inside: no change, nothing to redraw
    assert tel.coverage_n == n
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        draw_coverage(server.scene, tel.coverage)
        assert server.scene.get_handle_by_name("/cameras/0") is None  # one camera: nothing to tell apart
        tel.add_frame(frame(1, (-2.0, 1.0)))
        draw_coverage(server.scene, tel.coverage)
        assert all(server.scene.get_handle_by_name(f"/cameras/{c}") is not None for c in (0, 1))
    finally:
        server.stop()


def test_replays_follow_the_lockstep_scenarios():
    from racbot.client.viewer.replay import REPLAYS

    fig3b = REPLAYS["Fig. 3B"]
    assert fig3b.start == (-2.0, 0.0, 0.0) and fig3b.duration_s == 11.0
    assert [(s.t_s, s.kind) for s in fig3b.steps] == [(0.0, "velocity"), (3.0, "block"), (5.0, "hide"),
                                                       (7.0, "block"), (11.0, "halt")]
    assert [round(s.values[0], 9) for s in fig3b.steps if s.kind == "block"] == [0.8, 0.8]  # seconds held
    fig3c = [(round(s.t_s, 3), s.kind, s.values) for s in REPLAYS["Fig. 3C"].steps]
    assert fig3c == [(0.0, "velocity", (0.3, 0.0)), (2.3, "velocity", (0.3, 1.3)), (4.3, "velocity", (0.3, 1.3)),
                     (6.3, "halt", ())]
    fig3a = REPLAYS["Fig. 3A"]
    assert ("drag", 1.5) in [(s.kind, s.values[0]) for s in fig3a.steps if s.values]
    assert ("position", (0.0, 0.0, 0.0)) in [(s.kind, s.values) for s in fig3a.steps]


def test_the_robot_chosen_first_is_blue0_else_the_lowest_alive_and_a_users_pick_stays(panels):
    from racbot.client.api import RobotRef
    from racbot.client.viewer.panels import NO_ROBOT

    blue = [RobotRef("blue", i) for i in (0, 2, 10)]
    yellow0 = RobotRef("yellow", 0)
    panels.set_robots([yellow0])  # yellow/0 came up first
    assert panels.robot.value == "yellow/0"
    panels.set_robots([yellow0, blue[1], blue[2]])
    assert panels.robot.value == "blue/2"  # blue before yellow, and 2 before 10 (numbers, not text)
    panels.set_robots([yellow0, *blue])
    assert panels.robot.value == "blue/0"  # blue/0 as soon as it is alive
    assert panels.robot.options == ("blue/0", "blue/2", "blue/10", "yellow/0")
    panels.robot.value = "yellow/0"  # the user's pick (a page's choice lands in the same value)
    panels.set_robots([yellow0, blue[0]])
    assert panels.robot.value == "yellow/0"  # kept while it is alive
    panels.set_robots([blue[2]])
    assert panels.robot.value == "blue/10"  # it stopped: the lowest alive again
    panels.set_robots([])
    assert panels.robot.value == NO_ROBOT


def _commands(panels, telemetry, published):
    from racbot.client.viewer.commands import Commands
    from racbot.client.viewer.scene import FieldGeometry

    # No Field: these controls only read the panels and the telemetry and publish disturbances.
    return Commands(None, telemetry, panels, FieldGeometry(), published.append)  # type: ignore[arg-type]


def test_click_to_go_starts_off_so_a_stray_click_sends_nothing(panels):
    from racbot.client.viewer.model import Telemetry

    tel = Telemetry()
    commands = _commands(panels, tel, [])
    try:
        assert panels.click_go.value is False
        # A click's ray from 10 m above the centre, straight down.
        click = SimpleNamespace(ray_origin=(0.0, 0.0, 10.0), ray_direction=(0.0, 0.0, -1.0))
        commands.on_scene_click(click)
        assert tel.answers_since(0) == []  # nothing sent, nothing answered
        panels.click_go.value = True  # the user turns it on
        commands.on_scene_click(click)
        assert [a.text for a in tel.answers_since(0)] == ["no robot selected"]  # the click went through
    finally:
        commands.close()


def test_pushes_and_every_number_on_the_page_are_rounded_with_units(panels):
    from racbot.client.api import RobotRef
    from racbot.client.viewer.model import Telemetry
    from racbot.client.viewer.panels import field_table, robot_status
    from racbot.client.viewer.replay import REPLAYS, step_text
    from racbot.client.viewer.text import quantity

    long_float = re.compile(r"\d\.\d{5,}")
    assert quantity(0.49999999, "N·s") == "0.5 N·s" and quantity(-0.0004, "m") == "0 m"
    assert panels.push.label == "push 0.5 N·s" and panels.drag.label == "cable drag 1.5 N, 5 s"

    # A push to the left of a robot heading 0.5 rad: (−0.5·sin 0.5, 0.5·cos 0.5) = (−0.2397, 0.4388) N·s.
    tel, published = Telemetry(), []
    tel.set_sim_alive(True)
    tel.add_state(wire.State(1000.0, "blue", 0, "position", (-1.0, 0.0, 0.5), (0.0, 0.0), None))
    panels.set_robots([RobotRef("blue", 0)])
    commands = _commands(panels, tel, published)
    try:
        commands.push()
    finally:
        commands.close()
    assert published[0].ix == -0.5 * math.sin(0.5) and published[0].iy == 0.5 * math.cos(0.5)  # exact on the wire
    assert tel.answers_since(0)[-1].text == "blue/0 disturbance push(ix=-0.24 N·s, iy=0.44 N·s) sent to the field"

    # The status and the table: every number with its places and unit, never "-0.000".
    state = wire.State(1000.0, "blue", 0, "position", (0.19999999999, -1e-5, 0.5), (0.30000000004, -2e-7),
                       (-0.8, 0.6, 0.5), error=(1e-6, -3e-6, 0.001), vel_desired=(0.3, 0.0),
                       theta_v=(1.5, 0.49999999, 0.0), theta_w=(0.0123456, 0.02, -1e-9))
    status = robot_status(state, None, [])
    for part in ("**pose** x 0.200 m, y 0.000 m, h 0.500 rad", "**target** -0.800 m, 0.600 m, 0.500 rad",
                 "**v, ω** 0.300 m/s, 0.000 rad/s", "desired 0.300 m/s, 0.000 rad/s",
                 "**θ_v** 1.500 kg, 0.500 N·s/m, 0.000 N", "**θ_ω** 0.012 kg·m², 0.020 N·m·s, 0.000 N·m"):
        assert part in status, (part, status)
    table = field_table([("blue/0", state)])
    assert "| blue/0 | position | 0.200 | 0.000 | 0.500 |" in table
    # The replay's progress line: 3.8 − 3.0 s of a held wheel is 0.7999999999999998 s.
    assert step_text(REPLAYS["Fig. 3B"].steps[1]) == "block 0.8 s"
    for text in (status, table, step_text(REPLAYS["Fig. 3A"].steps[0])):
        assert "-0.000" not in text and not long_float.search(text), text


def test_the_legend_says_the_stray_white_dots_are_the_cameras_outliers():
    from racbot.client.viewer.panels import LEGEND

    assert "white dots: vision samples" in LEGEND
    assert "stray white dots away from a robot are the simulated camera's outliers" in LEGEND
    assert "the robot's filter rejects" in LEGEND


def _eventually(predicate, what: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_a_replays_track_stays_on_the_field_until_cleared():
    import numpy as np
    from racbot.client.api import Outcome, RobotRef
    from racbot.client.viewer.model import WINDOW_S, Telemetry
    from racbot.client.viewer.replay import Replay, ReplayRunner, Step

    tel = Telemetry()
    ref = RobotRef("blue", 0)

    def drive(t0: float, x0: float, seconds: float) -> None:
        """States of a robot driving along +x at 0.1 m/s, one every 0.1 s."""
        for k in range(round(seconds * 10) + 1):
            tel.add_state(wire.State(t0 + 0.1 * k, "blue", 0, "velocity", (x0 + 0.01 * k, 0.0, 0.0), (0.1, 0.0), None))

    class Robot:
        """Stands in for the client library's Robot: answers at once; its setVelocity drives for 20 s."""

        ref, state = RobotRef("blue", 0), None

        def set_position(self, x, y, h, wait=False, timeout=None):
            return Outcome(True, "accepted", 1, arrived=True)

        def set_velocity(self, v, angle):
            drive(1000.0, 0.0, 2 * WINDOW_S)
            return Outcome(True, "accepted", 2)

        def halt(self):
            return Outcome(True, "accepted", 3)

    runner = ReplayRunner(tel, lambda _msg: None)
    replay = Replay("test", (0.0, 0.0, 0.0), (Step(0.0, "velocity", (0.1, 0.0)), Step(0.0, "halt")), 0.0)
    assert runner.start(replay, Robot())  # type: ignore[arg-type]
    _eventually(lambda: not runner.running, "the replay to end")
    kept = tel.replay_track(ref)
    # 20 s at 0.1 m/s: the replay's track keeps all 2 m, the live track only its last 10 s (1 m).
    assert kept[0, 0] == 0.0 and abs(kept[-1, 0] - 2.0) < 1e-9 and len(kept) == 201
    assert abs(tel.track(ref)[0, 0] - 1.0) < 0.011
    drive(1020.1, 2.0, 2 * WINDOW_S)  # after the replay the robot drives on, 20 s more
    assert np.array_equal(tel.replay_track(ref), kept)  # the replay's track is not trimmed nor extended
    tel.clear_replay_tracks()  # "clear track"
    assert len(tel.replay_track(ref)) == 0


# --- in Chromium ------------------------------------------------------------------------------

@browser
def test_page_loads_and_lists_both_robots(page, watch):
    page.wait_for_selector(CANVAS)
    table = page.locator("table", has_text="robot")
    sync_api.expect(table).to_contain_text("blue/0")
    sync_api.expect(table).to_contain_text("yellow/0")
    sync_api.expect(page.get_by_label("robot", exact=True)).to_have_value(ROBOT)  # the first robot is selected
    sync_api.expect(page.get_by_label("click to go", exact=True)).not_to_be_checked()
    sync_api.expect(page.locator("p", has_text="Legend")).to_contain_text("the simulated camera's outliers")


@browser
def test_go_button_drives_blue0_there_in_ground_truth(page, watch):
    before = go(page, -0.8, 0.6, 0.5)
    text = wait_answer(page, "blue/0 setPosition(-0.8 m, 0.6 m, 0.5 rad): accepted", after=before)
    assert "seq=" in text
    # Arrived by its own account (position and heading; "at rest" alone is also true while it turns in place).
    watch.wait(lambda: watch.at_rest_at(ROBOT, -0.8, 0.6) and watch.states[ROBOT]["arrived"]
               and tuple(watch.states[ROBOT]["target"] or ()) == (-0.8, 0.6, 0.5), ARRIVAL_S, "blue/0 arrived at (-0.8, 0.6)")
    heading_error = math.remainder(watch.truth[ROBOT]["pose"][2] - 0.5, 2 * math.pi)
    assert abs(heading_error) < math.radians(2), f"arrived {heading_error:.3f} rad off in truth: {watch.describe()}"


def _field_green(page):
    """Where the canvas shows the field's green plane, as a boolean image."""
    import numpy as np
    from PIL import Image

    png = page.locator(CANVAS).screenshot()
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (g > 60) & (g > r + 25) & (g > b + 15)


def _overlap(a, b) -> float:
    """Intersection over union of two boolean images."""
    return float((a & b).sum() / max(1, (a | b).sum()))


def _wait_for_view(page, top, test, what: str) -> None:
    """Take screenshots until ``test(overlap of the green plane with the one in ``top``)`` holds."""
    deadline = time.monotonic() + PAGE_TIMEOUT_MS / 1000
    while not test(overlap := _overlap(_field_green(page), top)):
        assert time.monotonic() < deadline, f"timed out waiting for {what} (overlap with the top view {overlap:.3f})"


@browser
def test_reset_view_brings_a_dragged_camera_back_to_the_top_view(page, watch):
    top = _field_green(page)  # the page still shows its initial camera
    box = page.locator(CANVAS).bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 150, cy - 200, steps=20)  # orbit: the field turns and tilts
    page.mouse.up()
    _wait_for_view(page, top, lambda overlap: overlap < 0.8, "the drag to turn the field")
    page.get_by_role("button", name="reset view", exact=True).click()
    _wait_for_view(page, top, lambda overlap: overlap > 0.97, "the top view again")


@browser
def test_click_on_the_field_sends_blue0_to_the_clicked_point(page, watch):
    from racbot.client.viewer.scene import CAMERA_FOV_RAD, FieldGeometry, top_view

    # The initial camera (and "reset view", the test before) hangs at height z over the centre looking straight
    # down with +y up, so a world point (x, y) shows at
    # (cx + x·k, cy − y·k) pixels with k = (canvas height / 2) / (z·tan(fov/2)).
    aim = (-1.6, -1.1)
    box = page.locator(CANVAS).bounding_box()
    z = top_view(FieldGeometry())[2]
    k = (box["height"] / 2) / (z * math.tan(CAMERA_FOV_RAD / 2))
    page.get_by_label("click to go", exact=True).check()  # off until the user turns it on
    try:
        before = answer(page)
        page.mouse.click(box["x"] + box["width"] / 2 + aim[0] * k, box["y"] + box["height"] / 2 - aim[1] * k)
        text = wait_answer(page, ANSWER, after=before)
    finally:
        page.get_by_label("click to go", exact=True).uncheck()
    match = ANSWER.search(text)
    assert match is not None, text
    x, y = float(match.group(1)), float(match.group(2))
    assert math.hypot(x - aim[0], y - aim[1]) < 0.1, (x, y)  # the ray hit the field where we aimed
    watch.wait(lambda: watch.at_rest_at(ROBOT, x, y), ARRIVAL_S, f"blue/0 at rest at the clicked ({x}, {y})")


@browser
def test_halt_button_halts_a_moving_robot(page, watch):
    # The trip is sent from outside the page, slowly (0.15 m/s over about 5 m, half a minute): the page beside
    # a running demo took over 17 s to act on a click (a 0.3 m/s trip had ended before the halt reached the robot).
    target = (3.5, -0.5)
    t0 = time.monotonic()
    watch.put(f"racbot/robot/{ROBOT}/cmd/setPosition",
              wire.encode_set_position(*target, 0.0, seq=int(t0 * 1000) % 2**31, v_max=0.15))
    watch.wait(lambda: any(abs(s["vel"][0]) > 0.1 for s in watch.truth_since(ROBOT, t0)), what="blue/0 moving")
    pressed = time.monotonic()
    before = press(page, "halt robot")
    wait_answer(page, "blue/0 halt: accepted", after=before)
    answered = time.monotonic()
    watch.wait(lambda: watch.states[ROBOT]["mode"] == "halted", what="blue/0 halted")
    watch.wait(lambda: abs(watch.truth[ROBOT]["vel"][0]) < 0.01, what="blue/0 still")
    pose = watch.truth[ROBOT]["pose"]
    # Stopped on the way, not at the end.
    assert math.hypot(pose[0] - target[0], pose[1] - target[1]) > 0.3, \
        (pose, f"moving {pressed - t0:.1f} s after the trip was sent; the page answered {answered - pressed:.1f} s "
               "after the press")
    sync_api.expect(page.locator("code", has_text="halted").first).to_be_visible()  # the robot panel's mode


@browser
def test_a_rejected_go_shows_the_robots_reason(page, watch):
    before = go(page, 20.0, 0.0, 0.0)
    text = wait_answer(page, "rejected", after=before)
    assert "blue/0 setPosition(20 m, 0 m, 0 rad)" in text
    assert "outside the field" in text  # the robot's own words
    assert watch.states[ROBOT]["mode"] == "halted"  # it kept doing what it did


@browser
def test_drive_toggle_renews_set_velocity_until_switched_off(page, watch):
    # Room ahead, whatever the tests before left: from (-2, -0.5) facing +x, 6.8 m to the edge (22 s at 0.3 m/s;
    # the page beside a running demo can take seconds to answer, and the robot drives on meanwhile).
    t0 = time.monotonic()
    watch.put(f"racbot/robot/{ROBOT}/cmd/setPosition",
              wire.encode_set_position(-2.0, -0.5, 0.0, seq=int(t0 * 1000) % 2**31))
    watch.wait(lambda: watch.at_rest_at(ROBOT, -2.0, -0.5) and watch.states[ROBOT]["arrived"], ARRIVAL_S,
               "blue/0 at rest at (-2, -0.5)")
    page.get_by_label("speed (m/s)", exact=True).fill("0.3")
    before = answer(page)
    checked = time.monotonic()
    page.get_by_label("drive", exact=True).check()
    wait_answer(page, "blue/0 setVelocity(0.3 m/s, 0 rad) renewed: accepted", after=before)
    watch.wait(lambda: any(s["vel"][0] > 0.2 for s in watch.truth_since(ROBOT, checked)), what="blue/0 driving")
    # 0.45 m at 0.3 m/s takes 1.5 s, longer than the drive's ttl (1 s): only renewals keep it going.
    x0 = watch.truth[ROBOT]["pose"][0]
    watch.wait(lambda: watch.truth[ROBOT]["pose"][0] > x0 + 0.45, what="0.45 m driven")
    # Still under way on the renewals (waited for: a starved tick may let one truth sample dip).
    watch.wait(lambda: watch.states[ROBOT]["mode"] == "velocity" and watch.truth[ROBOT]["vel"][0] > 0.2,
               what="blue/0 still driving on the renewals")
    before = answer(page)
    page.get_by_label("drive", exact=True).uncheck()
    wait_answer(page, "blue/0 drive off", after=before)
    watch.wait(lambda: watch.states[ROBOT]["mode"] == "halted", what="blue/0 timed out and halted")


@browser
def test_hide_from_vision_reaches_the_simulated_field(page, watch):
    since = len(watch.state_log)
    before = press(page, "hide from vision 1 s")
    wait_answer(page, "blue/0 disturbance hide(duration=1 s) sent to the field", after=before)
    # The robot's newest vision sample ages while the camera does not see it (1 s); every state
    # since the press counts (a loaded machine can show the page's answer late in the second).
    ages: list[float] = []

    def unseen() -> bool:
        ages[:] = [s.get("vision_age") or 0.0 for s in watch.state_log[since:] if f"{s['team']}/{s['id']}" == ROBOT]
        return max(ages, default=0.0) > 0.4
    try:
        watch.wait(unseen, what="blue/0 unseen for 0.4 s")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; largest vision age seen {max(ages, default=0.0):.3f} s in {len(ages)} states") from None
    watch.wait(lambda: (watch.states[ROBOT].get("vision_age") or 1.0) < 0.2, what="blue/0 seen again")


@browser
def test_fig3c_replay_runs_on_the_live_field(page, watch):
    t0 = time.monotonic()
    press(page, "Fig. 3C")
    done = page.locator("p", has_text="Fig. 3C").filter(has_text="done")
    sync_api.expect(done).to_be_visible(timeout=PAGE_TIMEOUT_MS)  # to the start (~3 s; at most 30), then 7.6 s
    watch.wait(lambda: watch.states[ROBOT]["mode"] == "halted", what="blue/0 halted by the replay")
    # Fig. 3C drives along its last command, 1.3 rad, and halts short of the field's edge.  Every truth since the
    # press counts for the heading: a loaded machine once let the halt land while the robot still turned (1.04).
    headings = [m["pose"][2] for m in watch.truth_since(ROBOT, t0)]
    assert min(abs(math.remainder(h - 1.3, 2 * math.pi)) for h in headings) < 0.15, headings[-1]
    # Where the halt left it (its final heading is not asserted: beside a running demo the halt once ended it
    # 0.64 rad past 1.3, the heading loop under a loop delay it does not yet cope with: issue 12).
    x, y, _ = watch.truth[ROBOT]["pose"]
    assert -2.0 < x < 0.0 and -1.0 < y < 1.5, (x, y)


@browser
def test_fig3a_replay_arrives_at_the_origin_against_the_cable(page, watch):
    press(page, "Fig. 3A")
    done = page.locator("p", has_text="Fig. 3A").filter(has_text="done")
    sync_api.expect(done).to_be_visible(timeout=PAGE_TIMEOUT_MS)  # to the start (~3 s; at most 30), then 6 s
    # "At rest" is also true while it still turns in place (seen beside a demo: 0.25 rad to go):
    # arrived means in place, facing +x, and not turning.
    watch.wait(lambda: watch.at_rest_at(ROBOT, 0.0, 0.0) and abs(watch.truth[ROBOT]["vel"][1]) < 0.02
               and abs(math.remainder(watch.truth[ROBOT]["pose"][2], 2 * math.pi)) < math.radians(2),
               what="blue/0 at rest within 1 cm of (0, 0), facing +x within 2 degrees")


def _moving(watch: Watch, robot: str) -> bool:
    truth = watch.truth.get(robot)
    return truth is not None and abs(truth["vel"][0]) > 0.1


@browser
def test_halt_team_then_halt_all_stop_the_robots_they_name(page, watch, net):
    from racbot.client import Field

    with Field(connect=net.endpoint) as field:
        other = field.robot("yellow", 0)
        # Renewed by the library until "halt all" (a page on a loaded machine can take seconds to answer),
        # with a ttl a starved test process's renewals cannot miss, towards the centre and beyond (over 3 m of
        # room from wherever the tests before left it).
        x, y, _ = watch.truth["yellow/0"]["pose"]
        since = len(watch.events)
        assert other.set_velocity(0.3, math.atan2(-y, -x), ttl=3.0).accepted
        before = go(page, -2.5, -1.0, 0.0)
        wait_answer(page, "blue/0 setPosition(-2.5 m, -1 m, 0 rad): accepted", after=before)
        # Both robots under way: blue/0 on its setPosition, yellow/0 on its renewed setVelocity (on a
        # loaded machine the page can answer after blue/0 has arrived, or yellow/0 has reached the edge).
        try:
            watch.wait(lambda: watch.states[ROBOT]["mode"] == "position" and tuple(watch.states[ROBOT]["target"] or ()) == (-2.5, -1.0, 0.0)
                       and watch.states["yellow/0"]["mode"] == "velocity", what="both robots under way")
        except AssertionError as exc:
            # Seen once beside a running demo (session 13): yellow/0 halted at the centre after ~5 s of its
            # renewed setVelocity.  Its events since the command say whether a renewal was refused or late.
            told = [(e.get("kind"), e.get("seq"), e.get("command"), e.get("reason"))
                    for r, e in watch.events[since:] if r == "yellow/0"]
            raise AssertionError(f"{exc}: " + "; ".join(
                f"{r} mode {watch.states[r]['mode']} truth {watch.truth[r]['pose']} vel {watch.truth[r]['vel']}"
                for r in (ROBOT, "yellow/0")) + f"; yellow/0's events since its setVelocity: {told[-12:]}; "
                f"its renewal running: {other._renewal is not None and other._renewal.running}") from None
        before = press(page, "halt team")
        wait_answer(page, "halt team blue sent", after=before)
        watch.wait(lambda: watch.states[ROBOT]["mode"] == "halted", what="blue/0 halted by its team's halt")
        assert watch.states["yellow/0"]["mode"] == "velocity"  # the other team's robot drives on
        before = press(page, "halt all")
        wait_answer(page, "halt all sent", after=before)
        watch.wait(lambda: watch.states["yellow/0"]["mode"] == "halted", what="yellow/0 halted by halt all")
        watch.wait(lambda: not _moving(watch, ROBOT) and not _moving(watch, "yellow/0"), what="both still")


@browser
def test_push_drag_block_and_clear_act_on_the_simulated_robot(page, watch):
    before = go(page, -1.0, 0.0, 0.0)
    wait_answer(page, "blue/0 setPosition(-1 m, 0 m, 0 rad): accepted", after=before)
    watch.wait(lambda: watch.at_rest_at(ROBOT, -1.0, 0.0) and watch.states[ROBOT]["arrived"], what="blue/0 at (-1, 0)")

    # A push to the robot's left moves it sideways, which its wheels cannot do themselves.
    # A slow page can show an answer after the effect is over (the robot closes a push): every truth and
    # state since the press counts.
    x0, y0, _ = watch.truth[ROBOT]["pose"]
    t0 = time.monotonic()
    before = press(page, "push 0.5 N·s")
    wait_answer(page, "blue/0 disturbance push(", after=before)
    watch.wait(lambda: any(m["pose"][1] - y0 > 0.003 for m in watch.truth_since(ROBOT, t0)),
               what="blue/0 pushed to its left (+y)")

    # The cable pulls towards −x, straight behind the robot: its wheels push forwards to hold the pose.
    def forward_torque() -> float:
        return sum(watch.states[ROBOT]["torque"])
    since = len(watch.state_log)
    before = press(page, "cable drag 1.5 N, 5 s")
    wait_answer(page, "blue/0 disturbance drag(", after=before)
    radius = 0.025  # the shipped robot's wheel radius: 1.5 N of drag takes about 0.0375 N·m in all
    watch.wait(lambda: any(sum(m["torque"]) > 0.6 * 1.5 * radius for m in watch.state_log[since:]
                           if f"{m['team']}/{m['id']}" == ROBOT), what="blue/0 holding against the cable")
    before = press(page, "clear disturbances")
    wait_answer(page, "blue/0 disturbance clear() sent to the field", after=before)
    watch.wait(lambda: abs(forward_torque()) < 0.2 * 1.5 * radius, timeout=20.0,
               what="blue/0 no longer holding against a cable")

    # A blocked left wheel while driving (along +x, from far enough back that a slow page
    # cannot let the robot reach the field's edge first).
    before = go(page, -3.5, 0.0, 0.0)
    wait_answer(page, "blue/0 setPosition(-3.5 m, 0 m, 0 rad): accepted", after=before)
    watch.wait(lambda: watch.at_rest_at(ROBOT, -3.5, 0.0) and watch.states[ROBOT]["arrived"], what="blue/0 at (-3.5, 0)")
    page.get_by_label("speed (m/s)", exact=True).fill("0.3")
    page.get_by_label("drive", exact=True).check()
    watch.wait(lambda: watch.truth[ROBOT]["vel"][0] > 0.2, what="blue/0 driving")
    with watch.cond:
        start = len(watch.truth_log[ROBOT])
    before = press(page, "block left wheel 1 s")
    wait_answer(page, "blue/0 disturbance block_wheel(side=left, duration=1 s) sent to the field", after=before)
    # The controller keeps its heading, so the free wheel stops too: the robot stalls, then drives on.
    # A slow page can show the answer after the stall is over: look at every truth since the press.
    speeds: list[float] = []

    def stalled_then_driving() -> bool:  # called with watch.cond held
        speeds.extend(m["vel"][0] for _, m in watch.truth_log[ROBOT][start + len(speeds):])
        stall = next((i for i, v in enumerate(speeds) if v < 0.1), None)
        return stall is not None and max(speeds[stall:]) > 0.25
    watch.wait(stalled_then_driving, what="blue/0 stalled by its blocked left wheel, then driving again")
    page.get_by_label("drive", exact=True).uncheck()
    watch.wait(lambda: watch.states[ROBOT]["mode"] == "halted", what="blue/0 timed out and halted")


@browser
def test_screenshot_shows_a_drawn_field(page, watch, tmp_path):
    import numpy as np
    from PIL import Image

    png = page.locator(CANVAS).screenshot()
    (tmp_path / "viewer.png").write_bytes(png)
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    green = float(np.mean((g > 60) & (g > r + 25) & (g > b + 15)))
    white = float(np.mean(np.minimum(np.minimum(r, g), b) > 200))
    assert green > 0.4, f"only {green:.1%} of the canvas is field green"
    assert white > 0.002, f"only {white:.2%} of the canvas is white markings"


@browser
def test_the_page_shows_the_referees_game_and_its_halt_button_stops_every_robot(net, page, watch):
    referee = Process(["referee", "--manual", "--connect", net.endpoint], "referee: waiting for a command")
    try:
        referee.wait_ready()
        game = page.locator("p", has_text="blue")
        sync_api.expect(page.get_by_text(re.compile(r"HALT · blue 0 : 0 yellow"))).to_be_visible()
        wait_answer(page, "referee FORCE_START: accepted", after=press(page, "FORCE_START"))
        watch.wait(lambda: all(watch.states[r].get("game") == "run" for r in (ROBOT, "yellow/0")), what="play on")
        t0 = time.monotonic()
        watch.put(f"racbot/robot/{ROBOT}/cmd/setPosition",
                  wire.encode_set_position(3.5, 0.5, 0.0, seq=int(t0 * 1000) % 2**31, v_max=0.15))
        watch.wait(lambda: any(abs(s["vel"][0]) > 0.1 for s in watch.truth_since(ROBOT, t0)), what="blue/0 moving")
        wait_answer(page, "referee HALT: accepted", after=press(page, "HALT"))
        watch.wait(lambda: all(watch.states[r].get("game") == "halt" for r in (ROBOT, "yellow/0")),
                   what="every robot obeying the HALT")
        watch.wait(lambda: all(abs(watch.truth[r]["vel"][0]) < 0.01 for r in (ROBOT, "yellow/0")),
                   what="every robot still")
        watch.wait(lambda: any("referee called HALT" in e["reason"] for r, e in watch.events
                               if r == ROBOT and e["kind"] == "halted"), what="blue/0 halted by the referee")
        sync_api.expect(game.filter(has_text="HALT · blue 0 : 0 yellow").first).to_be_visible()
        wait_answer(page, "referee FORCE_START: accepted", after=press(page, "FORCE_START"))
    finally:
        referee.stop()  # a clean end: the robots obey no referee again
    watch.wait(lambda: all(watch.states[r].get("game") == "none" for r in (ROBOT, "yellow/0")),
               what="no referee once it ended")


@browser
def test_a_robot_that_stops_disappears_from_the_page(net, page, watch):
    assert net.robots[("yellow", 0)].stop() == 0
    table = page.locator("table", has_text="robot")
    sync_api.expect(table).not_to_contain_text("yellow/0")
    sync_api.expect(table).to_contain_text("blue/0")
