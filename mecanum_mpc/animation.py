"""An animated run: the robot with its four wheels on the path, the reference ahead, the MPC's predicted path,
and each wheel's speed against its limit.

Frames are drawn with matplotlib's ``FuncAnimation`` and written by the Pillow writer (GIF, Pillow ships with
matplotlib) or by ffmpeg (MP4, when it is on the PATH). The colors of the runs are the figures' (:mod:`.plotting`).
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import animation as mpl_animation
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from ._util import atomic_write, integer, positive
from .params import RobotParams
from .plotting import COLORS, Runs, named_runs

if TYPE_CHECKING:
    from .sim import SimResult

__all__ = ["RunAnimation", "animate", "SUFFIXES", "check_writable"]

#: The formats :func:`animate` writes, by suffix.
SUFFIXES = (".gif", ".mp4")
#: Frames per second, the figure size (inches) and resolution of the default animation: a 20 s run in real time
#: is 201 frames of 600 x 300 pixels (the README gives the size of such a GIF).
FPS = 10
FIGSIZE = (7.5, 3.75)
DPI = 80
#: Seconds of reference ahead of the robot that are drawn.
LOOKAHEAD = 1.5
_WHEEL_CMAP = colormaps["RdYlGn_r"]


def check_writable(path: str | Path) -> Path:
    """The animation's path, refused (ValueError naming it) when its format cannot be written here."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"animation {str(path)!r} must end in .gif or .mp4")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"animation {str(path)!r}: writing .mp4 needs ffmpeg on the PATH (not found); write a .gif")
    return path


def _robot_outlines(params: RobotParams) -> tuple[np.ndarray, list[np.ndarray]]:
    """Body and wheel outlines in the robot frame (x forward, y left), m: the body a rectangle between the wheels
    with a notch in front, the wheels rectangles centred on (+-L, +-L), one wheel diameter long."""
    L, r = params.half_length, params.wheel_radius
    half_width = max(L - 0.6 * r, 0.3 * L)
    body = np.array([[1.15 * L, half_width], [1.15 * L, 0.25 * half_width], [1.35 * L, 0.0],
                     [1.15 * L, -0.25 * half_width], [1.15 * L, -half_width], [-1.15 * L, -half_width],
                     [-1.15 * L, half_width]])
    wheel = np.array([[r, 0.4 * r], [r, -0.4 * r], [-r, -0.4 * r], [-r, 0.4 * r]])
    centers = [(L, L), (L, -L), (-L, L), (-L, -L)]  # wheels 1..4: front-left, front-right, rear-left, rear-right
    return body, [wheel + np.array(c) for c in centers]


