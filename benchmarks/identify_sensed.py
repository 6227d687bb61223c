"""Identification from sensor logs: the fit's errors, its intervals and the slip it leaves out, on the plant that
does not slip and on the slip plant.

Each run plays ``identify.excitation`` (random piecewise-constant torques up to ``level`` times the 0.5 N m limit,
held 0.1-0.5 s) for 10 s on the reference robot, with the realistic sensor suite (``examples/sensors.toml``:
2048-count encoders at 500 Hz, the gyro with its bias, the pose at 20 Hz, 60 ms late, 3 mm of noise), makes the
sensor log and fits all four parameters from a start 30-50 % off, with segments of 1 s. The slip plant's grip is
0.37 N m: at level 0.8 the torques reach 0.4 N m, at level 1 the limit. Writes
benchmarks/results/identify_sensed.md.

    python benchmarks/identify_sensed.py [--duration 10]

The machine is shared: the fit times are what one run measured, not a promise.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import platform
import time
from pathlib import Path

import numpy as np

from mecanum_mpc import MecanumModel, RobotParams, __version__, identify, logs, simulate, trajectory
from mecanum_mpc._util import cpu_model
from mecanum_mpc.plants import SlipPlant
from mecanum_mpc.sensing import Sensors

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "identify_sensed.md"
FOUR = ("mass", "inertia", "viscous_friction", "rotational_friction")
TRUTH = RobotParams()
START = TRUTH.replace(mass=14.0, inertia=0.3, viscous_friction=1.5, rotational_friction=0.1)
#: (plant, torque level, seeds)
CASES = (("seed", 0.8, (1, 2, 3)), ("slip", 0.8, (1, 2, 3, 4)), ("slip", 1.0, (1,)))


def one(plant_name: str, level: float, seed: int, duration: float) -> dict:
    model = MecanumModel(TRUTH)
    plant = SlipPlant(TRUTH) if plant_name == "slip" else model
    sensors = Sensors.from_toml(ROOT / "examples" / "sensors.toml").replace(seed=seed)
    t, u = identify.excitation(duration, 0.01, TRUTH.torque_max, level=level, seed=seed)
    res = simulate(identify.OpenLoop(model, t, u), trajectory.line(), np.zeros(6), duration=duration, dt=0.01,
                   plant=plant, sensors=sensors)
    log = logs.sensor_log(res, meta={"sensors": dataclasses.asdict(sensors)})
    start = time.perf_counter()
    fit = identify.identify(log, known=START, segment=1.0)
    elapsed = time.perf_counter() - start
    err = fit.relative_error(TRUTH)
    cover = {n: fit.interval[n][0] <= getattr(TRUTH, n) <= fit.interval[n][1] for n in FOUR}
    return {"plant": plant_name, "level": level, "seed": seed, "slip": fit.sensed["slip_fraction"], "err": err,
            "cover": cover, "widened": fit.widened, "time": elapsed, "rms": fit.sensed["rms"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    cpu = f"{cpu_model()} ({platform.machine()})"
    print(f"CPU: {cpu}", flush=True)
    rows = []
    for plant, level, seeds in CASES:
        for seed in seeds:
            r = one(plant, level, seed, args.duration)
            rows.append(r)
            print(plant, level, seed, f"slip {r['slip']:.0%}", {n: f"{e:+.2e}" for n, e in r["err"].items()},
                  flush=True)
    lines = [
        "# Identification from sensor logs",
        "",
        f"mecanum_mpc {__version__}, {datetime.date.today()}, CPU: {cpu}. `benchmarks/identify_sensed.py`: "
        f"{args.duration:g} s of random torques (up to the level times 0.5 N m) on the reference robot with the "
        "realistic sensor suite; all four parameters fitted from a start 30-50 % off, segments of 1 s; the slip "
        "plant's grip is 0.37 N m. Errors relative; 'in' when the 95 % interval holds the truth, with the factor "
        "it was widened by.",
        "",
        "| plant | level | seed | slip left out | " + " | ".join(FOUR) + " | encoder residual RMS (rad) | fit (s) |",
        "|---|---|---|---|" + "---|" * len(FOUR) + "---|---|",
    ]
    for r in rows:
        cells = [f"{r['err'][n]:+.1e} {'in' if r['cover'][n] else 'OUT'} x{r['widened'][n]:.1f}" for n in FOUR]
        lines.append(f"| {r['plant']} | {r['level']:g} | {r['seed']} | {r['slip']:.0%} | " + " | ".join(cells)
                     + f" | {r['rms']['encoders']:.2e} | {r['time']:.1f} |")
    lines += ["", "The encoders' quantization alone gives an RMS of q/sqrt(12) = 8.9e-4 rad (2048 counts)."]
    for plant, level, _ in CASES:
        sel = [r for r in rows if r["plant"] == plant and r["level"] == level]
        worst = {n: max(abs(r["err"][n]) for r in sel) for n in FOUR}
        held = {n: sum(r["cover"][n] for r in sel) for n in FOUR}
        lines.append(f"- {plant}, level {level:g}: largest errors " + ", ".join(f"{n} {worst[n]:.1e}" for n in FOUR)
                     + "; intervals holding the truth " + ", ".join(f"{n} {held[n]}/{len(sel)}" for n in FOUR) + ".")
    RESULTS.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
