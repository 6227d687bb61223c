"""`mecanum-mpc codegen`: generate (and build) the C solver of the real-time iteration."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ._common import (
    UsageError,
    check_size,
    generated_bytes,
    horizon,
    load_params,
    nonnegative_count,
    nonnegative_float,
    positive_float,
)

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
    cg.add_argument("--preview", type=positive_float("preview"), default=None,
                    help="look this far ahead, s, on the default non-uniform grid: --dt intervals first, longer ones "
                    "later (e.g. --dt 0.01 --preview 1.0: 27 intervals); with it, one QP iteration a step and a "
                    "deadline of 0.4 dt unless --budget-iterations, --budget-time say otherwise. Without it, "
                    "--horizon intervals of --dt")
    cg.add_argument("--route", choices=("daqp", "hpipm"), default=None,
                    help="the QP route (default daqp; overrides the config's [codegen] route)")
    cg.add_argument("--qp-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a QP option of the route (repeatable), e.g. daqp_iter_limit=500 or iter_max=30")
    cg.add_argument("--budget-iterations", type=nonnegative_count("budget-iterations"), default=None, metavar="N",
                    help="at most N QP iterations over the whole step (every round and solve); 0: none")
    cg.add_argument("--budget-time", type=nonnegative_float("budget-time"), default=None, metavar="S",
                    help="a deadline of S seconds on the step's own clock, checked between QP solves; 0: none")
    cg.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    cg.add_argument("--config", type=Path, default=None,
                    help="controller configuration, TOML: its [ocp] section is the generated problem, its [observer] "
                    "gain the generated disturbance observer's")
    cg.add_argument("--prefix", default="mmpc",
                    help="the C API's symbol prefix (default mmpc: mmpc_step, ...); two solvers under two prefixes "
                         "link into one program (make static builds libPREFIX.a)")
    cg.add_argument("--estimator", choices=("ekf",), default=None,
                    help="add the generated EKF (mmpc_est.h) for --sensors; example_main then runs the controller on "
                         "its estimate")
    cg.add_argument("--sensors", type=Path, default=None,
                    help="the sensors the generated EKF fuses, a TOML file with a [sensors] table (default with "
                         "--estimator: the realistic suite, examples/sensors.toml)")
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


def _option_value(text: str) -> Any:
    """A --qp-option value: an integer, a number, true/false, or the text."""
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def run(args: argparse.Namespace) -> int:
    """Generate the solver into ``--out`` (and build it with ``--build``)."""
    from .. import codegen
    from ..config import ControllerConfig, load
    from ..control.base import check_period
    from ..codegen.preview import preview_budget, preview_problem
    from ..control.nmpc import TrackingOCP
    from ..model import MecanumModel

    if args.out.exists() and not args.overwrite:
        raise UsageError(f"--out {str(args.out)!r} already exists: add --overwrite to replace its generated files")
    if args.sensors is not None and args.estimator is None:
        raise UsageError("--sensors needs --estimator ekf (the generated filter that fuses them)")
    config = load(args.config) if args.config is not None else ControllerConfig()
    settings = config.codegen
    preview = args.preview if args.preview is not None else settings.get("preview")
    if preview is not None and args.horizon is not None:
        raise UsageError("--horizon and --preview both set the grid: --horizon N gives N intervals of --dt, "
                         "--preview S the default non-uniform grid that looks S seconds ahead")
    flags: dict[str, Any] = {"horizon": args.horizon, "dt": args.dt}
    if preview is not None:
        dt = args.dt if args.dt is not None else config.ocp.get("dt", TrackingOCP.dt)
        try:
            flags.update({k: v for k, v in preview_problem(dt, preview).items() if k != "dt"})
        except ValueError as exc:
            raise UsageError(f"--preview {preview!r}: {exc}") from None
    ocp = config.tracking_ocp(MecanumModel(load_params(args.params)), **{k: v for k, v in flags.items() if v is not None})
    budget = dict(settings.get("budget", {}))
    if preview is not None:  # the preview solver's budget where the config file does not set one
        default = preview_budget(ocp.dt)
        budget.setdefault("deadline", default.deadline)
        budget.setdefault("iterations", default.iterations)
    if args.budget_iterations is not None:
        budget["iterations"] = args.budget_iterations or None
    if args.budget_time is not None:
        budget["deadline"] = args.budget_time or None
    qp_options = dict(settings.get("qp_options", {}))
    for item in args.qp_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--qp-option {item!r}: expected KEY=VALUE")
        qp_options[key.strip()] = _option_value(value.strip())
    route = args.route or settings.get("route", "daqp")
    check_size(f"--horizon {ocp.horizon}: the generated solver", generated_bytes(ocp.horizon),
               "generate a shorter horizon (a longer --dt previews as far with fewer stages)")
    warning = check_period(ocp.dt, ocp.model.params, "control period (--dt)")
    if warning is not None:
        sys.stderr.write(f"mecanum-mpc: warning: {warning}\n")
    estimator = None
    if args.estimator is not None:
        from ..estimation import EKF
        from ..sensing import Sensors, realistic

        estimator = EKF(ocp.model, Sensors.from_toml(args.sensors) if args.sensors is not None else realistic())
    created = _missing_parents(args.out)
    for directory in created:
        directory.mkdir()
    try:
        out = codegen.generate(ocp, args.out, overwrite=args.overwrite, target=args.target,
                               qp_lib=args.qp_lib, disturbance_observer=config.observer.get("gain"),
                               qp_solver=route, qp_options=qp_options or None,
                               budget={k: v for k, v in budget.items() if v is not None}, prefix=args.prefix,
                               estimator=estimator)
    except BaseException:
        for directory in reversed(created):  # nothing half-made remains
            directory.rmdir()
        raise
    print(f"generated {out}")
    if args.build:
        built = codegen.build(args.out)
        print(f"built {built}")
    return 0
