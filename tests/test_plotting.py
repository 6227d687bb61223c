"""The figures show what they must, read back through matplotlib's artist API: the reference above the tracks,
heading arrows for every run, the labelled settled window, log scales where errors span decades, solve-time
histograms normalised per controller, legends off the limit lines."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.container import BarContainer
from matplotlib.quiver import Quiver

from mecanum_mpc import metrics, plotting
from mecanum_mpc.sweep import Case, simulate_case


@pytest.fixture(scope="module")
def runs():
    # 6 s: a transient and a settled window; the PI steps 10 times as often as the MPC
    return {c: simulate_case(Case(controller=c, duration=6.0)) for c in ("mpc", "pi")}


@pytest.fixture(scope="module")
def figure(runs):
    fig = plotting.comparison_figure(runs)
    FigureCanvasAgg(fig).draw()  # laid out and drawn: window extents are final
    return fig


def _axes(fig, ylabel):
    matches = [ax for ax in fig.axes if ax.get_ylabel() == ylabel]
    assert len(matches) >= 1, [ax.get_ylabel() for ax in fig.axes]
    return matches


def test_the_reference_is_drawn_above_every_track_thin_dark_and_dashed(figure):
    ax = _axes(figure, "Y [m]")[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    reference = lines["reference"]
    tracks = [lines["mpc"], lines["pi"]]
    assert all(reference.get_zorder() > t.get_zorder() for t in tracks)
    r, g, b, _ = to_rgba(reference.get_color())
    assert 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.3  # dark (relative luminance)
    assert reference.get_linestyle() not in ("-", "solid") and reference.get_linewidth() < min(
        t.get_linewidth() for t in tracks)


def test_every_run_has_heading_arrows_in_its_color(figure, runs):
    ax = _axes(figure, "Y [m]")[0]
    quivers = [c for c in ax.collections if isinstance(c, Quiver)]
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert len(quivers) == len(runs)
    colors = [tuple(np.round(q.get_facecolor()[0], 6)) for q in quivers]
    for name in runs:
        assert tuple(np.round(to_rgba(lines[name].get_color()), 6)) in colors, name
    # staggered: no arrow of one run sits on an arrow of the other
    a, b = (np.asarray(q.get_offsets()) for q in quivers)
    distances = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    assert distances.min() > 1e-3


@pytest.mark.parametrize("ylabel", ["position error [m]", "|heading error| [rad]"])
def test_error_axes_are_logarithmic_with_a_labelled_settled_window(figure, ylabel):
    ax = _axes(figure, ylabel)[0]
    assert ax.get_yscale() == "log"
    settle = [line for line in ax.get_lines() if np.allclose(line.get_xdata(), metrics.SETTLE_TIME)]
    assert len(settle) == 1 and "settled window" in settle[0].get_label()
    assert settle[0].get_label() in [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("settled window" in t.get_text() for t in ax.texts)


def test_errors_that_do_not_span_decades_stay_linear(runs):
    res = runs["pi"]
    # the last second only: a settled error within one decade
    late = type(res)(**{**res.__dict__, "t": res.t[-20:], "x": res.x[-20:], "reference": res.reference[-20:]})
    values = metrics.position_errors(late)
    assert values.max() < 100 * values.min()
    ax = plotting.plot_position_error(late).axes[0]
    assert ax.get_yscale() == "linear"


def test_solve_time_histograms_are_normalised_per_controller(figure, runs):
    ax = _axes(figure, "fraction of the controller's steps")[0]
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    assert len(bars) == 2
    for container, (name, res) in zip(bars, runs.items()):
        heights = np.array([patch.get_height() for patch in container])
        assert heights.sum() == pytest.approx(1.0, abs=1e-12), name  # each controller's fractions sum to 1
        label = container.patches[0].get_label()
        assert label.startswith(name) and f"{len(res.info)} steps" in label
    assert len(runs["pi"].info) == 10 * len(runs["mpc"].info)
    assert ax.get_xscale() == "log"
    edges = np.array([patch.get_x() for patch in bars[0]])
    ratios = edges[1:] / edges[:-1]
    assert np.allclose(ratios, ratios[0], rtol=1e-9)  # log-spaced bins


def test_legends_stay_off_the_limit_lines(figure):
    renderer = figure.canvas.get_renderer()
    panels = _axes(figure, "torque [N m]") + _axes(figure, "wheel speed [rad/s]")
    assert len(panels) == 4
    for ax in panels:
        legend = ax.get_legend().get_window_extent(renderer)
        limits = [line for line in ax.get_lines() if np.ptp(line.get_ydata()) == 0 and line.get_linestyle() == "--"]
        assert len(limits) == 2
        for line in limits:
            y = ax.transData.transform((0.0, line.get_ydata()[0]))[1]
            x0, x1 = ax.get_window_extent(renderer).x0, ax.get_window_extent(renderer).x1
            # the line spans the axes' width at height y: the legend box must not cover any part of it
            assert not (legend.y0 <= y <= legend.y1 and legend.x0 < x1 and legend.x1 > x0)


def test_a_single_run_figure_has_the_same_panels(runs):
    fig = plotting.run_figure(runs["mpc"])
    labels = [ax.get_ylabel() for ax in fig.axes]
    for expected in ("Y [m]", "position error [m]", "|heading error| [rad]", "fraction of the controller's steps",
                     "torque [N m]", "wheel speed [rad/s]"):
        assert expected in labels
    path = [ax for ax in fig.axes if ax.get_ylabel() == "Y [m]"][0]
    assert len([c for c in path.collections if isinstance(c, Quiver)]) == 1
    assert not [c for c in path.collections if isinstance(c, PolyCollection) and not isinstance(c, Quiver)]
