"""What the page's controls do: every command through :mod:`racbot.client.api`, disturbances as ``wire.Disturb``.

:class:`Commands` is called from viser's GUI and click callbacks.  A command
that waits for the robot's answer runs on a small thread pool, so the page
never blocks; its :class:`~racbot.client.api.Outcome` (accepted, or the
robot's reason for rejecting it) becomes the page's "last answer" line
through :meth:`Telemetry.answer`.  Team and field halts have no single
answer: each robot's answer (and any rejection) arrives as its event.

Steering: once the user checks "click to go" (it starts unchecked, so a
stray click does nothing), a click on the field sends the selected robot
``setPosition`` to the point where the click's ray meets the plane z = 0,
with the heading in "click heading (rad)"; "go" sends the x, y,
h typed in.  "drive" sends ``setVelocity(speed, angle)`` renewed by the client
library while it stays checked (changing speed or angle re-sends it) and
cancels the renewal when unchecked; it unchecks itself when the robot takes
another command (a halt) or refuses one.  "reset view" puts every page's
camera back to the top view (``scene.configure_camera``); "clear track"
removes the replays' tracks.  Only :meth:`watch_drive` touches viser from the
render thread; the pool threads only store.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import viser

from racbot.wire import codec as wire
from racbot.client.api import Field, Outcome, Robot, RobotRef
from racbot.client.viewer.model import Telemetry
from racbot.client.viewer.panels import BLOCK_S, DRAG_N, DRAG_S, HIDE_S, NO_ROBOT, PUSH_NS, Panels
from racbot.client.viewer.replay import REPLAYS, ReplayRunner
from racbot.client.viewer.scene import FieldGeometry, configure_camera
from racbot.client.viewer.text import position_call, quantity, velocity_call

DRAG_ANCHOR_BEHIND_M = 1.0  # anchor this far beyond the boundary on the robot's own side
COMMAND_THREADS = 4
DISTURB_UNITS = {"duration": "s", "ix": "N·s", "iy": "N·s", "force": "N", "anchor": "m", "ratio": ""}
DISTURB_DECIMALS = 2

# The drive toggle's setVelocity ttl: a person steering from a browser on a busy machine.  The
# viewer renews it every ttl/3; a stall of the viewer longer than 2/3 of it lets the robot time
# out and brake (the library's 0.5 s default is for strategies that renew from a steady loop).
DRIVE_TTL_S = 1.0


def disturb_detail(values: dict[str, Any]) -> str:
    """A disturbance's values as the answer line writes them: ``ix=-0.24 N·s, iy=0.44 N·s``."""
    def one(name: str, value: Any) -> str:
        if isinstance(value, str):
            return value
        if isinstance(value, tuple):
            return "(" + ", ".join(one(name, v) for v in value) + ")"
        return quantity(value, DISTURB_UNITS[name], DISTURB_DECIMALS)
    return ", ".join(f"{name}={one(name, value)}" for name, value in values.items())


