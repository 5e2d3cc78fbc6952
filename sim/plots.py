"""Figures like the paper's: a top-down track with the vision samples as dots, plus time series.

Needs matplotlib (``pip install 'racbot-rt[plot]'``); nothing else in the
project imports this module.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from racbot.sim.lockstep import Trace
from racbot.sim.scenarios import ScenarioResult

FIELD_GREEN = "#2e7d32"


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise SystemExit("plotting needs matplotlib: pip install 'racbot-rt[plot]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _reference(trace: Trace, name: str) -> np.ndarray:
    """A reference column with the rows before the first command (no reference yet) left out."""
    ref = np.array(trace[name], dtype=float)
    if trace.modes:
        ref[np.array(trace.modes) == "idle"] = np.nan
    return ref


def _track(ax, trace: Trace, title: str, target=None, held=()) -> None:
    ax.set_facecolor(FIELD_GREEN)
    vis = trace.vision
    if len(vis):
        good = vis[:, 4] == 0
        # Faint dots: where the robot stood (a held wheel) they pile up into a bright patch.
        ax.plot(vis[good, 1], vis[good, 2], "o", ms=2.0, color="white", alpha=0.35, mew=0, label="vision samples")
        if (~good).any():
            ax.plot(vis[~good, 1], vis[~good, 2], "x", ms=5, color="red", label="vision outliers (simulated)")
    if "ref_x" in trace.columns:
        ax.plot(_reference(trace, "ref_x"), _reference(trace, "ref_y"), "--", color="#ffeb3b", lw=1.0,
                label="reference")
    for i, (a, b) in enumerate(held):
        during = (trace["t"] >= a) & (trace["t"] < b)
        ax.plot(trace["x"][during], trace["y"][during], "-", color="#e91e63", lw=3.0, alpha=0.8,
                label="left wheel held" if i == 0 else None)
    ax.plot(trace["x"], trace["y"], "-", color="black", lw=1.4, label="ground truth")
    ax.plot(trace["est_x"], trace["est_y"], "-", color="#03a9f4", lw=0.9, label="estimate")
    if target is not None:
        ax.plot([target.x], [target.y], "*", ms=14, color="#ff9800", mec="black", label="target")
        ax.arrow(target.x, target.y, 0.08 * math.cos(target.h), 0.08 * math.sin(target.h),
                 color="#ff9800", width=0.004)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=7, facecolor="#dddddd")


def _series(axes, trace: Trace) -> None:
    t = trace["t"]
    if "ref_x" in trace.columns:
        err = np.hypot(_reference(trace, "ref_x") - trace["x"], _reference(trace, "ref_y") - trace["y"])
        axes[0].plot(t, err * 1000, label="|reference − truth|")
    est_err = np.hypot(trace["est_x"] - trace["x"], trace["est_y"] - trace["y"])
    axes[0].plot(t, est_err * 1000, label="|estimate − truth|")
    if "ref_x" not in trace.columns and len(trace.vision):  # the filter's figure: what it starts from
        vis = trace.vision
        true_x, true_y = np.interp(vis[:, 0], t, trace["x"]), np.interp(vis[:, 0], t, trace["y"])
        axes[0].plot(vis[:, 0], np.hypot(vis[:, 1] - true_x, vis[:, 2] - true_y) * 1000, ".", ms=2,
                     alpha=0.5, label="|vision − truth| (raw)")
    axes[0].set_ylabel("position error (mm)")
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[0].legend(fontsize=7)
    if "ref_v" in trace.columns:
        axes[1].plot(t, trace["ref_v"], "--", label="v_r")
        axes[1].plot(t, trace["v"], label="v (truth)")
        axes[1].plot(t, trace["ref_w"], "--", label="ω_r")
        axes[1].plot(t, trace["w"], label="ω (truth)")
        axes[1].set_ylabel("m/s, rad/s")
        axes[1].legend(fontsize=7, ncol=2)
        axes[2].plot(t, trace["tau_l"], label="τ left")
        axes[2].plot(t, trace["tau_r"], label="τ right")
        axes[2].set_ylabel("torque (N·m)")
        axes[2].legend(fontsize=7)
    else:
        axes[1].plot(t, trace["x"], label="x (m)")
        axes[1].plot(t, trace["y"], label="y (m)")
        axes[1].plot(t, trace["h"], label="h (rad)")
        axes[1].set_ylabel("truth (m, rad)")
        axes[1].legend(fontsize=7)
        axes[2].plot(t, (trace["est_y"] - trace["y"]) * 1000, label="estimate y − truth y")
        axes[2].set_ylabel("y error (mm)")
        axes[2].legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")


def _ablation_figure(plt, result: ScenarioResult):
    """Per plant (ideal, each factor alone, all): success rate, p95 position and heading errors."""
    table = result.extra["table"]
    names = list(table)[::-1]  # ideal on top
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.35 * len(names) + 1.8), sharey=True, constrained_layout=True)
    columns = (("success_rate", 100.0, "success at 5 mm / 1° (%)"),
               ("p95_position_error_m", 1000.0, "p95 position error (mm)"),
               ("p95_heading_error_rad", 180.0 / np.pi, "p95 heading error (°)"))
    for ax, (key, scale, label) in zip(axes, columns):
        values = [table[n][key] * scale for n in names]
        ax.barh(names, values, color=["#c44" if n == "all" else "#888" if n == "ideal" else "#48c" for n in names])
        ax.set_xlabel(label)
        for y, value in enumerate(values):
            ax.text(value, y, f" {value:.1f}", va="center", fontsize=8)
    axes[1].axvline(5.0, color="k", lw=0.8, ls="--")  # the 5 mm tolerance
    axes[2].axvline(1.0, color="k", lw=0.8, ls="--")  # the 1° tolerance
    return fig


def plot_result(result: ScenarioResult, path: str | Path) -> Path:
    """Write the scenario's figure to ``path`` (PNG) and return it."""
    plt = _pyplot()
    path = Path(path)
    if result.name == "setpoint-battery":
        fig = _battery_figure(plt, result)
    elif result.name == "realism-ablation":
        fig = _ablation_figure(plt, result)
    else:
        n = len(result.traces)
        fig = plt.figure(figsize=(12, 4.2 * n), constrained_layout=True)
        grid = fig.add_gridspec(3 * n, 2, width_ratios=(1.2, 1))
        for i, (label, trace) in enumerate(result.traces.items()):
            ax = fig.add_subplot(grid[3 * i:3 * i + 3, 0])
            title = result.name if n == 1 else f"{result.name}: {label}"
            _track(ax, trace, title, result.extra.get("target"), result.extra.get("blocks", ()))
            if result.name == "fig2-filter":  # the whole field, so it shows the run stays on it
                _field_limits(ax)
            elif result.extra.get("blocks"):  # close in across the line, so the piled-up dots show
                ax.set_aspect("auto")
                ax.set_ylim(float(np.min(trace["y"])) - 0.05, float(np.max(trace["y"])) + 0.05)
                ax.set_ylabel("y (m, stretched)")
            axes = [fig.add_subplot(grid[3 * i + k, 1]) for k in range(3)]
            _series(axes, trace)
    lines = [f"{k} = {_rounded(v)}" for k, v in result.metrics.items()]
    rows = [",  ".join(lines[i:i + 3]) for i in range(0, min(len(lines), 9), 3)]
    fig.suptitle("\n".join([result.name, *rows]), fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _rounded(value: object) -> str:
    """A metric for a title: three significant digits, lists item by item."""
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_rounded(v) for v in value) + "]"
    return str(value)


