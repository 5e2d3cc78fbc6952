"""The controller's command state machine, rejections and faults, ticked by hand."""

import math

import pytest

from racbot.wire.commands import CommandError, Halt, SetPosition, SetVelocity
from racbot.server.geometry import Pose, VisionPose
from racbot.server.config import default_config
from racbot.server.controller import COMMAND_NAMES, REFUSALS, TRANSITIONS, Controller, Mode

CFG = default_config()
DT = 1.0 / CFG.control_rate_hz


def _tick(ctrl: Controller, k: int, **kwargs):
    return ctrl.tick(k * DT, (0, 0), **kwargs)


def _localized() -> Controller:
    return Controller(CFG, initial_pose=Pose(0.0, 0.0, 0.0))


def _rolling(k: int, v_mps: float) -> tuple[int, int]:
    """Encoder counts at tick ``k`` of a robot rolling straight at ``v_mps`` since tick 0."""
    counts = round(v_mps * k * DT / CFG.robot.metres_per_count)
    return counts, counts


def test_every_mode_and_command_has_a_transition_or_a_reason():
    # A command a mode does not take is refused with that mode's own reason, never a generic one.
    for mode in Mode:
        for name in COMMAND_NAMES.values():
            assert (mode, name) in TRANSITIONS or mode in REFUSALS, (mode, name)


def test_halt_is_accepted_in_every_mode():
    for mode in Mode:
        assert (mode, "halt") in TRANSITIONS


def test_commands_wait_for_the_first_vision_frame():
    ctrl = Controller(CFG)
    out = _tick(ctrl, 0, commands=[SetPosition(1.0, 0.0, seq=7)])
    assert out.events[0].kind == "rejected" and out.events[0].seq == 7
    assert "no pose yet" in out.events[0].reason
    assert not out.snapshot.localized and out.torque_left_nm == 0.0
    out = _tick(ctrl, 1, vision=[VisionPose(0.0, 0.5, 0.2, 0.1)], commands=[SetPosition(1.0, 0.0, seq=8)])
    assert out.snapshot.localized and out.snapshot.pose.x == pytest.approx(0.5)
    assert out.events[0].kind == "accepted" and out.snapshot.mode is Mode.POSITION


@pytest.mark.parametrize("command, fragment", [
    (SetPosition(20.0, 0.0, seq=1), "outside the field"),
    (SetPosition(0.0, -3.5, seq=1), "outside the field"),
    (SetPosition(1.0, 0.0, v_max_mps=9.0, seq=1), "exceeds the robot's limit"),
    (SetVelocity(5.0, 0.0, seq=1), "exceeds the robot's limit"),
    (SetVelocity(-5.0, 0.0, seq=1), "exceeds the robot's limit"),
])
def test_out_of_range_commands_are_rejected_and_change_nothing(command, fragment):
    ctrl = _localized()
    _tick(ctrl, 0, commands=[SetVelocity(0.5, 0.0)])
    out = _tick(ctrl, 1, commands=[command])
    assert out.events[0].kind == "rejected" and fragment in out.events[0].reason
    assert out.snapshot.mode is Mode.VELOCITY  # still doing what it did before


def test_non_finite_values_cannot_be_built():
    with pytest.raises(CommandError, match="finite"):
        SetPosition(math.nan, 0.0)
    with pytest.raises(CommandError, match="finite"):
        SetVelocity(0.3, math.inf)


def test_halt_from_rest_is_halted_at_once_and_halting_refuses_motion():
    ctrl = _localized()
    out = _tick(ctrl, 0, commands=[Halt(seq=1)])
    assert [e.kind for e in out.events] == ["accepted", "halted"]
    assert out.snapshot.mode is Mode.HALTED
    # A halt brakes from the robot's measured speed (here the encoders say 0.6 m/s):
    # it is halting for 0.6 / d_max = 0.15 s and refuses motion meanwhile.
    ctrl = _localized()
    ctrl.tick(0.0, _rolling(0, 0.6), commands=[SetVelocity(1.0, 0.0)])
    for k in range(1, 200):
        ctrl.tick(k * DT, _rolling(k, 0.6))
    out = ctrl.tick(200 * DT, _rolling(200, 0.6), commands=[Halt(seq=2)])
    assert out.snapshot.mode is Mode.HALTING
    out = ctrl.tick(201 * DT, _rolling(201, 0.6), commands=[SetPosition(1.0, 1.0, seq=3)])
    assert out.events[0].kind == "rejected" and "halting" in out.events[0].reason


