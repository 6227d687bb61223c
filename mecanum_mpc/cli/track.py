"""`mecanum-mpc track` and `mecanum-mpc compare`: closed-loop runs of the MPC and the PI, their metrics and figures."""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path
from typing import Any, Sequence

from ._common import UsageError, check_output, horizon, load_params, positive_float, write_json

__all__ = ["SOLVERS", "TRAJECTORY_CHOICES", "add_run_options", "add_parsers", "format_table", "run"]

SOLVERS = ("ipopt", "sqp", "fatrop", "rti")
TRAJECTORY_CHOICES = ("lemniscate", "circle", "square", "line", "s_curve", "fast_lemniscate")
RECORD_DT = 0.05

logger = logging.getLogger("mecanum_mpc.cli")


def _pose(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"x0 {text!r} must be X,Y,THETA (three numbers)") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"x0 {text!r} must be X,Y,THETA (three finite numbers)")
    return values


def _solver(text: str) -> str:
    if text in SOLVERS or (text.startswith("codegen:") and len(text) > len("codegen:")):
        return text
    raise argparse.ArgumentTypeError(f"solver {text!r} is not one of: {', '.join(SOLVERS)}, codegen:DIR")


def _trajectory(text: str) -> str:
    if text in TRAJECTORY_CHOICES:
        return text
    if text.lower().endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(
        f"trajectory {text!r} is not one of: {', '.join(TRAJECTORY_CHOICES)}, or a PATH.csv"
    )


def add_run_options(p: argparse.ArgumentParser, with_controller: bool) -> None:
    """The options of a closed-loop run (``track``; ``compare`` has all but ``--controller``)."""
    if with_controller:
        p.add_argument("--controller", choices=("mpc", "pi"), default="mpc", help="controller (default mpc)")
    p.add_argument("--trajectory", type=_trajectory, default="lemniscate",
                   help=f"{', '.join(TRAJECTORY_CHOICES)} or PATH.csv (default lemniscate)")
    p.add_argument("--duration", type=positive_float("duration"), default=None,
                   help="simulated time, s (default 20, or a CSV's last time)")
    p.add_argument("--dt", type=positive_float("dt"), default=0.05, help="MPC period, s (default 0.05)")
    p.add_argument("--pi-dt", type=positive_float("pi-dt"), default=0.005, help="PI period, s (default 0.005)")
    p.add_argument("--horizon", type=horizon, default=20, help="MPC horizon N (default 20)")
    p.add_argument("--solver", type=_solver, default="rti",
                   help=f"MPC backend: {', '.join(SOLVERS)} or codegen:DIR (default rti)")
    p.add_argument("--plant", choices=("seed", "rigid_body"), default="seed", help="plant model variant (default seed)")
    p.add_argument("--x0", type=_pose, default=None,
                   help="absolute start pose X,Y,THETA at rest (default: reference start + (0.3, -0.3, 0.2))")
    p.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON")
    p.add_argument("--plot", type=Path, default=None, help="write a figure (PNG)")


def add_parsers(sub: Any) -> None:
    """The ``track`` and ``compare`` subcommands."""
    track = sub.add_parser("track", help="run one controller on a trajectory and report its metrics")
    add_run_options(track, with_controller=True)
    track.set_defaults(handler=lambda args: run(args, [args.controller]))
    compare = sub.add_parser("compare", help="run the MPC and the PI on the same plant and compare them")
    add_run_options(compare, with_controller=False)
    compare.set_defaults(handler=lambda args: run(args, ["mpc", "pi"]))


def _record_dt(periods: Sequence[float]) -> float:
    """0.05 s when it is a multiple of every control period, else the longest period."""
    def divides(base: float, value: float) -> bool:
        k = round(value / base)
        return k >= 1 and abs(value / base - k) < 1e-6 * max(1.0, value / base)

    for candidate in (RECORD_DT, max(periods)):
        if all(divides(p, candidate) for p in periods):
            return candidate
    raise UsageError(
        "control periods " + ", ".join(f"{p:g} s" for p in periods)
        + " have no common recording period: make the longest a multiple of the others"
    )


