"""Timing of the generated C EKF (``generate(..., estimator=EKF(...))``): its update (feeding one control period's
readings and ``mmpc_est_predict``) at C level and through Python, next to the Python EKF, in one run.

The readings are those of a closed loop of the reference problem's lemniscate (x0 = [0.3, -0.3, 0.2, 0, 0, 0],
dt = 0.05 s, the compiled NMPC, N = 20) under the realistic sensor suite (``examples/sensors.toml``: 2048-count
encoders at 500 Hz, a 200 Hz gyro, a 20 Hz pose 60 ms late) with 2 % outliers of 0.3 m. Each control period the
filter gets about 25 encoder readings, 10 gyro samples, one pose and the torques.

- **C-level**: a small C program (compiled here with the folder's flags) reads the recorded updates into memory,
  then replays them ``--repeats`` times, timing each update with CLOCK_MONOTONIC; its final state is checked
  against the Python EKF's.
- **through Python**: the wall time of ``update`` in the closed loop, the compiled filter (``CompiledEKF``, through
  ctypes) and the Python EKF taking turns on the same readings each period.
- ``example_main``'s own line (``est_median_us``: one encoder reading, one gyro sample and one pose a period).

Writes ``benchmarks/results/codegen_estimator.md`` and prints the table and the CPU. Usage::

    python benchmarks/codegen_estimator.py [--seconds 20] [--repeats 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mecanum_mpc import MecanumModel, codegen, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.control.nmpc import TrackingOCP
from mecanum_mpc.estimation import EKF
from mecanum_mpc.sensing import AppliedTorques, EncoderReading, GyroReading, PoseReading, Sensors

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
LOAD = os.getloadavg()
_KINDS = {AppliedTorques: (0, "u"), EncoderReading: (1, "counts"), GyroReading: (2, "rate"), PoseReading: (3, "pose")}

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "mmpc_est.h"
static double now_s(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "r");
    int repeats = atoi(argv[2]), nu, nr, i, j, r, k = 0;
    double x0[6], z[MMPC_EST_NZ];
    if (!f || fscanf(f, "%lf %lf %lf %lf %lf %lf %d %d", x0, x0 + 1, x0 + 2, x0 + 3, x0 + 4, x0 + 5, &nu, &nr) != 8) return 2;
    double *ut = malloc(sizeof(double) * nu), *rt = malloc(sizeof(double) * nr), *rv = malloc(sizeof(double) * 4 * nr);
    int *un = malloc(sizeof(int) * nu), *rk = malloc(sizeof(int) * nr), *rn = malloc(sizeof(int) * nr);
    double *times = malloc(sizeof(double) * nu * repeats);
    for (i = 0, j = 0; i < nu; i++) {
        if (fscanf(f, "%lf %d", ut + i, un + i) != 2) return 2;
        for (r = 0; r < un[i]; r++, j++)
            if (fscanf(f, "%d %lf %d %lf %lf %lf %lf", rk + j, rt + j, rn + j, rv + 4 * j, rv + 4 * j + 1, rv + 4 * j + 2, rv + 4 * j + 3) != 7) return 2;
    }
    mmpc_est *e = mmpc_est_create();
    for (r = 0; r < repeats; r++) {
        mmpc_est_reset(e, x0, 0.0, NULL);
        for (i = 0, j = 0; i < nu; i++) {
            double start = now_s();
            int end = j + un[i];
            for (; j < end; j++)
                mmpc_est_feed(e, rk[j], rt[j], rv + 4 * j, rn[j]);
            mmpc_est_predict(e, ut[i], z, NULL);
            times[k++] = 1e6 * (now_s() - start);
        }
    }
    qsort(times, k, sizeof(double), cmp);
    printf("%.3f %.3f %.3f %.3f %d\n", times[k / 2], times[(int)(0.95 * (k - 1))], times[(int)(0.99 * (k - 1))], times[k - 1], k);
    for (i = 0; i < MMPC_EST_NZ; i++) printf("%.17g\n", z[i]);
    mmpc_est_free(e);
    return 0;
}
"""


class Race:
    """The compiled and the Python EKF on the same readings each period, taking turns in going first; the loop
    runs on the compiled one's estimate. Records both update times and the readings."""

    name = "ekf-codegen"

    def __init__(self, compiled: Any, python: EKF) -> None:
        self.compiled, self.python = compiled, python
        self.walls: dict[str, list[float]] = {"c": [], "python": []}
        self.updates: list[tuple[float, list[Any]]] = []
        self.diff = 0.0

    @property
    def rejected(self) -> dict[str, int]:
        return self.compiled.rejected

    def reset(self, x0: Any, t0: float = 0.0) -> None:
        self.compiled.reset(x0, t0)
        self.python.reset(x0, t0)

    def update(self, t: float, measurements: Any) -> Any:
        readings = list(measurements)
        self.updates.append((t, readings))
        order = [("c", self.compiled), ("python", self.python)]
        if len(self.updates) % 2:
            order.reverse()
        out = {}
        for name, est in order:
            start = time.perf_counter()
            out[name] = est.update(t, readings)
            self.walls[name].append(time.perf_counter() - start)
        self.diff = max(self.diff, float(np.max(np.abs(out["c"].z - out["python"].z))))
        return out["c"]


def stats(values_us: Any) -> dict[str, float]:
    v = np.asarray(values_us, dtype=float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "p99": float(np.percentile(v, 99)),
            "max": float(np.max(v))}


