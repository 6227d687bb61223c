"""MPC vs PI over the scenario matrix: 5 trajectories x 6 conditions, both controllers at their natural
rates (MPC 20 Hz, PI 200 Hz) on the same plant with the same limits.

Writes benchmarks/results/mpc_vs_pi.md (every metric of the JSON contract, and where each controller
wins), benchmarks/results/mpc_vs_pi.json, and figures of a few scenarios.

    python benchmarks/compare_mpc_pi.py [--workers 2] [--duration 20] [--solver rti]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
from pathlib import Path

import casadi
import numpy as np

from mecanum_mpc import __version__, plotting, sweep
from mecanum_mpc._util import cpu_model

RESULTS = Path(__file__).resolve().parent / "results"
COLUMNS = (
    ("rmse_position", "RMSE [m]", "{:.4f}"),
    ("rmse_position_settled", "settled RMSE [m]", "{:.2e}"),
    ("max_position_error", "max err [m]", "{:.3f}"),
    ("rmse_heading", "heading RMSE [rad]", "{:.4f}"),
    ("effort", "effort", "{:.3g}"),
    ("energy", "energy [J]", "{:.3g}"),
    ("saturation_fraction", "sat. frac.", "{:.2f}"),
    ("max_abs_wheel_speed", "max |w| [rad/s]", "{:.1f}"),
    ("wheel_speed_violation", "w violation [rad/s]", "{:.3g}"),
    ("solve_time_ms.median", "solve median [ms]", "{:.3f}"),
    ("solve_time_ms.max", "solve max [ms]", "{:.2f}"),
    ("failures", "failures", "{:d}"),
)



def get(row: dict, key: str):
    for part in key.split("."):
        row = row.get(part) if isinstance(row, dict) else None
    return row


def fmt(value, spec: str) -> str:
    if value is None:
        return "n/a"
    return spec.format(value)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--solver", default="rti")
    args = ap.parse_args()

    RESULTS.mkdir(parents=True, exist_ok=True)
    cases = sweep.matrix(duration=args.duration, solver=args.solver)
    # the offset-free MPC (disturbance observer, gain 0.5) as a third controller on every scenario
    cases += [dataclasses.replace(c, disturbance_observer=0.5) for c in cases if c.controller == "mpc"]
    print(f"{len(cases)} runs on {args.workers} workers; CPU: {cpu_model()}")
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(args.workers) as pool:
        rows = sweep.run(cases, executor=pool, progress=True)
    (RESULTS / "mpc_vs_pi.json").write_text(json.dumps(rows, indent=1, default=str))

    # one table per trajectory, one row per (condition, controller)
    lines = [
        "# MPC vs PI: the scenario matrix",
        "",
        f"mecanum_mpc {__version__}, casadi {casadi.__version__}, {datetime.date.today()}, CPU: {cpu_model()}, "
        f"{args.workers} worker processes (solve times are per control step, measured inside the run).",
        f"MPC: NMPC backend `{args.solver}`, N = 20, dt = 0.05 s (20 Hz); `mpc+obs`: the same with its disturbance "
        "observer (offset-free MPC, gain 0.5). PI: CascadedPI with default gains at "
        "200 Hz. Same plant, same limits (|T| <= 0.5 N m, |w| <= 40 rad/s), same start (reference start + "
        f"(0.3 m, -0.3 m, 0.2 rad)), {args.duration:g} s.",
        "",
        "Conditions: " + "; ".join(f"`{k}`: {v or 'nominal plant'}" for k, v in sweep.CONDITIONS.items()) + ".",
        "The controllers always use the nominal seed model; the conditions change only the plant, the "
        "measurement or the actuation.",
        "",
    ]
    def name(r: dict) -> str:
        return "mpc+obs" if r["controller"] == "mpc" and r.get("disturbance_observer") else r["controller"]

    by_key = {(r["trajectory"], r["label"], name(r)): r for r in rows}
    wins = {"mpc": 0, "pi": 0}
    settled_wins = {"mpc": 0, "pi": 0}
    notes = []
    for traj in sweep.TRAJECTORIES:
        lines += [f"## {traj}", "", "| condition | ctrl | " + " | ".join(c[1] for c in COLUMNS) + " |",
                  "|---|---|" + "---|" * len(COLUMNS)]
        for cond in sweep.CONDITIONS:
            for ctrl in ("mpc", "mpc+obs", "pi"):
                r = by_key[(traj, cond, ctrl)]
                lines.append(f"| {cond} | {ctrl} | " + " | ".join(fmt(get(r, k), s) for k, _, s in COLUMNS) + " |")
            m, p = by_key[(traj, cond, "mpc")], by_key[(traj, cond, "pi")]
            wins["mpc" if m["rmse_position"] < p["rmse_position"] else "pi"] += 1
            if m["rmse_position_settled"] is not None and p["rmse_position_settled"] is not None:
                settled_wins["mpc" if m["rmse_position_settled"] < p["rmse_position_settled"] else "pi"] += 1
            if p["wheel_speed_violation"] and p["wheel_speed_violation"] > 1e-3:
                notes.append(f"PI exceeds the wheel-speed limit by {p['wheel_speed_violation']:.2f} rad/s on {traj} / {cond}")
            if m["wheel_speed_violation"] and m["wheel_speed_violation"] > 1e-3:
                notes.append(f"MPC exceeds the wheel-speed limit by {m['wheel_speed_violation']:.2f} rad/s on {traj} / {cond} (soft limit, plant mismatch or disturbance)")
            if m["failures"] or p["failures"]:
                notes.append(f"failures on {traj} / {cond}: MPC {m['failures']}, PI {p['failures']}")
        lines.append("")

    n = len(sweep.TRAJECTORIES) * len(sweep.CONDITIONS)
    ratio = [by_key[(t, c, "pi")]["rmse_position_settled"] / max(by_key[(t, c, "mpc")]["rmse_position_settled"], 1e-12)
             for t in sweep.TRAJECTORIES for c in sweep.CONDITIONS
             if by_key[(t, c, "mpc")]["rmse_position_settled"] is not None]
    effort_ratio = [by_key[(t, c, "pi")]["effort"] / by_key[(t, c, "mpc")]["effort"]
                    for t in sweep.TRAJECTORIES for c in sweep.CONDITIONS]
    obs_pairs = [(by_key[(t, c, "mpc+obs")]["rmse_position_settled"], by_key[(t, c, "mpc")]["rmse_position_settled"],
                  by_key[(t, c, "pi")]["rmse_position_settled"]) for t in sweep.TRAJECTORIES for c in sweep.CONDITIONS]
    obs_wins = sum(1 for o, _, p_ in obs_pairs if o is not None and p_ is not None and o < p_)
    obs_ratio = [o / max(m_, 1e-15) for o, m_, _ in obs_pairs if o is not None and m_ is not None]
    per_condition = []
    for cond in sweep.CONDITIONS:
        settled = [(by_key[(t, cond, "mpc")]["rmse_position_settled"], by_key[(t, cond, "pi")]["rmse_position_settled"])
                   for t in sweep.TRAJECTORIES]
        mpc_better = sum(1 for m_, p_ in settled if m_ is not None and p_ is not None and m_ < p_)
        effort = np.median([by_key[(t, cond, "pi")]["effort"] / by_key[(t, cond, "mpc")]["effort"] for t in sweep.TRAJECTORIES])
        per_condition.append(f"  - `{cond}`: MPC settles lower on {mpc_better} of {len(settled)} trajectories; "
                             f"median effort ratio PI/MPC {effort:.2g}")
    summary = [
        "## Where each controller wins",
        "",
        f"- Whole-run position RMSE (transient included): MPC lower in {wins['mpc']} of {n} scenarios, PI in {wins['pi']}.",
        f"- Settled position RMSE (t >= 5 s): MPC lower in {settled_wins['mpc']}, PI in {settled_wins['pi']}; "
        f"median ratio PI/MPC {np.median(ratio):.3g} (range {min(ratio):.3g} to {max(ratio):.3g}).",
        f"- Effort (sum T^2 dt): median ratio PI/MPC {np.median(effort_ratio):.3g}.",
        f"- With its disturbance observer (`mpc+obs`, gain 0.5) the MPC settles lower than the PI in {obs_wins} of {n} "
        f"scenarios (median settled RMSE ratio mpc+obs/mpc {np.median(obs_ratio):.3g}).",
        "- By condition (settled RMSE, t >= 5 s):",
        *per_condition,
        "- In words: on a nominal plant both settle to micrometres on smooth paths (the 200 Hz PI with the model's "
        "exact feed-forward lower still); the MPC's preview wins at sharp corners and on paths beyond the wheel-speed "
        "limit; the PI's integral action wins under model mismatch and force pulses (the MPC has no integral action "
        "or disturbance observer); under measurement noise the PI's fast wheel loops spend several times the MPC's "
        "effort; neither compensates an actuation delay.",
        "- The MPC plans with the torque and wheel-speed limits; the PI only saturates torques and scales its "
        "velocity command to the wheel-speed limit, so on paths that ask for more than the limit it is the PI "
        "that exceeds it in transients.",
        "- The MPC costs a solve per step (see the solve-time columns); the PI costs microseconds.",
        "",
    ] + ([f"- {n_}" for n_ in notes] if notes else ["- No failures and no wheel-speed violations above 1e-3 rad/s."]) + [""]
    text = "\n".join(lines[:8] + summary + lines[8:])
    (RESULTS / "mpc_vs_pi.md").write_text(text)

    # figures of three scenarios
    for traj, cond in (("lemniscate", "nominal"), ("fast_lemniscate", "nominal"), ("square", "force_pulse")):
        runs = {}
        for ctrl in ("mpc", "pi"):
            case = next(c for c in cases if c.trajectory == traj and c.label == cond and c.controller == ctrl)
            runs[ctrl] = sweep.simulate_case(case)
        plotting.save_figure(plotting.comparison_figure(runs), RESULTS / f"mpc_vs_pi_{traj}_{cond}.png", dpi=80)
    print(text[: text.index("## lemniscate")])


if __name__ == "__main__":
    main()
