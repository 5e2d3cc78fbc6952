"""The viewer under load: 12 robots streaming state at 50 Hz.

    .venv/bin/python bench/bench_viewer.py [--robots 12] [--seconds 10]

This process is the Zenoh router (127.0.0.1, a free port) and plays 12 robots:
liveliness tokens, State at 50 Hz, Truth at 50 Hz and one 60 Hz vision frame
carrying all of them.  It starts ``racbot view`` on a free port, opens the page
in headless Chromium (so the viewer really serves a client) and measures:

- the viewer process's CPU (user + system time over wall time, from /proc),
  against a floor measured in the same run: a bare subscriber process that
  receives and decodes the same streams and does nothing else;
- the latency from a robot's state to the page: the bench publishes a state
  for the selected robot whose x is a fresh marker value and times, in the
  browser, until the panel shows it.

Prints one table.  Target: the viewer uses under half a core.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from racbot.wire import codec as wire
from racbot.wire.net import NetConfig, free_port, open_session, stream_publisher

CHROMIUM = "/usr/bin/chromium"
BARE_SUBSCRIBER = """
import sys, threading, msgpack, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/shared_memory/enabled", "false")
c.insert_json5("connect/endpoints", '["%s"]' % sys.argv[1])
s = zenoh.open(c)
for key in ("racbot/robot/*/*/state", "racbot/sim/*/*/truth", "racbot/vision/*"):
    s.declare_subscriber(key, lambda sample: msgpack.unpackb(sample.payload.to_bytes()))
