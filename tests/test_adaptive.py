"""MRAC channel on the plant J ṡ = u − c s + d, integrated exactly enough at 2 ms."""

import dataclasses
import math

import pytest

from racbot.server.adaptive import AdaptiveChannel, ChannelParams

NOMINAL = ChannelParams(inertia=2.5, friction=0.6, coulomb=0.0, lam_ps=25.0, eps_inertia=0.4,
                        eps_friction=2.0, eps_bias=40.0, bound_low=0.3, bound_high=3.0,
                        bias_max=12.0, friction_floor=0.025)


def _track(channel: AdaptiveChannel, J: float, c: float, d: float, seconds: float, u_max: float = math.inf):
    """Track a 1.5 s period square-ish speed profile; return the RMS error over the last 3 s."""
    dt, s = 0.002, 0.0
    errors = []
    for k in range(int(seconds / dt)):
        t = k * dt
        s_d = 0.8 * math.sin(2 * math.pi * t / 1.5)
        s_d_rate = 0.8 * 2 * math.pi / 1.5 * math.cos(2 * math.pi * t / 1.5)
        u = channel.output(s, s_d, s_d_rate)
        saturated = abs(u) > u_max
        u = max(-u_max, min(u_max, u))
        channel.adapt_step(dt, saturated)
        s += (u - c * s + d) / J * dt
        if t > seconds - 3.0:
            errors.append(s - s_d)
    return math.sqrt(sum(e * e for e in errors) / len(errors))


def test_adaptation_beats_a_wrong_fixed_model():
    # True plant 40 % heavier, friction doubled, a 2 N drag (d = −2 N).
    fixed = _track(AdaptiveChannel(NOMINAL, adapt=False), J=3.5, c=1.2, d=-2.0, seconds=15)
    adaptive = _track(AdaptiveChannel(NOMINAL, adapt=True), J=3.5, c=1.2, d=-2.0, seconds=15)
    assert adaptive < 0.5 * fixed


def test_bias_absorbs_a_constant_disturbance():
    # Holding s_d = 0 against d = −2 N: the bias converges to +2 N.
    ch = AdaptiveChannel(NOMINAL)
    dt, s = 0.002, 0.0
    for _ in range(int(10 / dt)):
        u = ch.output(s, 0.0, 0.0)
        ch.adapt_step(dt, saturated=False)
        s += (u - 0.6 * s - 2.0) / 2.5 * dt
    assert ch.bias == pytest.approx(2.0, rel=0.02)
    assert abs(s) < 1e-3


def test_parameters_stay_inside_their_bounds():
    params = dataclasses.replace(NOMINAL, eps_inertia=500.0, eps_friction=500.0, eps_bias=5000.0)
    ch = AdaptiveChannel(params)
    _track(ch, J=20.0, c=30.0, d=-50.0, seconds=5)
    assert 0.3 * 2.5 <= ch.inertia <= 3.0 * 2.5
    assert 0.0 <= ch.friction <= 3.0 * 0.6
    assert abs(ch.bias) <= 12.0


def test_adaptation_freezes_while_saturated():
    ch = AdaptiveChannel(NOMINAL)
    before = ch.theta
    ch.output(0.0, 1.0, 5.0)
    ch.adapt_step(0.002, saturated=True)
    assert ch.theta == before
    ch.adapt_step(0.002, saturated=False)
    assert ch.theta != before


def _steps_through_delay(channel: AdaptiveChannel, delay_s: float, seconds: float = 20.0) -> float:
    """Track ±0.5 speed steps (1.5 s period) on the nominal plant whose force lands ``delay_s`` late;
    return the worst error over the last quarter second of each half period in the final 3 s."""
    dt, s, J, c = 0.002, 0.0, 2.5, 0.6
    in_flight = [0.0] * round(delay_s / dt)
    worst = 0.0
    for k in range(int(seconds / dt)):
        t = k * dt
        s_d = 0.5 if (t % 1.5) < 0.75 else -0.5
        u = channel.output(s, s_d, 0.0)
        saturated = abs(u) > 20.0
        channel.adapt_step(dt, saturated)
        in_flight.append(max(-20.0, min(20.0, u)))
        s += (in_flight.pop(0) - c * s) / J * dt
        if t > seconds - 3.0 and (t % 0.75) > 0.5:
            worst = max(worst, abs(s - s_d))
    return worst


def test_a_late_loop_settles_because_the_feedback_gain_is_not_learned():
    # 40 ms between measuring and acting: with the nominal gain (λ τ = 1) the loop settles.  The
    # paper's law grows θ₁ on every step (θ₁' = ε λ e² when ṡ_d = 0) and takes the gain with it.
    nominal = AdaptiveChannel(NOMINAL)
    assert _steps_through_delay(nominal, 0.04) < 0.05
    learned = AdaptiveChannel(dataclasses.replace(NOMINAL, learned_feedback=True))
    assert _steps_through_delay(learned, 0.04) > 0.1
    assert learned.inertia > 1.3 * NOMINAL.inertia