class Commands:
    """The controls of one page, bound to one :class:`Field`."""

    def __init__(self, field: Field, telemetry: Telemetry, panels: Panels, geometry: FieldGeometry,
                 publish: Callable[[wire.Disturb], None]) -> None:
        self.field, self.telemetry, self.panels, self.geometry = field, telemetry, panels, geometry
        self._publish = publish
        self.replays = ReplayRunner(telemetry, publish)
        self._pool = ThreadPoolExecutor(max_workers=COMMAND_THREADS, thread_name_prefix="racbot-viewer-cmd")
        self._drive_ref: RobotRef | None = None  # the robot "drive" last sent setVelocity to
        self._driving: RobotRef | None = None  # ... once it accepted and the renewal runs
        self._drive_failed = False
        self._quiet_drive = False

    def connect(self, server: viser.ViserServer) -> None:
        """Wire every button, input and scene click of the page to its command."""
        p = self.panels
        p.reset_view.on_click(lambda _e: configure_camera(server, self.geometry))
        p.go.on_click(lambda _e: self.go(p.go_x.value, p.go_y.value, p.go_h.value))
        p.drive.on_update(lambda _e: self.drive_changed())
        p.speed.on_update(lambda _e: self.drive_retune())
        p.angle.on_update(lambda _e: self.drive_retune())
        p.halt_robot.on_click(lambda _e: self.halt("robot"))
        p.halt_team.on_click(lambda _e: self.halt("team"))
        p.halt_all.on_click(lambda _e: self.halt("all"))
        for command, button in (("HALT", p.ref_halt), ("STOP", p.ref_stop), ("FORCE_START", p.ref_start)):
            button.on_click(lambda _e, command=command: self.referee(command))
        p.block.on_click(lambda _e: self.disturb("block_wheel", side="left", duration=BLOCK_S))
        p.hide.on_click(lambda _e: self.disturb("hide", duration=HIDE_S))
        p.push.on_click(lambda _e: self.push())
        p.drag.on_click(lambda _e: self.drag())
        p.clear.on_click(lambda _e: self.disturb("clear"))
        for name, button in (("Fig. 3A", p.fig3a), ("Fig. 3B", p.fig3b), ("Fig. 3C", p.fig3c)):
            button.on_click(lambda _e, name=name: self.replay(name))
        p.replay_stop.on_click(lambda _e: self._pool.submit(self.replays.stop))
        p.clear_track.on_click(lambda _e: self.telemetry.clear_replay_tracks())
        server.scene.on_click()(self.on_scene_click)

    def close(self) -> None:
        """Stop the replay and wait for the commands in flight."""
        self.replays.stop()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def selected(self) -> RobotRef | None:
        """The robot chosen in the page's dropdown, None when no robot is alive."""
        value = self.panels.robot.value
        try:
            return None if value == NO_ROBOT else RobotRef.parse(value)
        except ValueError:
            return None

    def _robot(self) -> Robot | None:
        ref = self.selected()
        if ref is None:
            self.telemetry.answer("no robot selected", False)
            return None
        return self.field.robot(ref.team, ref.id)

    def _submit(self, what: str, command: Callable[[], Outcome],
                then: Callable[[Outcome], None] | None = None) -> None:
        def job() -> None:
            try:
                outcome = command()
            except Exception as exc:  # bad numbers (ValueError), a closed Field...
                self.telemetry.answer(f"{what}: not sent: {exc}", False)
                return
            self.telemetry.answer(f"{what}: {outcome}", outcome.accepted, outcome.seq)
            if then is not None:
                then(outcome)
        self._pool.submit(job)

    def go(self, x: float, y: float, h: float) -> None:
        """setPosition(x, y, h) [m, m, rad] to the selected robot."""
        robot = self._robot()
        if robot is not None:
            self._submit(f"{robot.ref} {position_call(x, y, h)}",
                         lambda: robot.set_position(float(x), float(y), float(h)))

    def on_scene_click(self, event: viser.SceneClickEvent) -> None:
        """A click on the scene: go to where its ray meets the field (z = 0), if "click to go" is checked."""
        if not self.panels.click_go.value:
            return
        (ox, oy, oz), (dx, dy, dz) = event.ray_origin, event.ray_direction
        if dz >= -1e-9:
            return  # the ray does not come down onto the field
        s = -oz / dz
        self.go(ox + s * dx, oy + s * dy, self.panels.click_h.value)

    def drive_changed(self) -> None:
        if self._quiet_drive:
            return
        if self.panels.drive.value:
            self.drive_retune()
        else:
            self.stop_drive("drive off: renewals stopped, the robot brakes when its ttl runs out")

    def drive_retune(self) -> None:
        """(Re)send setVelocity with the speed and angle shown, renewed, while "drive" is checked."""
        if not self.panels.drive.value:
            return
        robot = self._robot()
        if robot is None:
            self._uncheck_drive()
            return
        previous, self._drive_ref = self._drive_ref, robot.ref
        if previous is not None and previous != robot.ref:
            self._pool.submit(self.field.robot(previous.team, previous.id).cancel_velocity)
        v, angle = float(self.panels.speed.value), float(self.panels.angle.value)

        def started(outcome: Outcome) -> None:
            if self._drive_ref != robot.ref:
                return  # switched off or to another robot meanwhile
            if outcome.accepted and robot.renewing:
                self._driving = robot.ref
            else:
                self._drive_failed = True  # the render thread unchecks "drive"
        self._submit(f"{robot.ref} {velocity_call(v, angle)} renewed",
                     lambda: robot.set_velocity(v, angle, ttl=DRIVE_TTL_S), started)

    def stop_drive(self, reason: str | None) -> None:
        ref, self._drive_ref, self._driving = self._drive_ref, None, None
        self._uncheck_drive()
        if ref is not None:
            self._pool.submit(self.field.robot(ref.team, ref.id).cancel_velocity)
            if reason:
                self.telemetry.answer(f"{ref} {reason}", True)

    def _uncheck_drive(self) -> None:
        if not self.panels.drive.value:
            return
        self._quiet_drive = True
        try:
            self.panels.drive.value = False
        finally:
            self._quiet_drive = False

    def halt(self, scope: str) -> None:
        """Halt the selected robot (``robot``), its team (``team``) or every robot (``all``); ends a replay."""
        if self.replays.running:
            self._pool.submit(self.replays.stop)
        if scope == "all":
            self._send_group("halt all", self.field.halt_all)
            return
        robot = self._robot()
        if robot is None:
            return
        if scope == "robot":
            self._submit(f"{robot.ref} halt", robot.halt)
        else:
            self._send_group(f"halt team {robot.ref.team}", self.field.team(robot.ref.team).halt)

    def referee(self, command: str) -> None:
        """Give the referee ``command``; its answer (or that no referee answered) is the page's last answer."""
        self._submit(f"referee {command}", lambda: self.field.referee(command))

    def _send_group(self, what: str, send: Callable[[], int]) -> None:
        """A team or field halt: no single answer; each robot's (and any rejection) arrives as its event."""
        def job() -> None:
            try:
                seq = send()
            except Exception as exc:
                self.telemetry.answer(f"{what}: not sent: {exc}", False)
                return
            self.telemetry.answer(f"{what} sent (seq={seq}): every robot answers on its event key", True)
        self._pool.submit(job)

    def disturb(self, kind: str, **values: Any) -> None:
        """Send the simulated field a ``wire.Disturb`` of ``kind`` for the selected robot."""
        ref = self.selected()
        if ref is None:
            self.telemetry.answer("no robot selected", False)
            return
        if not self.telemetry.sim_alive:
            self.telemetry.answer(f"{ref} {kind}: no simulated field on this network (nothing holds sim/alive)",
                                  False)
            return
        msg = wire.Disturb(kind, ref.team, ref.id, **values)
        self._publish(msg)
        self.telemetry.answer(f"{ref} disturbance {kind}({disturb_detail(values)}) sent to the field", True)

    def push(self) -> None:
        """An impulse of PUSH_NS to the selected robot's left."""
        state = self._selected_state()
        h = state.pose[2] if state is not None else 0.0
        self.disturb("push", ix=-PUSH_NS * math.sin(h), iy=PUSH_NS * math.cos(h))

    def drag(self) -> None:
        """A cable pulling DRAG_N for DRAG_S towards the robot's own side of the field."""
        ref, state = self.selected(), self._selected_state()
        if ref is None:
            self.telemetry.answer("no robot selected", False)
            return
        side = -1.0 if ref.team == "blue" else 1.0  # blue starts on the −x half, yellow on +x
        g = self.geometry
        anchor = (side * (g.length_m / 2 + g.boundary_m + DRAG_ANCHOR_BEHIND_M), state.pose[1] if state else 0.0)
        self.disturb("drag", force=DRAG_N, anchor=anchor, duration=DRAG_S)

    def _selected_state(self) -> wire.State | None:
        ref = self.selected()
        data = self.telemetry.get(ref) if ref is not None else None
        return data.state if data is not None else None

    def replay(self, name: str) -> None:
        """Start the replay ``name`` (a key of ``REPLAYS``) with the selected robot."""
        robot = self._robot()
        if robot is None:
            return
        if not self.telemetry.sim_alive:
            self.telemetry.answer(f"{name}: needs the simulated field (racbot field) for its disturbances", False)
            return
        self.stop_drive(None)
        if not self.replays.start(REPLAYS[name], robot):
            self.telemetry.answer(f"{name}: a replay is already running (stop it first)", False)

    def watch_drive(self) -> None:
        """Uncheck "drive" once its setVelocity was refused or its renewal ended (a halt, another sender)."""
        if self._drive_failed:
            self._drive_failed = False
            self._drive_ref = self._driving = None
            self._uncheck_drive()
            return
        ref = self._driving
        if ref is None or self.field.robot(ref.team, ref.id).renewing:
            return
        self._drive_ref = self._driving = None
        self._uncheck_drive()  # the answer line shows the command (or the rejection) that ended it
