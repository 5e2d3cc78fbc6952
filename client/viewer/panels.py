"""The viewer's GUI: the selected robot's panel (right) and the field's panel (below it).

:class:`Panels` builds every widget once and exposes the handles the app
wires to commands (``go``, ``drive``, the halts, the disturbances, the
replays).  Its ``show_*`` methods turn stored telemetry into text and plot
data; the render thread calls them, at most a few times a second.

Robot panel: the robot chooser (blue/0 first, else the lowest alive; a
robot the user picks stays chosen while it lives), the last answer line,
steering (click to go, off until checked, with the heading given; go to
x/y/h; speed + angle + drive toggle; halt robot/team/all), the robot's status
and three uPlot plots of the last 10 s (``model.WINDOW_S``): tracking error,
velocities against their references, torques; the legend of the scene.
Field panel: "reset view", the robots' table, the simulated field's
disturbances and the replays of the paper's Fig. 3 ("clear track" removes
their tracks).  Every number is written by :mod:`~racbot.client.viewer.text`,
with its unit: m, rad, m/s, rad/s, N, N·s, N·m, s.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import viser

from racbot.wire import codec as wire
from racbot.client.api import RobotRef
from racbot.client.viewer.model import HISTORY_COLUMNS, Answer, ReplayStatus
from racbot.client.viewer.scene import COV_MAGNIFICATION
from racbot.client.viewer.text import POSE_UNITS, VELOCITY_UNITS, quantities, quantity

NO_ROBOT = "(no robot)"
_COL = {name: i for i, name in enumerate(HISTORY_COLUMNS)}
_PLOT_POINTS = 250  # the plots are decimated to about this many points
# The disturbance buttons, each labelled with its size.
PUSH_NS = 0.5  # impulse of "push", to the robot's left (N·s)
DRAG_N, DRAG_S = 1.5, 5.0  # "cable drag"
BLOCK_S = HIDE_S = 1.0  # "block left wheel", "hide from vision"

LEGEND = (f"**Legend** — filled disc: estimated pose (team colour, dark bar = heading) · "
          f"grey ring: ground truth (simulated field) · magenta: 2σ position ellipse ×{COV_MAGNIFICATION:g} · "
          "white dots: vision samples (last 300); stray white dots away from a robot are the simulated "
          "camera's outliers, vision samples the robot's filter rejects (\"outliers rejected\" in its status) · "
          "line: last 10 s of estimates · red line: a replay's track, kept until \"clear track\" · "
          "orange ring: target · small cyan ring: planner reference and mode.")


def _plot(gui: viser.GuiApi, title: str, labels: Sequence[tuple[str, str, str]],
          scales: Sequence[str]) -> viser.GuiUplotHandle:
    """A uPlot over time (s, relative to now) with one or two y scales (left, right)."""
    series: list[dict] = [{"label": "t (s)"}]
    for label, colour, scale in labels:
        series.append({"label": label, "stroke": colour, "width": 1.5, "scale": scale})
    axes: list[dict] = [{"label": "s"}]
    for i, scale in enumerate(scales):
        axis: dict = {"scale": scale, "label": scale, "side": 3 if i == 0 else 1}
        if i:
            axis["grid"] = {"show": False}
        axes.append(axis)
    data = tuple(np.zeros(2) for _ in series)
    return gui.add_uplot(data, tuple(series), title=title, scales={"x": {"time": False}},  # type: ignore[arg-type]
                         axes=tuple(axes), aspect=2.0, legend={"show": True})  # type: ignore[arg-type]


def _q(value: float, unit: str, decimals: int = 3) -> str:
    """A live number: every place kept, so the line keeps its width."""
    return quantity(value, unit, decimals, trim=False)


def robot_status(state: wire.State | None, truth: wire.Truth | None, events: Sequence[wire.Event]) -> str:
    """The selected robot's panel as markdown."""
    if state is None:
        return "no state received yet"
    x, y, h = state.pose
    ex, ey, eh = state.error
    lines = [f"**mode** `{state.mode}`" + ("" if state.localized else " · not localized")
             + (" · arrived" if state.arrived and state.mode == "position" else ""),
             f"**pose** x {_q(x, 'm')}, y {_q(y, 'm')}, h {_q(h, 'rad')}"]
    if state.target is not None:
        lines.append(f"**target** {quantities(state.target, POSE_UNITS, trim=False)}")
    lines.append(f"**tracking error** (robot frame) x {_q(ex, 'm', 4)}, y {_q(ey, 'm', 4)}, h {_q(eh, 'rad', 4)}")
    if truth is not None:
        dx, dy = x - truth.pose[0], y - truth.pose[1]
        dh = math.remainder(h - truth.pose[2], 2 * math.pi)
        lines.append(f"**estimate − truth** {_q(math.hypot(dx, dy) * 1000, 'mm', 1)}, h {_q(dh, 'rad', 4)}")
    lines += [f"**v, ω** {quantities(state.vel, VELOCITY_UNITS, trim=False)} · ref "
              f"{quantities(state.ref[3:], VELOCITY_UNITS, trim=False)} · desired "
              f"{quantities(state.vel_desired, VELOCITY_UNITS, trim=False)}",
              f"**torques** L {_q(state.torque[0], 'N·m', 4)}, R {_q(state.torque[1], 'N·m', 4)}",
              # the adaptive parameters: inertia, friction, bias (protocol.md)
              f"**θ_v** {quantities(state.theta_v, ('kg', 'N·s/m', 'N'), trim=False)} · "
              f"**θ_ω** {quantities(state.theta_w, ('kg·m²', 'N·m·s', 'N·m'), trim=False)}"]
    age = "—" if state.vision_age is None else f"{state.vision_age * 1000:.0f} ms"
    g = state.gating
    lines.append(f"**vision age** {age} · applied {g.get('applied', 0)} · outliers rejected {g.get('outliers', 0)}"
                 f" · too late {g.get('too_late', 0)}")
    lp = state.loop
    if lp:
        lines.append(f"**loop** {lp.get('rate_hz', 0.0):.1f} Hz · lateness p50 {lp.get('lateness_p50', 0.0) * 1e3:.2f}"
                     f" / p99 {lp.get('lateness_p99', 0.0) * 1e3:.2f} / max {lp.get('lateness_max', 0.0) * 1e3:.2f} ms"
                     f" · overruns {int(lp.get('overruns', 0))}")
    if events:
        runs: list[list] = []  # consecutive events of one kind, e.g. a renewal's "accepted" × n
        for e in events:
            if runs and runs[-1][0] == e.kind:
                runs[-1][1] += 1
            else:
                runs.append([e.kind, 1])
        lines.append("**events** " + ", ".join(kind + (f" ×{n}" if n > 1 else "") for kind, n in runs[-4:]))
    return "  \n".join(lines)


