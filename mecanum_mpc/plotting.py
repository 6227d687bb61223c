"""Matplotlib figures of a closed-loop run or of a comparison of runs.

Every ``plot_*`` function draws on ``ax`` (a new figure when ``ax=None``), returns the figure and
never calls ``plt.show()``. Figures are built with ``matplotlib.figure.Figure``, not pyplot, so
nothing global changes and no display is needed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Sequence, Union, cast

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure, SubFigure

from . import metrics
from ._util import atomic_write

if TYPE_CHECKING:
    from .sim import SimResult
    from .trajectory import TimedPath, TimingProfile

__all__ = [
    "plot_path",
    "plot_position_error",
    "plot_heading_error",
    "plot_torques",
    "plot_wheel_speeds",
    "plot_solve_times",
    "plot_timing",
    "run_figure",
    "comparison_figure",
    "save_figure",
    "named_runs",
    "COLORS",
]

Runs = Union["SimResult", Mapping[str, "SimResult"]]
#: One color a run, in order (the animation uses the same).
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
_COLORS = COLORS
#: Drawing order of the path panel: the tracks, then the reference on top of them.
TRACK_ZORDER = 2.0
REFERENCE_ZORDER = 4.0
#: The smallest error shown on a log scale (an exact zero would have no place on it).
ERROR_FLOOR = 1e-12


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 4.0)) -> Axes:
    if ax is not None:
        return ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig.add_subplot()


def named_runs(results: Runs) -> dict[str, "SimResult"]:
    """The runs of ``results`` by name (one result: named by its controller)."""
    if isinstance(results, Mapping):
        return dict(results)
    return {results.controller or "run": results}


def plot_path(results: Runs, ax: Axes | None = None, heading_every: float = 2.0) -> Figure | SubFigure:
    """XY path of each run, the reference drawn on top, and each run's heading arrows every ``heading_every`` s
    (staggered between runs, so that runs on the same path do not cover each other's arrows)."""
    ax = _axes(ax, (6.0, 5.0))
    named = named_runs(results)
    first = next(iter(named.values()))
    ref = first.reference
    scale = 0.08 * max(np.ptp(ref[:, 0]), np.ptp(ref[:, 1]), 0.5)
    for i, ((name, res), color) in enumerate(zip(named.items(), _COLORS)):
        ax.plot(res.x[:, 0], res.x[:, 1], color=color, lw=1.8, label=name, zorder=TRACK_ZORDER)
        step = max(1, int(round(heading_every / res.dt)))
        xs = res.x[(i * step) // len(named)::step]
        ax.quiver(xs[:, 0], xs[:, 1], np.cos(xs[:, 2]) * scale, np.sin(xs[:, 2]) * scale, color=color,
                  angles="xy", scale_units="xy", scale=1, width=0.005, zorder=TRACK_ZORDER + 0.5)
    # thin, dark and dashed, above the tracks: visible where a run follows it closely
    ax.plot(ref[:, 0], ref[:, 1], color="k", ls=(0, (4, 3)), lw=0.9, label="reference", zorder=REFERENCE_ZORDER)
    ax.plot(first.x[0, 0], first.x[0, 1], "ko", ms=4, label="start", zorder=REFERENCE_ZORDER + 1)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title("path (arrows: heading)")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def _settled_window(ax: Axes) -> None:
    """The line at the start of the settled window (the ``*_settled`` metrics), labelled on the axes."""
    ax.axvline(metrics.SETTLE_TIME, color="0.35", ls=":", lw=1.2,
               label=f"t = {metrics.SETTLE_TIME:g} s: settled window starts")
    # above the axes, where no legend or curve can cover it
    ax.text(metrics.SETTLE_TIME, 1.01, "settled window \u2192", transform=ax.get_xaxis_transform(),
            ha="left", va="bottom", fontsize="small", color="0.35")


def _error_plot(results: Runs, ax: Axes | None, errors: Callable[["SimResult"], np.ndarray], label: str) -> Axes:
    """|error| of each run over time, on a log scale when the values span more than two decades."""
    ax = _axes(ax)
    named = named_runs(results)
    values = {name: np.abs(errors(res)) for name, res in named.items()}
    positive = np.concatenate([v[v > 0] for v in values.values()] + [np.zeros(0)])
    log = positive.size > 0 and positive.max() > 100.0 * positive.min()
    for (name, v), res, color in zip(values.items(), named.values(), _COLORS):
        ax.plot(res.t, np.maximum(v, ERROR_FLOOR) if log else v, color=color, label=name)
    if log:
        ax.set_yscale("log")
    _settled_window(ax)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_position_error(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """Position error |(X, Y) - (Xref, Yref)| over time (log scale when it spans decades)."""
    return _error_plot(results, ax, metrics.position_errors, "position error [m]").figure


def plot_heading_error(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """|Wrapped heading error| over time (log scale when it spans decades)."""
    return _error_plot(results, ax, metrics.heading_errors, "|heading error| [rad]").figure


def _limits(ax: Axes, limit: float, unit: str) -> None:
    for sign in (1, -1):
        ax.axhline(sign * limit, color="k", ls="--", lw=1, label=f"limit \u00b1{limit:g} {unit}" if sign > 0 else None)


def _outside_legend(ax: Axes) -> None:
    """The legend to the right of the axes: off the limit lines, which run across the whole width."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small")


def plot_torques(result: "SimResult", ax: Axes | None = None, label: str | None = None) -> Figure | SubFigure:
    """The four commanded wheel torques with their limits."""
    ax = _axes(ax)
    for i in range(4):
        ax.step(result.t_u, result.u[:, i], where="post", lw=1, label=f"T{i + 1}")
    _limits(ax, result.torque_max, "N m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("torque [N m]")
    ax.set_title(f"{label or result.controller}: wheel torques")
    _outside_legend(ax)
    return ax.figure


def plot_wheel_speeds(result: "SimResult", ax: Axes | None = None, label: str | None = None) -> Figure | SubFigure:
    """The four wheel speeds with their limits."""
    ax = _axes(ax)
    for i in range(4):
        ax.plot(result.t, result.wheel_speeds[:, i], lw=1, label=f"w{i + 1}")
    _limits(ax, result.wheel_speed_max, "rad/s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wheel speed [rad/s]")
    ax.set_title(f"{label or result.controller}: wheel speeds")
    _outside_legend(ax)
    return ax.figure


def plot_solve_times(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """Histogram of per-step solve times (as each controller reports them), ms, log-spaced bins, each controller
    normalised to its own number of steps (the PI steps ten times as often as the MPC)."""
    ax = _axes(ax)
    times = {name: np.asarray(res.info.solve_time_s) * 1e3 for name, res in named_runs(results).items()}
    positive = np.concatenate([t[t > 0] for t in times.values()] + [np.array([1e-3])])
    bins = np.logspace(np.log10(positive.min()), np.log10(max(positive.max(), positive.min() * 10)), 40)
    tallest = 0.0
    for (name, t), color in zip(times.items(), _COLORS):
        if not t.size:
            continue
        # matplotlib takes an array of edges; its stub says Sequence[float], which ndarray is not
        heights, _, _ = ax.hist(np.clip(t, bins[0], bins[-1]), bins=cast(Sequence[float], bins),
                                weights=np.full(t.size, 1.0 / t.size), color=color, alpha=0.55,
                                label=f"{name} (median {np.median(t):.3g} ms, {t.size} steps)")
        tallest = max(tallest, float(np.max(heights)))
    ax.set_ylim(0.0, 1.45 * tallest if tallest > 0 else 1.0)  # room for the legend above the bars
    ax.set_xscale("log")
    ax.set_xlabel("solve time per step [ms] (as the controller reports it)")
    ax.set_ylabel("fraction of the controller's steps")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def plot_timing(timed: Union["TimedPath", "TimingProfile"], ax: Axes | None = None) -> Figure | SubFigure:
    """The speed profile sdot(s) of a time-optimal timing against its limit curves.

    The wheel-speed limit's bound on sdot, the torque limit's velocity curve (the largest sdot at which some
    sddot keeps the torques within their limit), and marks where each limit binds.
    """
    timing = cast("TimingProfile", getattr(timed, "timing", timed))
    ax = _axes(ax, (8.0, 4.5))
    s = timing.s
    top = 1.25 * float(np.max(timing.sdot_wheel_limit[np.isfinite(timing.sdot_wheel_limit)], initial=1.0))
    ax.plot(s, np.minimum(timing.sdot_wheel_limit, 2 * top), "--", color="tab:blue", lw=1.2,
            label="wheel-speed limit")
    ax.plot(s, np.minimum(timing.sdot_torque_limit, 2 * top), ":", color="tab:red", lw=1.4,
            label="torque limit (velocity curve)")
    ax.plot(s, timing.sdot, color="k", lw=1.6, label="planned speed")
    for limit, color in (("wheel_speed", "tab:blue"), ("torque", "tab:red")):
        hit = np.array([b == limit for b in timing.binding])
        ax.plot(s[hit], timing.sdot[hit], "o", color=color, ms=3, label=f"{limit.replace('_', ' ')} binds "
                f"({timing.fraction(limit):.0%} of the path)")
    ax.set_ylim(0.0, top)
    ax.set_xlabel("arc length s [m]")
    ax.set_ylabel("path speed [m/s]")
    ax.set_title(f"time-optimal timing: {timing.duration:.3g} s over {timing.length:.3g} m, "
                 f"margin {timing.margin:g} ({timing.variant})")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, fontsize="small")
    return ax.figure


def plot_planned_path(timed: "TimedPath", points: npt.ArrayLike, ax: Axes | None = None) -> Figure | SubFigure:
    """The x-y view of a planned path: the input points and the polyline through them, the planned path on top
    (equal axes, so that a corner cut or a bulge shows at its true size)."""
    ax = _axes(ax, (6.0, 5.0))
    pts = np.asarray(points, dtype=float)
    ax.plot(pts[:, 0], pts[:, 1], "--", color="0.6", lw=1.0, zorder=1)
    ax.plot(pts[:, 0], pts[:, 1], "o", color="tab:orange", ms=4, label=f"input points ({pts.shape[0]})", zorder=3)
    s = np.linspace(0.0, timed.geometry.length, 4001)
    q = timed.geometry.evaluate(s)[0]
    ax.plot(q[:, 0], q[:, 1], color="k", lw=1.5, label="planned path", zorder=2)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"planned path: {timed.geometry.length:.3g} m")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def run_figure(result: "SimResult") -> Figure:
    """One run: path, position and heading errors, torques, wheel speeds, solve times."""
    fig = Figure(figsize=(12.0, 12.0), layout="constrained")
    axes = fig.subplots(3, 2)
    plot_path(result, axes[0, 0])
    plot_position_error(result, axes[0, 1])
    plot_heading_error(result, axes[1, 0])
    plot_solve_times(result, axes[1, 1])
    plot_torques(result, axes[2, 0])
    plot_wheel_speeds(result, axes[2, 1])
    s = metrics.summarize(result)
    fig.suptitle(f"{result.controller} on {result.trajectory}: position RMSE {s['rmse_position']:.4g} m")
    return fig


def comparison_figure(results: Mapping[str, "SimResult"]) -> Figure:
    """Several runs of one scenario: shared path/error/solve-time panels, torques and wheel speeds per run."""
    runs = dict(results)
    n = len(runs)
    fig = Figure(figsize=(12.0, 8.0 + 3.2 * n), layout="constrained")
    grid = fig.add_gridspec(2 + n, 2)
    plot_path(runs, fig.add_subplot(grid[0, 0]))
    plot_position_error(runs, fig.add_subplot(grid[0, 1]))
    plot_heading_error(runs, fig.add_subplot(grid[1, 0]))
    plot_solve_times(runs, fig.add_subplot(grid[1, 1]))
    for i, (name, res) in enumerate(runs.items()):
        plot_torques(res, fig.add_subplot(grid[2 + i, 0]), label=name)
        plot_wheel_speeds(res, fig.add_subplot(grid[2 + i, 1]), label=name)
    first = next(iter(runs.values()))
    fig.suptitle(f"{' vs '.join(runs)} on {first.trajectory}")
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as an image (format from the suffix) atomically: no half-written file remains."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png"))