def test_a_halt_answered_in_the_same_tick_as_a_later_command_is_still_halted():
    # Seen under a flood: a halt reached a halted robot in the same tick as a setPosition
    # behind it.  Both are accepted in order; the halt's own ``halted`` must not be lost.
    ctrl = _localized()
    _tick(ctrl, 0, commands=[Halt(seq=1)])
    out = _tick(ctrl, 1, commands=[Halt(seq=2), SetPosition(1.0, 0.0, seq=3)])
    assert [(e.kind, e.seq) for e in out.events] == [("accepted", 2), ("halted", 2), ("accepted", 3)]
    assert out.snapshot.mode is Mode.POSITION


def test_a_halt_during_a_timeout_brake_joins_it_and_is_halted_only_when_still():
    # Braking after a setVelocity timeout, the robot still moves: a halt must not report
    # "already halted" then; it joins the brake, whose ``halted`` carries the halt's seq.
    ctrl = _localized()
    ctrl.tick(0.0, _rolling(0, 0.6), commands=[SetVelocity(0.6, 0.0, seq=1, ttl_s=0.2)])
    k = 1
    while "timeout" not in [e.kind for e in ctrl.tick(k * DT, _rolling(k, 0.6)).events]:
        k += 1
    k += 1
    out = ctrl.tick(k * DT, _rolling(k, 0.6), commands=[Halt(seq=2)])
    assert [(e.kind, e.seq) for e in out.events] == [("accepted", 2)]
    assert out.snapshot.mode is Mode.HALTING
    out = ctrl.tick((k + 1) * DT, _rolling(k + 1, 0.6), commands=[SetPosition(1.0, 1.0, seq=3)])
    assert out.events[0].kind == "rejected" and "halting" in out.events[0].reason
    # The wheels slow to a stop; the brake ends and its halted says seq 2.
    counts, halted = _rolling(k + 1, 0.6)[0], []
    v = 0.6
    for j in range(k + 2, k + 1000):
        v = max(0.0, v - CFG.limits.d_max_mps2 * DT)
        counts += round(v * DT / CFG.robot.metres_per_count)
        halted = [e.seq for e in ctrl.tick(j * DT, (counts, counts)).events if e.kind == "halted"]
        if halted:
            break
    assert halted == [2]


def test_an_encoder_jump_is_a_fault_and_halt_rearms():
    ctrl = _localized()
    _tick(ctrl, 0, commands=[SetVelocity(0.5, 0.0)])
    out = ctrl.tick(DT, (50_000, 0))
    assert out.snapshot.mode is Mode.FAULT and out.events[0].kind == "fault"
    assert (out.torque_left_nm, out.torque_right_nm) == (0.0, 0.0)
    out = ctrl.tick(2 * DT, (50_000, 0), commands=[SetVelocity(0.5, 0.0, seq=4)])
    assert out.events[0].kind == "rejected" and "fault" in out.events[0].reason
    out = ctrl.tick(3 * DT, (50_000, 0), commands=[Halt(seq=5)])
    assert out.events[0].kind == "accepted"
    assert out.snapshot.mode in (Mode.HALTING, Mode.HALTED)


def test_idle_robot_puts_out_no_torque():
    ctrl = _localized()
    for k in range(10):
        out = _tick(ctrl, k)
    assert out.snapshot.mode is Mode.IDLE and (out.torque_left_nm, out.torque_right_nm) == (0.0, 0.0)


def test_a_setvelocity_times_out_then_brakes_and_takes_new_commands():
    # The encoders say the robot rolls at 0.5 m/s: braking from that takes 0.125 s.
    ctrl = _localized()
    ctrl.tick(0.0, _rolling(0, 0.5), commands=[SetVelocity(0.5, 0.0, seq=1, ttl_s=0.2)])
    kinds = []
    for k in range(1, 100):  # 0.2 s ttl = 100 ticks at 500 Hz
        kinds += [e.kind for e in ctrl.tick(k * DT, _rolling(k, 0.5)).events]
    assert kinds == []
    out = ctrl.tick(100 * DT, _rolling(100, 0.5))
    assert [e.kind for e in out.events] == ["timeout"] and out.snapshot.mode is Mode.HALTING
    # Braking after a timeout is not a referee halt: a renewed command is taken.
    out = ctrl.tick(101 * DT, _rolling(101, 0.5), commands=[SetVelocity(0.5, 0.0, seq=2, ttl_s=0.2)])
    assert out.events[0].kind == "accepted" and out.snapshot.mode is Mode.VELOCITY


def test_a_setvelocity_timeout_at_rest_is_halted_at_once():
    # A robot that does not move (here: encoders still) stops in no time: the brake
    # starts from its measured speed, 0, so "halted" follows "timeout" in the same tick.
    ctrl = _localized()
    _tick(ctrl, 0, commands=[SetVelocity(0.5, 0.0, seq=1, ttl_s=0.2)])
    for k in range(1, 100):
        _tick(ctrl, k)
    out = _tick(ctrl, 100)
    assert [(e.kind, e.seq) for e in out.events] == [("timeout", 1), ("halted", 1)]
    assert out.snapshot.mode is Mode.HALTED


