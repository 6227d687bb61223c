"""Planning time of ``trajectory.time_optimal`` on a 200-point path with straight segments and tight turns.

The path: the vertices (0, 0), (3, 0), (3, 1.5), (0.5, 1.5), (0.5, 3), (3, 3) joined by 0.25 m arcs, 200 points
(``trajectory.rounded_polyline``). For each case this script times one cold call (the first of the process for
that model variant: it builds the CasADi function of the path coefficients) and ``--repeats`` warm calls, and
splits a warm call into its parts (geometry, coefficients, linear programs). Writes ``benchmarks/results/plan.md``
next to this script and prints the table and the CPU. Usage::

    python benchmarks/plan_bench.py [--repeats 10]
"""

from __future__ import annotations

import argparse
import cProfile
import platform
import pstats
import time
from datetime import datetime, timezone
from pathlib import Path

import casadi as ca
import numpy as np
import scipy

from mecanum_mpc import trajectory
from mecanum_mpc._util import cpu_model

RESULTS = Path(__file__).resolve().parent / "results"
CORNERS = [[0, 0], [3, 0], [3, 1.5], [0.5, 1.5], [0.5, 3], [3, 3]]
CASES = (("seed", 200), ("rigid_body", 200), ("seed", 100), ("seed", 400))


def the_path(points: int = 200) -> np.ndarray:
    dense = trajectory.rounded_polyline(CORNERS, radius=0.25, spacing=0.005)
    return dense[np.unique(np.linspace(0, dense.shape[0] - 1, points).round().astype(int))]


def parts(path: np.ndarray, variant: str, grid: int) -> dict[str, float]:
    """Cumulative seconds of one warm call in the geometry, the coefficients and the linear programs."""
    profile = cProfile.Profile()
    profile.runcall(trajectory.time_optimal, path, variant=variant, grid=grid)
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    wanted = {"path_geometry": "geometry", "normalised_coefficients": "coefficients", "_linear_program": "LPs"}
    out = dict.fromkeys(wanted.values(), 0.0)
    for (_, _, name), (_, _, _, cumulative, _) in stats.items():
        if name in wanted:
            out[wanted[name]] += cumulative
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", type=Path, default=RESULTS / "plan.md")
    args = parser.parse_args(argv)
    cpu = cpu_model()
    print(f"CPU: {cpu}; python {platform.python_version()}", flush=True)
    path = the_path()
    rows = []
    for variant, grid in CASES:
        start = time.perf_counter()
        timed = trajectory.time_optimal(path, variant=variant, grid=grid)
        cold = time.perf_counter() - start
        warm = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            trajectory.time_optimal(path, variant=variant, grid=grid)
            warm.append(time.perf_counter() - start)
        split = parts(path, variant, grid)
        t = timed.timing
        rows.append({"variant": variant, "grid": grid, "cold": cold, "median": float(np.median(warm)),
                     "max": float(np.max(warm)), "rounds": t.rounds, "duration": t.duration,
                     "wheel": t.fraction("wheel_speed"), "torque": t.fraction("torque"), **split})
        print(f"{variant:>10} grid {grid:>3}: cold {cold:.3f} s, warm median {np.median(warm):.3f} s, "
              f"{t.rounds} LPs, {t.duration:.3f} s to traverse", flush=True)
    text = render(rows, cpu, path.shape[0], args.repeats)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


def render(rows: list[dict], cpu: str, points: int, repeats: int) -> str:
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "n/a"
    lines = [
        "# Planning time of `trajectory.time_optimal`",
        "",
        f"Written by `benchmarks/plan_bench.py` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC: **{cpu}** "
        f"(shared VM; load average at the end {load}); casadi {ca.__version__}, scipy {scipy.__version__}, "
        f"numpy {np.__version__}, Python {platform.python_version()}.",
        "",
        f"Path: {points} points, straight segments joined by 0.25 m arcs (10.6 m); margin 0.1, tangent heading, "
        f"the reference robot. *cold*: the first call of the process for the variant (builds the CasADi function "
        f"of the path coefficients); *warm*: median and max of {repeats} calls; the parts of one warm call "
        f"(cProfile, cumulative).",
        "",
        "| variant | grid | cold s | warm median s | warm max s | geometry s | coefficients s | LPs s | LPs "
        "| duration s | wheel binds | torque binds |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {r['grid']} | {r['cold']:.3f} | {r['median']:.3f} | {r['max']:.3f} | "
            f"{r['geometry']:.3f} | {r['coefficients']:.3f} | {r['LPs']:.3f} | {r['rounds']} | "
            f"{r['duration']:.3f} | {r['wheel']:.0%} | {r['torque']:.0%} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
