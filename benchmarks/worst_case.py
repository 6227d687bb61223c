"""The generated solver's worst step: a stress set of transients, each step's cost on the step's own clock and
in thread CPU time (which preemption on a shared machine does not inflate), with and without a step budget.

Controllers (all generated "daqp" route, default problem with the input reference):

- ``20Hz``: N = 20, dt = 0.05 s (uniform, the reference problem's grid);
- ``100Hz``: dt = 0.01 s with a 1 s preview on the default non-uniform grid (``preview_grid(0.01, 1.0)``);
- ``200Hz``: dt = 0.005 s, 1 s preview (``preview_grid(0.005, 1.0)``);
- ``100Hz-uniform``: N = 100, dt = 0.01 s (the uniform 1 s horizon, for comparison; ``--uniform``).

Each runs with no budget; with the budget ``--budget-fraction`` of its period as a deadline (and an iteration
budget of ``--budget-iterations``); with a tight deadline of ``--tight-factor`` times the median step of its
unbounded runs, measured first in the same run (the quasi-fixed step time, and its cost in tracking); and with
one QP iteration a step and the same deadline (``one``: at most one held-row solve or DAQP iteration, whatever the
machine; the budget ``codegen --preview`` sets). The stress set, on the lemniscate: offset starts of 0.5, 1 and
2 m (and 0.2 rad) at rest; a start moving at 2.4 m/s (above the wheel-speed limit's 2 m/s) from the 0.3 m
offset; a 1 m jump of the reference at t = 10 s; the plant applying the torques 0.05 s late (uncompensated).

Per controller and condition: median, p99, max and the first (cold) step, C clock and thread CPU, ms; steps
over the period and over half of it (thread CPU); steps whose budget ran out; the tracking: settled RMSE (t >= 5 s;
after the jump, t >= 15 s), time to within 1 mm for good (from the start; for the jump from 8 s, before any
preview sees it) and the largest wheel-speed excess over the limit (%).

Writes ``benchmarks/results/worst_case.md`` and ``worst_case.json`` next to this script. Usage::

    python benchmarks/worst_case.py [--duration 20] [--budget-fraction 0.4] [--budget-iterations 400]
                                    [--tight-factor 2] [--route daqp|hpipm] [--conditions A,B]
                                    [--uniform] [--only 100Hz,200Hz]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mecanum_mpc import MecanumModel, codegen, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.control.base import StepBudget
from mecanum_mpc.control.nmpc import TrackingOCP, preview_grid
from mecanum_mpc.trajectory import Trajectory

RESULTS = Path(__file__).resolve().parent / "results"
LOAD = os.getloadavg()
JUMP_TIME, JUMP = 10.0, 1.0


def jumped(base: Trajectory, t_jump: float, dx: float) -> Trajectory:
    """``base`` moved by dx along X from t_jump on: a step of the reference."""

    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s = base.sample(t)
        pos = s.pose[:, :2] + np.where(t[:, None] >= t_jump, [dx, 0.0], [0.0, 0.0])
        return pos, s.velocity_global[:, :2], s.acceleration_global[:, :2], np.zeros_like(pos)

    def heading(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = base.sample(t)
        return s.pose[:, 2], s.velocity_global[:, 2], s.acceleration_global[:, 2]

    return Trajectory(f"{base.name}+jump", path, heading, period=None)


class Recorder:
    """A generated controller that keeps every step's C record (both clocks)."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.dt, self.model, self.name = inner, inner.dt, inner.model, inner.name
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def reset(self, x0: np.ndarray) -> None:
        self.inner.reset(x0)
        self.wall, self.cpu = [], []

    def step(self, t: float, x: np.ndarray, reference: Any) -> Any:
        out = self.inner.step(t, x, reference)
        rec = self.inner.info_record()
        self.wall.append(rec["solve_time_s"])
        self.cpu.append(rec["cpu_time_s"])
        return out


def conditions(ref: Trajectory) -> dict[str, dict[str, Any]]:
    p0 = ref.sample(0.0).pose
    def start(d: float, v: float = 0.0) -> np.ndarray:
        return np.concatenate([p0 + [d / np.sqrt(2), -d / np.sqrt(2), 0.2], [v, 0.0, 0.0]])
    return {
        "offset 0.5 m": {"x0": start(0.5)},
        "offset 1 m": {"x0": start(1.0)},
        "offset 2 m": {"x0": start(2.0)},
        "moving 2.4 m/s": {"x0": start(0.3 * np.sqrt(2), 2.4)},
        "jump 1 m at 10 s": {"x0": start(0.3 * np.sqrt(2)), "ref": jumped(ref, JUMP_TIME, JUMP),
                             "settle": JUMP_TIME + 5.0, "t_from": JUMP_TIME - 2.0},
        "delay 0.05 s": {"x0": start(0.3 * np.sqrt(2)), "delay": 0.05},
    }


