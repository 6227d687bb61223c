"""`mecanum-mpc plan`: the time-optimal timing of a path (CSV of x, y[, theta]) as a trajectory CSV for `track`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from ._common import UsageError, check_grid, check_output, load_params

__all__ = ["add_parser", "run", "SAMPLES_PER_INTERVAL"]

#: Rows of the output per grid interval of the timing (enough for the trajectory read back to stay feasible).
SAMPLES_PER_INTERVAL = 16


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
    p.add_argument("--plot", type=Path, default=None, help="write the speed profile against the limits (PNG)")
    p.set_defaults(handler=run)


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
    timed = trajectory.time_optimal(
        args.path, load_params(args.params), variant=args.variant, margin=args.margin,
        heading=None if heading == "path" else heading, grid=args.grid,
    )
    timing = timed.timing
    figure = None
    if args.plot is not None:
        figure = Figure(figsize=(8.0, 4.5), layout="constrained")
        plotting.plot_timing(timed, figure.add_subplot())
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
          f"(margin {timing.margin:g}, variant {timing.variant}, grid {timing.s.shape[0]}, "
          f"path fitted within {timed.geometry.deviation:.2g} m)")
    print(f"wheel-speed limit binds on {timing.fraction('wheel_speed'):.1%} of the path, "
          f"torque limit on {timing.fraction('torque'):.1%}, neither on {timing.fraction('none'):.1%}")
    print(f"wrote {args.out} ({times.shape[0]} rows)" + (f" and {args.plot}" if args.plot is not None else ""))
    return 0
