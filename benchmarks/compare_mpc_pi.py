"""MPC vs PI over the scenario matrix: 5 trajectories x 7 conditions, four controllers (and two adaptive ones
where the plant differs from the model) on the same plant with the same limits.

- ``mpc``: the NMPC at 20 Hz (N = 20, dt = 0.05 s, a 1 s preview) with the input reference (the default problem);
- ``mpc+obs``: the same with its disturbance observer (offset-free, gain ``DEFAULT_OBSERVER_GAIN``);
- ``mpc-fast``: the generated solver at 100 Hz with a 1 s preview on the default non-uniform grid and the default
  step budget (``FAST_PROBLEM``, ``FAST_BUDGET``: what ``mecanum-mpc codegen --dt 0.01 --preview 1.0`` generates),
  offset-free (gain ``FAST_GAIN``, the same time constant as the 20 Hz observer's);
- ``pi``: the cascaded PI+Sat baseline at 200 Hz;
- ``mpc+rls`` and ``mpc-fast+rls``: ``mpc+obs`` and ``mpc-fast`` adapting the model's parameters online
  (``estimator="rls"``), where the plant differs from the model (``ADAPTIVE_CONDITIONS``).

By default the 20 Hz rows run on the generated solver too (``--solver codegen``: the rti backend's algorithm in C,
equal to the Python rti backend with DAQP to rounding, and about 30x faster through Python); ``--solver rti``
runs them on the Python backend. Every run lasts ``--duration`` (23 s): the finite references (square, s_curve)
end at 20 s and hold their last pose, so both controllers face the stop the reference makes (the MPC previews it
and slows before it, the PI overshoots after it); the settled window is t >= 5 s to the end of the run.

The noise condition runs ``--noise-seeds`` times (its seed the only difference): the tables give the mean over the
seeds, the counts compare the means and the report states the spread. The counts count each distinct scenario
once (``DUPLICATES``: a condition that reproduces another is reported, not counted again) and call a practical tie
a tie (``TIE_FLOOR``, ``TIE_RATIO``).

Writes benchmarks/results/mpc_vs_pi.md (every metric of the JSON contract, where each controller wins, the bounded
row's budget-exhausted steps, the matrix's own wall time and where it goes: each run's CPU time), benchmarks/results/mpc_vs_pi.json, and figures of a few scenarios. ``--report-only``
writes the report again from the JSON, without running anything. The matrix's sensing axis (the controllers through
the EKF under realistic sensors) is benchmarks/mpc_vs_pi_sensing.py, with its own results file.

The runs go to the workers longest first (by each run's CPU time in the last results file); the generated solvers
are built while the workers run the PI, or taken from ``BUILD_CACHE`` (a folder of the system's temporary
directory) when a build of the same sources is there (``--fresh-build`` builds anyway).

    python benchmarks/compare_mpc_pi.py [--workers 2] [--duration 23] [--solver codegen|rti] [--noise-seeds 5]
    python benchmarks/compare_mpc_pi.py --report-only
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import math
import os
import resource
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import casadi

from mecanum_mpc import MecanumModel, __version__, codegen, plotting, sweep
from mecanum_mpc._util import cpu_model
from mecanum_mpc.codegen import layout
from mecanum_mpc.control.nmpc import DEFAULT_OBSERVER_GAIN, TrackingOCP

RESULTS = Path(__file__).resolve().parent / "results"
# 100 Hz with a 1 s preview on the default non-uniform grid and the default step budget: the solver
# `mecanum-mpc codegen --dt 0.01 --preview 1.0` generates (PREVIEW_ITERATIONS QP iterations a step and a deadline
# of DEADLINE_FRACTION of the period)
FAST_DT, FAST_PREVIEW = 0.01, 1.0
FAST_PROBLEM = codegen.preview_problem(FAST_DT, FAST_PREVIEW)
FAST_N = FAST_PROBLEM["horizon"]
FAST_BUDGET = codegen.preview_budget(FAST_DT)
SLOW_PROBLEM = {"horizon": 20, "dt": 0.05}
# the observer's gain is per step: its time constant is -dt / ln(1 - g) and its noise gain grows as g / dt. The
# fast MPC keeps the 20 Hz default's time constant (72 ms): 0.13 at 100 Hz (0.5 there loses stability under
# measurement noise on the fast lemniscate and under any uncompensated delay)
FAST_GAIN = round(1.0 - (1.0 - DEFAULT_OBSERVER_GAIN) ** (FAST_DT / 0.05), 2)
#: Conditions where the plant differs from the model: the adaptive MPCs run there.
ADAPTIVE_CONDITIONS = ("rigid_body_plant", "mass+30%_inertia-20%")
#: Conditions that reproduce another by construction (the delay compensation predicts over the commands in flight
#: exactly, so the loop is the undelayed one): reported, not counted as scenarios of their own.
DUPLICATES = {"delay_0.05s_compensated": "nominal"}
#: A practical tie: both settled RMSEs below TIE_FLOOR (m), or within TIE_RATIO of each other.
TIE_FLOOR = 1e-6
TIE_RATIO = 1.1
#: The condition run over several seeds.
SEEDED_CONDITION = "noise"
#: The controllers' row names (see ``name``), in the tables' order.
COLUMN_ORDER = ("mpc", "mpc+obs", "mpc+rls", "mpc-fast", "mpc-fast+rls", "pi")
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
    ("steps_over_budget", "over budget", "{:d}"),
    ("steps_over_period", "over period", "{:d}"),
)


def _runs(intervals) -> list[tuple[float, int]]:
    """The grid as (interval length, how many in a row)."""
    out: list[tuple[float, int]] = []
    for h in intervals:
        if out and math.isclose(out[-1][0], h):
            out[-1] = (h, out[-1][1] + 1)
        else:
            out.append((h, 1))
    return out


def get(row: dict, key: str):
    for part in key.split("."):
        row = row.get(part) if isinstance(row, dict) else None
    return row


def fmt(value, spec: str) -> str:
    return "n/a" if value is None else spec.format(value)


def generated(folder: Path, problem: dict, gain: float | None, budget=None) -> str:
    """A generated solver of the default problem on ``problem``'s grid (TrackingOCP keywords) with an observer of
    ``gain`` and a step ``budget``: its solver name. Generated here and built once by :func:`run_cases` while the
    workers run the cases that need no solver; each worker loads it once (sweep's cache)."""
    out = folder / f"N{problem['horizon']}_dt{problem['dt']:g}_g{gain}"
    codegen.generate(TrackingOCP(MecanumModel(), **problem), out, disturbance_observer=gain, budget=budget)
    return f"codegen:{out}"


#: Built solvers by the hash of their generated files and of the compiler (:func:`build_cached`): a rerun with the
#: same sources skips the compiler. A folder of the system's temporary directory that only the benchmarks use.
BUILD_CACHE = Path(tempfile.gettempdir()) / "mecanum_mpc_benchmarks" / "solvers"


def build_key(folder: Path) -> str:
    """The hash of everything a build of ``folder`` depends on: its files (names and bytes), the build flags and
    the compiler's version text."""
    h = hashlib.sha256()
    for f in sorted(p for p in folder.rglob("*") if p.is_file() and p.name != "libmmpc.so"):
        h.update(str(f.relative_to(folder)).encode() + b"\0" + f.read_bytes() + b"\0")
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or ""
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout if cc else ""
    h.update(" ".join(layout.CFLAGS).encode() + version.encode())
    return h.hexdigest()[:24]


def build_cached(folder: Path, cache: Path | None = BUILD_CACHE) -> None:
    """``codegen.build(folder)``, or the library of an earlier build of the same sources from ``cache`` (None: always
    build); a new build's library goes into the cache."""
    if cache is None:
        codegen.build(folder)
        return
    kept = cache / build_key(folder) / "libmmpc.so"
    if kept.is_file():
        shutil.copyfile(kept, folder / "libmmpc.so")
        return
    codegen.build(folder)
    kept.parent.mkdir(parents=True, exist_ok=True)
    staged = kept.with_name(f".libmmpc.so.{os.getpid()}")  # renamed when complete: never a truncated library
    shutil.copyfile(folder / "libmmpc.so", staged)
    os.replace(staged, kept)


def unbuilt(case: sweep.Case) -> Path | None:
    """The folder of the case's generated solver while it is not built yet, else None."""
    if case.controller != "mpc" or not case.solver.startswith("codegen:"):
        return None
    folder = Path(case.solver.split(":", 1)[1])
    return None if (folder / "libmmpc.so").exists() else folder


def fast_case(case: sweep.Case, solver: str) -> sweep.Case:
    """``case`` with the 100 Hz controller: the bounded preview solver ``solver`` and its observer."""
    return dataclasses.replace(case, solver=solver, horizon=FAST_N, mpc_dt=FAST_DT, disturbance_observer=FAST_GAIN)


def matrix(folder: Path, solver: str, duration: float, noise_seeds: int = 1) -> list[sweep.Case]:
    """Every trajectory x condition for the four controllers, labelled by ``name``; the noise condition once per
    seed 0 .. noise_seeds - 1."""
    slow = {g: generated(folder, SLOW_PROBLEM, g) if solver == "codegen" else solver
            for g in (None, DEFAULT_OBSERVER_GAIN)}
    fast = generated(folder, FAST_PROBLEM, FAST_GAIN, FAST_BUDGET)
    cases = sweep.matrix(duration=duration, controllers=("mpc", "pi"), compiled_plant=True)
    out = []
    for c in cases:
        if c.controller == "pi":
            out.append(c)
            continue
        out.append(dataclasses.replace(c, solver=slow[None]))
        obs = dataclasses.replace(c, solver=slow[DEFAULT_OBSERVER_GAIN], disturbance_observer=DEFAULT_OBSERVER_GAIN)
        quick = fast_case(c, fast)
        out += [obs, quick]
        if c.label in ADAPTIVE_CONDITIONS:
            out += [dataclasses.replace(obs, estimator="rls"), dataclasses.replace(quick, estimator="rls")]
    return [dataclasses.replace(c, seed=k) for c in out for k in range(noise_seeds if c.label == SEEDED_CONDITION else 1)]


def timed_case(case: sweep.Case, keep: bool = False) -> dict:
    """``sweep.run_case`` with the case's own wall and CPU time (s, the worker process's), for the profile; with
    ``keep`` the run itself too (``"result"``: its SimResult, for the figures)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = sweep.simulate_case(case)
    row = sweep.case_row(case, result)
    row["case_wall_s"], row["case_cpu_s"] = time.perf_counter() - wall, time.process_time() - cpu
    if keep:
        row["result"] = result
    return row


def longest_first(cases: list[sweep.Case], previous: list[dict]) -> list[int]:
    """The order to run ``cases`` in: the most CPU first, as each run took in ``previous`` (the rows of the last
    results file, with their ``case_cpu_s``), so that no worker is left alone with a long run at the end. A run
    the rows do not have costs its controller's mean there (or, for a controller they lack, goes first)."""
    cost = {(r["trajectory"], r["label"], r["name"], r["seed"]): r["case_cpu_s"] for r in previous
            if "case_cpu_s" in r and "name" in r}
    by_name: dict[str, list[float]] = {}
    for (_, _, n, _), c in cost.items():
        by_name.setdefault(n, []).append(c)

    def estimate(case: sweep.Case) -> float:
        n = name(case)
        known = cost.get((case.trajectory, case.label, n, case.seed))
        if known is not None:
            return known
        return sum(by_name[n]) / len(by_name[n]) if n in by_name else math.inf

    return sorted(range(len(cases)), key=lambda i: -estimate(cases[i]))


def previous_rows(path: Path) -> list[dict]:
    """The rows of an earlier results file (none when there is no readable one)."""
    try:
        return list(json.loads(path.read_text())["rows"])
    except (OSError, ValueError, KeyError, TypeError):
        return []


def run_cases(cases: list[sweep.Case], workers: int, previous: list[dict] | None = None,
              keep: Callable[[sweep.Case], bool] | None = None, cache: Path | None = BUILD_CACHE,
              ) -> tuple[list[dict], float, tuple[float, ...], dict]:
    """Run ``cases`` on ``workers`` processes, longest first by ``previous`` (see :func:`longest_first`): the rows
    in the order of ``cases`` (each with its ``name``; with its SimResult as ``"result"`` where ``keep(case)``),
    the wall time (s, the generated solvers' build included), the load average at the start and the build's
    account (solvers built, taken from the cache, its wall and the compilers' CPU time, s).

    The cases that need no solver built go to the workers first; the generated solvers are built meanwhile (side
    by side, or taken from ``cache``: :func:`build_cached`), and their cases follow, so no core waits for the
    compiler."""
    load = os.getloadavg()
    print(f"{len(cases)} runs on {workers} workers; CPU: {cpu_model()}; load {load[0]:.2f}", flush=True)
    order = longest_first(cases, previous or [])
    start, cpu_start = time.perf_counter(), _children_cpu() + time.process_time()
    to_build = sorted({f for f in map(unbuilt, cases) if f is not None})
    first = [i for i in order if unbuilt(cases[i]) is None]
    futures = {}
    with ProcessPoolExecutor(workers) as pool:
        for i in first:
            futures[i] = pool.submit(timed_case, cases[i], bool(keep and keep(cases[i])))
        built_at, compilers = time.perf_counter(), _children_cpu()
        cached = sum(cache is not None and (cache / build_key(f) / "libmmpc.so").is_file() for f in to_build)
        with ThreadPoolExecutor(max(1, len(to_build))) as builders:
            list(builders.map(lambda folder: build_cached(folder, cache), to_build))
        build = {"solvers": len(to_build), "from_cache": cached, "wall_s": time.perf_counter() - built_at,
                 "cpu_s": _children_cpu() - compilers}
        for i in order:
            if i not in futures:
                futures[i] = pool.submit(timed_case, cases[i], bool(keep and keep(cases[i])))
        rows = [futures[i].result() for i in range(len(cases))]
    wall = time.perf_counter() - start
    build["total_cpu_s"] = _children_cpu() + time.process_time() - cpu_start  # the workers have exited: counted
    for case, row in zip(cases, rows):
        row["name"] = name(case)
    return rows, wall, load, build


def _children_cpu() -> float:
    """CPU time (s) of this process's finished children (the compilers; the workers finish only at the end)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def name(case: sweep.Case) -> str:
    """The controller's row name in the tables."""
    if case.controller == "pi":
        return "pi"
    if case.mpc_dt == FAST_DT:
        return "mpc-fast+rls" if case.estimator else "mpc-fast"
    if case.estimator:
        return "mpc+rls"  # with the observer, as mpc-fast+rls
    return "mpc+obs" if case.disturbance_observer else "mpc"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=23.0)
    ap.add_argument("--solver", default="codegen", help="the 20 Hz rows: codegen (default) or a Python backend")
    ap.add_argument("--noise-seeds", type=int, default=5, help="runs of the noise condition, one per seed")
    ap.add_argument("--report-only", action="store_true", help="write the report again from the JSON")
    ap.add_argument("--only", metavar="CONDITION", help="run this condition alone and replace its rows in the JSON")
    ap.add_argument("--fresh-build", action="store_true",
                    help=f"build the generated solvers even when {BUILD_CACHE} has them built from the same sources")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.only:
        rerun(args)
        return
    if args.report_only:
        data = json.loads((RESULTS / "mpc_vs_pi.json").read_text())
        text = report(data["rows"], data, data["wall_time_s"], tuple(data["load_average"]))
        (RESULTS / "mpc_vs_pi.md").write_text(text)
        print(text[: text.index("## lemniscate")], flush=True)
        return
    with tempfile.TemporaryDirectory(prefix="mpc_vs_pi_") as tmp:
        cases = matrix(Path(tmp), args.solver, args.duration, args.noise_seeds)
        rows, wall, load, build = run_cases(cases, args.workers, previous_rows(RESULTS / "mpc_vs_pi.json"),
                                            keep=in_figure, cache=None if args.fresh_build else BUILD_CACHE)
        results = {(r["trajectory"], r["label"], r["name"]): r.pop("result") for r in rows if "result" in r}
        data = {"wall_time_s": wall, "workers": args.workers, "load_average": load, "date": str(datetime.date.today()),
                "cpu": cpu_model(), "version": __version__, "casadi": casadi.__version__, "solver": args.solver,
                "duration": args.duration, "noise_seeds": args.noise_seeds, "runs": len(rows), "build": build}
        (RESULTS / "mpc_vs_pi.json").write_text(json.dumps({**data, "rows": rows}, indent=1, default=str))
        text = report(rows, data, wall, load)
        (RESULTS / "mpc_vs_pi.md").write_text(text)
        print(text[: text.index("## lemniscate")], flush=True)
        for traj, cond in FIGURES:  # the matrix's own runs
            runs = {k: results[traj, cond, k] for k in FIGURE_CONTROLLERS if (traj, cond, k) in results}
            path = RESULTS / f"mpc_vs_pi_{traj}_{cond.replace('%', '').replace('+', '_')}.png"
            plotting.save_figure(plotting.comparison_figure(runs), path, dpi=70)


