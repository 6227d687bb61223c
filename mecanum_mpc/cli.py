"""The `mecanum-mpc` command line: track, compare, codegen, bench.

Bad input prints one line on stderr and exits with status 2; no output file is written then.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NoReturn, Sequence

from ._util import cpu_model, current_umask
from ._version import __version__

SOLVERS = ("ipopt", "sqp", "fatrop", "rti")
TRAJECTORY_CHOICES = ("lemniscate", "circle", "square", "line", "s_curve", "fast_lemniscate")
RECORD_DT = 0.05


class UsageError(Exception):
    """Bad input: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage block
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


# -- argument types -------------------------------------------------------------------------------
def _positive_float(name: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be a positive number of seconds")
        return value

    return parse


def _horizon(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"horizon {text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"horizon {text!r} must be an integer >= 1")
    return value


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


def _add_run_options(p: argparse.ArgumentParser, with_controller: bool) -> None:
    if with_controller:
        p.add_argument("--controller", choices=("mpc", "pi"), default="mpc", help="controller (default mpc)")
    p.add_argument("--trajectory", type=_trajectory, default="lemniscate",
                   help=f"{', '.join(TRAJECTORY_CHOICES)} or PATH.csv (default lemniscate)")
    p.add_argument("--duration", type=_positive_float("duration"), default=None,
                   help="simulated time, s (default 20, or a CSV's last time)")
    p.add_argument("--dt", type=_positive_float("dt"), default=0.05, help="MPC period, s (default 0.05)")
    p.add_argument("--pi-dt", type=_positive_float("pi-dt"), default=0.005, help="PI period, s (default 0.005)")
    p.add_argument("--horizon", type=_horizon, default=20, help="MPC horizon N (default 20)")
    p.add_argument("--solver", type=_solver, default="rti",
                   help=f"MPC backend: {', '.join(SOLVERS)} or codegen:DIR (default rti)")
    p.add_argument("--plant", choices=("seed", "rigid_body"), default="seed", help="plant model variant (default seed)")
    p.add_argument("--x0", type=_pose, default=None,
                   help="absolute start pose X,Y,THETA at rest (default: reference start + (0.3, -0.3, 0.2))")
    p.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON")
    p.add_argument("--plot", type=Path, default=None, help="write a figure (PNG)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mecanum-mpc",
        description="Model predictive control of mecanum-drive robots: track, compare, codegen, bench.",
    )
    parser.add_argument("--version", action="version", version=f"mecanum-mpc {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    track = sub.add_parser("track", help="run one controller on a trajectory and report its metrics")
    _add_run_options(track, with_controller=True)
    compare = sub.add_parser("compare", help="run the MPC and the PI on the same plant and compare them")
    _add_run_options(compare, with_controller=False)
    cg = sub.add_parser("codegen", help="generate (and build) the C solver of the real-time iteration")
    cg.add_argument("--out", type=Path, required=True, help="output directory")
    cg.add_argument("--horizon", type=_horizon, default=20)
    cg.add_argument("--dt", type=_positive_float("dt"), default=0.05)
    cg.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    cg.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    cg.add_argument("--build", action="store_true", help="compile the library and the example")
    bench = sub.add_parser("bench", help="solve-time table of every MPC backend on the reference problem")
    bench.add_argument("--steps", type=_horizon, default=100, help="closed-loop steps per backend (default 100)")
    bench.add_argument("--horizon", type=_horizon, default=20)
    bench.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated backends")
    bench.add_argument("--json", type=Path, default=None)
    return parser


# -- helpers --------------------------------------------------------------------------------------
def _check_output(path: Path | None, what: str) -> None:
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UsageError(f"--{what} {str(path)!r} is a directory, expected a file path")
    if not parent.is_dir():
        raise UsageError(f"--{what} {str(path)!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--{what} {str(path)!r}: directory {str(parent)!r} is not writable")


def _write_json(path: Path, data: Any) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=path.parent if str(path.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, default=str)
            fh.write("\n")
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load_params(path: Path | None) -> Any:
    from .params import RobotParams

    return RobotParams() if path is None else RobotParams.from_toml(path)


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
    from .sweep import Case

    params = _load_params(args.params)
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
def _run(args: argparse.Namespace, controllers: Sequence[str]) -> int:
    from . import metrics, plotting
    from .sweep import simulate_case

    _check_output(args.json, "json")
    _check_output(args.plot, "plot")
    cases = _cases(args, controllers)
    results, summaries = {}, {}
    for case in cases:
        start = time.perf_counter()
        res = simulate_case(case, keep_predictions=False)
        logging.getLogger("mecanum_mpc.cli").info("%s ran in %.1f s", case.controller, time.perf_counter() - start)
        results[case.controller] = res
        s = metrics.summarize(res)
        s["controller"] = case.controller
        s["solver"] = case.solver if case.controller == "mpc" else None
        summaries[case.controller] = s
    first = results[controllers[0]]
    print(f"{first.trajectory}, {first.t[-1]:g} s, plant {first.plant_variant}")
    print(format_table(summaries))
    if args.json is not None:
        _write_json(args.json, summaries if len(controllers) > 1 else summaries[controllers[0]])
    if args.plot is not None:
        fig = plotting.comparison_figure(results) if len(controllers) > 1 else plotting.run_figure(first)
        plotting.save_figure(fig, args.plot)
    return 0


def _codegen(args: argparse.Namespace) -> int:
    from . import codegen
    from .control.nmpc import TrackingOCP
    from .model import MecanumModel

    ocp = TrackingOCP(MecanumModel(_load_params(args.params)), horizon=args.horizon, dt=args.dt)
    out = codegen.generate(ocp, args.out, overwrite=args.overwrite)
    print(f"generated {out}")
    if args.build:
        built = codegen.build(args.out)
        print(f"built {built}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from . import metrics
    from .sweep import Case, simulate_case

    _check_output(args.json, "json")
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    for s in solvers:
        if s not in SOLVERS and not s.startswith("codegen:"):
            raise UsageError(f"solver {s!r} is not one of: {', '.join(SOLVERS)}, codegen:DIR")
    rows = {}
    for s in solvers:
        case = Case(controller="mpc", solver=s, horizon=args.horizon, duration=args.steps * 0.05)
        summary = metrics.summarize(simulate_case(case))
        rows[s] = summary
    base = rows.get("ipopt", {}).get("solve_time_ms", {}).get("median")
    header = f"{'solver':<16}{'median ms':>11}{'p95 ms':>10}{'p99 ms':>10}{'max ms':>10}{'RMSE m':>10}{'fail':>6}{'vs ipopt':>10}"
    print(f"reference problem, N={args.horizon}, {args.steps} steps; CPU: {cpu_model()}")
    print(header)
    print("-" * len(header))
    for s, r in rows.items():
        t = r["solve_time_ms"]
        ratio = f"{base / t['median']:.1f}x" if base and t["median"] else "n/a"
        print(f"{s:<16}{t['median']:>11.3f}{t['p95']:>10.3f}{t['p99']:>10.3f}{t['max']:>10.3f}"
              f"{r['rmse_position']:>10.4f}{r['failures']:>6d}{ratio:>10}")
    if args.json is not None:
        _write_json(args.json, rows)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 0
    commands = {
        "track": lambda: _run(args, [args.controller]),
        "compare": lambda: _run(args, ["mpc", "pi"]),
        "codegen": lambda: _codegen(args),
        "bench": lambda: _bench(args),
    }
    try:
        return commands[args.command]()
    except (UsageError, ValueError, OSError, ImportError) as exc:
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        sys.stderr.write(f"mecanum-mpc: error: {first_line}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("mecanum-mpc: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
