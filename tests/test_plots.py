"""The scenario figures say what they show: on the field, no artefacts, every run drawn, readable titles."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from racbot.server.config import default_config  # noqa: E402
from racbot.sim import plots  # noqa: E402
from racbot.sim.scenarios import SCENARIOS  # noqa: E402

FIELD = default_config().field


@pytest.fixture(scope="module")
def fig3b():
    return SCENARIOS["fig3b-velocity"]()


def test_the_reference_is_not_drawn_before_the_first_command(fig3b):
    trace = fig3b.traces["run"]
    assert trace.modes[0] == "idle" and trace["ref_x"][0] == 0.0  # (0, 0): no reference yet
    ref_x = plots._reference(trace, "ref_x")
    idle = np.array(trace.modes) == "idle"
    assert np.all(np.isnan(ref_x[idle])) and not np.any(np.isnan(ref_x[~idle]))
    # So the tracking error has no spike of the start's distance from (0, 0) at t = 0.
    err = np.hypot(ref_x - trace["x"], plots._reference(trace, "ref_y") - trace["y"])
    assert np.nanmax(err) < 0.1


def test_titles_round_their_figures_and_fit_the_page(fig3b, tmp_path):
    assert plots._rounded(0.26000000000000007) == "0.26"
    assert plots._rounded([0.26000000000000007, 0.22599999999999998]) == "[0.26, 0.226]"
    import matplotlib.pyplot as plt

    captured = {}
    real_savefig = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        captured["title"] = fig._suptitle.get_text()
        return real_savefig(fig, *args, **kwargs)

    plt.Figure.savefig = keep
    try:
        plots.plot_result(fig3b, tmp_path / "fig3b.png")
    finally:
        plt.Figure.savefig = real_savefig
    lines = captured["title"].splitlines()
    assert max(len(line) for line in lines) <= 110, lines  # 12 in at 9 pt: no line runs off the page
    assert "0000000" not in captured["title"]


def test_fig2_stays_on_the_field_and_shows_the_raw_vision_error():
    result = SCENARIOS["fig2-filter"]()
    x = result.traces["run"]["x"]
    assert np.all(np.abs(x) <= FIELD.length_m / 2) and x[-1] - x[0] > 5.0  # a long run, on the field
    assert dict(result.checks)["stays on the field"]
    import matplotlib.pyplot as plt

    fig = plt.figure()
    axes = [fig.add_subplot(3, 1, k) for k in (1, 2, 3)]
    plots._series(axes, result.traces["run"])
    labels = [line.get_label() for line in axes[0].get_lines()]
    assert "|vision − truth| (raw)" in labels
    assert all(ax.get_ylabel() for ax in axes)  # every panel says its units
    plt.close(fig)


def test_the_battery_figure_shows_every_start_and_target():
    result = SCENARIOS["setpoint-battery"](runs=12)
    import matplotlib.pyplot as plt

    fig = plots._battery_figure(plt, result)
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for start, target in result.extra["pairs"]:
        for p in (start, target):
            assert x0 <= p.x <= x1 and y0 <= p.y <= y1
    assert len([c for c in ax.get_children() if type(c).__name__ == "Annotation"]) == len(result.extra["pairs"])
    plt.close(fig)
