"""The robot as it is sensed: the MPC and the PI on the full state and through the EKF (and the MHE) under the
realistic sensor suite, on the nominal lemniscate; outliers, late-pose fusion, the slip plant.

    python benchmarks/estimation.py [--duration 12] [--out benchmarks/results/estimation.md]

Every row is one closed loop of ``--duration`` s from the default start (reference + (0.3 m, -0.3 m, 0.2 rad));
settled: t >= 5 s. The ratios are of runs made in this one invocation.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import datetime
import json
import os
import time
from pathlib import Path

import numpy as np

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, TrackingOCP, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.estimation import EKF
from mecanum_mpc.estimation.mhe import MHE
from mecanum_mpc.plants import SlipPlant
from mecanum_mpc.sensing import realistic

ROWS = [
    # label, controller, sensing, estimator options, plant
    ("mpc, full state", "mpc", None, None, "seed"),
    ("pi, full state", "pi", None, None, "seed"),
    ("mpc, EKF", "mpc", "realistic", {}, "seed"),
    ("pi, EKF", "pi", "realistic", {}, "seed"),
    ("mpc, EKF, 2 % outliers of 0.3 m", "mpc", "outliers", {}, "seed"),
    ("mpc, EKF fusing the pose on arrival (no gate)", "mpc", "realistic", {"latency_aware": False, "gate": 1.0}, "seed"),
    ("mpc, MHE", "mpc", "realistic", "mhe", "seed"),
    ("mpc, MHE, 2 % outliers of 0.3 m", "mpc", "outliers", "mhe", "seed"),
    ("mpc, EKF, slip plant", "mpc", "realistic", {}, "slip"),
    ("pi, EKF, slip plant", "pi", "realistic", {}, "slip"),
    ("mpc, full state, slip plant", "mpc", None, None, "slip"),
    ("mpc, EKF with slip states", "mpc", "realistic", {"slip_states": True}, "seed"),
    ("mpc, EKF with slip states, slip plant", "mpc", "realistic", {"slip_states": True}, "slip"),
    ("pi, EKF with slip states, slip plant", "pi", "realistic", {"slip_states": True}, "slip"),
]


def run_row(row: tuple, duration: float) -> dict:
    label, controller, sensing, options, plant_name = row
    model = MecanumModel()
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    ctrl = NMPC(TrackingOCP(model, horizon=20, dt=0.05), solver="rti") if controller == "mpc" else CascadedPI(model)
    sensors = None
    if sensing is not None:
        sensors = realistic(seed=0)
        if sensing == "outliers":
            sensors = sensors.replace(pose=dataclasses.replace(sensors.pose, outlier_rate=0.02, outlier_size=0.3))
    estimator = None
    if sensors is not None:
        estimator = MHE(model, sensors) if options == "mhe" else EKF(model, sensors, **(options or {}))
    plant = SlipPlant(model.params) if plant_name == "slip" else None
    start = time.perf_counter()
    res = simulate(ctrl, ref, x0, duration=duration, sensors=sensors, estimator=estimator, plant=plant,
                   keep_predictions=False)
    m = metrics.summarize(res)
    slip = getattr(getattr(estimator, "ekf", estimator), "slip_log", None)
    return {"label": label, "tracking": m["rmse_position_settled"], "estimation": m["estimation_rmse_position_settled"],
            "nees": m["nees_mean"], "rejected": res.rejected or {}, "wall_s": time.perf_counter() - start,
            "slip_flags": None if slip is None else int(sum(1 for _, _, s in slip if s))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "estimation.md")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    start = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_row, ROWS, [args.duration] * len(ROWS)))
    wall = time.perf_counter() - start
    by = {r["label"]: r for r in results}

    def mm(v: float | None) -> str:
        return "n/a" if v is None else f"{v * 1e3:.3g}"

    lines = [
        "# The robot as it is sensed: estimation and control through it",
        "",
        f"mecanum_mpc, {datetime.date.today()}, CPU: {cpu_model()}, {args.workers} worker processes, load average "
        f"{load:.2f} at the start; {len(ROWS)} runs took {wall:.0f} s of wall time. Made by `benchmarks/estimation.py`.",
        "",
        f"Nominal lemniscate, {args.duration:g} s from the default start; settled: t >= 5 s. Realistic suite: "
        "2048-count encoders at 500 Hz, a gyro at 200 Hz (0.014 deg/s/sqrt(Hz), a 0.3 deg/s bias that wanders), "
        "a pose at 20 Hz arriving 60 ms late with 3 mm / 5 mrad of noise; seed 0. The MPC: rti, N = 20, "
        "dt = 0.05 s; the PI: CascadedPI at 200 Hz, its wheel loops on the encoders' speeds. NEES of the 6 "
        "states (95 % interval of one sample: 1.24 to 14.4).",
        "",
        "| run | tracking, settled RMSE [mm] | estimation, settled RMSE [mm] | mean NEES | rejected readings | slip flags |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if v) or "none"
        nees = "n/a" if r["nees"] is None else f"{r['nees']:.2f}"
        flags = "n/a" if r["slip_flags"] is None else str(r["slip_flags"])
        lines.append(f"| {r['label']} | {mm(r['tracking'])} | {mm(r['estimation'])} | {nees} | {rej} | {flags} |")

    def ratio(a: str, b: str, key: str) -> str:
        x, y = by[a][key], by[b][key]
        return "n/a" if x is None or y is None or y == 0 else f"{x / y:.2f}"

    lines += [
        "",
        "Ratios (this run):",
        "",
        f"- EKF estimation error over the pose sensor's noise (3 mm): "
        f"{by['mpc, EKF']['estimation'] / 0.003:.3f}",
        f"- 2 % outliers: EKF error with / without: {ratio('mpc, EKF, 2 % outliers of 0.3 m', 'mpc, EKF', 'estimation')}",
        f"- fusing the 60 ms late pose on arrival / at its time: "
        f"{ratio('mpc, EKF fusing the pose on arrival (no gate)', 'mpc, EKF', 'estimation')}",
        f"- tracking over the EKF's own error: MPC {by['mpc, EKF']['tracking'] / by['mpc, EKF']['estimation']:.2f}, PI "
        f"{by['pi, EKF']['tracking'] / by['pi, EKF']['estimation']:.2f}",
        f"- MHE / EKF estimation error: {ratio('mpc, MHE', 'mpc, EKF', 'estimation')} (outliers: "
        f"{ratio('mpc, MHE, 2 % outliers of 0.3 m', 'mpc, EKF, 2 % outliers of 0.3 m', 'estimation')})",
        f"- slip plant / nominal, EKF error: {ratio('mpc, EKF, slip plant', 'mpc, EKF', 'estimation')}",
        f"- EKF error with / without slip states: slip plant MPC "
        f"{ratio('mpc, EKF with slip states, slip plant', 'mpc, EKF, slip plant', 'estimation')}, PI "
        f"{ratio('pi, EKF with slip states, slip plant', 'pi, EKF, slip plant', 'estimation')}; nominal plant MPC "
        f"{ratio('mpc, EKF with slip states', 'mpc, EKF', 'estimation')}",
        f"- through the EKF / on the full state, tracking: MPC {ratio('mpc, EKF', 'mpc, full state', 'tracking')}, "
        f"PI {ratio('pi, EKF', 'pi, full state', 'tracking')}; MPC / PI through the EKF: "
        f"{ratio('mpc, EKF', 'pi, EKF', 'tracking')}, on the slip plant: "
        f"{ratio('mpc, EKF, slip plant', 'pi, EKF, slip plant', 'tracking')}",
        "",
        "Wall time per run [s] (simulation and estimator in Python): "
        + ", ".join(f"{r['label']} {r['wall_s']:.0f}" for r in results) + ".",
        "",
    ]
    args.out.write_text("\n".join(lines), encoding="utf-8")
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
