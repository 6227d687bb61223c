"""`mecanum-mpc bench`: the solve-time table of every MPC backend on the reference problem."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .._util import cpu_model
from ._common import Outputs, UsageError, check_horizon, count, generated_solver, horizon, progress_bar, write_json
from .track import SOLVERS

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``bench`` subcommand."""
    bench = sub.add_parser("bench", help="solve-time table of every MPC backend on the reference problem")
    bench.add_argument("--steps", type=count("steps"), default=100, help="closed-loop steps per backend (default 100)")
    bench.add_argument("--horizon", type=horizon, default=20, help="MPC horizon N, intervals (default 20)")
    bench.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated backends (codegen:DIR too)")
    bench.add_argument("--json", type=Path, default=None,
                       help="write each backend's metrics (solve-time statistics included) as JSON")
    bench.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Run every backend on the reference problem and print the solve-time table."""
    from .. import metrics
    from ..sweep import Case, Options, simulate_case

    with Outputs() as out:
        out.add("json", args.json)
        check_horizon(args.horizon)
        solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
        if not solvers:
            raise UsageError(f"--solvers {args.solvers!r} names no solver (a comma-separated list of: "
                             f"{', '.join(SOLVERS)}, codegen:DIR)")
        for s in solvers:
            if s not in SOLVERS and not s.startswith("codegen:"):
                raise UsageError(f"solver {s!r} is not one of: {', '.join(SOLVERS)}, codegen:DIR")
            if s.startswith("codegen:"):  # the table is one problem: the reference problem at --horizon
                generated_solver(Path(s.split(":", 1)[1]), horizon=args.horizon, option="--solvers")
        rows = {}
        for s in solvers:
            # the reference problem's torque cost u'Ru; a generated solver runs the problem it was generated for
            reference = Options() if s.startswith("codegen:") else Options.of({"input_reference": "zero"})
            case = Case(controller="mpc", solver=s, horizon=args.horizon, duration=args.steps * 0.05,
                        ocp_options=reference)
            with progress_bar(args, s) as bar:
                rows[s] = metrics.summarize(simulate_case(case, progress=bar))
        if args.json is not None:  # before the table: a reader that stops early (``| head``) cannot cost the file
            write_json(out.staged(args.json), rows)
            out.commit()
    base = rows.get("ipopt", {}).get("solve_time_ms", {}).get("median")
    header = (f"{'solver':<16}{'median ms':>11}{'p95 ms':>10}{'p99 ms':>10}{'max ms':>10}{'step ms':>10}"
              f"{'RMSE m':>10}{'fail':>6}{'vs ipopt':>10}")
    print(f"reference problem, N={args.horizon}, {args.steps} steps; CPU: {cpu_model()}")
    print("times per step: the solver's own clock (a generated solver's C clock); 'step ms': the median wall time "
          "of the whole step through Python")
    print(header)
    print("-" * len(header))
    for s, r in rows.items():
        t = r["solve_time_ms"]
        ratio = f"{base / t['median']:.1f}x" if base and t["median"] else "n/a"
        print(f"{s:<16}{t['median']:>11.3f}{t['p95']:>10.3f}{t['p99']:>10.3f}{t['max']:>10.3f}"
              f"{r['step_time_ms']['median']:>10.3f}{r['rmse_position']:>10.4f}{r['failures']:>6d}{ratio:>10}")
    return 0