def controllers(uniform: bool) -> dict[str, TrackingOCP]:
    model = MecanumModel()
    out = {"20Hz": TrackingOCP(model, horizon=20, dt=0.05)}
    for name, dt in (("100Hz", 0.01), ("200Hz", 0.005)):
        g = preview_grid(dt, 1.0)
        out[name] = TrackingOCP(model, horizon=len(g), dt=dt, intervals=g)
    if uniform:
        out["100Hz-uniform"] = TrackingOCP(model, horizon=100, dt=0.01)
    return out


def ms(v: np.ndarray) -> dict[str, float]:
    v = np.asarray(v) * 1e3
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(np.max(v)),
            "first": float(v[0])}


def recovery_time(res: Any, t_from: float, tol: float = 1e-3) -> float | None:
    """First time >= t_from after which the position error stays below tol (None: never)."""
    err = metrics.position_errors(res)
    bad = np.flatnonzero((res.t >= t_from - 1e-12) & (err >= tol))
    if bad.size == 0:
        return 0.0
    last = bad[-1]
    return None if last + 1 >= res.t.size else float(res.t[last + 1] - t_from)


def run_one(cg: Any, ref: Trajectory, cond: dict[str, Any], duration: float) -> dict[str, Any]:
    rec = Recorder(cg)
    res = simulate(rec, cond.get("ref", ref), cond["x0"], duration=duration, dt=0.05,
                   delay=cond.get("delay", 0.0), keep_predictions=False)
    m = metrics.summarize(res)
    cpu, wall = np.array(rec.cpu), np.array(rec.wall)
    period = cg.dt
    status = res.info.status
    t_from = cond.get("t_from", 0.0)
    return {
        "wall_ms": ms(wall),
        "cpu_ms": ms(cpu),
        "cpu_all_ms": cpu * 1e3,
        "cpu_over_period": int(np.count_nonzero(cpu > period)),
        "cpu_over_half_period": int(np.count_nonzero(cpu > 0.5 * period)),
        "wall_over_period": int(np.count_nonzero(wall > period)),
        "over_budget": int(sum(s == "budget_exhausted" for s in status)),
        "failures": int(m["failures"]),
        "steps": int(m["steps"]),
        "rmse_settled": metrics.position_rmse(res, cond.get("settle", 5.0)),
        "within_1mm_s": recovery_time(res, t_from),
        "wheel_excess_pct": 100.0 * float(m["wheel_speed_violation"] or 0.0) / float(cg.params.wheel_speed_max),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--budget-fraction", type=float, default=0.4, help="deadline as a fraction of the period")
    ap.add_argument("--budget-iterations", type=int, default=400)
    ap.add_argument("--uniform", action="store_true", help="also the uniform N = 100 grid at 100 Hz")
    ap.add_argument("--only", default="", help="comma-separated controller names")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--budget-only", action="store_true")
    ap.add_argument("--tight-factor", type=float, default=2.0,
                    help="the tight budget's deadline over the unbounded runs' median step (0: no tight budget)")
    ap.add_argument("--route", default="daqp", choices=("daqp", "hpipm"), help="the generated QP route")
    ap.add_argument("--conditions", default="", help="comma-separated condition names (default: all)")
    args = ap.parse_args()
    ref = trajectory.lemniscate()
    conds = conditions(ref)
    if args.conditions:
        conds = {k: v for k, v in conds.items() if k in args.conditions.split(",")}
    ocps = controllers(args.uniform)
    if args.only:
        ocps = {k: v for k, v in ocps.items() if k in args.only.split(",")}
    print(f"CPU: {cpu_model()} ({platform.machine()}), load {LOAD[0]:.2f}", flush=True)
    rows: dict[str, Any] = {}
    tight_deadlines: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, ocp in ocps.items():
            out = codegen.generate(ocp, Path(tmp) / name, qp_solver=args.route)
            codegen.build(out)
            cg = codegen.load(out)
            budgets: dict[str, StepBudget | None] = {
                "none": StepBudget(), "budget": StepBudget(args.budget_iterations, args.budget_fraction * ocp.dt)}
            if args.tight_factor > 0:
                budgets["tight"] = None  # set from the unbounded runs' median below
            budgets["one"] = StepBudget(1, args.budget_fraction * ocp.dt)
            if args.budget_only:
                del budgets["none"]
            for bname, budget in budgets.items():
                if budget is None:
                    free = [rows[f"{name}|none|{c}"]["cpu_all_ms"] for c in conds if f"{name}|none|{c}" in rows]
                    median_s = float(np.median(np.concatenate(free))) * 1e-3 if free else 1e-4
                    budget = StepBudget(None, args.tight_factor * median_s)
                    tight_deadlines[name] = budget.deadline
                cg.set_budget(budget)
                for cname, cond in conds.items():
                    t0 = time.perf_counter()
                    r = run_one(cg, ref, cond, args.duration)
                    r["wall_s"] = time.perf_counter() - t0
                    rows[f"{name}|{bname}|{cname}"] = r
                    print(f"{name:14s} {bname:6s} {cname:18s} cpu med {r['cpu_ms']['median']:.3f} p99 "
                          f"{r['cpu_ms']['p99']:.3f} max {r['cpu_ms']['max']:.3f} first {r['cpu_ms']['first']:.3f} ms;"
                          f" >T/2 {r['cpu_over_half_period']}, budget {r['over_budget']}, fail {r['failures']};"
                          f" settled {r['rmse_settled'] or float('nan'):.2e} m, 1mm at {r['within_1mm_s']} s,"
                          f" wheel +{r['wheel_excess_pct']:.2f} %", flush=True)
            cg.close()
    if args.no_write:
        return
    meta = {"cpu": cpu_model(), "machine": platform.machine(), "load": LOAD[0], "date": time.strftime("%Y-%m-%d"),
            "duration": args.duration, "budget_fraction": args.budget_fraction,
            "budget_iterations": args.budget_iterations, "tight_factor": args.tight_factor,
            "tight_deadline_s": tight_deadlines, "route": args.route,
            "grids": {k: {"horizon": v.horizon, "dt": v.dt, "preview": v.preview} for k, v in ocps.items()}}
    RESULTS.mkdir(exist_ok=True)
    stripped = {k: {f: v for f, v in r.items() if f != "cpu_all_ms"} for k, r in rows.items()}  # per-step times: md only
    (RESULTS / "worst_case.json").write_text(json.dumps({"meta": meta, "rows": stripped}, indent=1) + "\n")
    (RESULTS / "worst_case.md").write_text(report(meta, rows))
    print(f"wrote {RESULTS / 'worst_case.md'}")


def report(meta: dict[str, Any], rows: dict[str, Any]) -> str:
    lines = [
        "# The generated solver's worst step",
        "",
        f"`benchmarks/worst_case.py`, {meta['date']}, {meta['cpu']} ({meta['machine']}), load {meta['load']:.2f} "
        f"when it started; {meta['duration']:g} s runs. Times in ms: the step's own clock (wall) and its thread "
        "CPU time (cpu). Budget: a deadline of "
        f"{meta['budget_fraction']:g} x the period and {meta['budget_iterations']} QP iterations per step; tight: a "
        f"deadline of {meta['tight_factor']:g} x the median step of the unbounded runs ("
        + ", ".join(f"{k} {v * 1e3:.3f} ms" for k, v in meta["tight_deadline_s"].items())
        + "); one: one QP iteration per step (one held-row solve or one DAQP iteration) and the same deadline as "
        "budget, the default of `codegen --preview`. "
        f"QP route: {meta.get('route', 'daqp')}.",
        "",
        "Grids: " + "; ".join(f"{k} N = {v['horizon']}, dt = {v['dt']:g} s, preview {v['preview']:g} s"
                               for k, v in meta["grids"].items()) + ".",
        "",
        "| controller | budget | condition | cpu median | cpu p99 | cpu max | cpu first | wall max | steps > T/2 (cpu) |"
        " steps > T (wall) | over budget | settled RMSE m | within 1 mm s | wheel excess % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, r in rows.items():
        name, budget, cond = key.split("|")
        rec = "never" if r["within_1mm_s"] is None else f"{r['within_1mm_s']:.2f}"
        lines.append(
            f"| {name} | {budget} | {cond} | {r['cpu_ms']['median']:.3f} | {r['cpu_ms']['p99']:.3f} | "
            f"{r['cpu_ms']['max']:.3f} | {r['cpu_ms']['first']:.3f} | {r['wall_ms']['max']:.3f} | "
            f"{r['cpu_over_half_period']} | {r['wall_over_period']} | {r['over_budget']} | "
            f"{r['rmse_settled'] or float('nan'):.2e} | {rec} | {r['wheel_excess_pct']:.2f} |")
    lines += ["", "Pooled over the stress set (every step of every condition; thread CPU time, ms; recovery: within 1 mm "
              "from the 1 m / 2 m offsets, s):", "",
              "| controller | budget | median | p99 | max | p99 / median | steps > T/2 | steps | recovery 1 m / 2 m |",
              "|---|---|---|---|---|---|---|---|---|"]
    for (name, budget), group in pooled(rows).items():
        cpu = np.concatenate([g["cpu_all_ms"] for g in group.values()])
        rec = [group.get(c, {}).get("within_1mm_s") for c in ("offset 1 m", "offset 2 m")]
        rec_s = " / ".join("never" if v is None else f"{v:.2f}" for v in rec)
        med, p99 = float(np.median(cpu)), float(np.percentile(cpu, 99))
        lines.append(f"| {name} | {budget} | {med:.3f} | {p99:.3f} | {cpu.max():.3f} | {p99 / med:.1f} | "
                     f"{sum(g['cpu_over_half_period'] for g in group.values())} | {cpu.size} | {rec_s} |")
    return "\n".join(lines) + "\n"


def pooled(rows: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    """The rows grouped by (controller, budget), each group by condition."""
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for key, r in rows.items():
        name, budget, cond = key.split("|")
        out.setdefault((name, budget), {})[cond] = r
    return out


if __name__ == "__main__":
    main()