def _place(outline: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return outline @ np.array([[c, s], [-s, c]]) + pose[:2]


class RunAnimation:
    """The frames of an animated run (or of several runs of one scenario), ready to draw or save.

    Parameters
    ----------
    results : SimResult or mapping of name -> SimResult
        Runs on the same reference; a run whose ``info.x_pred`` was kept shows its predicted path.
    params : RobotParams, optional
        The robot drawn (its ``half_length`` and ``wheel_radius``); default the reference robot.
    fps : int
        Frames per second of the animation; with ``speed`` 1 each frame advances 1 / fps s of the run.
    speed : float
        Run seconds per animation second.
    figsize, dpi :
        Figure size (inches) and resolution: the frames are ``figsize * dpi`` pixels.
    lookahead : float
        Seconds of reference ahead of the robot that are drawn.

    Attributes
    ----------
    fig : Figure
    ax_path, ax_wheels : Axes
        The path panel and the wheel-speed panel.
    times : ndarray, shape (n_frames,)
        The run time of each frame, s.
    """

    def __init__(self, results: Runs, params: RobotParams | None = None, fps: int = FPS, speed: float = 1.0,
                 figsize: tuple[float, float] = FIGSIZE, dpi: int = DPI, lookahead: float = LOOKAHEAD) -> None:
        self.runs = named_runs(results)
        self.params = RobotParams() if params is None else params
        self.fps = integer(fps, "fps", 1)
        speed = positive(speed, "speed")
        self.dpi = int(dpi)
        self.lookahead = positive(lookahead, "lookahead", "s")
        first = next(iter(self.runs.values()))
        self._ref = first
        duration = min(float(r.t[-1]) for r in self.runs.values())
        self.times = np.arange(int(math.floor(duration * self.fps / speed + 1e-9)) + 1) * speed / self.fps
        self.fig = Figure(figsize=figsize, dpi=self.dpi, layout="constrained")
        self.ax_path, self.ax_wheels = self.fig.subplots(1, 2, width_ratios=(1.6, 1.0))
        self._build()
        self.draw(0)
        # the layout is computed once, for the first frame: every frame has the same artists in the same places
        self.fig.draw_without_rendering()
        self.fig.set_layout_engine(None)

    # -- the artists ------------------------------------------------------------------------------
    def _build(self) -> None:
        ax, ref = self.ax_path, self._ref.reference
        ax.plot(ref[:, 0], ref[:, 1], color="0.8", lw=1.0, zorder=1)
        self._ahead, = ax.plot([], [], color="k", ls=(0, (3, 2)), lw=1.4, zorder=5, label="reference ahead")
        body, wheels = _robot_outlines(self.params)
        self._body_outline, self._wheel_outlines = body, wheels
        self._robots: list[tuple[Any, Polygon, list[Polygon], Any]] = []
        for i, ((name, res), color) in enumerate(zip(self.runs.items(), COLORS)):
            trace, = ax.plot([], [], color=color, lw=1.2, zorder=2)
            # the first robot filled, the others outlined on top: robots on the same spot stay visible
            style = dict(facecolor=color, edgecolor="k", lw=0.8, alpha=0.85) if i == 0 else dict(
                facecolor="none", edgecolor=color, lw=2.0)
            body_patch = Polygon(body, closed=True, zorder=6 + i, label=name, **style)
            wheel_patches = [Polygon(w, closed=True, facecolor="0.15", edgecolor="none", zorder=7) for w in wheels]
            ax.add_patch(body_patch)
            for w in wheel_patches:
                ax.add_patch(w)
            predicted = None
            if res.info.x_pred is not None:
                predicted, = ax.plot([], [], color=color, marker=".", ms=3, lw=0.8, ls="-", zorder=4,
                                     label=f"{name} predicted")
            self._robots.append((trace, body_patch, wheel_patches, predicted))
        xy = np.concatenate([ref[:, :2]] + [r.x[:, :2] for r in self.runs.values()])
        margin = 2.0 * self.params.half_length
        ax.update_datalim(np.array([xy.min(axis=0) - margin, xy.max(axis=0) + margin]))
        ax.margins(0.0)
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("X [m]")
        ax.set_ylabel("Y [m]")
        ax.legend(loc="upper right", fontsize="x-small")
        self._clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize="small")

        axw = self.ax_wheels
        n = len(self.runs)
        width = 0.8 / n
        self._bars = []
        for i, ((name, res), color) in enumerate(zip(self.runs.items(), COLORS)):
            x = np.arange(4) + (i - (n - 1) / 2) * width
            self._bars.append(axw.bar(x, np.zeros(4), width=width * 0.95, edgecolor=color, lw=1.5))
        limit = self._ref.wheel_speed_max
        for sign in (1, -1):
            axw.axhline(sign * limit, color="k", ls="--", lw=1)
        axw.set_ylim(-1.2 * limit, 1.2 * limit)
        axw.set_xticks(range(4), ["w1 FL", "w2 FR", "w3 RL", "w4 RR"], fontsize="small")
        axw.set_ylabel("wheel speed [rad/s]")
        axw.set_title(f"limit \u00b1{limit:g} rad/s (color: |w| / limit)", fontsize="small")

    def robot_pose(self, frame: int, run: str | None = None) -> np.ndarray:
        """The pose [X, Y, theta] drawn in ``frame`` for ``run`` (default the first)."""
        res = self.runs[run] if run is not None else self._ref
        return res.x[self._index(res, frame), :3]

    def _index(self, res: "SimResult", frame: int) -> int:
        return min(int(round(self.times[frame] / res.dt)), res.x.shape[0] - 1)

    def draw(self, frame: int) -> list[Any]:
        """Update every artist to ``frame``; returns them (FuncAnimation's frame function)."""
        t = float(self.times[frame])
        artists: list[Any] = [self._clock, self._ahead]
        ref = self._ref
        k0 = self._index(ref, frame)
        k1 = min(k0 + int(round(self.lookahead / ref.dt)) + 1, ref.reference.shape[0])
        self._ahead.set_data(ref.reference[k0:k1, 0], ref.reference[k0:k1, 1])
        self._clock.set_text(f"t = {t:5.1f} s")
        for (res, (trace, body, wheels, predicted), bars) in zip(self.runs.values(), self._robots, self._bars):
            k = self._index(res, frame)
            pose = res.x[k, :3]
            trace.set_data(res.x[: k + 1, 0], res.x[: k + 1, 1])
            body.set_xy(_place(self._body_outline, pose))
            for patch, outline in zip(wheels, self._wheel_outlines):
                patch.set_xy(_place(outline, pose))
            if predicted is not None:
                assert res.info.x_pred is not None
                j = min(int(math.floor(t / res.control_dt + 1e-9)), res.info.x_pred.shape[0] - 1)
                plan = res.info.x_pred[j]
                if np.all(np.isfinite(plan[:, :2])):
                    predicted.set_data(plan[:, 0], plan[:, 1])
                else:  # a failed step kept no plan
                    predicted.set_data([], [])
                artists.append(predicted)
            speeds = res.wheel_speeds[k]
            for bar, w in zip(bars, speeds):
                bar.set_height(w)
                bar.set_facecolor(_WHEEL_CMAP(min(abs(w) / res.wheel_speed_max, 1.0)))
            artists += [trace, body, *wheels, *bars]
        return artists

    def save(self, path: str | Path, progress: Callable[[int, int], None] | None = None) -> Path:
        """Write the animation to ``path`` (.gif with Pillow, .mp4 with ffmpeg) whole or not at all.

        ``progress(frames_done, total)`` is called as frames are drawn.
        """
        path = check_writable(path)
        writer: Any
        if path.suffix.lower() == ".gif":
            writer = mpl_animation.PillowWriter(fps=self.fps)
        else:
            writer = mpl_animation.FFMpegWriter(fps=self.fps)
        anim = mpl_animation.FuncAnimation(self.fig, self.draw, frames=len(self.times), blit=False, repeat=False)
        total = len(self.times)

        def report(i: int, n: int) -> None:
            if progress is not None:
                progress(i + 1, total)

        return atomic_write(path, lambda tmp: anim.save(tmp, writer=writer, dpi=self.dpi, progress_callback=report))


def animate(results: Runs, path: str | Path, params: RobotParams | None = None, *, fps: int = FPS,
            speed: float = 1.0, dpi: int = DPI, progress: Callable[[int, int], None] | None = None) -> Path:
    """Animate a run (or several runs of one scenario) into ``path`` (.gif, or .mp4 with ffmpeg); see
    :class:`RunAnimation`. Returns ``path``."""
    return RunAnimation(results, params, fps=fps, speed=speed, dpi=dpi).save(path, progress)
