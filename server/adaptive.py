"""Model-reference adaptive velocity control (errata eqs. 12-13), one channel.

A channel controls one body velocity ``s`` (forward speed v in m/s, or yaw
rate ω in rad/s) of the plant ``J ṡ = u − c s + d`` with unknown inertia ``J``
(mass or moment of inertia), viscous friction ``c`` and constant disturbance
``d`` (the cable drag).  Inputs each tick: the measured ``s``, the desired
``s_d`` and its rate ``ṡ_d``.  Output: the generalised force ``u`` (N or N·m).

Control and adaptation, with ``e = s − s_d`` and ``J₀`` the nominal inertia::

    u   = θ₁ ṡ_d − J₀ λ e + θ₂ s_d + θ₃ + u_c sgn(s_d)
    θ₁' = −ε₁ e ṡ_d              (inertia)
    θ₂' = −ε₂ e s_d              (friction)
    θ₃' = −ε₃ e                  (bias: constant disturbances)

``V = ½ J e² + Σ θ̃ᵢ²/(2εᵢ)`` gives ``V̇ = −(J₀ λ + c) e² ≤ 0``.

This departs from the errata's eq. 12, ``u = θ₁ (ṡ_d − λ e) + ...``, in one
place: the feedback gain is the nominal model's, ``J₀ λ``, not the learned
``θ₁ λ``; the inertia is learned on the feed-forward alone.  Both laws have
the same Lyapunov proof, but only on a plant without delay.  With a loop
delay (torques that reach the motors 10-20 ms late, as on a loaded machine
or a networked drive) the paper's law is the textbook failure of
model-reference adaptation against unmodelled dynamics (Rohrs et al.,
1985): the error correlates with ``−λ e`` itself, ``θ₁`` climbs to its upper
bound and takes the loop gain with it, and the channel breaks into a
saturated oscillation.  Measured in lockstep against a plant whose torques
arrive late (``tests/test_adaptive.py``, ``bench/bench_delay.py``): the
paper's law brought a robot to rest at its goal up to 10-12 ms of delay,
this one up to 20 ms.  ``learned_feedback`` (config
``adaptive.learned_feedback_gain``) restores the paper's law.

The parameters are projected onto known bounds (a fraction to a multiple of
the nominal inertia and friction; the bias to a fraction of the force
limit), and adaptation is frozen while the wheel torques saturate (no
wind-up).
``u_c`` is the nominal Coulomb friction, a fixed feed-forward.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ChannelParams:
    """One channel's nominal model, reference-model rate, learning rates and bounds."""

    inertia: float
    friction: float
    coulomb: float
    lam_ps: float
    eps_inertia: float
    eps_friction: float
    eps_bias: float
    bound_low: float
    bound_high: float
    bias_max: float
    friction_floor: float
    learned_feedback: bool = False  # True: the errata's eq. 12 exactly, the feedback gain θ₁ λ


class AdaptiveChannel:
    """State: θ = (θ₁ inertia, θ₂ friction, θ₃ bias), starting at the nominal model."""

    def __init__(self, params: ChannelParams, adapt: bool = True) -> None:
        self.params = params
        self.adapt = adapt
        self.inertia = params.inertia
        self.friction = params.friction
        self.bias = 0.0
        self._inertia_bounds = (params.bound_low * params.inertia, params.bound_high * params.inertia)
        friction_hi = params.bound_high * max(params.friction, params.friction_floor)
        self._friction_bounds = (0.0, friction_hi)
        self._regressor = 0.0
        self._error = 0.0
        self._desired = 0.0

    @property
    def theta(self) -> tuple[float, float, float]:
        return (self.inertia, self.friction, self.bias)

    def output(self, measured: float, desired: float, desired_rate: float) -> float:
        """The force for this tick (call :meth:`adapt_step` after allocation)."""
        p = self.params
        e = measured - desired
        coulomb = p.coulomb if desired > 1e-6 else (-p.coulomb if desired < -1e-6 else 0.0)
        if p.learned_feedback:  # the paper's law: θ₁ (ṡ_d − λ e)
            regressor = desired_rate - p.lam_ps * e
            self._regressor, self._error, self._desired = regressor, e, desired
            return self.inertia * regressor + self.friction * desired + self.bias + coulomb
        self._regressor, self._error, self._desired = desired_rate, e, desired
        feedback = p.inertia * p.lam_ps  # J₀ λ: the loop gain is never learned
        return self.inertia * desired_rate - feedback * e + self.friction * desired + self.bias + coulomb

    def adapt_step(self, dt_s: float, saturated: bool) -> None:
        """Integrate the adaptation laws over ``dt_s`` unless frozen."""
        if not self.adapt or saturated:
            return
        p = self.params
        e_dt = self._error * dt_s
        self.inertia = _project(self.inertia - p.eps_inertia * e_dt * self._regressor, *self._inertia_bounds)
        self.friction = _project(self.friction - p.eps_friction * e_dt * self._desired, *self._friction_bounds)
        self.bias = _project(self.bias - p.eps_bias * e_dt, -p.bias_max, p.bias_max)


def _project(value: float, lo: float, hi: float) -> float:
    """Parameter projection onto [lo, hi]."""
    if value < lo:
        return lo
    if value > hi:
        return hi
    return value