#: The scenarios drawn (seed 0), and the controllers in each figure.
FIGURES = (("lemniscate", "nominal"), ("fast_lemniscate", "nominal"), ("square", "force_pulse"),
           ("lemniscate", "mass+30%_inertia-20%"))
FIGURE_CONTROLLERS = ("mpc", "mpc-fast", "mpc-fast+rls", "pi")


def in_figure(case: sweep.Case) -> bool:
    """Whether the case's run is drawn (see FIGURES)."""
    return case.seed == 0 and (case.trajectory, case.label) in FIGURES and name(case) in FIGURE_CONTROLLERS


def rerun(args: argparse.Namespace) -> None:
    """Run one condition of the matrix again (every trajectory and controller, every seed) and replace its rows
    in the stored JSON; the report then says which rows come from which run."""
    path = RESULTS / "mpc_vs_pi.json"
    data = json.loads(path.read_text())
    with tempfile.TemporaryDirectory(prefix="mpc_vs_pi_") as tmp:
        cases = [c for c in matrix(Path(tmp), args.solver, args.duration, args.noise_seeds) if c.label == args.only]
        rows, wall, load, _ = run_cases(cases, args.workers, data["rows"],
                                        cache=None if args.fresh_build else BUILD_CACHE)
    data["rows"] = [r for r in data["rows"] if r["label"] != args.only] + rows
    data.setdefault("reruns", []).append({"condition": args.only, "date": str(datetime.date.today()),
                                          "cpu": cpu_model(), "wall_time_s": wall, "load_average": load,
                                          "runs": len(rows), "noise_seeds": args.noise_seeds})
    if args.only == SEEDED_CONDITION:
        data["noise_seeds"] = args.noise_seeds
    path.write_text(json.dumps(data, indent=1, default=str))
    text = report(data["rows"], data, data["wall_time_s"], tuple(data["load_average"]))
    (RESULTS / "mpc_vs_pi.md").write_text(text)
    print(text[: text.index("## lemniscate")], flush=True)


