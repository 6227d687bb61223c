"""`mecanum-mpc plan`: the time-optimal timing of a path (CSV of x, y[, theta]) as a trajectory CSV for `track`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..trajectory import corridor
from ..trajectory.corridor import TOLERANCE
from ._common import UsageError, check_grid, check_output, load_params, real_number

__all__ = ["add_parser", "run", "SAMPLES_PER_INTERVAL"]

#: Rows of the output per grid interval of the timing (enough for the trajectory read back to stay feasible).
SAMPLES_PER_INTERVAL = 16
#: Points of the planned path at which its distance from the polyline is measured.
DEVIATION_SAMPLES = 20001


def _heading(text: str) -> str | float:
    if text in ("tangent", "path"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"heading {text!r} is not 'tangent', 'path' or an angle in rad") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"heading {text!r} must be a finite angle in rad")
    return value


def _metres(name: str) -> Any:
    """An argparse type: a positive, finite length in m, the error naming the option."""
    return real_number(name, positive=True, what="a positive length in m")


def add_parser(sub: Any) -> None:
    """The ``plan`` subcommand."""
    p = sub.add_parser("plan", help="time-optimal timing of a path (CSV x,y[,theta]) under the robot's limits")
    p.add_argument("path", type=Path, metavar="PATH.csv", help="the path: columns x, y and optionally theta; no t")
    p.add_argument("--out", type=Path, required=True, help="the timed trajectory, CSV (t,x,y,theta,vx,vy,omega)")
    p.add_argument("--margin", type=float, default=0.1,
                   help="share of the wheel-speed and torque limits left unused, in [0, 1) (default 0.1)")
    p.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    p.add_argument("--variant", choices=("seed", "rigid_body"), default="seed",
                   help="model variant of the inverse dynamics (default seed)")
    p.add_argument("--heading", type=_heading, default=None,
                   help="'tangent', 'path' (the file's theta column) or a fixed angle in rad "
                        "(default: the theta column if the file has one, else the tangent)")
    p.add_argument("--grid", type=int, default=200, help="grid points along the path, >= 3 (default 200)")
    p.add_argument("--tolerance", type=_metres("tolerance"), default=TOLERANCE,
                   help="largest distance of the planned path from the polyline through the points, m (default "
                        f"{TOLERANCE:g}): where a spline through the points would leave it, the corners are "
                        "rounded by arcs within it")
    p.add_argument("--corner-radius", type=_metres("corner-radius"), default=None,
                   help="round every corner by an arc of at most this radius, m (default: as large as --tolerance "
                        "allows, and only where a spline through the points would leave the tolerance)")
    p.add_argument("--plot", type=Path, default=None,
                   help="write the planned path over the input points and the speed profile against the limits (PNG)")
    p.set_defaults(handler=run)


def _follow(args: argparse.Namespace, points: np.ndarray, heading: str | float) -> tuple[Any, Any]:
    """(what to time, the rounded corners or None): the file as given where a spline through its points stays
    within the tolerance of their polyline (a dense path keeps its smoothing), else the polyline with its corners
    rounded within it (``--corner-radius`` rounds them always). Refuses a path that reverses."""
    from .. import trajectory

    xy = points[:, :2]
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > trajectory.paths.REPEAT_TOLERANCE])
    corridor.check_reversals(xy[keep], f"the path {args.path}")
    if args.corner_radius is None:
        spline = trajectory.path_geometry(args.path, None if heading == "path" else heading, intervals=args.grid - 1)
        q = spline.evaluate(np.linspace(0.0, spline.length, DEVIATION_SAMPLES))[0][:, :2]
        if float(np.max(corridor.polyline_distance(q, xy))) <= args.tolerance:
            return args.path, None
    corners = corridor.plan_corners(xy[keep], args.tolerance, args.corner_radius)
    if points.shape[1] == 3:  # the headings given at the points, carried along the rounded path
        return np.column_stack([corners.points, corners.carry(np.unwrap(points[keep, 2]))]), corners
    return corners.points, corners


def run(args: argparse.Namespace) -> int:
    """Plan, then write the CSV (and the figure); print the duration and where each limit binds."""
    from matplotlib.figure import Figure

    from .. import plotting, trajectory
    from .._util import atomic_write

    check_grid(args.grid)
    check_output(args.out, "out")
    check_output(args.plot, "plot")
    if args.out.resolve() == args.path.resolve():
        raise UsageError(f"--out {str(args.out)!r} is the input path: refusing to overwrite it")
    points = trajectory.read_path_csv(args.path)
    has_theta = points.shape[1] == 3
    heading = args.heading if args.heading is not None else ("path" if has_theta else "tangent")
    if heading == "path" and not has_theta:
        raise UsageError(f"--heading path: {args.path} has no theta column")
    if heading != "path" and has_theta:
        raise UsageError(f"--heading {heading}: {args.path} has a theta column; use --heading path or drop it")
    path_input, corners = _follow(args, points, heading)
    timed = trajectory.time_optimal(
        path_input, load_params(args.params), variant=args.variant, margin=args.margin,
        heading=None if heading == "path" else heading, grid=args.grid,
    )
    timing = timed.timing
    planned = timed.geometry.evaluate(np.linspace(0.0, timed.geometry.length, DEVIATION_SAMPLES))[0][:, :2]
    from_segments = float(np.max(corridor.polyline_distance(planned, points[:, :2])))
    from_points = float(np.max(corridor.polyline_distance(points[:, :2], planned)))
    if from_segments > args.tolerance * (1 + 1e-9):
        raise UsageError(f"at --grid {args.grid} the planned path leaves the polyline through the points of "
                         f"{args.path} by {from_segments:.3g} m, more than --tolerance {args.tolerance:g} m: a "
                         "finer --grid follows it more closely")
    figure = None
    if args.plot is not None:
        figure = Figure(figsize=(12.0, 4.8), layout="constrained")
        left, right = figure.subplots(1, 2, width_ratios=(1.0, 1.4))
        plotting.plot_planned_path(timed, points[:, :2], left)
        plotting.plot_timing(timed, right)
    times = timed.sample_times(SAMPLES_PER_INTERVAL)

    def write(tmp: str) -> None:
        trajectory.to_csv(timed, tmp, times)

    atomic_write(args.out, write)
    if figure is not None:
        try:
            plotting.save_figure(figure, args.plot)
        except BaseException:
            args.out.unlink(missing_ok=True)  # nothing half-written: no CSV without its figure
            raise
    print(f"{args.path}: {timing.length:.4g} m, planned in {timing.duration:.4g} s "
          f"(margin {timing.margin:g}, variant {timing.variant}, grid {timing.s.shape[0]})")
    if corners is None:
        how = "a spline through the points"
    else:
        used = corners.radii[corners.radii > 0]
        span = f"{used.min():.3g}-{used.max():.3g} m" if used.size and used.min() < used.max() else (
            f"{used.max():.3g} m" if used.size else "none")
        how = f"corners rounded (arc radii {span})"
    print(f"path: {how}; within {from_segments:.2g} m of the segments between the {points.shape[0]} points "
          f"(tolerance {args.tolerance:g} m), within {from_points:.2g} m of the points themselves")
    print(f"wheel-speed limit binds on {timing.fraction('wheel_speed'):.1%} of the path, "
          f"torque limit on {timing.fraction('torque'):.1%}, neither on {timing.fraction('none'):.1%}")
    print(f"wrote {args.out} ({times.shape[0]} rows)" + (f" and {args.plot}" if args.plot is not None else ""))
    return 0
