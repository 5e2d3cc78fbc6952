"""The paper's experiments, reproduced in lockstep and measured.

Each scenario is a function ``(seed, progress, plant, rate_hz) -> ScenarioResult``
registered in ``SCENARIOS``; ``racbot scenario NAME`` runs one.  A result carries the
metrics (SI units, the names of the issue's acceptance list), the traces a
figure is drawn from and the scenario's own acceptance checks.

All metrics are measured against the simulator's ground truth, never against
the controller's own estimate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from racbot.server.config import ControllerConfig, default_config
from racbot.server.estimator import PoseEstimator
from racbot.server.geometry import Pose, wrap_angle
from racbot.sim.camera import CameraParams
from racbot.sim.disturbances import BlockedWheel, CableDrag, Push, Script
from racbot.sim.field import FieldSim
from racbot.sim.lockstep import ROBOT_KEY, Lockstep, Trace
from racbot.sim.plant import IDEAL, REALISTIC, Plant, factors
from racbot.wire.commands import Halt, SetPosition, SetVelocity

Progress = Callable[[str], None]


@dataclass
class ScenarioResult:
    name: str
    metrics: dict[str, float | list[float]]
    checks: list[tuple[str, bool]]
    traces: dict[str, Trace] = field(default_factory=dict)
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(ok for _, ok in self.checks)


def scenario_config(rate_hz: float | None = None) -> ControllerConfig:
    """The shipped robot's config, at ``rate_hz`` control ticks a second (None: its own rate)."""
    cfg = default_config()
    # A gain the rate cannot carry (adaptive.lambda_* at most half the rate) is a ConfigError.
    return cfg if rate_hz is None else dataclasses.replace(cfg, control_rate_hz=float(rate_hz))


def _quiet(_: str) -> None:
    pass


def _settle_time(t: np.ndarray, err: np.ndarray, threshold: float, t_from: float) -> float:
    """Time after ``t_from`` until ``err`` stays below ``threshold`` (inf if never)."""
    idx = np.nonzero(t >= t_from)[0]
    if idx.size == 0:
        return math.inf
    tail = err[idx] >= threshold
    if not tail.any():
        return 0.0
    last_bad = idx[np.nonzero(tail)[0][-1]]
    if last_bad >= len(t) - 1:
        return math.inf
    return float(t[last_bad + 1] - t_from)


