"""The MPC and the PI in closed loop on the MuJoCo robot with rollers: tracking on three trajectories with the
lecture's parameters and with the ones identified on MuJoCo, and the wall and CPU time of a 20 s run.

The plant is always ``MujocoPlant(RobotParams())``; the controllers' model has the lecture's parameters or those
identified on MuJoCo (benchmarks/results/mujoco_identified_*.toml: run benchmarks/mujoco_fidelity.py first), in
the seed or the rigid-body model. Every run starts at the
reference's first pose offset by (+0.3 m, -0.3 m, +0.2 rad), as the command line does, and is reproducible (no
noise; MuJoCo is deterministic). Writes benchmarks/results/mujoco_closed_loop.md and .json.

    python benchmarks/mujoco_closed_loop.py [--duration 20]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, RobotParams, TrackingOCP, __version__, codegen, metrics, simulate
from mecanum_mpc import trajectory
from mecanum_mpc._util import cpu_model, package_versions
from mecanum_mpc.control.nmpc import DEFAULT_OBSERVER_GAIN
from mecanum_mpc.mujoco import MujocoOptions, MujocoPlant

RESULTS = Path(__file__).resolve().parent / "results"
TRAJECTORIES = ("lemniscate", "square", "circle")
CONTROLLERS = ("mpc", "mpc+obs", "mpc-fast", "pi")
OFFSET = np.array([0.3, -0.3, 0.2])


FAST_N, FAST_DT, FAST_GAIN = 50, 0.01, 0.13  # the fast MPC of benchmarks/compare_mpc_pi.py
_GENERATED: dict[str, Path] = {}


def generated(variant: str, folder: Path) -> Path:
    """The fast MPC's generated solver for a model variant, built once (its parameters are set at run time)."""
    if variant not in _GENERATED:
        out = folder / f"fast_{variant}"
        codegen.generate(TrackingOCP(MecanumModel(RobotParams(), variant), horizon=FAST_N, dt=FAST_DT), out,
                         disturbance_observer=FAST_GAIN)
        codegen.build(out)
        _GENERATED[variant] = out
    return _GENERATED[variant]


def controller(kind: str, params: RobotParams, variant: str, folder: Path) -> Any:
    model = MecanumModel(params, variant)
    if kind in ("mpc", "mpc+obs"):
        return NMPC(TrackingOCP(model, horizon=20, dt=0.05), solver="rti",
                    disturbance_observer=DEFAULT_OBSERVER_GAIN if kind == "mpc+obs" else None)
    if kind == "mpc-fast":
        fast = codegen.load(generated(variant, folder))
        fast.set_params(params)
        return fast
    return CascadedPI(model)


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run(kind: str, params: RobotParams, variant: str, name: str, duration: float, folder: Path) -> dict[str, Any]:
    ref = getattr(trajectory, name)()
    x0 = ref.sample(0.0).pose + OFFSET
    ctrl = controller(kind, params, variant, folder)
    plant = MujocoPlant(RobotParams())
    wall, cpu = time.perf_counter(), cpu_seconds()
    res = simulate(ctrl, ref, x0, duration=duration, dt=0.05, plant=plant, keep_predictions=False)
    wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
    s = metrics.summarize(res)
    return {"controller": kind, "trajectory": name, "wall_s": wall, "cpu_s": cpu,
            **{k: s[k] for k in ("rmse_position", "rmse_position_settled", "max_position_error", "rmse_heading",
                                 "failures", "saturation_fraction", "max_abs_wheel_speed")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    sets = {"lecture's, seed model": (RobotParams(), "seed"),
            "identified, seed model": (RobotParams.from_toml(RESULTS / "mujoco_identified_seed.toml"), "seed"),
            "identified, rigid-body model": (RobotParams.from_toml(RESULTS / "mujoco_identified_rigid_body.toml"),
                                             "rigid_body")}
    rows = []
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as scratch:
        for label, (params, variant) in sets.items():
            for name in TRAJECTORIES:
                for kind in CONTROLLERS:
                    row = {"parameters": label, **run(kind, params, variant, name, args.duration, Path(scratch))}
                    rows.append(row)
                    print(row, flush=True)
    opts = MujocoOptions()
    lines = [
        "# The MPC and the PI on the MuJoCo robot with rollers",
        "",
        f"mecanum_mpc {__version__}, MuJoCo {package_versions(('mujoco',))['mujoco']}, {cpu_model()}, "
        f"{datetime.date.today().isoformat()}. Written by `benchmarks/mujoco_closed_loop.py`.",
        "",
        f"Plant: `MujocoPlant(RobotParams())`, {opts.rollers} rollers a wheel, timestep {opts.timestep:g} s. `mpc`: "
        f"the RTI NMPC, horizon 20, 20 Hz; `mpc+obs`: with its disturbance observer (gain {DEFAULT_OBSERVER_GAIN}); "
        f"`mpc-fast`: the generated solver at {1 / FAST_DT:.0f} Hz, N = {FAST_N}, "
        f"with its disturbance observer (gain {FAST_GAIN}); `pi`: the cascaded PI+Sat at 200 Hz with its default gains; each built on the "
        f"model and parameters of the row. {args.duration:g} s from the reference's start offset by (0.3 m, -0.3 m, "
        "0.2 rad). Settled: t >= 5 s. Wall and CPU time of the whole closed loop (controller, MuJoCo, recording) "
        f"on a machine shared with other work (load average {load:.1f} at the start, {os.getloadavg()[0]:.1f} at the "
        "end, on 2 cores): the CPU time is what a run costs (one thread: its wall time on an idle core), the wall "
        "time what it took here.",
        "",
        "| parameters | trajectory | controller | RMSE mm | settled RMSE mm | max error mm | heading RMSE rad | "
        "saturated | failures | wall s | CPU s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['parameters']} | {r['trajectory']} | {r['controller']} | {1e3 * r['rmse_position']:.3g} | "
                     f"{1e3 * r['rmse_position_settled']:.3g} | {1e3 * r['max_position_error']:.3g} | "
                     f"{r['rmse_heading']:.3g} | {r['saturation_fraction']:.2f} | {r['failures']} | "
                     f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} |")
    lines += ["", "Settled RMSE over the PI's (below 1: that MPC tracks better):", "",
              "| parameters | trajectory | mpc / pi | mpc+obs / pi | mpc-fast / pi |", "|---|---|---|---|---|"]
    for label in sets:
        for name in TRAJECTORIES:
            got = {r["controller"]: r["rmse_position_settled"] for r in rows
                   if r["parameters"] == label and r["trajectory"] == name}
            lines.append(f"| {label} | {name} | {got['mpc'] / got['pi']:.3g} | {got['mpc+obs'] / got['pi']:.3g} | "
                         f"{got['mpc-fast'] / got['pi']:.3g} |")
    lines.append("")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "mujoco_closed_loop.md").write_text("\n".join(lines), encoding="utf-8")
    (RESULTS / "mujoco_closed_loop.json").write_text(json.dumps(rows, indent=1), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
