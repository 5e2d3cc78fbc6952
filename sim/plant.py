"""The simulated plant: what a real robot and camera have that the controller's model lacks.

A :class:`Plant` names every way the simulated robot may differ from the
controller's model.  ``ideal`` is the model itself (every figure before issue
12 was measured on it); ``realistic`` gives each factor a value typical of a
small-size league robot on carpet under an overhead camera:

=========================  ==========================  =========================================
factor                     realistic                   where the value comes from
=========================  ==========================  =========================================
wheel radius errors        left +1.0 %, right −0.5 %   tyre wear and moulding tolerance; UMBmark
                                                       (Borenstein & Feng 1996) finds E_d ≈ 1 %
wheelbase error            +3 %                        the contact patch's width on soft tyres
traction (each wheel)      μ = 0.8 of half the weight  rubber on SSL carpet, 0.6-1.0 measured:
                                                       about the torque limit, so full torque slips
lateral grip               μ = 0.7                     a sideways push or a fast turn skids
back-EMF                   torque falls to 0 at the    a DC motor's available torque is linear
                           no-load speed (80 rad/s)    in its speed
motor time constant        10 ms (model: 4 ms)         electrical plus gear backlash, measured
                                                       at the wheel
odometry noise             2e-5 m² per metre rolled    σ ≈ 4.5 mm a metre: carpet and tyres
torque delay               2 ms                        a motor board's serial link
encoder delay              1 ms                        the encoder's sampling before the tick
vision noise               1.5 × the filter's σ        the filter is tuned on a calm day
camera bias                1 mm per axis, varying      calibration error drifting with lighting
                           over 20 s, per camera       (a floor no controller can beat in ground
                                                       truth: the robot knows only the camera)
capture stamp jitter       2 ms                        a frame's timestamp is the frame
                                                       grabber's, not the shutter's
mis-identifications        1 in 10,000 frames a robot  another robot's pattern read as this one
                           sees a robot 0.3 m away     (issue 12's identity swap)
                           reported as it for 0.5 s
=========================  ==========================  =========================================

The plant is applied where the simulator builds its robots and camera
(:class:`racbot.sim.field.FieldSim`, and through it the lockstep runner and
``racbot field``): :meth:`Plant.robot` turns the model's parameters into the
true robot's, :meth:`Plant.camera` the model camera into the real one, and
:meth:`Plant.wheels` gives the body its traction.  The ideal plant changes
nothing, bit for bit.  Nothing here reads a clock or draws a random number.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from racbot.server.config import RobotParams
from racbot.sim.camera import CameraParams

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True, slots=True)
class Wheels:
    """What the ideal body assumes away: per-wheel radii, friction-limited traction and grip, back-EMF.

    ``radius_scale``: each wheel's true radius over the model's (left, right).  ``traction_mu``:
    each wheel's ground force is at most this times the weight it carries (half the robot's);
    beyond it the wheel slips, spinning up by the excess torque against ``inertia_kgm2`` (wheel,
    gear and rotor, at the wheel).  ``lateral_mu``: the sideways force the tyres hold at most,
    over the weight (beyond it the robot skids).  ``back_emf``: the torque that drives a wheel
    falls linearly from the motor's limit at rest to zero at ``RobotParams.wheel_speed_max_radps``.
    """

    radius_scale: tuple[float, float] = (1.0, 1.0)
    traction_mu: float = math.inf
    lateral_mu: float = math.inf
    back_emf: bool = False
    inertia_kgm2: float = 2e-5

    def __post_init__(self) -> None:
        if not all(math.isfinite(s) and 0.5 <= s <= 1.5 for s in self.radius_scale) or len(self.radius_scale) != 2:
            raise ValueError(f"Wheels.radius_scale must be two numbers in [0.5, 1.5], got {self.radius_scale!r}")
        for name in ("traction_mu", "lateral_mu"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Wheels.{name} must be > 0 (inf: unlimited), got {getattr(self, name)!r}")
        if not (math.isfinite(self.inertia_kgm2) and self.inertia_kgm2 > 0):
            raise ValueError(f"Wheels.inertia_kgm2 must be finite and > 0, got {self.inertia_kgm2!r}")

    @property
    def ideal(self) -> bool:
        return (self.radius_scale == (1.0, 1.0) and self.traction_mu == math.inf and self.lateral_mu == math.inf
                and not self.back_emf)


IDEAL_WHEELS = Wheels()


@dataclass(frozen=True, slots=True)
class Plant:
    """Every way the simulated robot and camera differ from the controller's model (module docstring)."""

    name: str = "ideal"
    wheels: Wheels = IDEAL_WHEELS
    wheel_base_scale: float = 1.0
    motor_time_constant_s: float | None = None  # None: the model's
    odometry_noise_m2pm: float = 0.0
    torque_delay_s: float = 0.0
    encoder_delay_s: float = 0.0
    vision_sigma_scale: float = 1.0
    vision_bias_m: float = 0.0
    vision_bias_time_s: float = 20.0
    stamp_jitter_s: float = 0.0
    misid_probability: float = 0.0
    misid_distance_m: float = 0.3
    misid_duration_s: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("name", "wheels") or value is None:
                continue
            if isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ValueError(f"Plant.{f.name} must be a finite number >= 0, got {value!r}")
        if not 0.5 <= self.wheel_base_scale <= 1.5:
            raise ValueError(f"Plant.wheel_base_scale must be in [0.5, 1.5], got {self.wheel_base_scale!r}")
        if not self.vision_bias_time_s > 0:
            raise ValueError(f"Plant.vision_bias_time_s must be > 0, got {self.vision_bias_time_s!r}")
        if self.misid_probability > 1:
            raise ValueError(f"Plant.misid_probability must be in [0, 1], got {self.misid_probability!r}")

    def robot(self, model: RobotParams) -> RobotParams:
        """The true robot's parameters, from the controller's model of it."""
        changes: dict[str, float] = {}
        if self.wheel_base_scale != 1.0:
            base = model.wheel_base_m * self.wheel_base_scale
            changes["wheel_base_m"] = base
            changes["body_radius_m"] = max(model.body_radius_m, base / 2)  # the wheels stay inside the body
        if self.motor_time_constant_s is not None:
            changes["motor_time_constant_s"] = self.motor_time_constant_s
        return dataclasses.replace(model, **changes) if changes else model

    def camera(self, model: CameraParams) -> CameraParams:
        """The real camera, from the one the controller's filter was tuned for."""
        if (self.vision_sigma_scale, self.vision_bias_m, self.stamp_jitter_s, self.misid_probability) == (1, 0, 0, 0):
            return model
        return dataclasses.replace(model, sigma_m=model.sigma_m * self.vision_sigma_scale,
                                   sigma_rad=model.sigma_rad * self.vision_sigma_scale,
                                   bias_m=self.vision_bias_m, bias_time_s=self.vision_bias_time_s,
                                   stamp_jitter_s=self.stamp_jitter_s, misid_probability=self.misid_probability,
                                   misid_distance_m=self.misid_distance_m, misid_duration_s=self.misid_duration_s)


