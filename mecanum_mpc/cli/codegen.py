"""`mecanum-mpc codegen`: generate (and build) the C solver of the real-time iteration."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ._common import UsageError, check_size, generated_bytes, horizon, load_params, positive_float

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``codegen`` subcommand."""
    cg = sub.add_parser("codegen", help="generate (and build) the C solver of the real-time iteration")
    cg.add_argument("--out", type=Path, required=True,
                    help="output directory (created, with missing parents; an existing one needs --overwrite)")
    cg.add_argument("--horizon", type=horizon, default=None,
                    help="MPC horizon N, intervals (default 20; overrides the config's [ocp] horizon; up to 200 "
                    "for the high rates)")
    cg.add_argument("--dt", type=positive_float("dt"), default=None,
                    help="interval and control period, s (default 0.05; overrides the config's [ocp] dt; e.g. "
                    "0.01 or 0.005 with a longer horizon for 100-200 Hz)")
    cg.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    cg.add_argument("--config", type=Path, default=None,
                    help="controller configuration, TOML: its [ocp] section is the generated problem, its [observer] "
                    "gain the generated disturbance observer's")
    cg.add_argument("--prefix", default="mmpc",
                    help="the C API's symbol prefix (default mmpc: mmpc_step, ...); two solvers under two prefixes "
                         "link into one program (make static builds libPREFIX.a)")
    cg.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    cg.add_argument("--build", action="store_true", help="compile the library and the example")
    cg.add_argument("--target", default="native", help="native (default) or aarch64-linux-gnu (a cross build)")
    cg.add_argument("--qp-lib", type=Path, default=None,
                    help="the QP library's source: a casadi wheel or package folder (default: the installed casadi, "
                         "or for another target its casadi wheel, downloaded with pip into the user's cache)")
    cg.set_defaults(handler=run)


def _missing_parents(path: Path) -> list[Path]:
    """The ancestors of ``path`` that do not exist yet, outermost first."""
    missing = [p for p in path.absolute().parents if not p.exists()]
    return missing[::-1]


def run(args: argparse.Namespace) -> int:
    """Generate the solver into ``--out`` (and build it with ``--build``)."""
    from .. import codegen
    from ..config import ControllerConfig, load
    from ..control.base import check_period
    from ..model import MecanumModel

    if args.out.exists() and not args.overwrite:
        raise UsageError(f"--out {str(args.out)!r} already exists: add --overwrite to replace its generated files")
    config = load(args.config) if args.config is not None else ControllerConfig()
    flags = {"horizon": args.horizon, "dt": args.dt}
    ocp = config.tracking_ocp(MecanumModel(load_params(args.params)), **{k: v for k, v in flags.items() if v is not None})
    check_size(f"--horizon {ocp.horizon}: the generated solver", generated_bytes(ocp.horizon),
               "generate a shorter horizon (a longer --dt previews as far with fewer stages)")
    warning = check_period(ocp.dt, ocp.model.params, "control period (--dt)")
    if warning is not None:
        sys.stderr.write(f"mecanum-mpc: warning: {warning}\n")
    created = _missing_parents(args.out)
    for directory in created:
        directory.mkdir()
    try:
        out = codegen.generate(ocp, args.out, overwrite=args.overwrite, target=args.target,
                               qp_lib=args.qp_lib, disturbance_observer=config.observer.get("gain"),
                               prefix=args.prefix)
    except BaseException:
        for directory in reversed(created):  # nothing half-made remains
            directory.rmdir()
        raise
    print(f"generated {out}")
    if args.build:
        built = codegen.build(args.out)
        print(f"built {built}")
    return 0