def _cases(args: argparse.Namespace, controllers: Sequence[str]) -> list[Any]:
    from ..sweep import Case

    params = load_params(args.params)
    periods = [args.dt if c == "mpc" else args.pi_dt for c in controllers]
    record = _record_dt(periods)
    if args.trajectory.lower().endswith(".csv") and not Path(args.trajectory).is_file():
        raise UsageError(f"trajectory file {args.trajectory!r} does not exist")
    return [
        Case(
            controller=c,
            solver=args.solver,
            trajectory=args.trajectory,
            duration=args.duration,
            mpc_dt=args.dt,
            pi_dt=args.pi_dt,
            horizon=args.horizon,
            params=params,
            plant_variant=args.plant,
            x0=args.x0,
            record_dt=record,
        )
        for c in controllers
    ]


_ROWS = (
    ("rmse_position", "position RMSE [m]", "{:.4g}"),
    ("rmse_position_settled", "settled position RMSE (t>=5 s) [m]", "{:.3g}"),
    ("max_position_error", "max position error [m]", "{:.4g}"),
    ("rmse_heading", "heading RMSE [rad]", "{:.4g}"),
    ("max_abs_torque", "max |torque| [N m]", "{:.4g}"),
    ("saturation_fraction", "steps at a torque limit", "{:.1%}"),
    ("max_abs_wheel_speed", "max |wheel speed| [rad/s]", "{:.4g}"),
    ("wheel_speed_violation", "wheel-speed violation [rad/s]", "{:.3g}"),
    ("effort", "effort sum T^2 dt [N^2 m^2 s]", "{:.4g}"),
    ("energy", "energy sum |T w| dt [J]", "{:.4g}"),
    ("failures", "failed steps", "{:d}"),
    ("steps", "control steps", "{:d}"),
)


def _format(value: Any, fmt: str) -> str:
    if value is None:
        return "n/a"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def format_table(summaries: dict[str, dict[str, Any]]) -> str:
    """A plain-text table: one row per metric, one column per run."""
    names = list(summaries)
    rows = [("metric", *names)]
    for key, label, fmt in _ROWS:
        rows.append((label, *(_format(summaries[n].get(key), fmt) for n in names)))
    for stat in ("median", "p95", "max"):
        rows.append((f"solve time {stat} [ms]", *(_format(summaries[n]["solve_time_ms"][stat], "{:.3g}") for n in names)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for j, r in enumerate(rows):
        lines.append("  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r)))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


# -- commands -------------------------------------------------------------------------------------
def run(args: argparse.Namespace, controllers: Sequence[str]) -> int:
    """Run each controller on the same plant; print the table; write the JSON and the figure if asked."""
    from .. import metrics, plotting
    from ..sweep import simulate_case

    check_output(args.json, "json")
    check_output(args.plot, "plot")
    cases = _cases(args, controllers)
    results, summaries = {}, {}
    for case in cases:
        start = time.perf_counter()
        res = simulate_case(case, keep_predictions=False)
        logger.info("%s ran in %.1f s", case.controller, time.perf_counter() - start)
        results[case.controller] = res
        s = metrics.summarize(res)
        s["controller"] = case.controller
        s["solver"] = case.solver if case.controller == "mpc" else None
        summaries[case.controller] = s
    first = results[controllers[0]]
    print(f"{first.trajectory}, {first.t[-1]:g} s, plant {first.plant_variant}")
    print(format_table(summaries))
    if args.json is not None:
        write_json(args.json, summaries if len(controllers) > 1 else summaries[controllers[0]])
    if args.plot is not None:
        fig = plotting.comparison_figure(results) if len(controllers) > 1 else plotting.run_figure(first)
        plotting.save_figure(fig, args.plot)
    return 0
