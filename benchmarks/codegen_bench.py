"""Timing of the generated C solver: C-level (its example main), through Python (``codegen.load``), next to the
Python "rti" and "ipopt" backends, on the reference problem, in one run; and the high rates.

For every horizon N (default 10, 20, 40, 80) this script generates and builds the C solver of the reference
problem (dt = 0.05 s, ``input_reference="zero"``; both QP routes, "daqp" and "hpipm") into a temporary
directory, runs ``example_main`` (closed loop against an RK4 plant with 10 substeps, the reference lemniscate,
x0 = [0.3, -0.3, 0.2, 0, 0, 0], 400 steps, repeated ``--repeats`` times; its own CLOCK_MONOTONIC timer per
step), then runs the same closed loop through ``mecanum_mpc.simulate`` with the loaded library and with the
Python backends. "Through Python" is the wall time of ``controller.step`` (the reference
window, the ctypes call, the info record), measured the same way for every controller; for the compiled solver
it stands next to the C step's own time in the same steps, and their ratio.

The high rates (default N = 100 at dt = 0.01 s and N = 200 at dt = 0.005 s, a 1 s horizon each) are the
default problem (input reference), "daqp" route: C-level over 20 s, through Python over ``--high-seconds``
next to the Python "rti" backend, and the memory the solver allocates.

Writes ``benchmarks/results/codegen.md`` next to this script and prints the table and the CPU. Usage::

    python benchmarks/codegen_bench.py [--horizons 10,20,40,80] [--high-rates 100:0.01,200:0.005]
                                       [--repeats 5] [--steps 400] [--no-ipopt]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mecanum_mpc import MecanumModel, codegen, metrics, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP

X0 = [0.3, -0.3, 0.2, 0.0, 0.0, 0.0]
REFERENCE_RMSE = 0.05785  # docs/reference_problem.md, every converged solver
RESULTS = Path(__file__).resolve().parent / "results"
LOAD = os.getloadavg()  # the shared machine's load when the run started



def stats_us(values_s: np.ndarray) -> dict[str, float]:
    v = np.asarray(values_s, dtype=float) * 1e6
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
        "first": float(v[0]),
    }


def run_example(example: Path, steps: int, repeats: int) -> dict[str, Any]:
    out = subprocess.run([str(example), "-q", "-n", str(steps), "-r", str(repeats)], capture_output=True,
                         text=True, check=True).stdout
    res = {}
    for line in out.splitlines():
        if line.startswith("RESULT "):
            _, key, value = line.split(None, 2)
            try:
                res[key] = float(value)
            except ValueError:
                res[key] = value
    return res


class Timed:
    """Wraps a controller; records the wall time of every step (the same way for every controller)."""

    def __init__(self, controller: Any) -> None:
        self.inner = controller
        self.dt = controller.dt
        self.model = controller.model
        self.name = getattr(controller, "name", type(controller).__name__)
        self.walls: list[float] = []

    def reset(self, x0: np.ndarray) -> None:
        self.walls.clear()
        self.inner.reset(x0)

    def step(self, t: float, x: np.ndarray, reference: Any) -> Any:
        start = time.perf_counter()
        out = self.inner.step(t, x, reference)
        self.walls.append(time.perf_counter() - start)
        return out


def closed_loops(controllers: dict[str, Any], steps: int, repeats: int, dt: float = 0.05) -> dict[str, dict[str, Any]]:
    """The reference closed loop of every controller, ``repeats`` rounds, the controllers taking turns in each
    round (so that a change of the shared machine's load hits them alike); the statistics pool every step."""
    walls: dict[str, list[float]] = {name: [] for name in controllers}
    own: dict[str, list[np.ndarray]] = {name: [] for name in controllers}
    first: dict[str, Any] = {}
    for _ in range(repeats):
        for name, controller in controllers.items():
            timed = Timed(controller)
            res = simulate(timed, trajectory.lemniscate(), X0, duration=steps * dt, dt=dt, keep_predictions=False)
            walls[name] += timed.walls
            own[name].append(res.info.solve_time_s)
            first.setdefault(name, res)
    out = {}
    for name in controllers:
        summary = metrics.summarize(first[name])
        out[name] = {
            "wall_us": stats_us(np.array(walls[name])),
            "own_us": stats_us(np.concatenate(own[name])),
            "rmse_position": summary["rmse_position"],
            "failures": summary["failures"],
            "x": first[name].x,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="10,20,40,80")
    parser.add_argument("--repeats", type=int, default=5, help="closed-loop runs of example_main per N")
    parser.add_argument("--py-repeats", type=int, default=2, help="closed-loop runs through Python per controller")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--no-ipopt", action="store_true", help="skip the IPOPT backend")
    parser.add_argument("--high-rates", default="100:0.01,200:0.005", help="N:dt pairs of the high-rate rows")
    parser.add_argument("--high-seconds", type=float, default=5.0, help="simulated time through Python, high rates")
    parser.add_argument("--out", type=Path, default=RESULTS / "codegen.md")
    args = parser.parse_args(argv)
    horizons = [int(h) for h in args.horizons.split(",") if h.strip()]
    cpu = cpu_model()
    print(f"CPU: {cpu}; python {platform.python_version()}; {args.steps} steps per closed loop", flush=True)

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="mmpc_bench_") as tmp:
        for N in horizons:
            ocp = TrackingOCP(MecanumModel(), horizon=N, dt=0.05, input_reference="zero")
            row: dict[str, Any] = {"N": N}
            for route in ("daqp", "hpipm"):
                out = Path(tmp) / f"N{N}_{route}"
                start = time.perf_counter()
                codegen.generate(ocp, out, qp_solver=route)
                gen_s = time.perf_counter() - start
                built = codegen.build(out)
                c = run_example(built.example, args.steps, args.repeats)
                row[route] = {"generate_s": gen_s, "build_s": built.build_time_s, "c": c}
                print(f"N={N:3d} {route:5s}: C median {c['median_us']:8.1f} us, p99 {c['p99_us']:8.1f}, "
                      f"max {c['max_us']:8.1f}, first {c['first_step_us']:8.1f}; build {built.build_time_s:.1f} s; "
                      f"RMSE {c['rmse_position']:.6f}", flush=True)
            controllers = {"compiled_py": codegen.load(Path(tmp) / f"N{N}_daqp"), "rti": NMPC(ocp, solver="rti")}
            if N <= 20:  # the same algorithm in Python with an exact QP solver: the parity reference
                controllers["rti_daqp"] = NMPC(ocp, solver="rti", qp_solver="daqp")
            if not args.no_ipopt:
                controllers["ipopt"] = NMPC(ocp, solver="ipopt")
            row.update(closed_loops(controllers, args.steps, args.py_repeats))
            controllers["compiled_py"].close()
            for name in controllers:
                print(f"N={N:3d} through Python {name}: median {row[name]['wall_us']['median']:9.1f} us, "
                      f"RMSE {row[name]['rmse_position']:.6f}", flush=True)
            cp = row["compiled_py"]
            row["parity_vs_rti_m"] = float(np.max(np.abs(cp["x"][:, :2] - row["rti"]["x"][:, :2])))
            if "rti_daqp" in row:
                row["parity_vs_rti_daqp_m"] = float(np.max(np.abs(cp["x"][:, :2] - row["rti_daqp"]["x"][:, :2])))
            if "ipopt" in row:
                row["parity_vs_ipopt_m"] = float(np.max(np.abs(cp["x"][:, :2] - row["ipopt"]["x"][:, :2])))
            rows.append(row)
        high = [high_rate(int(n), float(dt), Path(tmp), args) for n, dt in
                (pair.split(":") for pair in args.high_rates.split(",") if pair.strip())]

    text = render(rows, cpu, args) + render_high(high, args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print()
    print(text)
    print(f"written: {args.out}")
    return 0


def high_rate(N: int, dt: float, tmp: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One high-rate row: the default problem at (N, dt), "daqp" route, C level over 20 s and through Python."""
    ocp = TrackingOCP(MecanumModel(), horizon=N, dt=dt)
    out = tmp / f"high_N{N}"
    codegen.generate(ocp, out)
    built = codegen.build(out)
    steps = int(round(20.0 / dt))
    c = run_example(built.example, steps, max(1, args.repeats // 2))
    compiled = codegen.load(out)
    row: dict[str, Any] = {"N": N, "dt": dt, "build_s": built.build_time_s, "c": c,
                           "memory_bytes": compiled.memory_bytes}
    py_steps = int(round(args.high_seconds / dt))
    row.update(closed_loops({"compiled_py": compiled, "rti": NMPC(ocp, solver="rti")}, py_steps, 1, dt))
    compiled.close()
    print(f"N={N:3d} dt={dt}: C median {c['median_us']:8.1f} us, p99 {c['p99_us']:8.1f}, max {c['max_us']:8.1f}; "
          f"through Python {row['compiled_py']['wall_us']['median']:8.1f} us (python rti "
          f"{row['rti']['wall_us']['median']:8.1f}); memory {row['memory_bytes'] / 2**20:.1f} MiB", flush=True)
    return row


def render_high(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    if not rows:
        return ""
    lines = [
        "",
        "## High rates: a 1 s horizon at 100 and 200 Hz",
        "",
        "The default problem (`TrackingOCP(model, horizon=N, dt=dt)`: input reference), \"daqp\" route. C level: "
        f"`example_main` over 20 s ({max(1, args.repeats // 2)} closed loops); through Python: `simulate` over "
        f"{args.high_seconds:g} s, next to the Python rti backend (OSQP). *first*: the cold first step of the "
        "start-up transient (a third of the rows active); memory: `mmpc_memory_bytes` (everything `mmpc_create` "
        "allocates, DAQP's workspace included).",
        "",
        "| N | dt s | C median us | C p95 | C p99 | C max | first | through Python median us | python rti median us "
        "| memory MiB | build s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["c"]
        lines.append(
            f"| {r['N']} | {r['dt']} | {c['median_us']:.1f} | {c['p95_us']:.1f} | {c['p99_us']:.1f} | "
            f"{c['max_us']:.1f} | {c['first_step_us']:.1f} | {r['compiled_py']['wall_us']['median']:.1f} | "
            f"{r['rti']['wall_us']['median']:.1f} | {r['memory_bytes'] / 2**20:.1f} | {r['build_s']:.1f} |"
        )
    lines.append("")
    return "\n".join(lines)


def render(rows: list[dict[str, Any]], cpu: str, args: argparse.Namespace) -> str:
    lines = [
        "# Generated C solver (real-time iteration): timing",
        "",
        f"Written by `benchmarks/codegen_bench.py` in one run on: **{cpu}**, load average "
        f"{', '.join(f'{v:.2f}' for v in LOAD)} at the start (2 vCPU VM shared with other jobs: "
        "compare ratios within the table, not absolute times across runs).",
        f"Reference problem (docs/reference_problem.md; `input_reference='zero'`, the torque cost u'Ru): lemniscate, "
        f"x0 = {X0}, dt = 0.05 s, {args.steps} steps, plant = nominal model, RK4 with 10 substeps.",
        "",
        "- **C-level**: `example_main` (no Python), the step's own CLOCK_MONOTONIC time (shift, linearization, QP, "
        f"update), {args.repeats} closed loops; *first* = the cold first step after `mmpc_create` + `mmpc_reset`.",
        "- **through Python**: wall time of `controller.step` in `simulate` (the reference window, the ctypes "
        "call, the `StepInfo`), measured the same way for every controller.",
        "- Python backends: `NMPC(ocp, solver='rti')` (OSQP), `NMPC(ocp, solver='ipopt')` and, for N <= 20, "
        "`NMPC(ocp, solver='rti', qp_solver='daqp')` (the parity reference); "
        f"{args.py_repeats} rounds of closed loops through Python, the controllers taking turns in each round; "
        "statistics over all steps.",
        "- Spikes of 1-2 ms on single steps with nothing to do are the shared VM's preemptions (they land on "
        "the p99/max of every controller alike).",
        "",
        "## C-level, per step (us)",
        "",
        "| N | route | median | p95 | p99 | max | first | p99/median | build s | RMSE m |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for route in ("daqp", "hpipm"):
            c = r[route]["c"]
            lines.append(
                f"| {r['N']} | {route} | {c['median_us']:.1f} | {c['p95_us']:.1f} | {c['p99_us']:.1f} | "
                f"{c['max_us']:.1f} | {c['first_step_us']:.1f} | {c['p99_us'] / c['median_us']:.1f} | "
                f"{r[route]['build_s']:.1f} | {c['rmse_position']:.6f} |"
            )
    lines += [
        "",
        "## Through Python, per step (us), next to the Python backends",
        "",
        "| N | controller | median | p95 | p99 | max | ipopt median / median | RMSE m | RMSE vs ipopt |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ip = r.get("ipopt")
        base = ip["wall_us"]["median"] if ip else None
        entries = [("mpc-codegen (daqp)", r["compiled_py"]), ("python rti (osqp)", r["rti"])]
        if "rti_daqp" in r:
            entries.append(("python rti (daqp)", r["rti_daqp"]))
        if ip:
            entries.append(("python ipopt", ip))
        for name, e in entries:
            w = e["wall_us"]
            ratio = f"{base / w['median']:.1f}x" if base else "n/a"
            rel = f"{(e['rmse_position'] / ip['rmse_position'] - 1) * 100:+.3f} %" if ip else "n/a"
            lines.append(
                f"| {r['N']} | {name} | {w['median']:.1f} | {w['p95']:.1f} | {w['p99']:.1f} | {w['max']:.1f} | "
                f"{ratio} | {e['rmse_position']:.6f} | {rel} |"
            )
    lines += [
        "",
        "## Through Python against the C step itself (the same steps, one process)",
        "",
        "Wall time of `CompiledNMPC.step` next to the C step's own time in those steps (`StepInfo.solve_time_s`, "
        "CLOCK_MONOTONIC inside `mmpc_step`), and `example_main`'s C-level median for comparison.",
        "",
        "| N | through Python median us | C step median us | ratio | example_main median us |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cp = r["compiled_py"]
        wall, own = cp["wall_us"]["median"], cp["own_us"]["median"]
        lines.append(f"| {r['N']} | {wall:.1f} | {own:.1f} | {wall / own:.2f} | {r['daqp']['c']['median_us']:.1f} |")
    lines += [
        "",
        "## Checks",
        "",
    ]
    for r in rows:
        c20 = r["daqp"]["c"]
        cp = r["compiled_py"]
        parts = [f"N={r['N']}: compiled (through Python) vs the Python rti closed loop, max position difference "
                 f"{r['parity_vs_rti_m']:.2e} m (OSQP at its 1e-6 tolerances)"]
        if "parity_vs_rti_daqp_m" in r:
            parts.append(f"{r['parity_vs_rti_daqp_m']:.1e} m (rti with DAQP, the same exact algorithm)")
        if "parity_vs_ipopt_m" in r:
            parts.append(f"vs ipopt {r['parity_vs_ipopt_m']:.2e} m")
        parts.append(f"C timer through Python median {cp['own_us']['median']:.1f} us")
        parts.append(f"example RMSE {c20['rmse_position']:.6f} m (reference {REFERENCE_RMSE} m)")
        lines.append("- " + "; ".join(parts))
    bar = [r for r in rows if r["N"] == 20 and "ipopt" in r]
    if bar:
        r = bar[0]
        ratio = r["ipopt"]["wall_us"]["median"] / r["compiled_py"]["wall_us"]["median"]
        rel = abs(r["compiled_py"]["rmse_position"] / r["ipopt"]["rmse_position"] - 1) * 100
        c = r["daqp"]["c"]
        lines += [
            "",
            "## The bar and the goal (N = 20)",
            "",
            f"- through Python the compiled median is 1/{ratio:.0f} of ipopt's (bar: <= 1/30): "
            f"{'met' if ratio >= 30 else 'NOT met'}; RMSE {rel:.3f} % from ipopt's (bar: within 1 %): "
            f"{'met' if rel <= 1 else 'NOT met'}",
            f"- C-level median {c['median_us']:.1f} us (goal <= 50: {'met' if c['median_us'] <= 50 else 'not met'}), "
            f"p99 {c['p99_us']:.1f} us = {c['p99_us'] / c['median_us']:.1f} x median (goal <= 3: "
            f"{'met' if c['p99_us'] <= 3 * c['median_us'] else 'not met'}), cold first step "
            f"{c['first_step_us']:.0f} us (goal <= 1000: {'met' if c['first_step_us'] <= 1000 else 'not met'})",
        ]
    for r in rows:
        if r["N"] == 20:
            cp = r["compiled_py"]
            ratio = cp["wall_us"]["median"] / cp["own_us"]["median"]
            lines.append(f"- through Python the median step is {ratio:.2f} x the C step's own median (goal <= 3: "
                         f"{'met' if ratio <= 3 else 'not met'})")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
