"""Solve time of every NMPC backend on the reference problem, in one process, as a Markdown table.

The reference problem (``docs/reference_problem.md``): the lemniscate, x0 = [0.3, -0.3, 0.2, 0, 0, 0],
N = 20, dt = 0.05 s, the torque cost u'Ru (``input_reference="zero"``), 400 steps, nominal plant with 10 RK4
substeps. Per backend: the per-step solve time
(preparation + feedback, as ``StepInfo.solve_time_s``) median / p95 / p99 / max, the feedback alone for the RTI,
position RMSE, failures, and the ratio of IPOPT's median to the backend's. A second table surveys the QP solvers
of CasADi's ``sqpmethod`` on the first steps of the same problem.

Usage::

    python benchmarks/solve_time.py [--steps 400] [--repeats 1] [--no-jit-nlp] [--out benchmarks/results/solve_time.md]

The machine is shared and timings are noisy: compare the ratios of one run, not absolute numbers across runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import osqp

from mecanum_mpc import MecanumModel, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.control.base import ControlOutput
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP

X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
RESULTS = Path(__file__).resolve().parent / "results" / "solve_time.md"



class SplitTimer:
    """A Controller around an NMPC that calls prepare() and feedback() and times each."""

    def __init__(self, ctrl: NMPC) -> None:
        self.ctrl = ctrl
        self.dt = ctrl.dt
        self.model = ctrl.model
        self.name = ctrl.name
        self.feedback_s: list[float] = []

    def reset(self, x0: np.ndarray) -> None:
        self.ctrl.reset(x0)
        self.feedback_s.clear()

    def step(self, t: float, x: np.ndarray, reference: Any) -> ControlOutput:
        start = time.perf_counter()
        self.ctrl.prepare(t, reference)
        middle = time.perf_counter()
        out = self.ctrl.feedback(x)
        end = time.perf_counter()
        self.feedback_s.append(end - middle)
        return ControlOutput(out.u, dataclasses.replace(out.info, solve_time_s=end - start))


def run(label: str, ctrl: NMPC, steps: int, repeats: int) -> dict[str, Any]:
    reference = trajectory.lemniscate()
    best: dict[str, Any] | None = None
    for _ in range(repeats):
        timer = SplitTimer(ctrl)
        res = simulate(timer, reference, X0, duration=steps * ctrl.dt, dt=ctrl.dt, keep_predictions=False)
        s = metrics.summarize(res)
        row = {
            "label": label,
            "times": s["solve_time_ms"],
            "feedback_median": float(np.median(timer.feedback_s)) * 1e3,
            "rmse": s["rmse_position"],
            "rmse_heading": s["rmse_heading"],
            "failures": s["failures"],
            "iterations": float(np.median(res.info.iterations)),
            "max_wheel": s["max_abs_wheel_speed"],
        }
        if best is None or row["times"]["median"] < best["times"]["median"]:
            best = row
    assert best is not None
    return best


def sqp_survey(ocp: TrackingOCP, steps: int) -> list[dict[str, Any]]:
    """sqpmethod with each QP solver in the casadi wheel, on the first steps of the reference problem."""
    quiet = {
        "qpoases": {"printLevel": "none"},
        "highs": {"highs": {"output_flag": False}},
        "osqp": {"osqp": {"verbose": False}},
        "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    }
    rows = []
    for qp in ("piqp", "proxqp", "qpoases", "highs", "daqp", "osqp", "qrqp", "hpipm"):
        row: dict[str, Any] = {"qpsol": qp}
        try:
            start = time.perf_counter()
            ctrl = NMPC(ocp, "sqp", sqp_options={"qpsol": qp, "qpsol_options": quiet.get(qp, {})})
            res = simulate(ctrl, trajectory.lemniscate(), X0, duration=steps * ocp.dt, keep_predictions=False)
            row.update(
                failures=res.failures,
                first_ms=float(res.info.solve_time_s[0]) * 1e3,
                median_ms=float(np.median(res.info.solve_time_s)) * 1e3,
                statuses=", ".join(f"{k}: {v}" for k, v in res.info.status_counts().items()),
                seconds=time.perf_counter() - start,
            )
        except ValueError as exc:
            row.update(error=str(exc))
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=1, help="closed loops per backend; the fastest is reported")
    parser.add_argument(
        "--no-jit-nlp", action="store_true", help="skip the compiled IPOPT/SQP/fatrop rows (slow to build)"
    )
    parser.add_argument("--survey-steps", type=int, default=10)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    cpu = cpu_model()
    print(f"CPU: {cpu}; load average {os.getloadavg()[0]:.2f}")
    ocp = TrackingOCP(MecanumModel(), input_reference="zero")  # the reference problem: the torque cost u'Ru
    backends: list[tuple[str, dict[str, Any]]] = [
        ("ipopt", {"solver": "ipopt"}),
        ("sqp (PIQP)", {"solver": "sqp"}),
        ("fatrop", {"solver": "fatrop"}),
        ("rti (OSQP)", {"solver": "rti"}),
        ("rti (OSQP), jit", {"solver": "rti", "jit": True}),
        ("rti (HPIPM)", {"solver": "rti", "qp_solver": "hpipm"}),
        ("rti (DAQP)", {"solver": "rti", "qp_solver": "daqp"}),
    ]
    if not args.no_jit_nlp:
        backends += [
            ("ipopt, jit", {"solver": "ipopt", "jit": True}),
            ("sqp (PIQP), jit", {"solver": "sqp", "jit": True}),
            ("fatrop, jit", {"solver": "fatrop", "jit": True}),
        ]
    rows = []
    for label, kwargs in backends:
        start = time.perf_counter()
        ctrl = NMPC(ocp, **kwargs)
        build = time.perf_counter() - start
        row = run(label, ctrl, args.steps, args.repeats)
        row["build_s"] = build
        rows.append(row)
        t = row["times"]
        print(f"{label:<18} median {t['median']:.3f} ms  p95 {t['p95']:.3f}  max {t['max']:.3f}  "
              f"RMSE {row['rmse']:.6f}  failures {row['failures']}  (built in {build:.1f} s)")
    survey = sqp_survey(ocp, args.survey_steps)
    load = os.getloadavg()[0]

    base = rows[0]["times"]["median"]
    ref_rmse = rows[0]["rmse"]
    lines = [
        "# Solve time of the NMPC backends on the reference problem",
        "",
        f"- date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}",
        f"- CPU: {cpu} ({os.cpu_count()} logical CPUs, shared with other jobs; load average at the end {load:.2f})",
        f"- casadi {ca.__version__}, osqp {osqp.__version__}, numpy {np.__version__}, "
        f"Python {platform.python_version()}",
        f"- problem: lemniscate, x0 = {X0.tolist()}, N = {ocp.horizon}, dt = {ocp.dt} s, {args.steps} steps, "
        "nominal plant (10 RK4 substeps); the fastest of "
        f"{args.repeats} closed loop(s) per backend",
        "- time per step = preparation + feedback (reference window, shift, linearization, QP or NLP solve, clamp);"
        " 'feedback' is the part after the measurement arrives (`NMPC.feedback`)",
        "",
        "| backend | median ms | p95 ms | p99 ms | max ms | feedback median ms | iterations (median) "
        "| position RMSE m | RMSE vs ipopt | failures | ipopt median / median | build s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["times"]
        lines.append(
            f"| {r['label']} | {t['median']:.3f} | {t['p95']:.3f} | {t['p99']:.3f} | {t['max']:.2f} "
            f"| {r['feedback_median']:.3f} | {r['iterations']:g} | {r['rmse']:.6f} "
            f"| {100 * (r['rmse'] - ref_rmse) / ref_rmse:+.3f} % | {r['failures']} | {base / t['median']:.1f} "
            f"| {r['build_s']:.1f} |"
        )
    lines += [
        "",
        "Iterations: IPOPT / SQP / fatrop iterations, or the QP solver's (OSQP: ADMM iterations; DAQP reports none).",
        "'jit': the CasADi functions compiled with the system C compiler (`NMPC(..., jit=True)`; for the RTI only",
        "the stage linearization is compiled). HPIPM and DAQP go through `casadi.conic` with DM conversions on every",
        "call: they are the exact QP solvers for parity checks, not the fast path.",
        "Other tools are not measured here: their dated external figures are in docs/reference_problem.md.",
        "",
        f"## QP solvers for `sqpmethod` (first {args.survey_steps} steps of the same problem, cold start first)",
        "",
        "| qpsol | failures | first step ms | median ms | statuses |",
        "|---|---|---|---|---|",
    ]
    for r in survey:
        if "error" in r:
            lines.append(f"| {r['qpsol']} | - | - | - | cannot be built: {r['error']} |")
        else:
            lines.append(
                f"| {r['qpsol']} | {r['failures']} | {r['first_ms']:.1f} | {r['median_ms']:.2f} | {r['statuses']} |"
            )
    lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