def outcome(a: float, b: float) -> str:
    """"win" when a settles lower than b, "loss" when higher, "tie" when practically equal (both below TIE_FLOOR,
    or within TIE_RATIO)."""
    if (a < TIE_FLOOR and b < TIE_FLOOR) or max(a, b) <= TIE_RATIO * min(a, b):
        return "tie"
    return "win" if a < b else "loss"


def report(rows: list[dict], run: dict, wall: float, load: tuple[float, ...]) -> str:
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["trajectory"], r["label"], r["name"]), []).append(r)
    by_key = {k: v[0] for k, v in groups.items()}  # the detailed tables: seed 0
    scenarios = [(t, c) for t in sweep.TRAJECTORIES for c in sweep.CONDITIONS]
    distinct = [(t, c) for t, c in scenarios if c not in DUPLICATES]
    runs_of = {k: [r["rmse_position_settled"] for r in v] for k, v in groups.items()}
    settled = {k: sum(v) / len(v) for k, v in runs_of.items()}
    seeds = max(len(runs_of[k]) for k in runs_of if k[1] == SEEDED_CONDITION)
    solver = run.get("solver", "codegen")
    lines = [
        "# MPC vs PI: the scenario matrix",
        "",
        f"mecanum_mpc {run.get('version', __version__)}, casadi {run.get('casadi', casadi.__version__)}, "
        f"{run['date']}, CPU: {run['cpu']}, "
        f"{run['workers']} worker processes, load average {load[0]:.2f} at the start. The matrix ({run.get('runs', len(rows))} runs) "
        f"took **{wall:.1f} s** of wall time (solve times are per control step, measured inside the run).",
        *[f"The `{r['condition']}` rows ({r['runs']} runs) come from a later run of that condition alone: {r['date']}, "
          f"CPU: {r['cpu']}, load average {r['load_average'][0]:.2f}, {r['wall_time_s']:.1f} s of wall time."
          for r in run.get("reruns", [])],
        "",
        f"- `mpc`: the NMPC at 20 Hz, N = 20, dt = 0.05 s, with the input reference (the default problem); "
        f"`mpc+obs`: the same with its disturbance observer (gain {DEFAULT_OBSERVER_GAIN}). Both on "
        + ("the generated solver (the rti backend's algorithm in C, equal to the Python rti backend with DAQP to "
           "rounding)." if solver == "codegen" else f"the Python `{solver}` backend."),
        f"- `mpc-fast`: the generated solver at {1 / FAST_DT:.0f} Hz, dt = {FAST_DT} s, with a {FAST_PREVIEW:g} s "
        f"preview on the default non-uniform grid ({FAST_N} intervals: "
        + ", ".join(f"{n} x {h:g}" for h, n in _runs(FAST_PROBLEM["intervals"])) + " s) and the default step budget "
        f"({FAST_BUDGET.iterations} QP iteration a step, a deadline of {FAST_BUDGET.deadline * 1e3:g} ms on the "
        "step's own clock): the solver "
        f"`mecanum-mpc codegen --dt {FAST_DT:g} --preview {FAST_PREVIEW:g}` generates. With the input reference and "
        f"the disturbance observer (gain {FAST_GAIN}: the gain is per step, the observer's time constant "
        "-dt / ln(1 - g); this one keeps the 20 Hz default's, 72 ms, and with it the same noise gain, which grows "
        "as g / dt). A step whose budget runs out returns its best input (status `budget_exhausted`): the column "
        "`over budget` counts them, `over period` the steps whose solve took longer than the period.",
        "- `pi`: CascadedPI with default gains at 200 Hz.",
        "- `mpc+rls`, `mpc-fast+rls`: `mpc+obs` and `mpc-fast` with the online parameter estimate (recursive least "
        "squares on 1/M, b/M, 1/I, beta/I, `estimator=\"rls\"`), under " + ", ".join(f"`{c}`" for c in
                                                                                   ADAPTIVE_CONDITIONS) + " only.",
        "- Same plant, same limits (|T| <= 0.5 N m, |w| <= 40 rad/s), same start (reference start + (0.3 m, -0.3 m, "
        f"0.2 rad)), {run['duration']:g} s. The finite references (square, s_curve) end at 20 s and hold their last "
        "pose: every run goes on past the end, so both controllers face the stop (the MPC's preview sees it and "
        "slows before it, the PI, which sees no future, overshoots after it). Settled: t >= 5 s to the end.",
        "",
        "Conditions: " + "; ".join(f"`{k}`: {v or 'nominal plant'}" for k, v in sweep.CONDITIONS.items()) + ".",
        "The controllers always use the nominal seed model; the conditions change only the plant, the "
        "measurement or the actuation.",
        "",
        "## Where each controller wins",
        "",
        f"Each distinct scenario counts once: " + "; ".join(f"`{d}` reproduces `{o}` by construction and is reported "
                                                           "below, not counted" for d, o in DUPLICATES.items())
        + f". A tie: both settled RMSEs below {TIE_FLOOR:g} m, or within {round((TIE_RATIO - 1) * 100)} % of each "
        f"other. `{SEEDED_CONDITION}`: the mean over {seeds} seed{'s' if seeds != 1 else ''}"
        + (" (the spread below)." if seeds > 1 else " (one seed: no spread measured)."),
        "",
    ]
    for ctrl in (k for k in COLUMN_ORDER if k != "pi"):
        runs = [(t, c) for t, c in distinct if (t, c, ctrl) in settled]
        got = [outcome(settled[t, c, ctrl], settled[t, c, "pi"]) for t, c in runs]
        lines.append(f"- `{ctrl}` against the PI over {len(runs)} distinct scenarios: wins {got.count('win')}, "
                     f"ties {got.count('tie')}, losses {got.count('loss')}.")
    for dup, orig in DUPLICATES.items():
        same = [t for t in sweep.TRAJECTORIES
                if all(outcome(settled[t, dup, k], settled[t, dup, "pi"]) == outcome(settled[t, orig, k],
                                                                                      settled[t, orig, "pi"])
                       for k in COLUMN_ORDER if k != "pi" and (t, dup, k) in settled)]
        lines.append(f"- `{dup}` gives the outcomes of `{orig}` on {len(same)} of {len(sweep.TRAJECTORIES)} "
                     "trajectories" + ("." if len(same) == len(sweep.TRAJECTORIES) else
                                       " (" + ", ".join(t for t in sweep.TRAJECTORIES if t not in same) + " differ)."))
    if seeds > 1:
        lines.append(f"- `{SEEDED_CONDITION}`, settled RMSE over the seeds (mean, min–max) [m]:")
        for t in sweep.TRAJECTORIES:
            lines.append(f"  - {t}: " + "; ".join(
                f"{k} {settled[t, SEEDED_CONDITION, k]:.2e} ({min(runs_of[t, SEEDED_CONDITION, k]):.2e}–"
                f"{max(runs_of[t, SEEDED_CONDITION, k]):.2e})" for k in COLUMN_ORDER
                if (t, SEEDED_CONDITION, k) in runs_of))
    best = {}
    for t, c in scenarios:
        ranked = sorted((k for k in COLUMN_ORDER if (t, c, k) in settled), key=lambda k: settled[t, c, k])
        tied = [k for k in ranked if outcome(settled[t, c, ranked[0]], settled[t, c, k]) == "tie"]
        best[t, c] = tied
    lines.append("- Lowest settled RMSE, by condition (trajectories: " + ", ".join(sweep.TRAJECTORIES) + "; a tie "
                 "names every controller tied with the lowest):")
    for cond in sweep.CONDITIONS:
        lines.append(f"  - `{cond}`: " + ", ".join(
            f"{t} {best[t, cond][0]}" if len(best[t, cond]) == 1 else f"{t} tie ({' = '.join(best[t, cond])})"
            for t in sweep.TRAJECTORIES))
    lines += ["", f"Settled RMSE [m] (t >= 5 s), all scenarios (`{SEEDED_CONDITION}`: the mean over the seeds; bold: "
              "the lowest and every controller tied with it):", "",
              "| trajectory | condition | " + " | ".join(COLUMN_ORDER) + " |", "|---|---|" + "---|" * len(COLUMN_ORDER)]
    for t, c in scenarios:
        lines.append(f"| {t} | {c} | " + " | ".join(
            "—" if (t, c, k) not in settled else
            ("**" if k in best[t, c] else "") + fmt(settled[t, c, k], "{:.2e}") + ("**" if k in best[t, c] else "")
            for k in COLUMN_ORDER) + " |")
    notes = []
    for t, c in scenarios:
        for ctrl in (k for k in COLUMN_ORDER if (t, c, k) in by_key):
            r = by_key[t, c, ctrl]
            if r["wheel_speed_violation"] and r["wheel_speed_violation"] > 1e-3:
                notes.append(f"{ctrl} exceeds the wheel-speed limit by {r['wheel_speed_violation']:.2f} rad/s on "
                             f"{t} / {c}")
            failed = r["failures"] - (r.get("steps_over_budget") or 0)
            if failed:
                notes.append(f"{ctrl}: {failed} failed steps (not counting budget-exhausted ones) on {t} / {c}")
    lines += ["", "Wheel-speed limit and failures (the MPC's limit is soft; a plant mismatch or a disturbance can "
              "push it over; the PI only saturates torques; a budget-exhausted step is not a failure here, see "
              "below):", ""]
    lines += [f"- {n}" for n in notes] if notes else ["- No failures and no wheel-speed violations above 1e-3 rad/s."]
    lines += ["", *budget_section(rows), "", *time_section(rows, wall, run.get("workers", 2), run.get("build")), ""]
    for traj in sweep.TRAJECTORIES:
        lines += [f"## {traj}", "", f"(`{SEEDED_CONDITION}`: seed 0)", "", "| condition | ctrl | " + " | ".join(c[1] for c in COLUMNS) + " |",
                  "|---|---|" + "---|" * len(COLUMNS)]
        for cond in sweep.CONDITIONS:
            for ctrl in (k for k in COLUMN_ORDER if (traj, cond, k) in by_key):
                r = by_key[traj, cond, ctrl]
                lines.append(f"| {cond} | {ctrl} | " + " | ".join(fmt(get(r, k), s) for k, _, s in COLUMNS) + " |")
        lines.append("")
    return "\n".join(lines)