IDEAL = Plant()
REALISTIC = Plant(
    name="realistic",
    wheels=Wheels(radius_scale=(1.010, 0.995), traction_mu=0.8, lateral_mu=0.7, back_emf=True),
    wheel_base_scale=1.03,
    motor_time_constant_s=0.010,
    odometry_noise_m2pm=2e-5,
    torque_delay_s=0.002,
    encoder_delay_s=0.001,
    vision_sigma_scale=1.5,
    vision_bias_m=0.001,
    stamp_jitter_s=0.002,
    misid_probability=1e-4,
)
PLANTS: dict[str, Plant] = {"ideal": IDEAL, "realistic": REALISTIC}


def factors(plant: Plant = REALISTIC) -> dict[str, Plant]:
    """``plant``'s factors one at a time: {factor: the ideal plant with that factor alone}."""
    w = plant.wheels
    alone = {
        "wheel radii": {"wheels": Wheels(radius_scale=w.radius_scale)},
        "traction": {"wheels": Wheels(traction_mu=w.traction_mu, inertia_kgm2=w.inertia_kgm2)},
        "lateral grip": {"wheels": Wheels(lateral_mu=w.lateral_mu)},
        "back-EMF": {"wheels": Wheels(back_emf=w.back_emf)},
        "wheelbase": {"wheel_base_scale": plant.wheel_base_scale},
        "motor lag": {"motor_time_constant_s": plant.motor_time_constant_s},
        "odometry noise": {"odometry_noise_m2pm": plant.odometry_noise_m2pm},
        "delays": {"torque_delay_s": plant.torque_delay_s, "encoder_delay_s": plant.encoder_delay_s},
        "vision noise": {"vision_sigma_scale": plant.vision_sigma_scale},
        "camera bias": {"vision_bias_m": plant.vision_bias_m, "vision_bias_time_s": plant.vision_bias_time_s},
        "stamp jitter": {"stamp_jitter_s": plant.stamp_jitter_s},
        "mis-identification": {"misid_probability": plant.misid_probability,
                               "misid_distance_m": plant.misid_distance_m,
                               "misid_duration_s": plant.misid_duration_s},
    }
    return {name: dataclasses.replace(IDEAL, name=name, **changes) for name, changes in alone.items()}
