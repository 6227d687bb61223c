"""`mecanum-mpc codegen`: generate (and build) the C solver of the real-time iteration."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import horizon, load_params, positive_float

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``codegen`` subcommand."""
    cg = sub.add_parser("codegen", help="generate (and build) the C solver of the real-time iteration")
    cg.add_argument("--out", type=Path, required=True, help="output directory")
    cg.add_argument("--horizon", type=horizon, default=20)
    cg.add_argument("--dt", type=positive_float("dt"), default=0.05)
    cg.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    cg.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    cg.add_argument("--build", action="store_true", help="compile the library and the example")
    cg.add_argument("--target", default="native", help="native (default) or aarch64-linux-gnu (a cross build)")
    cg.add_argument("--qp-lib", type=Path, default=None,
                    help="the QP library's source: a casadi wheel or package folder (default: the installed casadi, "
                         "or for another target its casadi wheel, downloaded with pip into the user's cache)")
    cg.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Generate the solver into ``--out`` (and build it with ``--build``)."""
    from .. import codegen
    from ..control.nmpc import TrackingOCP
    from ..model import MecanumModel

    ocp = TrackingOCP(MecanumModel(load_params(args.params)), horizon=args.horizon, dt=args.dt)
    out = codegen.generate(ocp, args.out, overwrite=args.overwrite, target=args.target, qp_lib=args.qp_lib)
    print(f"generated {out}")
    if args.build:
        built = codegen.build(args.out)
        print(f"built {built}")
    return 0
