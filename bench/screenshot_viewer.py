"""Screenshot of the web viewer while it replays the paper's Fig. 3B on a live simulated field.

    .venv/bin/python bench/screenshot_viewer.py [--out docs/viewer-fig3b.png] [--at 8.0]

Starts ``racbot field --robots blue:0-1,yellow:0-1`` on a free loopback port
and one ``racbot robot`` per robot, serves the viewer in this process
(:class:`racbot.client.viewer.Viewer`), opens it in headless Chromium
(``/usr/bin/chromium`` through Playwright), presses "Fig. 3B" for blue/0,
zooms the camera onto its path and saves a screenshot ``--at`` seconds into
the run (default 8.0 s: after both wheel blocks and the vision outage, the
white vision dots piled up where the left wheel was held).  Every process
is ended on the way out.  About 40 s.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from racbot.client import NetConfig
from racbot.wire.net import free_port
from racbot.client.viewer import Viewer
from racbot.client.viewer.scene import CAMERA_FOV_RAD

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ROBOTS = (("blue", 0), ("blue", 1), ("yellow", 0), ("yellow", 1))
TIMEOUT_S = 30.0
PATH_CENTRE = (-0.6, 0.05)  # Fig. 3B drives from (-2, 0) along +x for 11 s at 0.3 m/s
PATH_SPAN_M = 2.8  # the camera shows this much of the path across the canvas


class _Process:
    """A ``racbot`` subcommand, ready once ``ready`` appears on its stderr."""

    def __init__(self, args: list[str], ready: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", *args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.ready = threading.Event()
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(ready,), daemon=True)
        self._thread.start()

    def _read(self, ready: str) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            if ready in line:
                self.ready.set()

    def wait_ready(self) -> None:
        if not self.ready.wait(TIMEOUT_S):
            raise TimeoutError(f"not ready after {TIMEOUT_S} s: {self.lines[-5:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.05)  # polling a condition, bounded by the deadline


def shoot(out: Path, at_s: float) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    spec = ",".join(f"{team}:{rid}" for team, rid in ROBOTS)
    procs = [_Process(["field", "--robots", spec, "--listen", endpoint], "listening on")]
    try:
        procs[0].wait_ready()
        procs += [_Process(["robot", "--team", team, "--id", str(rid), "--connect", endpoint], "drive field")
                  for team, rid in ROBOTS]
        for proc in procs[1:]:
            proc.wait_ready()
        with Viewer(NetConfig(connect=(endpoint,)), port=0) as viewer, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.set_default_timeout(TIMEOUT_S * 1000)
                page.goto(viewer.url)
                page.wait_for_selector("canvas")
                for team, rid in ROBOTS:
                    page.locator("table").get_by_text(f"{team}/{rid}", exact=True).wait_for()
                warning = page.get_by_role("alert").filter(has_text="Software WebGL")
                if warning.count():
                    warning.get_by_role("button").first.click()
                page.get_by_text("Steer", exact=True).click()  # fold the steering: show status and plots
                _zoom(viewer, page)
                page.locator("div.u-title", has_text="tracking error").evaluate("e => e.scrollIntoView({block: 'start'})")
                page.get_by_role("button", name="Fig. 3B").click()
                tel = viewer.telemetry
                _wait(lambda: tel.replay.text.startswith("t = "), TIMEOUT_S, "Fig. 3B under way")
                t0 = time.monotonic()
                _wait(lambda: time.monotonic() - t0 >= at_s, at_s + 5.0, f"t = {at_s} s")
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out))
                print(f"screenshot: {out} at {tel.replay.text}", file=sys.stderr)
                _wait(lambda: not tel.replay.running, TIMEOUT_S, "Fig. 3B done")
            finally:
                browser.close()
    finally:
        for proc in reversed(procs):
            proc.stop()


def _zoom(viewer: Viewer, page) -> None:
    """Point every browser's camera straight down at Fig. 3B's path."""
    box = page.locator("canvas").first.bounding_box()
    aspect = box["width"] / box["height"]
    height = (PATH_SPAN_M / 2) / (aspect * math.tan(CAMERA_FOV_RAD / 2))
    cx, cy = PATH_CENTRE
    for client in viewer.server.get_clients().values():
        client.camera.up_direction = (0.0, 1.0, 0.0)
        client.camera.look_at = (cx, cy, 0.0)
        client.camera.position = (cx, cy, height)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "viewer-fig3b.png")
    p.add_argument("--at", type=float, default=8.0, metavar="S", help="seconds into the run (default 8.0)")
    args = p.parse_args()
    shoot(args.out, args.at)
    return 0


if __name__ == "__main__":
    sys.exit(main())