def game_text(state: wire.GameState | None) -> str:
    """The referee's state in one line: command, score, clock (or that no referee is heard)."""
    if state is None:
        return "referee: not heard (robots play without one; `racbot referee` starts a game)"
    minutes, seconds = divmod(int(round(state.time_left)), 60)
    text = (f"**{state.command}** · blue **{state.score[0]}** : **{state.score[1]}** yellow · "
            f"{minutes}:{seconds:02d} left · {state.stage.lower().replace('_', ' ')}")
    return text + (f" · next {state.next_command}" if state.next_command else "")


def field_table(rows: Sequence[tuple[str, wire.State | None]]) -> str:
    """The robots alive as a markdown table: robot, mode, pose."""
    if not rows:
        return "no robot alive on this field"
    out = ["| robot | mode | x (m) | y (m) | h (rad) |", "|---|---|---|---|---|"]
    for name, state in rows:
        if state is None:
            out.append(f"| {name} | — | | | |")
        else:
            x, y, h = (quantity(v, trim=False) for v in state.pose)  # the units are in the header
            out.append(f"| {name} | {state.mode} | {x} | {y} | {h} |")
    return "\n".join(out)


class Panels:
    """Every widget of the page; the app reads the inputs and wires the buttons."""

    def __init__(self, server: viser.ViserServer) -> None:
        gui = self.gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=True, show_share_button=False)
        gui.main_panel.dock_right()
        gui.main_panel.set_width(460)
        self.robot = gui.add_dropdown("robot", (NO_ROBOT,), initial_value=NO_ROBOT)
        self._auto_robot = NO_ROBOT  # what set_robots chose; any other value is the user's pick
        self.answer = gui.add_markdown("**last answer** —")
        with gui.add_folder("Steer"):
            self.click_go = gui.add_checkbox("click to go", False,
                                             hint="when checked, a click on the field sends setPosition there, "
                                                  "heading below")
            self.click_h = gui.add_number("click heading (rad)", 0.0, min=-math.pi, max=math.pi, step=0.01)
            self.go_x = gui.add_number("go x (m)", 0.0, step=0.01)
            self.go_y = gui.add_number("go y (m)", 0.0, step=0.01)
            self.go_h = gui.add_number("go h (rad)", 0.0, min=-math.pi, max=math.pi, step=0.01)
            self.go = gui.add_button("go", hint="setPosition(x, y, h) to the selected robot")
            self.speed = gui.add_number("speed (m/s)", 0.3, min=-2.0, max=2.0, step=0.05)
            self.angle = gui.add_slider("angle (rad)", -math.pi, math.pi, 0.01, 0.0)
            self.drive = gui.add_checkbox("drive", False, hint="setVelocity, renewed while checked")
            self.halt_robot = gui.add_button("halt robot", color="red")
            self.halt_team = gui.add_button("halt team", color="red")
            self.halt_all = gui.add_button("halt all", color="red")
        with gui.add_folder("Robot"):
            self.status = gui.add_markdown("no robot selected")
            self.plot_err = _plot(gui, "tracking error", [("|e_xy| (m)", "#d6336c", "m"),
                                                          ("e_h (rad)", "#1c7ed6", "rad")], ["m", "rad"])
            self.plot_vel = _plot(gui, "v and ω against the reference",
                                  [("v (m/s)", "#2f9e44", "m/s"), ("v_ref", "#8ce99a", "m/s"),
                                   ("ω (rad/s)", "#f76707", "rad/s"), ("ω_ref", "#ffc078", "rad/s")],
                                  ["m/s", "rad/s"])
            self.plot_tau = _plot(gui, "wheel torques", [("τ_L (N·m)", "#7048e8", "N·m"),
                                                         ("τ_R (N·m)", "#0c8599", "N·m")], ["N·m"])
        gui.add_markdown(LEGEND)

        field_panel = gui.add_panel()
        with field_panel.add_tab("Field"):
            self.reset_view = gui.add_button("reset view", hint="every page's camera back to the top view")
            self.table = gui.add_markdown(field_table([]))
            with gui.add_folder("Referee"):
                self.game = gui.add_markdown(game_text(None))
                self.ref_halt = gui.add_button("HALT", color="red",
                                               hint="the referee's HALT: every robot stops and stays still")
                self.ref_stop = gui.add_button("STOP", hint="the referee's STOP: every robot at most 1.5 m/s")
                self.ref_start = gui.add_button("FORCE_START", color="green", hint="play on")
            with gui.add_folder("Simulated field"):
                self.sim_note = gui.add_markdown("simulated field: not seen")
                self.block = gui.add_button(f"block left wheel {quantity(BLOCK_S, 's')}")
                self.hide = gui.add_button(f"hide from vision {quantity(HIDE_S, 's')}")
                self.push = gui.add_button(f"push {quantity(PUSH_NS, 'N·s')}")
                self.drag = gui.add_button(f"cable drag {quantity(DRAG_N, 'N')}, {quantity(DRAG_S, 's')}")
                self.clear = gui.add_button("clear disturbances")
            with gui.add_folder("Replay (paper Fig. 3)"):
                self.fig3a = gui.add_button("Fig. 3A", hint="setPosition to (0, 0, 0) against a 1.5 N cable")
                self.fig3b = gui.add_button("Fig. 3B", hint="setVelocity 0.3 m/s; left wheel held twice; vision hidden 1 s")
                self.fig3c = gui.add_button("Fig. 3C", hint="setVelocity 0.3 m/s at 0, then 1.3 rad twice, then halt")
                self.replay_stop = gui.add_button("stop replay")
                self.clear_track = gui.add_button("clear track", hint="remove the replays' tracks from the field")
                self.replay_bar = gui.add_progress_bar(0.0, animated=False)
                self.replay_text = gui.add_markdown("no replay running")
        field_panel.dock_below(gui.main_panel)

    # --- the render thread's updates -------------------------------------------------

    def set_robots(self, alive: Sequence[RobotRef]) -> None:
        """Offer the robots alive, blue 0..15 then yellow 0..15.

        The lowest is chosen (blue/0 whenever it is alive) unless the user
        picked another robot, which stays chosen while it is alive.
        """
        ordered = sorted(alive, key=lambda r: (wire.TEAMS.index(r.team), r.id))
        options = tuple(str(r) for r in ordered) or (NO_ROBOT,)
        picked = self.robot.value != self._auto_robot and self.robot.value in options
        if tuple(self.robot.options) != options:
            self.robot.options = options
        if not picked:
            self.robot.value = self._auto_robot = options[0]

    def show_answers(self, answers: Sequence[Answer]) -> None:
        if not answers:
            return
        last = answers[-1]
        self.answer.content = f"**last answer** (#{last.n}) {last.text}"

    def show_status(self, text: str) -> None:
        if self.status.content != text:
            self.status.content = text

    def show_table(self, text: str) -> None:
        if self.table.content != text:
            self.table.content = text

    def show_game(self, state: wire.GameState | None) -> None:
        text = game_text(state)
        if self.game.content != text:
            self.game.content = text

    def show_sim(self, alive: bool) -> None:
        text = "simulated field: **running**" if alive else "simulated field: not seen (disturbances need `racbot field`)"
        if self.sim_note.content != text:
            self.sim_note.content = text

    def show_replay(self, status: ReplayStatus) -> None:
        self.replay_bar.value = 100.0 * max(0.0, min(1.0, status.fraction))
        self.replay_bar.animated = status.running
        self.replay_text.content = (f"**{status.name}** " if status.name else "") + status.text

    def show_plots(self, rows: np.ndarray) -> None:
        """Redraw the three plots from history rows (shape (N, len(HISTORY_COLUMNS)))."""
        if len(rows) < 2:
            rows = np.zeros((2, len(HISTORY_COLUMNS)))
        step = max(1, -(-len(rows) // _PLOT_POINTS))
        rows = rows[::-step][::-1]  # decimated from the newest, so "now" is always drawn
        t = rows[:, _COL["t"]] - rows[-1, _COL["t"]]
        rows = rows.astype(np.float32)  # half the bytes to the page (the plots were 3/4 of its traffic)
        c = lambda name: rows[:, _COL[name]]  # noqa: E731
        self.plot_err.data = (t, c("e_xy"), c("e_h"))
        self.plot_vel.data = (t, c("v"), c("v_ref"), c("w"), c("w_ref"))
        self.plot_tau.data = (t, c("tau_l"), c("tau_r"))