def write_updates(path: Path, updates: list[tuple[float, list[Any]]]) -> None:
    lines = [" ".join(repr(float(v)) for v in X0) + f" {len(updates)} {sum(len(r) for _, r in updates)}"]
    for t, readings in updates:
        lines.append(f"{t!r} {len(readings)}")
        for m in readings:
            kind, attribute = _KINDS[type(m)]
            values = np.atleast_1d(np.asarray(getattr(m, attribute), dtype=float))
            padded = np.zeros(4)
            padded[: values.size] = values
            lines.append(f"{kind} {float(m.t)!r} {values.size} " + " ".join(repr(float(v)) for v in padded))
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="closed-loop duration, s")
    parser.add_argument("--repeats", type=int, default=20, help="C-level replays of the recorded updates")
    parser.add_argument("--out", type=Path, default=RESULTS / "codegen_estimator.md")
    args = parser.parse_args(argv)
    cpu = cpu_model()
    print(f"CPU: {cpu}; python {platform.python_version()}", flush=True)
    model = MecanumModel()
    base = Sensors.from_toml(ROOT / "examples" / "sensors.toml")
    sensors = base.replace(pose=dataclasses.replace(base.pose, outlier_rate=0.02, outlier_size=0.3))
    ocp = TrackingOCP(model, horizon=20, dt=0.05)
    with tempfile.TemporaryDirectory(prefix="mmpc_est_bench_") as tmp:
        out = Path(tmp) / "solver"
        codegen.generate(ocp, out, estimator=EKF(model, sensors))
        built = codegen.build(out)
        race = Race(codegen.load_estimator(out), EKF(model, sensors))
        simulate(codegen.load(out), trajectory.lemniscate(), X0, duration=args.seconds, sensors=sensors,
                 estimator=race)
        data = Path(tmp) / "updates.txt"
        write_updates(data, race.updates)
        (Path(tmp) / "drive.c").write_text(DRIVER)
        exe = Path(tmp) / "drive"
        subprocess.run(["cc", *codegen.CFLAGS, f"-I{out}", str(Path(tmp) / "drive.c"), str(out / "mmpc_est.c"),
                        str(out / "mmpc_est_model.c"), "-lm", "-o", str(exe)], check=True)
        lines = subprocess.run([str(exe), str(data), str(args.repeats)], capture_output=True, text=True,
                               check=True).stdout.split("\n")
        median, p95, p99, worst, n = lines[0].split()
        c_level = {"median": float(median), "p95": float(p95), "p99": float(p99), "max": float(worst)}
        z_c = np.array([float(v) for v in lines[1:] if v.strip()])
        z_py = race.python.update(race.updates[-1][0], []).z  # the Python EKF's final state (no new readings)
        example = subprocess.run([str(built.example), "-q", "-r", "5"], capture_output=True, text=True,
                                 check=True).stdout
        ex = {line.split()[1]: float(line.split()[2]) for line in example.splitlines()
              if line.startswith("RESULT est_") and "memory" not in line and "rejected" not in line}
        memory = race.compiled.memory_bytes
        record = race.compiled.manifest["estimator"]
    py_c, py_py = stats(np.array(race.walls["c"]) * 1e6), stats(np.array(race.walls["python"]) * 1e6)
    readings = np.mean([len(r) for _, r in race.updates])
    text = "\n".join([
        "# Generated C EKF: update time",
        "",
        f"Written by `benchmarks/codegen_estimator.py` in one run on: **{cpu}**, load average "
        f"{LOAD[0]:.2f}, {LOAD[1]:.2f}, {LOAD[2]:.2f} at the start (a 2 vCPU VM shared with other jobs: compare "
        "ratios within the table, not absolute times across runs).",
        f"Readings: a {args.seconds:g} s closed loop (compiled NMPC N = 20, dt = 0.05 s, lemniscate) under "
        f"`examples/sensors.toml` with 2 % outliers of 0.3 m: {len(race.updates)} updates, {readings:.1f} readings "
        f"each on average. The filter: state of {record['nz']}, history ring of {record['history_length']} "
        f"entries, queue of {record['queue_length']} readings, {memory} bytes allocated at create.",
        "",
        "One update = feeding one control period's readings + `mmpc_est_predict` (fusing them at their times, a late "
        "pose by going back in the history and replaying, and propagating to now).",
        "",
        "| what | median us | p95 us | p99 us | max us | Python EKF median / median |",
        "|---|---|---|---|---|---|",
        f"| C-level, {n} updates ({args.repeats} replays) | {c_level['median']:.1f} | {c_level['p95']:.1f} | "
        f"{c_level['p99']:.1f} | {c_level['max']:.1f} | {py_py['median'] / c_level['median']:.0f}x |",
        f"| CompiledEKF.update (through ctypes) | {py_c['median']:.1f} | {py_c['p95']:.1f} | {py_c['p99']:.1f} | "
        f"{py_c['max']:.1f} | {py_py['median'] / py_c['median']:.0f}x |",
        f"| Python EKF.update | {py_py['median']:.1f} | {py_py['p95']:.1f} | {py_py['p99']:.1f} | "
        f"{py_py['max']:.1f} | 1x |",
        f"| example_main (1 encoder, 1 gyro, 1 pose a period; 5 loops) | {ex['est_median_us']:.1f} | - | "
        f"{ex['est_p99_us']:.1f} | {ex['est_max_us']:.1f} | - |",
        "",
        f"Parity: largest |z_C - z_Python| over the closed loop {race.diff:.1e}; the C-level replay's final state "
        f"against the Python EKF's {float(np.max(np.abs(z_c - z_py))):.1e}.",
        "",
    ])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
