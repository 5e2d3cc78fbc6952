"""An in-process simulated drive: the robot's own body and camera, in real time.

``racbot robot --drive sim`` uses it to run a self-contained robot: each
``read(now)`` steps the body at 1 kHz up to ``now`` (catching up at most
``max_catch_up_s``), the camera watches it, and ``vision(now)`` hands the
controller the frames that have arrived.  Times are the caller's clock.
``write(..., brake=True)`` holds the wheels still as a motor driver would.
"""

from __future__ import annotations

from racbot.server.commands import VisionPose
from racbot.server.config import RobotParams
from racbot.server.drive import EncoderReading
from racbot.server.geometry import Pose
from racbot.sim.camera import Camera, CameraParams
from racbot.sim.robot import RobotBody

_KEY = "self"


class SimDrive:
    def __init__(self, robot: RobotParams, start: Pose, t0_s: float, camera: CameraParams | None = None,
                 seed: int = 0, physics_rate_hz: float = 1000.0, max_catch_up_s: float = 0.05) -> None:
        self.body = RobotBody.at(robot, start, seed=seed + 1)
        self.camera = Camera(camera or CameraParams(), seed=seed)
        self._dt = 1.0 / physics_rate_hz
        self._t0 = t0_s
        self._sim_t = 0.0
        self._torques: tuple[float, float] | None = (0.0, 0.0)  # None: the motor drivers brake
        self.last_data_s: float | None = None
        self._max_catch_up = max_catch_up_s
        self.skipped_s = 0.0

    def _advance(self, now_s: float) -> None:
        target = now_s - self._t0
        if target - self._sim_t > self._max_catch_up:
            self.skipped_s += target - self._sim_t - self._max_catch_up
            self._sim_t = target - self._max_catch_up
        while self._sim_t + self._dt <= target:
            self._sim_t += self._dt
            if self._sim_t >= self.camera.next_capture_s:
                self.camera.step(self._sim_t, {_KEY: self.body.pose})
            torques = self._torques
            self.body.step(self._dt, self.body.holding_torques() if torques is None else torques)

    def read(self, now_s: float) -> EncoderReading:
        self._advance(now_s)
        left, right = self.body.encoder_counts
        self.last_data_s = now_s
        return EncoderReading(self._t0 + self._sim_t, left, right)

    def write(self, now_s: float, torque_left_nm: float, torque_right_nm: float, brake: bool = False) -> None:
        self._torques = None if brake else (torque_left_nm, torque_right_nm)

    def vision(self, now_s: float) -> list[VisionPose]:
        out = []
        for frame in self.camera.arrived(now_s - self._t0):
            meas = frame.pose_of(_KEY)
            if meas is not None:
                out.append(VisionPose(meas.t_capture_s + self._t0, meas.x, meas.y, meas.h))
        return out

    def close(self) -> None:
        pass