def test_renewing_a_setvelocity_keeps_it_alive():
    ctrl = _localized()
    for k in range(0, 500, 50):  # renewed every 0.1 s with a 0.2 s ttl
        out = _tick(ctrl, k, commands=[SetVelocity(0.5, 0.0, ttl_s=0.2)])
        assert out.snapshot.mode is Mode.VELOCITY
        for j in range(k + 1, k + 50):
            assert "timeout" not in [e.kind for e in _tick(ctrl, j).events]


def test_early_ticks_between_encoder_samples_are_not_a_fault():
    # A networked drive samples at its own rate; a tick woken early by a command
    # sees counts that moved 2 ms worth (4 mm at 2 m/s) though only 0.1 ms passed.
    ctrl = _localized()
    counts = 0
    per_sample = round(0.004 / CFG.robot.metres_per_count)
    t = 0.0
    for k in range(200):
        t += 0.002
        counts += per_sample
        out = ctrl.tick(t, (counts, counts), encoder_time_s=t - 0.0019)
        out = ctrl.tick(t + 0.0001, (counts, counts), encoder_time_s=t - 0.0019)
        assert out.snapshot.mode is not Mode.FAULT
    # And the speed comes from the sample times: 4 mm every 2 ms is 2 m/s.
    assert out.snapshot.v_mps == pytest.approx(2.0, rel=0.01)


SCHEDULED = CFG.replace(adaptive={"delay_design_s": 0.02})  # the schedule is opt-in


def test_the_gains_follow_the_measured_loop_delay_down_and_back_up():
    # Encoder samples 20 ms old at every tick: a 40 ms loop, twice the 20 ms design.
    ctrl = Controller(SCHEDULED, initial_pose=Pose(0.0, 0.0, 0.0))
    design = SCHEDULED.adaptive.delay_design_s
    k = 0
    for k in range(1, int(1.5 / DT)):
        snap = _tick(ctrl, k, encoder_time_s=k * DT - 0.02).snapshot
    assert snap.loop_delay_s == pytest.approx(0.04, rel=0.05)
    assert snap.gain_scale == pytest.approx(design / 0.04, abs=0.051)
    assert ctrl.terminal.gains.k_alpha_ps == pytest.approx(CFG.kinematic.k_alpha_ps * snap.gain_scale)
    assert ctrl.channel_w.params.lam_ps == pytest.approx(CFG.adaptive.lambda_w_ps * snap.gain_scale)
    # Fresh samples again: the configured gains are back within seconds.
    for k in range(k + 1, k + int(8.0 / DT)):
        snap = _tick(ctrl, k, encoder_time_s=k * DT).snapshot
    assert snap.gain_scale == 1.0 and ctrl.channel_w.params.lam_ps == CFG.adaptive.lambda_w_ps
    assert ctrl.terminal.gains == CFG.kinematic
    # One sample 200 ms late (a stall of the drive's link) hardly moves it.
    start = k + 1
    for k in range(start, start + 50):
        snap = _tick(ctrl, k, encoder_time_s=k * DT - (0.2 if k == start else 0.0)).snapshot
    assert snap.gain_scale == 1.0


def test_a_delay_design_of_zero_restores_the_configured_gains_at_once():
    ctrl = Controller(SCHEDULED, initial_pose=Pose(0.0, 0.0, 0.0))
    for k in range(1, int(1.0 / DT)):
        _tick(ctrl, k, encoder_time_s=k * DT - 0.03)
    assert ctrl.gain_scale < 1.0
    ctrl.reconfigure(CFG.replace(adaptive={"delay_design_s": 0.0}))
    snap = _tick(ctrl, k + 1, encoder_time_s=(k + 1) * DT - 0.03).snapshot
    assert snap.gain_scale == 1.0 and ctrl.terminal.gains == CFG.kinematic
    assert ctrl.channel_v.params.lam_ps == CFG.adaptive.lambda_v_ps


def test_a_drive_that_repeats_its_last_sample_does_not_read_as_a_late_loop():
    # A quiet drive hands the same reading tick after tick (a fault of its own, after 1 s):
    # its growing age is not a loop delay, and the gains stay as they are.
    ctrl = Controller(SCHEDULED, initial_pose=Pose(0.0, 0.0, 0.0))
    for k in range(1, 100):
        _tick(ctrl, k, encoder_time_s=k * DT, torque_time_s=(k - 1) * DT)
    for k in range(100, 100 + int(0.8 / DT)):
        snap = _tick(ctrl, k, encoder_time_s=99 * DT, torque_time_s=98 * DT).snapshot
    assert snap.loop_delay_s < 0.005 and snap.gain_scale == 1.0
