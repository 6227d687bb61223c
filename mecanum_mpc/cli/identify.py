"""`mecanum-mpc identify`: robot parameters from a run log or a ROS 2 bag, written as a TOML file that ``--params``
reads."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from .._util import atomic_write
from ._bag import add_bag_options, read_run
from ._common import UsageError, check_output, load_params, positive_float, write_json

__all__ = ["add_parser", "run"]

logger = logging.getLogger("mecanum_mpc.cli")


def add_parser(sub: Any) -> None:
    """The ``identify`` subcommand."""
    p = sub.add_parser("identify", help="fit mass, inertia and frictions to a run log")
    p.add_argument("log", type=Path, metavar="LOG",
                   help="run log, .csv or .npz (t,x,y,theta,vx,vy,omega,T1..T4), or a ROS 2 bag (.mcap, .db3, folder)")
    p.add_argument("--variant", choices=("seed", "rigid_body"), default="seed", help="model to fit (default seed)")
    p.add_argument("--known", type=Path, default=None,
                   help="robot TOML: the values of the parameters not fitted (default: the reference robot)")
    p.add_argument("--fit", default="mass,inertia,viscous_friction,rotational_friction",
                   help="comma-separated parameters to fit (default: all four)")
    p.add_argument("--segment", type=positive_float("segment"), default=2.0,
                   help="multiple-shooting segment length, s (default 2)")
    p.add_argument("--out", type=Path, required=True, help="write the fitted robot as TOML")
    p.add_argument("--plot", type=Path, default=None, help="write measured vs predicted velocities (PNG)")
    p.add_argument("--json", type=Path, default=None, help="write the fit (values, errors, intervals) as JSON")
    add_bag_options(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Identify, write the TOML (and the figure and JSON when asked), then print the table."""
    from ..identify import identify

    for path, what in ((args.out, "out"), (args.plot, "plot"), (args.json, "json")):
        check_output(path, what)
    if args.out.suffix.lower() != ".toml":
        raise UsageError(f"--out {str(args.out)!r} must end in .toml")
    known = load_params(args.known)
    fit = [name.strip() for name in args.fit.split(",") if name.strip()]
    start = time.perf_counter()
    log = read_run(args, args.log, None if args.known is None else known)
    result = identify(log, variant=args.variant, fit=fit, known=known, segment=args.segment)
    logger.info("identified in %.2f s", time.perf_counter() - start)
    figure = None
    if args.plot is not None:
        figure = result.figure()  # before any file is written: a failure here leaves nothing behind
    text = result.params.to_toml()

    def write_toml(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")

    atomic_write(args.out, write_toml)
    if figure is not None:
        from ..plotting import save_figure

        save_figure(figure, args.plot)
    if args.json is not None:
        write_json(args.json, result.to_dict())
    # printed last: a reader that stops early (``| head``) cannot cost a file
    print(f"{result.source}: {result.t.shape[0]} rows, {result.t[-1] - result.t[0]:.3g} s, "
          f"{result.variant} model, {result.segment_starts.shape[0]} segments")
    print(result.summary())
    print(f"wrote {args.out}")
    return 0
