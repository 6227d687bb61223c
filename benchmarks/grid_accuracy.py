"""What a coarse time grid costs in accuracy: the settled error of the generated 100 Hz controller with a 1 s
preview on several grids, on the nominal lemniscate from the reference problem's offset start.

Grids: the default ``preview_grid(0.01, 1.0)`` (10 fine intervals) with and without the grid correction
(``TrackingOCP(grid_correction=...)``), ``preview_grid(0.01, 1.0, fine=25)``, and the uniform N = 100. Default problem (input reference), "daqp" route, no budget; ``--duration`` s runs (default 20).
Writes ``benchmarks/results/grid_accuracy.md``. Usage: ``python benchmarks/grid_accuracy.py [--duration 20]``.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from mecanum_mpc import MecanumModel, codegen, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.control.nmpc import TrackingOCP, preview_grid

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    model, dt = MecanumModel(), 0.01
    grids = {"preview_grid(0.01, 1.0)": (preview_grid(dt, 1.0), True),
             "preview_grid(0.01, 1.0), no grid correction": (preview_grid(dt, 1.0), False),
             "preview_grid(0.01, 1.0, fine=25)": (preview_grid(dt, 1.0, fine=25), True),
             "uniform N = 100": (None, True)}
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    print(f"CPU: {cpu_model()} ({platform.machine()})", flush=True)
    lines = ["# Accuracy of the time grid", "",
             f"`benchmarks/grid_accuracy.py`, {time.strftime('%Y-%m-%d')}, {cpu_model()} ({platform.machine()}): the "
             f"generated 100 Hz controller (1 s preview, default problem, no budget) on the nominal lemniscate from "
             f"(+0.3 m, -0.3 m, +0.2 rad), {args.duration:g} s.", "",
             "| grid | intervals | settled RMSE (t >= 5 s) m | position RMSE m |", "|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, (grid, correction)) in enumerate(grids.items()):
            ocp = (TrackingOCP(model, horizon=100, dt=dt) if grid is None
                   else TrackingOCP(model, horizon=len(grid), dt=dt, intervals=grid, grid_correction=correction))
            out = codegen.generate(ocp, Path(tmp) / f"g{i}")
            codegen.build(out)
            m = metrics.summarize(simulate(codegen.load(out), ref, x0, duration=args.duration, keep_predictions=False))
            lines.append(f"| {name} | {ocp.horizon} | {m['rmse_position_settled']:.2e} | {m['rmse_position']:.6f} |")
            print(lines[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "grid_accuracy.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {RESULTS / 'grid_accuracy.md'}")


if __name__ == "__main__":
    main()
