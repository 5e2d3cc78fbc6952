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


def _track(ax, trace: Trace, title: str, target=None) -> None:
    ax.set_facecolor(FIELD_GREEN)
    vis = trace.vision
    if len(vis):
        good = vis[:, 4] == 0
        ax.plot(vis[good, 1], vis[good, 2], "o", ms=2.2, color="white", alpha=0.85, label="vision samples")
        if (~good).any():
            ax.plot(vis[~good, 1], vis[~good, 2], "x", ms=5, color="red", label="vision outliers")
    if "ref_x" in trace.columns:
        ax.plot(trace["ref_x"], trace["ref_y"], "--", color="#ffeb3b", lw=1.0, label="reference")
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
        err = np.hypot(trace["ref_x"] - trace["x"], trace["ref_y"] - trace["y"])
        axes[0].plot(t, err * 1000, label="|reference − truth|")
    est_err = np.hypot(trace["est_x"] - trace["x"], trace["est_y"] - trace["y"])
    axes[0].plot(t, est_err * 1000, label="|estimate − truth|")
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
        axes[1].plot(t, trace["x"], label="x")
        axes[1].plot(t, trace["y"], label="y")
        axes[1].plot(t, trace["h"], label="h")
        axes[1].legend(fontsize=7)
        axes[2].plot(t, (trace["est_y"] - trace["y"]) * 1000, label="estimate y error (mm)")
        axes[2].legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")


def plot_result(result: ScenarioResult, path: str | Path) -> Path:
    """Write the scenario's figure to ``path`` (PNG) and return it."""
    plt = _pyplot()
    path = Path(path)
    if result.name == "setpoint-battery":
        fig = _battery_figure(plt, result)
    else:
        n = len(result.traces)
        fig = plt.figure(figsize=(12, 4.2 * n), constrained_layout=True)
        grid = fig.add_gridspec(3 * n, 2, width_ratios=(1.2, 1))
        for i, (label, trace) in enumerate(result.traces.items()):
            ax = fig.add_subplot(grid[3 * i:3 * i + 3, 0])
            title = result.name if n == 1 else f"{result.name}: {label}"
            _track(ax, trace, title, result.extra.get("target"))
            axes = [fig.add_subplot(grid[3 * i + k, 1]) for k in range(3)]
            _series(axes, trace)
    lines = [f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in result.metrics.items()]
    fig.suptitle(result.name + "\n" + ",  ".join(lines[:6]), fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _battery_figure(plt, result: ScenarioResult):
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    ax0.set_facecolor(FIELD_GREEN)
    for (start, target), r in zip(result.extra["pairs"], result.extra["results"]):
        colour = "white" if r["success"] else "red"
        ax0.annotate("", (target.x, target.y), (start.x, start.y),
                     arrowprops={"arrowstyle": "->", "color": colour, "lw": 0.6})
    ax0.set_aspect("equal")
    ax0.set_title("start → target of every run (red: failed)")
    pos = np.array([r["position_error_m"] for r in result.extra["results"]]) * 1000
    head = np.degrees([r["heading_error_rad"] for r in result.extra["results"]])
    ax1.scatter(pos, head, s=10)
    ax1.axvline(5, color="red", ls="--", lw=0.8)
    ax1.axhline(1, color="red", ls="--", lw=0.8)
    ax1.set_xlabel("final position error (mm)")
    ax1.set_ylabel("final heading error (deg)")
    ax1.set_title("final errors against the 5 mm / 1° tolerance")
    return fig
