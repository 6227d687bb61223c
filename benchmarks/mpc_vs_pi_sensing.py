"""MPC vs PI as the robot is sensed: the scenario matrix's sensing axis.

The controllers of ``compare_mpc_pi.py`` (``mpc``: the generated solver at 20 Hz, N = 20; ``mpc-fast``: the bounded
100 Hz solver with a 1 s preview; ``pi``: the cascaded PI+Sat at 200 Hz) under ``sweep.SENSING_CONDITIONS``: the
full state (as every other condition of the matrix), the realistic sensor suite (``sensing.realistic()``:
2048-count encoders at 500 Hz, a consumer gyro, a 20 Hz pose 60 ms late with 3 mm of noise) through the EKF, and
the same on the slip plant; on the lemniscate and the square (its corners, and the stop at 20 s). The MPCs run on
the EKF's estimate; the PI's wheel loops on the encoders' speeds and its pose loop on the estimate. Settled: t >= 5 s.

Writes benchmarks/results/mpc_vs_pi_sensing.md (the table, each controller's tracking error over the EKF's own
estimation error, who wins where) and benchmarks/results/mpc_vs_pi_sensing.json. ``--report-only`` writes the
report again from the JSON.

    python benchmarks/mpc_vs_pi_sensing.py [--workers 2] [--duration 23] [--trajectories lemniscate square]
    python benchmarks/mpc_vs_pi_sensing.py --report-only
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import tempfile
from pathlib import Path

import casadi

from compare_mpc_pi import (
    FAST_BUDGET,
    FAST_GAIN,
    FAST_PROBLEM,
    RESULTS,
    SLOW_PROBLEM,
    TIE_RATIO,
    fast_case,
    generated,
    previous_rows,
    run_cases,
)
from mecanum_mpc import __version__, sweep
from mecanum_mpc._util import cpu_model

CONTROLLERS = ("mpc", "mpc-fast", "pi")
SENSED = ("realistic_sensing", "realistic_sensing_slip")
#: The claim the README states: each controller through the EKF settles within this factor of the EKF's own error.
WITHIN = 2.0


def cases(folder: Path, trajectories: tuple[str, ...], duration: float) -> list[sweep.Case]:
    """Every trajectory x sensing condition for the three controllers."""
    slow = generated(folder, SLOW_PROBLEM, None)
    fast = generated(folder, FAST_PROBLEM, FAST_GAIN, FAST_BUDGET)
    out = []
    for c in sweep.matrix(trajectories, tuple(sweep.SENSING_CONDITIONS), ("mpc", "pi"), duration=duration,
                          compiled_plant=True):
        if c.controller == "pi":
            out.append(c)
        else:
            out += [dataclasses.replace(c, solver=slow), fast_case(c, fast)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=23.0)
    ap.add_argument("--trajectories", nargs="+", default=["lemniscate", "square"])
    ap.add_argument("--report-only", action="store_true", help="write the report again from the JSON")
    args = ap.parse_args()
    path = RESULTS / "mpc_vs_pi_sensing.json"
    if args.report_only:
        data = json.loads(path.read_text())
    else:
        with tempfile.TemporaryDirectory(prefix="mpc_vs_pi_sensing_") as tmp:
            rows, wall, load, _ = run_cases(cases(Path(tmp), tuple(args.trajectories), args.duration), args.workers,
                                            previous_rows(path))
        data = {"wall_time_s": wall, "workers": args.workers, "load_average": load,
                "date": str(datetime.date.today()), "cpu": cpu_model(), "version": __version__,
                "casadi": casadi.__version__, "duration": args.duration, "trajectories": args.trajectories,
                "runs": len(rows), "rows": rows}
        path.write_text(json.dumps(data, indent=1, default=str))
    text = report(data)
    (RESULTS / "mpc_vs_pi_sensing.md").write_text(text)
    print(text, flush=True)


def _ratio(a: float | None, b: float | None) -> float:
    """a / b, NaN where either is missing (a run too short to have a settled window)."""
    return float("nan") if a is None or b is None else a / b


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3g}"


def report(data: dict) -> str:
    rows = {(r["trajectory"], r["label"], r["name"]): r for r in data["rows"]}
    trajectories = data["trajectories"]
    lines = [
        "# MPC vs PI as the robot is sensed: the matrix's sensing axis",
        "",
        f"mecanum_mpc {data['version']}, casadi {data['casadi']}, {data['date']}, CPU: {data['cpu']}, "
        f"{data['workers']} worker processes, load average {data['load_average'][0]:.2f} at the start; "
        f"{data['runs']} runs took {data['wall_time_s']:.1f} s of wall time. Made by "
        "`benchmarks/mpc_vs_pi_sensing.py`.",
        "",
        f"{data['duration']:g} s from the default start, settled: t >= 5 s. Conditions: `full_state` (the controller "
        "is given the plant's state, as everywhere else in the matrix); `realistic_sensing`: 2048-count encoders at "
        "500 Hz, a consumer gyro, a 20 Hz pose 60 ms late with 3 mm of noise, through the EKF (`state_estimator="
        "\"ekf\"`); `realistic_sensing_slip`: the same on the slip plant. `mpc`: the generated solver at 20 Hz, "
        f"N = 20; `mpc-fast`: the bounded 100 Hz solver with a 1 s preview ({FAST_PROBLEM['horizon']} intervals, "
        f"a {FAST_BUDGET.deadline * 1e3:g} ms deadline); `pi`: CascadedPI at 200 Hz, its wheel loops on the "
        "encoders' speeds. Tracking: the true position's settled RMSE; EKF: the estimate's settled RMSE against the "
        "true position.",
        "",
        "| trajectory | condition | ctrl | tracking [mm] | EKF [mm] | tracking / EKF | mean NEES | effort | "
        "max \\|w\\| [rad/s] | over budget | failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in trajectories:
        for c in sweep.SENSING_CONDITIONS:
            for k in CONTROLLERS:
                r = rows.get((t, c, k))
                if r is None:
                    continue
                est = r.get("estimation_rmse_position_settled")
                ratio = f"{_ratio(r['rmse_position_settled'], est):.2f}"
                nees = "n/a" if r.get("nees_mean") is None else f"{r['nees_mean']:.2f}"
                lines.append(f"| {t} | {c} | {k} | {_mm(r['rmse_position_settled'])} | {_mm(est)} | {ratio} | {nees} "
                             f"| {r['effort']:.3g} | {r['max_abs_wheel_speed']:.1f} | {r['steps_over_budget']} | "
                             f"{r['failures'] - r['steps_over_budget']} |")
    lines += ["", "Ratios (this run):", ""]
    for c in SENSED:
        for k in CONTROLLERS:
            got = [(t, rows[t, c, k]) for t in trajectories if (t, c, k) in rows]
            ratios = [_ratio(r["rmse_position_settled"], r["estimation_rmse_position_settled"]) for _, r in got]
            lines.append(f"- {c}, {k}, tracking over the EKF's own error: "
                         + ", ".join(f"{t} {q:.2f}" for (t, _), q in zip(got, ratios))
                         + (f" (all within {WITHIN:g}x)" if all(q <= WITHIN for q in ratios) else
                            f" (NOT all within {WITHIN:g}x)"))
    for c in SENSED:
        for k in ("mpc", "mpc-fast"):
            pairs = [(t, _ratio(rows[t, c, k]["rmse_position_settled"], rows[t, c, "pi"]["rmse_position_settled"]))
                     for t in trajectories if (t, c, k) in rows and (t, c, "pi") in rows]
            lines.append(f"- {c}, {k} / pi, tracking: " + ", ".join(f"{t} {q:.2f}" for t, q in pairs))
    for k in CONTROLLERS:
        pairs = [(t, _ratio(rows[t, "realistic_sensing", k]["rmse_position_settled"],
                            rows[t, "full_state", k]["rmse_position_settled"])) for t in trajectories
                 if (t, "realistic_sensing", k) in rows and (t, "full_state", k) in rows]
        lines.append(f"- {k}, through the EKF / on the full state, tracking: "
                     + ", ".join(f"{t} {q:.3g}" for t, q in pairs))
    lines += ["", f"Who settles lower (a tie: within {round((TIE_RATIO - 1) * 100)} %):", ""]
    for t in trajectories:
        for c in sweep.SENSING_CONDITIONS:
            got = {k: rows[t, c, k]["rmse_position_settled"] for k in CONTROLLERS
                   if (t, c, k) in rows and rows[t, c, k]["rmse_position_settled"] is not None}
            if not got:
                continue
            best = min(got.values())
            tied = [k for k, v in sorted(got.items(), key=lambda kv: kv[1]) if v <= TIE_RATIO * best]
            lines.append(f"- {t} / {c}: " + (tied[0] if len(tied) == 1 else "tie (" + " = ".join(tied) + ")"))
    lines += ["", "CPU time per run [s] (simulation and EKF in Python): " + ", ".join(
        f"{r['trajectory']} {r['label']} {r['name']} {r['case_cpu_s']:.0f}" for r in data["rows"]
        if "case_cpu_s" in r) + "."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