print("ready", flush=True)
threading.Event().wait()
"""



def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure_cpu(pid: int, seconds: float) -> float:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)  # the measurement window itself, not a synchronisation
    return (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


class FakeRobots:
    """n robots driving circles: states and truth at 50 Hz, one vision frame at 60 Hz."""

    def __init__(self, session, keys: wire.Keys, n: int) -> None:
        self.robots = [("blue" if i < 6 else "yellow", i % 6) for i in range(n)]
        self.keys, self.session = keys, session
        self.tokens = [session.liveliness().declare_token(keys.alive(t, i)) for t, i in self.robots]
        self.state_pubs = [stream_publisher(session, keys.state(t, i)) for t, i in self.robots]
        self.truth_pubs = [stream_publisher(session, keys.sim_truth(t, i), realtime=True) for t, i in self.robots]
        self.vision_pub = stream_publisher(session, keys.vision(0), realtime=True)
        self.stop = threading.Event()
        self.marker: float | None = None  # x of robot 0 while a latency trial runs
        self.sent = 0

    def pose(self, k: int, t: float) -> tuple[float, float, float]:
        a = 0.5 * t + k
        return (-3.0 + (k % 6) * 1.2 + 0.4 * math.cos(a), -2.0 + (k // 6) * 2.0 + 0.4 * math.sin(a), a + math.pi / 2)

    def state(self, k: int, t: float) -> wire.State:
        team, rid = self.robots[k]
        x, y, h = self.pose(k, t)
        if k == 0 and self.marker is not None:
            x = self.marker
        return wire.State(t=t, team=team, id=rid, mode="velocity", pose=(x, y, h), vel=(0.2, 0.5), target=None,
                          cov=(1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-4), ref=(x, y, h, 0.2, 0.5),
                          gating={"applied": 1, "outliers": 0}, loop={"rate_hz": 500.0, "lateness_p99": 1e-4})

    def run(self) -> None:
        next_state = next_vision = time.monotonic()
        frame = 0
        while not self.stop.is_set():
            now = time.monotonic()
            t = time.time()
            if now >= next_state:
                next_state += 0.02
                for k in range(len(self.robots)):
                    self.state_pubs[k].put(self.state(k, t).encode())
                    x, y, h = self.pose(k, t)
                    team, rid = self.robots[k]
                    self.truth_pubs[k].put(wire.Truth(t, team, rid, (x, y, h), (0.2, 0.5)).encode())
                    self.sent += 2
            if now >= next_vision:
                next_vision += 1 / 60
                frame += 1
                dets = tuple(wire.Detection(team, rid, *self.pose(k, t - 0.04))
                             for k, (team, rid) in enumerate(self.robots))
                self.vision_pub.put(wire.VisionFrame(frame, 0, t - 0.04, t, dets).encode())
            self.stop.wait(max(0.0, min(next_state, next_vision) - time.monotonic()))

    def close(self) -> None:
        for tok in self.tokens:
            tok.undeclare()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=12)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--trials", type=int, default=20)
    args = parser.parse_args()

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(NetConfig(connect=(), listen=(endpoint,), mode="router"))
    fake = FakeRobots(session, wire.Keys(), args.robots)
    feeder = threading.Thread(target=fake.run, daemon=True)
    feeder.start()
    http_port = free_port()
    procs: list[subprocess.Popen] = []
    try:
        viewer = subprocess.Popen([sys.executable, "-m", "racbot.client.cli", "view", "--port", str(http_port),
                                   "--connect", endpoint], stderr=subprocess.PIPE, text=True)
        procs.append(viewer)
        for line in viewer.stderr:  # type: ignore[union-attr]
            if "viewer:" in line:
                break
        bare = subprocess.Popen([sys.executable, "-c", BARE_SUBSCRIBER, endpoint], stdout=subprocess.PIPE, text=True)
        procs.append(bare)
        bare.stdout.readline()  # type: ignore[union-attr]

        from playwright.sync_api import sync_playwright
        with sync_playwright() as pw, tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
            browser = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, headless=True, viewport={"width": 1400, "height": 900},
                args=["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                      "--disable-background-networking", "--disable-component-update", "--disable-sync"])
            page = browser.pages[0] if browser.pages else browser.new_page()
            page.goto(f"http://127.0.0.1:{http_port}")
            page.wait_for_selector("canvas", timeout=30000)
            page.wait_for_function("() => document.body.innerText.includes('blue/0')", timeout=30000)
            print("page up; measuring CPU ...", file=sys.stderr)
            viewer_cpu = measure_cpu(viewer.pid, args.seconds)
            bare_cpu = measure_cpu(bare.pid, args.seconds)
            latencies = []
            for trial in range(args.trials):
                marker = 3.0 + trial * 0.0111 + 0.0003
                text = f"{marker:.3f}"
                t0 = time.monotonic()
                fake.marker = marker
                try:
                    page.wait_for_function(f"() => document.body.innerText.includes('{text}')",
                                           timeout=5000, polling="raf")
                    latencies.append((time.monotonic() - t0) * 1000)
                except Exception:
                    print(f"trial {trial}: marker {text} not shown within 5 s", file=sys.stderr)
                fake.marker = None
            browser.close()
        print(f"\n{'measurement':44s} {'value':>10s}  {'floor / target':>28s}")
        print(f"{'viewer CPU, ' + str(args.robots) + ' robots at 50 Hz (cores)':44s} {viewer_cpu:10.3f}  "
              f"{'bare subscriber ' + format(bare_cpu, '.3f'):>28s}")
        if latencies:
            lat = sorted(latencies)
            print(f"{'state -> page latency median (ms)':44s} {statistics.median(lat):10.1f}  "
                  f"{'(n=' + str(len(lat)) + ')':>28s}")
            print(f"{'state -> page latency p90 (ms)':44s} {lat[int(0.9 * (len(lat) - 1))]:10.1f}")
        verdict = "PASS" if viewer_cpu < 0.5 else "FAIL"
        print(f"\n  {verdict}  viewer CPU {viewer_cpu:.3f} < 0.5 core")
    finally:
        fake.stop.set()
        feeder.join(5)
        for p in procs:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        fake.close()
        session.close()


if __name__ == "__main__":
    main()
