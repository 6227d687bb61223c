"""Matplotlib figures of a closed-loop run or of a comparison of runs.

Every ``plot_*`` function draws on ``ax`` (a new figure when ``ax=None``), returns the figure and
never calls ``plt.show()``. Figures are built with ``matplotlib.figure.Figure``, not pyplot, so
nothing global changes and no display is needed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Sequence, Union, cast

import numpy as np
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
]

Runs = Union["SimResult", Mapping[str, "SimResult"]]
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 4.0)) -> Axes:
    if ax is not None:
        return ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig.add_subplot()


def _runs(results: Runs) -> dict[str, "SimResult"]:
    if isinstance(results, Mapping):
        return dict(results)
    return {results.controller or "run": results}


def plot_path(results: Runs, ax: Axes | None = None, heading_every: float = 2.0) -> Figure | SubFigure:
    """XY path of each run with the reference, and heading arrows every ``heading_every`` s."""
    ax = _axes(ax, (6.0, 5.0))
    runs = _runs(results)
    first = next(iter(runs.values()))
    ref = first.reference
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for (name, res), color in zip(runs.items(), _COLORS):
        ax.plot(res.x[:, 0], res.x[:, 1], color=color, lw=1.5, label=name)
        step = max(1, int(round(heading_every / res.dt)))
        xs = res.x[::step]
        scale = 0.08 * max(np.ptp(ref[:, 0]), np.ptp(ref[:, 1]), 0.5)
        ax.quiver(xs[:, 0], xs[:, 1], np.cos(xs[:, 2]) * scale, np.sin(xs[:, 2]) * scale, color=color,
                  angles="xy", scale_units="xy", scale=1, width=0.004)
    ax.plot(first.x[0, 0], first.x[0, 1], "ko", ms=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title("path (arrows: heading)")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def plot_position_error(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """Position error |(X, Y) - (Xref, Yref)| over time, log scale."""
    ax = _axes(ax)
    for (name, res), color in zip(_runs(results).items(), _COLORS):
        ax.semilogy(res.t, np.maximum(metrics.position_errors(res), 1e-9), color=color, label=name)
    ax.axvline(metrics.SETTLE_TIME, color="0.6", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def plot_heading_error(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """Wrapped heading error over time."""
    ax = _axes(ax)
    for (name, res), color in zip(_runs(results).items(), _COLORS):
        ax.plot(res.t, metrics.heading_errors(res), color=color, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("heading error [rad]")
    ax.legend(loc="best", fontsize="small")
    return ax.figure


def _limits(ax: Axes, limit: float) -> None:
    for sign in (1, -1):
        ax.axhline(sign * limit, color="k", ls="--", lw=1)


def plot_torques(result: "SimResult", ax: Axes | None = None, label: str | None = None) -> Figure | SubFigure:
    """The four commanded wheel torques with their limits."""
    ax = _axes(ax)
    for i in range(4):
        ax.step(result.t_u, result.u[:, i], where="post", lw=1, label=f"T{i + 1}")
    _limits(ax, result.torque_max)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("torque [N m]")
    ax.set_title(f"{label or result.controller}: wheel torques")
    ax.legend(loc="upper right", fontsize="small", ncol=4)
    return ax.figure


def plot_wheel_speeds(result: "SimResult", ax: Axes | None = None, label: str | None = None) -> Figure | SubFigure:
    """The four wheel speeds with their limits."""
    ax = _axes(ax)
    for i in range(4):
        ax.plot(result.t, result.wheel_speeds[:, i], lw=1, label=f"w{i + 1}")
    _limits(ax, result.wheel_speed_max)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wheel speed [rad/s]")
    ax.set_title(f"{label or result.controller}: wheel speeds")
    ax.legend(loc="upper right", fontsize="small", ncol=4)
    return ax.figure


def plot_solve_times(results: Runs, ax: Axes | None = None) -> Figure | SubFigure:
    """Histogram of per-step solve times, ms, log-spaced bins."""
    ax = _axes(ax)
    runs = _runs(results)
    times = {name: np.asarray(res.info.solve_time_s) * 1e3 for name, res in runs.items()}
    positive = np.concatenate([t[t > 0] for t in times.values()] + [np.array([1e-3])])
    bins = np.logspace(np.log10(positive.min()), np.log10(max(positive.max(), positive.min() * 10)), 40)
    for (name, t), color in zip(times.items(), _COLORS):
        # matplotlib takes an array of edges; its stub says Sequence[float], which ndarray is not
        ax.hist(np.clip(t, bins[0], bins[-1]), bins=cast(Sequence[float], bins), color=color, alpha=0.6,
                label=f"{name} (median {np.median(t):.3g} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("solve time per step [ms]")
    ax.set_ylabel("steps")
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