def _rmse(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else math.nan


def _estimate_vs_vision(trace: Trace, t_from: float = 0.5) -> tuple[float, float]:
    """Position RMSE of the fused estimate and of the raw vision, both against truth."""
    t = trace["t"]
    sel = t >= t_from
    est = _rmse(np.hypot(trace["est_x"][sel] - trace["x"][sel], trace["est_y"][sel] - trace["y"][sel]))
    vis = trace.vision
    vis = vis[(vis[:, 0] >= t_from) & (vis[:, 4] == 0)]
    tx = np.interp(vis[:, 0], t, trace["x"])
    ty = np.interp(vis[:, 0], t, trace["y"])
    return est, _rmse(np.hypot(vis[:, 1] - tx, vis[:, 2] - ty))


# --- Fig. 2: the filter alone, open loop -----------------------------------

FIG2_SIGMA_VIS_M = 0.01          # σ²_vis = 1 cm²
FIG2_ODO_VAR_M2PM = 1e-4         # σ²_odo = 1 cm² per metre of wheel travel


FIG2_START = Pose(-4.0, 0.0, 0.0)   # from near one goal line ...
FIG2_TORQUE_NM = 0.014               # ... at a torque that stops short of the other one in 10 s
FIG2_DURATION_S = 10.0


def fig2_filter(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                rate_hz: float | None = None) -> ScenarioResult:
    """Open loop, straight along +x at constant torque; the EKF fuses noisy odometry and vision.

    Units of the paper's σ²_vis = σ²_odo = 1: σ²_vis = 1 cm² of vision
    position noise per axis, σ²_odo = 1 cm² of wheel-travel variance per
    metre rolled (a random walk on each wheel).
    """
    cfg = scenario_config(rate_hz)
    est_params = dataclasses.replace(cfg.estimator, vision_sigma_m=FIG2_SIGMA_VIS_M,
                                     odo_wheel_var_m2pm=FIG2_ODO_VAR_M2PM)
    start = FIG2_START
    sim = FieldSim([ROBOT_KEY], {ROBOT_KEY: start}, robot_params=cfg.robot, seed=seed,
                   camera_params=CameraParams(sigma_m=FIG2_SIGMA_VIS_M, drop_probability=0.0, outlier_probability=0.0),
                   odometry_noise_m2pm=FIG2_ODO_VAR_M2PM, field=cfg.field, plant=plant)
    body = sim.bodies[ROBOT_KEY]
    est = PoseEstimator(est_params, cfg.robot, initial=start)
    sim.set_torque(ROBOT_KEY, FIG2_TORQUE_NM, FIG2_TORQUE_NM)
    last = sim.encoder(ROBOT_KEY)
    mpc = cfg.robot.metres_per_count
    rows, vis_rows = [], []
    for k in range(int(FIG2_DURATION_S * cfg.control_rate_hz)):
        t = k / cfg.control_rate_hz
        sim.advance(t)
        counts = sim.encoder(ROBOT_KEY)
        est.predict(t, (counts[0] - last[0]) * mpc, (counts[1] - last[1]) * mpc)
        last = counts
        for frame in sim.arrived_frames(t):
            meas = frame.pose_of(ROBOT_KEY)
            if meas is not None:
                est.add_vision(t, meas)
                vis_rows.append((meas.t_capture_s, meas.x, meas.y, meas.h, 0.0))
        p = est.pose
        s = body.state
        rows.append((t, s.x, s.y, s.h, p.x, p.y, p.h))
    arr = np.array(rows)
    cols = dict(zip(("t", "x", "y", "h", "est_x", "est_y", "est_h"), arr.T))
    trace = Trace(cols, [], np.array(vis_rows), [])
    est_rmse, vis_rmse = _estimate_vs_vision(trace)
    metrics = {"estimate_rmse_m": est_rmse, "vision_rmse_m": vis_rmse,
               "distance_travelled_m": float(arr[-1, 1] - start.x)}
    checks = [("fused estimate RMSE below raw vision RMSE", est_rmse < vis_rmse),
              ("stays on the field", bool(np.all(np.abs(arr[:, 1]) <= cfg.field.length_m / 2)))]
    return ScenarioResult("fig2-filter", metrics, checks, {"run": trace})


# --- Fig. 3A: setPosition with the cable drag ------------------------------

FIG3A_START = Pose(-0.75, 0.55, -0.4)
FIG3A_DRAG_N = 1.5


def fig3a_setpoint(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                   rate_hz: float | None = None) -> ScenarioResult:
    """setPosition to (0, 0, 0) from about 0.93 m away, a 1.5 N cable pulling back to its anchor."""
    cfg = scenario_config(rate_hz)
    script = Script([CableDrag(FIG3A_DRAG_N, anchor_x_m=-3.0, anchor_y_m=2.0)])
    sim = Lockstep(cfg, FIG3A_START, script=script, seed=seed, plant=plant)
    t_cmd = 0.2
    sim.schedule(t_cmd, SetPosition(0.0, 0.0, 0.0, seq=1))
    trace = sim.run(6.0)
    t = trace["t"]
    pos_err = np.hypot(trace["x"], trace["y"])
    head_err = np.abs([wrap_angle(h) for h in trace["h"]])
    settled = np.maximum(pos_err / 0.005, head_err / math.radians(1.0))
    metrics = {
        "final_position_error_m": float(pos_err[-1]),
        "final_heading_error_rad": float(head_err[-1]),
        "settle_time_s": _settle_time(t, settled, 1.0, t_cmd),
        "final_y_error_m": float(abs(trace["y"][-1])),
        "drag_force_n": FIG3A_DRAG_N,
    }
    arrived = trace.events_of("arrived")
    metrics["arrived_event_s"] = arrived[0].t_s - t_cmd if arrived else math.inf
    checks = [
        ("final position error <= 5 mm", metrics["final_position_error_m"] <= 0.005),
        ("final heading error <= 1 deg", metrics["final_heading_error_rad"] <= math.radians(1.0)),
    ]
    return ScenarioResult("fig3a-setpoint", metrics, checks, {"run": trace}, {"target": Pose(0, 0, 0)})


# --- Fig. 3B: setVelocity, a blocked wheel twice, vision hidden -------------

FIG3B_START = Pose(-2.0, 0.0, 0.0)
FIG3B_BLOCKS = ((3.0, 3.8), (7.0, 7.8))
FIG3B_OCCLUSION = (5.0, 6.0)


def fig3b_velocity(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                   rate_hz: float | None = None) -> ScenarioResult:
    """setVelocity 0.3 m/s at angle 0; the left wheel held twice; the marker hidden for 1 s."""
    cfg = scenario_config(rate_hz)
    script = Script([BlockedWheel("left", a, b) for a, b in FIG3B_BLOCKS])
    sim = Lockstep(cfg, FIG3B_START, script=script, seed=seed, plant=plant)
    sim.camera.occlude(ROBOT_KEY, *FIG3B_OCCLUSION)
    t_cmd = 0.2
    sim.schedule(t_cmd, SetVelocity(0.3, 0.0, seq=1))
    trace = sim.run(11.0)
    t = trace["t"]
    lateral = np.abs(trace["y"] - FIG3B_START.y)
    after_start = t >= 1.5
    # Recovery after each block: until the lateral error stays under 1 cm, up to the next block.
    window_ends = [b[0] for b in FIG3B_BLOCKS[1:]] + [math.inf]
    recoveries = [_settle_time(t[t < stop], lateral[t < stop], 0.01, end)
                  for (_, end), stop in zip(FIG3B_BLOCKS, window_ends)]
    occl = (t >= FIG3B_OCCLUSION[0]) & (t <= FIG3B_OCCLUSION[1])
    est_err = np.hypot(trace["est_x"] - trace["x"], trace["est_y"] - trace["y"])
    est_rmse, vis_rmse = _estimate_vs_vision(trace)
    metrics = {
        "max_lateral_error_m": float(lateral[after_start].max()),
        "recovery_time_s": float(max(recoveries)),
        "recovery_times_s": [float(r) for r in recoveries],
        "max_estimate_error_during_occlusion_m": float(est_err[occl].max()),
        "estimate_rmse_m": est_rmse,
        "vision_rmse_m": vis_rmse,
    }
    checks = [
        ("back within 1 cm of the line after each block", all(math.isfinite(r) for r in recoveries)),
        ("estimate within 3 cm of truth during the occlusion", metrics["max_estimate_error_during_occlusion_m"] <= 0.03),
    ]
    return ScenarioResult("fig3b-velocity", metrics, checks, {"run": trace},
                          {"blocks": FIG3B_BLOCKS, "occlusion": FIG3B_OCCLUSION})


# --- Fig. 3C: a sequence of setVelocity, then halt ---------------------------

FIG3C_START = Pose(-2.0, -1.0, 0.5)
FIG3C_COMMANDS = ((0.2, 0.0), (2.5, 1.3), (4.5, 1.3))
FIG3C_HALT_S = 6.5


def fig3c_sequence(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                   rate_hz: float | None = None) -> ScenarioResult:
    """setVelocity 0.3 m/s at 0 rad, then twice at 1.3 rad, then halt."""
    cfg = scenario_config(rate_hz)
    sim = Lockstep(cfg, FIG3C_START, seed=seed, plant=plant)
    for i, (t_s, angle) in enumerate(FIG3C_COMMANDS):
        sim.schedule(t_s, SetVelocity(0.3, angle, seq=i + 1))
    sim.schedule(FIG3C_HALT_S, Halt(seq=len(FIG3C_COMMANDS) + 1))
    trace = sim.run(9.0)
    t = trace["t"]
    settles = []
    for i, (t_s, angle) in enumerate(FIG3C_COMMANDS):
        t_end = FIG3C_COMMANDS[i + 1][0] if i + 1 < len(FIG3C_COMMANDS) else FIG3C_HALT_S
        sel = t < t_end
        err = np.abs([wrap_angle(h - angle) for h in trace["h"][sel]])
        settles.append(_settle_time(t[sel], err, math.radians(2.0), t_s))
    i_halt = trace.index_at(FIG3C_HALT_S)
    speed_at_halt = float(abs(trace["v"][i_halt]))
    stop_dist = float(math.hypot(trace["x"][-1] - trace["x"][i_halt], trace["y"][-1] - trace["y"][i_halt]))
    bound = speed_at_halt ** 2 / (2 * cfg.limits.d_max_mps2) + 0.02
    est_rmse, vis_rmse = _estimate_vs_vision(trace)
    metrics = {
        "heading_settle_time_s": [float(s) for s in settles],
        "halt_stop_distance_m": stop_dist,
        "halt_stop_bound_m": bound,
        "speed_at_halt_mps": speed_at_halt,
        "final_speed_mps": float(abs(trace["v"][-1])),
        "estimate_rmse_m": est_rmse,
        "vision_rmse_m": vis_rmse,
    }
    halted = trace.events_of("halted")
    metrics["halted_event_after_s"] = halted[0].t_s - FIG3C_HALT_S if halted else math.inf
    checks = [
        ("each heading change settles within 2 deg in under 1.5 s", all(s < 1.5 for s in settles)),
        ("stops within v^2/(2 a_max) + 2 cm after halt", stop_dist <= bound),
        ("estimate RMSE below vision RMSE", est_rmse < vis_rmse),
    ]
    return ScenarioResult("fig3c-sequence", metrics, checks, {"run": trace})


# --- A battery of random setpoints -----------------------------------------

BATTERY_RUNS = 100
BATTERY_TIME_BOUND_S = 12.0
BATTERY_TOL_M = 0.005
BATTERY_TOL_RAD = math.radians(1.0)
BATTERY_HOLD_S = 0.5


def _random_pose(rng: np.random.Generator, cfg: ControllerConfig) -> Pose:
    margin = cfg.robot.body_radius_m + 0.2
    return Pose(float(rng.uniform(-cfg.field.length_m / 2 + margin, cfg.field.length_m / 2 - margin)),
                float(rng.uniform(-cfg.field.width_m / 2 + margin, cfg.field.width_m / 2 - margin)),
                float(rng.uniform(-math.pi, math.pi)))


def battery_run(cfg: ControllerConfig, start: Pose, target: Pose, seed: int,
                plant: Plant = IDEAL) -> dict[str, float]:
    """One setPosition with heading; stops early once arrived and held for BATTERY_HOLD_S."""
    sim = Lockstep(cfg, start, seed=seed, plant=plant)
    t_cmd = 0.2
    sim.schedule(t_cmd, SetPosition(target.x, target.y, target.h, seq=1))
    trace = sim.run(t_cmd)
    arrived_s = math.inf
    while sim.now_s < t_cmd + BATTERY_TIME_BOUND_S:
        trace = sim.run(0.25)
        arrivals = trace.events_of("arrived")
        if arrivals and math.isinf(arrived_s):
            arrived_s = arrivals[0].t_s - t_cmd
        if math.isfinite(arrived_s) and sim.now_s - t_cmd >= arrived_s + BATTERY_HOLD_S:
            break
    pose = sim.body.pose
    pos_err = pose.distance_to(target)
    head_err = abs(wrap_angle(target.h - pose.h))
    ok = math.isfinite(arrived_s) and pos_err <= BATTERY_TOL_M and head_err <= BATTERY_TOL_RAD
    return {"position_error_m": pos_err, "heading_error_rad": head_err, "time_to_arrive_s": arrived_s,
            "success": float(ok), "distance_m": start.distance_to(target)}


def setpoint_battery(seed: int = 0, progress: Progress = _quiet, runs: int = BATTERY_RUNS,
                     plant: Plant = IDEAL, rate_hz: float | None = None) -> ScenarioResult:
    """``runs`` seeded random start and target poses across the field, each with a random heading.

    Success: the robot reports arrival and, after holding for 0.5 s, its true
    pose is within 5 mm and 1° of the target, all within 12 s of the command.
    """
    cfg = scenario_config(rate_hz)
    rng = np.random.default_rng(seed)
    results, pairs = [], []
    for i in range(runs):
        start, target = _random_pose(rng, cfg), _random_pose(rng, cfg)
        results.append(battery_run(cfg, start, target, seed=seed * 1000 + i, plant=plant))
        pairs.append((start, target))
        progress(f"battery run {i + 1}/{runs}: {results[-1]['position_error_m'] * 1000:.2f} mm")
    pos = np.array([r["position_error_m"] for r in results])
    head = np.array([r["heading_error_rad"] for r in results])
    times = np.array([r["time_to_arrive_s"] for r in results])
    success = float(np.mean([r["success"] for r in results]))
    metrics = {
        "runs": float(runs),
        "success_rate": success,
        "p95_position_error_m": float(np.percentile(pos, 95)),
        "max_position_error_m": float(pos.max()),
        "p95_heading_error_rad": float(np.percentile(head, 95)),
        "p95_time_to_arrive_s": float(np.percentile(times, 95)),
        "time_bound_s": BATTERY_TIME_BOUND_S,
    }
    checks = [("success rate 100 % (5 mm / 1 deg)", success == 1.0),
              ("p95 position error <= 3 mm", metrics["p95_position_error_m"] <= 0.003)]
    return ScenarioResult("setpoint-battery", metrics, checks, extra={"results": results, "pairs": pairs})


# --- Latency compensation on and off ---------------------------------------

def _square_drive(sim: Lockstep, speed: float = 1.0, leg_s: float = 1.5) -> float:
    t = 0.2
    for i, angle in enumerate((0.0, math.pi / 2, math.pi, -math.pi / 2)):
        sim.schedule(t, SetVelocity(speed, angle, seq=i + 1))
        t += leg_s
    sim.schedule(t, Halt(seq=9))
    return t + 1.0


def latency_ablation(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                     rate_hz: float | None = None) -> ScenarioResult:
    """The same 1 m/s square drive with vision-latency compensation on, then off."""
    cfg = scenario_config(rate_hz)
    traces, rmse = {}, {}
    for label, on in (("with", True), ("without", False)):
        run_cfg = cfg.replace(estimator={"latency_compensation": on})
        sim = Lockstep(run_cfg, Pose(-1.0, -1.0, 0.0), seed=seed, plant=plant)
        duration = _square_drive(sim)
        trace = sim.run(duration)
        sel = trace["t"] >= 0.5
        rmse[label] = _rmse(np.hypot(trace["est_x"][sel] - trace["x"][sel], trace["est_y"][sel] - trace["y"][sel]))
        traces[label] = trace
        progress(f"latency compensation {'on' if on else 'off'}: RMSE {rmse[label] * 1000:.2f} mm")
    metrics = {"rmse_with_compensation_m": rmse["with"], "rmse_without_compensation_m": rmse["without"],
               "latency_s": CameraParams().latency_s}
    checks = [("compensation at least halves the RMSE", rmse["with"] <= rmse["without"] / 2)]
    return ScenarioResult("latency-ablation", metrics, checks, traces)


# --- Model mismatch: adaptation on and off ---------------------------------

MISMATCH = {"mass_kg": 1.4, "inertia_kgm2": 0.6, "viscous_linear_nspm": 1.4,
            "viscous_angular_nmsprad": 1.4, "coulomb_force_n": 1.4, "coulomb_moment_nm": 0.6}


def model_mismatch(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                   rate_hz: float | None = None) -> ScenarioResult:
    """True mass, inertia and friction ±40 % off the controller's model; MRAC on vs off."""
    cfg = scenario_config(rate_hz)
    true_robot = dataclasses.replace(cfg.robot, **{k: getattr(cfg.robot, k) * f for k, f in MISMATCH.items()})
    traces, rmse = {}, {}
    for label, on in (("adaptive", True), ("fixed", False)):
        run_cfg = cfg.replace(adaptive={"enabled": on})
        sim = Lockstep(run_cfg, Pose(-1.0, -1.0, 0.0), true_robot=true_robot, seed=seed,
                       plant=plant)
        duration = _square_drive(sim, speed=1.5, leg_s=1.6)
        trace = sim.run(duration)
        sel = trace["t"] >= 0.5
        rmse[label] = _rmse(np.hypot(trace["ref_x"][sel] - trace["x"][sel], trace["ref_y"][sel] - trace["y"][sel]))
        traces[label] = trace
        progress(f"adaptation {'on' if on else 'off'}: tracking RMSE {rmse[label] * 1000:.2f} mm")
    metrics = {"tracking_rmse_adaptive_m": rmse["adaptive"], "tracking_rmse_fixed_m": rmse["fixed"]}
    checks = [("adaptation lowers the tracking RMS error", rmse["adaptive"] < rmse["fixed"])]
    return ScenarioResult("model-mismatch", metrics, checks, traces, {"mismatch": MISMATCH})


# --- Realism ablation: which of a real robot's factors costs what ------------

ABLATION_RUNS = 20


def realism_ablation(seed: int = 0, progress: Progress = _quiet, plant: Plant = REALISTIC,
                     runs: int = ABLATION_RUNS, rate_hz: float | None = None) -> ScenarioResult:
    """The setpoint battery on the ideal plant, each realistic factor alone, and all of them together.

    The same ``runs`` random start and target poses for every plant (the ideal
    plant asked for is taken as the realistic one: the ablation is of it).
    Per plant: the success rate at 5 mm / 1° and the p95 position and
    heading errors, in ground truth.
    """
    cfg = scenario_config(rate_hz)
    plant = REALISTIC if plant is IDEAL else plant
    rng = np.random.default_rng(seed)
    poses = [(_random_pose(rng, cfg), _random_pose(rng, cfg)) for _ in range(runs)]
    plants = {"ideal": IDEAL, **factors(plant), "all": plant}
    metrics: dict[str, float | list[float]] = {}
    table: dict[str, dict[str, float]] = {}
    for name, each in plants.items():
        results = [battery_run(cfg, start, target, seed=seed * 1000 + i, plant=each)
                   for i, (start, target) in enumerate(poses)]
        row = {"success_rate": float(np.mean([r["success"] for r in results])),
               "p95_position_error_m": float(np.percentile([r["position_error_m"] for r in results], 95)),
               "p95_heading_error_rad": float(np.percentile([r["heading_error_rad"] for r in results], 95))}
        table[name] = row
        key = name.replace(" ", "_").replace("-", "_").lower()
        metrics.update({f"{key}_{k}": v for k, v in row.items()})
        progress(f"{name:20s} success {row['success_rate'] * 100:5.1f} %  p95 {row['p95_position_error_m'] * 1000:6.2f} mm"
                 f"  {math.degrees(row['p95_heading_error_rad']):6.2f} deg")
    metrics["runs"] = float(runs)
    checks = [("every run arrives on the ideal plant", table["ideal"]["success_rate"] == 1.0),
              ("every run arrives on the realistic plant", table["all"]["success_rate"] == 1.0)]
    return ScenarioResult("realism-ablation", metrics, checks, extra={"table": table})


# --- Identity swap: another robot read as this one, mid-move ---------------

SWAP_RUNS = 100
SWAP_DISTANCE_M = 0.3
SWAP_DURATIONS_S = (0.6, 1.0)
SWAP_AFTER_S = 1.0      # after the command: mid-move for every path of the battery's field
SWAP_MIN_DISTANCE_M = 1.5  # start and target at least this far apart, so the swap falls mid-move
# The moves' cruise speed: at the 2 m/s default v_max the realistic plant's motors (back-EMF, no
# torque left at their 2 m/s no-load speed) cannot keep up with the reference, which runs 0.1 m
# ahead and is re-planned, swap or not: that is a saturation question, not the filter's.
SWAP_SPEED_MPS = 1.5


def swap_run(cfg: ControllerConfig, start: Pose, target: Pose, seed: int, duration_s: float,
             angle_rad: float, plant: Plant = REALISTIC) -> tuple[dict[str, float], Trace]:
    """One setPosition during which, from SWAP_AFTER_S on, a robot SWAP_DISTANCE_M away (towards
    ``angle_rad``, moving with ours) is reported as ours for ``duration_s`` and ours is not seen."""
    sim = Lockstep(cfg, start, seed=seed, plant=plant)
    t_cmd = 0.2
    sim.schedule(t_cmd, SetPosition(target.x, target.y, target.h, v_max_mps=SWAP_SPEED_MPS, seq=1))
    t_swap = t_cmd + SWAP_AFTER_S
    sim.camera.misidentify(ROBOT_KEY, t_swap, t_swap + duration_s, SWAP_DISTANCE_M * math.cos(angle_rad),
                           SWAP_DISTANCE_M * math.sin(angle_rad), 2.0)
    snaps: list = []
    trace = sim.run(t_cmd + BATTERY_TIME_BOUND_S, on_tick=snaps.append)
    arrivals = trace.events_of("arrived")
    arrived_s = arrivals[0].t_s - t_cmd if arrivals else math.inf
    after = trace["t"] >= t_cmd
    excursion = np.hypot(trace["x"][after] - trace["ref_x"][after], trace["y"][after] - trace["ref_y"][after])
    pose = sim.body.pose
    pos_err, head_err = pose.distance_to(target), abs(wrap_angle(target.h - pose.h))
    ok = math.isfinite(arrived_s) and pos_err <= BATTERY_TOL_M and head_err <= BATTERY_TOL_RAD
    stats = snaps[-1].estimator
    return ({"success": float(ok), "max_excursion_m": float(excursion.max()), "position_error_m": pos_err,
             "heading_error_rad": head_err, "time_to_arrive_s": arrived_s, "resets": float(stats.resets),
             "outliers": float(stats.outliers_rejected)}, trace)


def identity_swap(seed: int = 0, progress: Progress = _quiet, plant: Plant = REALISTIC,
                  runs: int = SWAP_RUNS, rate_hz: float | None = None) -> ScenarioResult:
    """A robot 0.3 m away reported as ours for 0.6 s, and for 1.0 s, mid-move (``runs`` seeds each).

    Moves at 1.5 m/s (``SWAP_SPEED_MPS``).  The other robot moves with ours (its frames agree with our odometry: the hardest case for
    a filter that re-seeds on agreeing frames) and ours is not seen meanwhile.  Success as the
    setpoint battery's; the excursion is the ground truth's largest distance from the reference.
    """
    cfg = scenario_config(rate_hz)
    rng = np.random.default_rng(seed)
    metrics: dict[str, float] = {}
    worst: tuple[float, Trace | None] = (-1.0, None)
    every = []
    for duration in SWAP_DURATIONS_S:
        results = []
        for i in range(runs):
            start = _random_pose(rng, cfg)
            target = _random_pose(rng, cfg)
            while target.distance_to(start) < SWAP_MIN_DISTANCE_M:
                target = _random_pose(rng, cfg)
            result, trace = swap_run(cfg, start, target, seed * 1000 + i, duration,
                                     float(rng.uniform(-math.pi, math.pi)), plant)
            results.append(result)
            if result["max_excursion_m"] > worst[0]:
                worst = (result["max_excursion_m"], trace)
            progress(f"swap {duration:.1f} s, run {i + 1}/{runs}: excursion {result['max_excursion_m'] * 1000:.1f} mm"
                     f"{'' if result['success'] else '  FAILED'}")
        key = f"{duration:.1f}".replace(".", "_")
        metrics[f"success_rate_{key}s"] = float(np.mean([r["success"] for r in results]))
        metrics[f"max_excursion_{key}s_m"] = max(r["max_excursion_m"] for r in results)
        metrics[f"resets_{key}s"] = float(sum(r["resets"] for r in results))
        every += results
    metrics["runs"] = float(runs * len(SWAP_DURATIONS_S))
    metrics["success_rate"] = float(np.mean([r["success"] for r in every]))
    metrics["max_excursion_m"] = max(r["max_excursion_m"] for r in every)
    metrics["p95_position_error_m"] = float(np.percentile([r["position_error_m"] for r in every], 95))
    checks = [("every run arrives (5 mm / 1 deg)", metrics["success_rate"] == 1.0),
              ("no excursion beyond 5 cm from the reference", metrics["max_excursion_m"] <= 0.05)]
    traces = {"worst run": worst[1]} if worst[1] is not None else {}
    return ScenarioResult("identity-swap", metrics, checks, traces, {"results": every})


# --- The battery at every control rate a team runs ---------------------------

RATE_SWEEP_RATES_HZ = (100.0, 200.0, 500.0, 1000.0)
RATE_SWEEP_RUNS = 50


def rate_sweep(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
               runs: int = RATE_SWEEP_RUNS, rate_hz: float | None = None) -> ScenarioResult:
    """The setpoint battery (``runs`` poses, the same at every rate) at 100, 200, 500 and 1000 Hz control.

    Physics at 1 kHz throughout; the gains are the shipped ones at every rate.
    ``rate_hz`` is refused: the sweep runs every rate.
    """
    if rate_hz is not None:
        raise ValueError("rate-sweep runs the battery at every rate; it takes no rate")
    metrics: dict[str, float] = {"runs": float(runs)}
    table: dict[str, dict[str, float]] = {}
    for rate in RATE_SWEEP_RATES_HZ:
        result = setpoint_battery(seed=seed, runs=runs, plant=plant, rate_hz=rate,
                                  progress=lambda m, r=rate: progress(f"{r:g} Hz: {m}"))
        key = f"{rate:g}hz"
        row = {k: float(result.metrics[k]) for k in ("success_rate", "p95_position_error_m", "p95_heading_error_rad",
                                                     "p95_time_to_arrive_s")}
        table[key] = row
        metrics.update({f"{k}_{key}": v for k, v in row.items()})
        progress(f"{rate:6g} Hz  success {row['success_rate'] * 100:5.1f} %  p95 {row['p95_position_error_m'] * 1000:.2f} mm"
                 f"  {math.degrees(row['p95_heading_error_rad']):.2f} deg")
    checks = [(f"every run arrives at {rate:g} Hz", table[f"{rate:g}hz"]["success_rate"] == 1.0)
              for rate in RATE_SWEEP_RATES_HZ]
    return ScenarioResult("rate-sweep", metrics, checks, extra={"table": table})


# --- Pushes and drags, mid-move and after arrival ------------------------------

PUSH_START, PUSH_TARGET = Pose(-1.0, 0.3, 0.0), Pose(0.6, -0.2, 0.4)
PUSH_IMPULSE_NS = 1.0          # the 1 N·s (0.4 m/s on the 2.5 kg robot)
PUSH_MID_MOVE_S = 1.0          # after the command, mid-move
DRAG_N, DRAG_S = 3.0, 2.0      # the 3 N, for 2 s
PUSH_SETTLE_S = 8.0            # to be back within tolerance after the disturbance
PUSH_HEADING_MAX_RAD = math.radians(5.0)

# (name, when: "mid-move" or "arrived", kind: "push" or "drag", direction: "side" or "along")
PUSH_CASES = tuple((f"{kind} {direction} {when}", when, kind, direction)
                   for kind in ("push", "drag") for when in ("mid-move", "arrived")
                   for direction in ("side", "along"))


def _disturb_at(sim: Lockstep, t_s: float, kind: str, direction: str) -> float:
    """Start the disturbance at ``t_s`` on the robot as it stands; returns when it ends."""
    h = sim.body.pose.h
    ux, uy = (-math.sin(h), math.cos(h)) if direction == "side" else (math.cos(h), math.sin(h))
    script = sim.field.scripts[ROBOT_KEY]
    if kind == "push":
        script.add(Push(t_s, PUSH_IMPULSE_NS * ux, PUSH_IMPULSE_NS * uy))
        return t_s
    # A cable pulling sideways (to the robot's left), or back along its heading, from 100 m away.
    sign = 1.0 if direction == "side" else -1.0
    pose = sim.body.pose
    script.add(CableDrag(DRAG_N, pose.x + sign * 100.0 * ux, pose.y + sign * 100.0 * uy, t_s, t_s + DRAG_S))
    return t_s + DRAG_S


def push_run(cfg: ControllerConfig, when: str, kind: str, direction: str, seed: int,
             plant: Plant) -> tuple[dict[str, float], Trace]:
    """One setPosition disturbed once; success: back within 5 mm / 1° (ground truth) and, after arrival, never
    more than 5° off the target's heading."""
    sim = Lockstep(cfg, PUSH_START, seed=seed, plant=plant)
    t_cmd = 0.2
    target = PUSH_TARGET
    sim.schedule(t_cmd, SetPosition(target.x, target.y, target.h, seq=1))
    traces = [sim.run(t_cmd)]
    if when == "mid-move":
        traces.append(sim.run(PUSH_MID_MOVE_S))
    else:  # arrived and held a moment
        arrived = None
        while arrived is None and sim.now_s < t_cmd + BATTERY_TIME_BOUND_S:
            traces.append(sim.run(0.1))
            arrivals = traces[-1].events_of("arrived")
            arrived = arrivals[0].t_s if arrivals else None
        traces.append(sim.run(0.5))
    t_disturb = sim.now_s + 0.01
    ends = _disturb_at(sim, t_disturb, kind, direction)
    traces.append(sim.run(ends - sim.now_s + PUSH_SETTLE_S))
    trace = _joined(traces)
    t = trace["t"]
    after = t >= t_disturb
    pos_err = np.hypot(trace["x"] - target.x, trace["y"] - target.y)
    head_err = np.abs([wrap_angle(target.h - h) for h in trace["h"]])
    pose = sim.body.pose
    final_pos, final_head = pose.distance_to(target), abs(wrap_angle(target.h - pose.h))
    ok = final_pos <= BATTERY_TOL_M and final_head <= BATTERY_TOL_RAD
    # After arrival: how far the robot turned from the target's heading, and how far the disturbance
    # moved it; mid-move: how far it went off its reference.
    worst_heading = float(head_err[after].max()) if when == "arrived" else math.nan
    if when == "arrived":
        ok = ok and worst_heading <= PUSH_HEADING_MAX_RAD
    off_path = np.hypot(trace["x"] - trace["ref_x"], trace["y"] - trace["ref_y"])
    settled = np.maximum(pos_err / BATTERY_TOL_M, head_err / BATTERY_TOL_RAD)
    return ({"success": float(ok), "position_error_m": final_pos, "heading_error_rad": final_head,
             # how far the disturbance itself moved it: until 0.2 s after it ended (the slide has stopped)
             "max_displacement_m": float(pos_err[after & (t <= ends + 0.2)].max()) if when == "arrived" else math.nan,
             "max_path_error_m": float(off_path[after].max()) if when == "mid-move" else math.nan,
             "max_heading_excursion_rad": worst_heading,
             "recovery_time_s": _settle_time(t, settled, 1.0, ends)}, trace)


def _joined(traces: list[Trace]) -> Trace:
    """Consecutive chunks of one run as one trace."""
    columns = {k: np.concatenate([tr.columns[k] for tr in traces]) for k in traces[0].columns}
    return Trace(columns, [m for tr in traces for m in tr.modes], np.concatenate([tr.vision for tr in traces]),
                 [e for tr in traces for e in tr.events])


def push_recovery(seed: int = 0, progress: Progress = _quiet, plant: Plant = IDEAL,
                  rate_hz: float | None = None) -> ScenarioResult:
    """1 N·s pushes and 3 N drags (2 s), sideways and along the heading, mid-move and after arrival.

    Each case is one setPosition with a heading, disturbed once.  Success: back within 5 mm / 1° of
    the target in ground truth, 8 s after the disturbance ends; after arrival, never more than 5°
    off the target's heading (a small push is no reason to turn around).
    """
    cfg = scenario_config(rate_hz)
    metrics: dict[str, float] = {}
    traces: dict[str, Trace] = {}
    results = []
    for i, (name, when, kind, direction) in enumerate(PUSH_CASES):
        result, trace = push_run(cfg, when, kind, direction, seed * 1000 + i, plant)
        results.append(result)
        traces[name] = trace
        key = name.replace(" ", "_").replace("-", "_")
        metrics[f"{key}_position_error_m"] = result["position_error_m"]
        metrics[f"{key}_recovery_time_s"] = result["recovery_time_s"]
        if when == "arrived":
            metrics[f"{key}_heading_excursion_rad"] = result["max_heading_excursion_rad"]
            metrics[f"{key}_displacement_m"] = result["max_displacement_m"]
            how = (f"turned {math.degrees(result['max_heading_excursion_rad']):5.2f} deg, "
                   f"moved {result['max_displacement_m'] * 1000:5.1f} mm")
        else:
            metrics[f"{key}_path_error_m"] = result["max_path_error_m"]
            how = f"off its path {result['max_path_error_m'] * 1000:5.1f} mm"
        progress(f"{name:22s} final {result['position_error_m'] * 1000:5.2f} mm, {how}, within tolerance after "
                 f"{result['recovery_time_s']:.2f} s{'' if result['success'] else '  FAILED'}")
    arrived = [r for (_, when, _, _), r in zip(PUSH_CASES, results) if when == "arrived"]
    metrics["success_rate"] = float(np.mean([r["success"] for r in results]))
    metrics["max_heading_excursion_after_arrival_rad"] = max(r["max_heading_excursion_rad"] for r in arrived)
    metrics["max_position_error_m"] = max(r["position_error_m"] for r in results)
    checks = [("every case back within 5 mm / 1 deg", all(r["position_error_m"] <= BATTERY_TOL_M
                                                          and r["heading_error_rad"] <= BATTERY_TOL_RAD
                                                          for r in results)),
              ("no heading excursion beyond 5 deg after arrival",
               metrics["max_heading_excursion_after_arrival_rad"] <= PUSH_HEADING_MAX_RAD)]
    return ScenarioResult("push-recovery", metrics, checks, traces, {"results": results})


SCENARIOS: dict[str, Callable[..., ScenarioResult]] = {
    "fig2-filter": fig2_filter,
    "fig3a-setpoint": fig3a_setpoint,
    "fig3b-velocity": fig3b_velocity,
    "fig3c-sequence": fig3c_sequence,
    "setpoint-battery": setpoint_battery,
    "latency-ablation": latency_ablation,
    "model-mismatch": model_mismatch,
    "realism-ablation": realism_ablation,
    "identity-swap": identity_swap,
    "rate-sweep": rate_sweep,
    "push-recovery": push_recovery,
}
