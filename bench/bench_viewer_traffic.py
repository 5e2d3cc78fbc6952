"""What the viewer sends a page: bytes a second by kind, the plots as they were and as they are.

    .venv/bin/python bench/bench_viewer_traffic.py [--seconds 20]

Starts ``racbot field --robots blue:0,yellow:0`` and one ``racbot robot`` a
team on a free loopback port (the robots idle, as in a demo nobody steers),
runs the viewer in this process with viser's outgoing messages counted by
kind (their msgpack size plus their binary buffers), and opens the page in
headless Chromium.  Two phases of ``--seconds`` each, in the same run:

- ``float64 plots`` (the baseline): the plots sent as before fc632d9, the
  history rows in float64, decimated by a step rounded down (up to 499
  points);
- ``float32 plots``: this checkout (float32, at most 250 points).

A page slowed by a loaded machine (SwiftShader draws WebGL on the CPU)
falls behind what it is sent; less traffic, less to fall behind.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import time

import msgspec
import numpy as np
from viser.infra import _messages

from racbot.wire.net import NetConfig, free_port

CHROMIUM = "/usr/bin/chromium"
_bytes: collections.Counter[str] = collections.Counter()
_original = _messages.Message.as_serializable_dict


def _counted(self, binary_buffers):  # type: ignore[no-untyped-def]
    before = sum(b.nbytes for b in binary_buffers)
    out = _original(self, binary_buffers)
    size = len(msgspec.msgpack.encode(out)) + sum(b.nbytes for b in binary_buffers) - before
    name = type(self).__name__
    kind = ("plots" if name == "GuiUpdateMessage" and "data" in out.get("updates", {}) else
            "scene" if name.startswith("Scene") else "panels" if name.startswith("Gui") else "other")
    _bytes[kind] += size
    return out


def _old_show_plots(panels, rows):  # type: ignore[no-untyped-def]
    """Panels.show_plots as it was: float64 rows, the step rounded down."""
    from racbot.client.viewer.panels import _COL, _PLOT_POINTS, HISTORY_COLUMNS

    if len(rows) < 2:
        rows = np.zeros((2, len(HISTORY_COLUMNS)))
    step = max(1, len(rows) // _PLOT_POINTS)
    rows = rows[::-step][::-1]
    t = rows[:, _COL["t"]] - rows[-1, _COL["t"]]
    c = lambda name: rows[:, _COL[name]]  # noqa: E731
    panels.plot_err.data = (t, c("e_xy"), c("e_h"))
    panels.plot_vel.data = (t, c("v"), c("v_ref"), c("w"), c("w_ref"))
    panels.plot_tau.data = (t, c("tau_l"), c("tau_r"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args()
    from playwright import sync_api

    from racbot.client.viewer.app import Viewer
    from racbot.client.viewer.panels import Panels

    _messages.Message.as_serializable_dict = _counted
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cli = [sys.executable, "-m", "racbot.client.cli"]
    field = subprocess.Popen([*cli, "field", "--robots", "blue:0,yellow:0", "--listen", endpoint],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [field]
    try:
        time.sleep(3.0)  # the field listening before the robots connect (a bench, not a test)
        procs += [subprocess.Popen([*cli, "robot", "--team", team, "--id", "0", "--connect", endpoint],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for team in ("blue", "yellow")]
        viewer = Viewer(NetConfig(connect=(endpoint,)), port=0)
        rows = []
        try:
            with sync_api.sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--headless", "--no-sandbox", "--disable-gpu"])
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(viewer.url)
                page.wait_for_selector('canvas[data-engine^="three.js"]', timeout=120_000)
                time.sleep(10.0)  # the robots localized, the plots filled
                current = Panels.show_plots
                for phase, show in (("float64 plots (baseline)", _old_show_plots), ("float32 plots (now)", current)):
                    Panels.show_plots = show  # type: ignore[method-assign]
                    time.sleep(2.0)
                    _bytes.clear()
                    time.sleep(args.seconds)
                    rows.append((phase, {k: v / args.seconds / 1024 for k, v in _bytes.items()}))
                Panels.show_plots = current  # type: ignore[method-assign]
                browser.close()
        finally:
            viewer.close()
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(10)
    print(f"\nviewer -> page, two idle robots, {args.seconds:g} s a phase (KB/s)\n")
    print("| phase | total | plots | scene | panels | other |")
    print("|---|---|---|---|---|---|")
    for phase, kb in rows:
        print(f"| {phase} | {sum(kb.values()):.1f} | {kb.get('plots', 0):.1f} | {kb.get('scene', 0):.1f} | "
              f"{kb.get('panels', 0):.1f} | {kb.get('other', 0):.1f} |")
    base, now = (sum(kb.values()) for _, kb in rows)
    print(f"\nnow / baseline: {now / base:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