def _field_limits(ax) -> None:
    from racbot.server.config import default_config

    f = default_config().field
    ax.set_xlim(-f.length_m / 2 - f.boundary_m, f.length_m / 2 + f.boundary_m)
    ax.set_ylim(-f.width_m / 2 - f.boundary_m, f.width_m / 2 + f.boundary_m)
    ax.add_patch(_rect(f))


def _rect(f):
    from matplotlib.patches import Rectangle

    return Rectangle((-f.length_m / 2, -f.width_m / 2), f.length_m, f.width_m, fill=False, ec="white", lw=1.0)


def _battery_figure(plt, result: ScenarioResult):
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    ax0.set_facecolor(FIELD_GREEN)
    for (start, target), r in zip(result.extra["pairs"], result.extra["results"]):
        colour = "white" if r["success"] else "red"
        ax0.annotate("", (target.x, target.y), (start.x, start.y),
                     arrowprops={"arrowstyle": "->", "color": colour, "lw": 0.6})
    _field_limits(ax0)  # annotations do not scale the axes: without limits most arrows fall outside
    ax0.set_aspect("equal")
    ax0.set_title(f"start → target of all {len(result.extra['results'])} runs (red: failed)")
    pos = np.array([r["position_error_m"] for r in result.extra["results"]]) * 1000
    head = np.degrees([r["heading_error_rad"] for r in result.extra["results"]])
    ax1.scatter(pos, head, s=10)
    ax1.axvline(5, color="red", ls="--", lw=0.8)
    ax1.axhline(1, color="red", ls="--", lw=0.8)
    ax1.set_xlabel("final position error (mm)")
    ax1.set_ylabel("final heading error (deg)")
    ax1.set_title("final errors against the 5 mm / 1° tolerance")
    return fig
