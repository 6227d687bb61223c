"""Soak: one hour of simulated time (72,000 steps at 20 Hz) in one closed loop, with memory growth and
solve-time drift.

The lemniscate repeats every 20 s, so the loop sees the same problems again and again: anything that
grows (memory) or slows down (solve time) shows. The simulator preallocates its record for the whole run
before the first step, so growth is measured from a sample taken after the first simulated minute (when
the record and every cache exist) to the end: tracemalloc's traced Python memory and the process RSS.
Drift compares the 10th-percentile solve time of the first and the last 10 simulated minutes (the work per step
is the same; a low percentile is what other jobs on a shared machine disturb least); the medians of every window
are reported too.

    python benchmarks/soak.py [--solver rti|codegen:DIR|codegen] [--hours 1.0]

``--solver codegen`` generates and builds the C solver into a temporary folder first (the fastest backend).
Writes benchmarks/results/soak.md and soak.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

import casadi
import numpy as np

from mecanum_mpc import NMPC, MecanumModel, TrackingOCP, __version__, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model

RESULTS = Path(__file__).resolve().parent / "results"


def rss_mb() -> float:
    """Current resident set size, MB (from /proc; falls back to the peak)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="codegen")
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args()

    model = MecanumModel()
    ocp = TrackingOCP(model)
    tmp = None
    if args.solver.startswith("codegen"):
        from mecanum_mpc import codegen

        folder = args.solver.split(":", 1)[1] if ":" in args.solver else None
        if folder is None:
            tmp = tempfile.TemporaryDirectory(prefix="mecanum_mpc_soak_")
            folder = str(Path(tmp.name) / "solver")
            codegen.generate(ocp, folder)
            codegen.build(folder)
        controller = codegen.load(folder)
    else:
        controller = NMPC(ocp, solver=args.solver)

    ref = trajectory.lemniscate()
    x0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
    duration = 3600.0 * args.hours
    marks: dict[str, tuple[float, float]] = {}

    def probe(t: float, x: np.ndarray) -> np.ndarray:
        # called every step with the measurement: sample memory after the first simulated minute
        if "start" not in marks and t >= 60.0:
            marks["start"] = (tracemalloc.get_traced_memory()[0] / 2**20, rss_mb())
        return x

    tracemalloc.start()
    wall = time.perf_counter()
    res = simulate(controller, ref, x0, duration=duration, keep_predictions=False, measurement=probe)
    wall = time.perf_counter() - wall
    end = (tracemalloc.get_traced_memory()[0] / 2**20, rss_mb())
    tracemalloc.stop()

    times = np.asarray(res.info.solve_time_s) * 1e3
    per_10min = int(600.0 / controller.dt)
    starts = range(0, times.size - per_10min + 1, per_10min)
    windows = [float(np.median(times[i : i + per_10min])) for i in starts]
    # drift on each window's 10th percentile: the work per step is the same, and a low percentile is what other
    # jobs on a shared machine disturb least (the medians are reported next to it)
    lows = [float(np.percentile(times[i : i + per_10min], 10)) for i in starts]
    first, last = lows[0], lows[-1]
    s = metrics.summarize(res)
    report = {
        "solver": args.solver,
        "steps": int(times.size),
        "simulated_s": duration,
        "wall_s": wall,
        "tracemalloc_growth_mb": end[0] - marks["start"][0],
        "rss_growth_mb": end[1] - marks["start"][1],
        "rss_end_mb": end[1],
        "solve_p10_first_10min_ms": float(first),
        "solve_p10_last_10min_ms": float(last),
        "solve_p10_per_10min_ms": lows,
        "solve_time_drift": float(last / first - 1.0),
        "solve_median_per_10min_ms": windows,
        "window_spread": float((max(windows) - min(windows)) / np.median(windows)),
        "failures": s["failures"],
        "rmse_position_settled": s["rmse_position_settled"],
        "cpu": cpu_model(),
        "date": str(datetime.date.today()),
        "versions": {"mecanum_mpc": __version__, "casadi": casadi.__version__},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "soak.json").write_text(json.dumps(report, indent=2))
    ok_mem = report["tracemalloc_growth_mb"] < 10 and report["rss_growth_mb"] < 10
    ok_drift = abs(report["solve_time_drift"]) < 0.10
    lines = [
        "# Soak: one hour of simulated time",
        "",
        f"{report['date']}, mecanum_mpc {__version__}, casadi {casadi.__version__}, CPU: {report['cpu']}.",
        f"Backend `{args.solver}`, reference lemniscate repeated, {report['steps']} steps at 20 Hz, "
        f"`keep_predictions=False`, tracemalloc on for the whole run; wall time {wall:.0f} s.",
        "",
        "| measure | value | goal |",
        "|---|---|---|",
        f"| traced Python memory growth (after the first minute to the end) | {report['tracemalloc_growth_mb']:.3f} MB | < 10 MB {'(met)' if report['tracemalloc_growth_mb'] < 10 else '(MISSED)'} |",
        f"| RSS growth (same span) | {report['rss_growth_mb']:.2f} MB | < 10 MB {'(met)' if report['rss_growth_mb'] < 10 else '(MISSED)'} |",
        f"| 10th-percentile solve time, first 10 min | {first * 1e3:.2f} us | |",
        f"| 10th-percentile solve time, last 10 min | {last * 1e3:.2f} us | |",
        f"| drift (last vs first, 10th percentile) | {100 * report['solve_time_drift']:+.1f} % | < 10 % {'(met)' if ok_drift else '(MISSED)'} |",
        f"| 10th percentiles of the 10-min windows | {', '.join(f'{w * 1e3:.1f}' for w in lows)} us | |",
        f"| medians of the 10-min windows | {', '.join(f'{w * 1e3:.1f}' for w in windows)} us | |",
        f"| failures | {report['failures']} | 0 |",
        f"| settled position RMSE | {report['rmse_position_settled']:.3g} m | |",
        "",
        "The simulator's record (states, inputs, per-step info) is allocated for all 72,000 steps before the",
        "first one (and its pages written), so it is not growth. Solve times include tracemalloc's overhead on both",
        "ends alike; the machine is shared with other jobs, so compare the drift with the spread of the windows.",
        "" if ok_mem and ok_drift else "A goal was missed: see the table.",
    ]
    (RESULTS / "soak.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