def budget_section(rows: list[dict]) -> list[str]:
    """The bounded rows' budget: steps whose budget ran out and steps over the period, per run."""
    bounded = [r for r in rows if r["name"].startswith("mpc-fast") and r.get("steps_over_budget") is not None]
    if not bounded:
        return []
    total = sum(r["steps"] for r in bounded)
    out = sum(r["steps_over_budget"] for r in bounded)
    late = sum(r["steps_over_period"] for r in bounded)
    lines = ["## The bounded 100 Hz row", "",
             f"Over its {len(bounded)} runs ({total} steps) the 100 Hz solver ran out of its budget on {out} steps "
             f"({100 * out / total:.2f} %) and took longer than its period on {late} ({100 * late / total:.2f} %; "
             "the clock is the wall clock through Python, so a preempted step counts). The deadline is on the wall "
             "clock too: on a loaded machine more steps reach it, so these counts, and the rows of the runs where "
             "they are many, depend on the load. Runs with any budget-exhausted step, most first:", "",
             "| trajectory | condition | ctrl | seed | over budget | over period | steps | settled RMSE [m] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sorted(bounded, key=lambda r: -r["steps_over_budget"]):
        if r["steps_over_budget"]:
            lines.append(f"| {r['trajectory']} | {r['label']} | {r['name']} | {r['seed']} | {r['steps_over_budget']} "
                         f"| {r['steps_over_period']} | {r['steps']} | {r['rmse_position_settled']:.2e} |")
    return lines


def time_section(rows: list[dict], wall: float, workers: int, build: dict | None = None) -> list[str]:
    """Where the matrix's time goes: the solvers' build, each controller's runs, and the slowest runs (each run's
    own clocks)."""
    if not all("case_cpu_s" in r for r in rows):
        return []
    cpu = sum(r["case_cpu_s"] for r in rows)
    made = ""
    if build is not None:
        made = (f" The {build['solvers']} generated solvers were built during it, while the workers ran the cases "
                f"that need none ({build['from_cache']} taken from the build cache; {build['wall_s']:.1f} s of wall "
                f"time, {build['cpu_s']:.1f} s of the compilers' CPU time)")
        made += "."
        cpu_all = build.get("total_cpu_s", cpu + build["cpu_s"])
    else:
        cpu_all = cpu
    lines = ["## Where the time goes", "",
             f"Wall time {wall:.1f} s on {workers} workers; the runs' CPU time adds up to {cpu:.1f} s.{made} All "
             f"told {cpu_all:.1f} s of CPU (the workers' from start to exit, the compilers' of the solvers and of each "
             f"worker's model plants, and this process's), {cpu_all / workers:.1f} s per worker: the wall time the "
             f"matrix would take on {workers} idle cores (the runs go longest first, so the workers finish "
             "together). "
             "By controller (CPU per control step: the whole run's CPU time over its steps, simulation included; "
             "solver median: the controller's own median step):", "",
             "| ctrl | runs | CPU [s] | share | CPU per run [s] | slowest run, CPU [s] | CPU per step [ms] | "
             "solver median [ms] |", "|---|---|---|---|---|---|---|---|"]
    for ctrl in COLUMN_ORDER:
        mine = [r for r in rows if r["name"] == ctrl]
        if mine:
            times = [r["case_cpu_s"] for r in mine]
            per_step = 1e3 * sum(times) / sum(r["steps"] for r in mine)
            median = sorted(r["solve_time_ms"]["median"] for r in mine)[len(mine) // 2]
            lines.append(f"| {ctrl} | {len(mine)} | {sum(times):.1f} | {100 * sum(times) / cpu:.0f} % | "
                         f"{sum(times) / len(mine):.2f} | {max(times):.2f} | {per_step:.2f} | {median:.3f} |")
    steps = {c: 1e3 * sum(r["case_cpu_s"] for r in rows if r["name"] == c) / sum(r["steps"] for r in rows
                                                                              if r["name"] == c)
             for c in COLUMN_ORDER if any(r["name"] == c for r in rows)}
    lines += ["", f"Each control step costs {min(steps.values()):.2f}–{max(steps.values()):.2f} ms of CPU, of which "
              "the controller's own step is a fraction (its median above): the rest is the simulation around it in "
              "Python (the plant's RK4 substeps, evaluated in place, the checks and the record), paid once per "
              "control step, so the runs at 100 and 200 Hz cost the most whatever their solver."]
    lines += ["", "The ten slowest runs:", "", "| trajectory | condition | ctrl | seed | CPU [s] | wall [s] |",
              "|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["case_cpu_s"])[:10]:
        lines.append(f"| {r['trajectory']} | {r['label']} | {r['name']} | {r['seed']} | {r['case_cpu_s']:.2f} | "
                     f"{r['case_wall_s']:.2f} |")
    return lines


if __name__ == "__main__":
    main()
