"""Identification on synthetic logs: fit errors per parameter and variant, interval coverage, run time.

Each run draws a robot (mass 6-16 kg, inertia 0.2-0.8 kg m^2, viscous friction 0.5-2 N s/m, rotational friction
0.1-0.4 N m s), logs 20 s at 50 Hz of random piecewise-constant torques (``identify.excitation``) with white noise
on every state column (0.005 m, 0.005 m, 0.005 rad, 0.02 m/s, 0.02 m/s, 0.05 rad/s), and identifies all four
parameters from the default robot. A second table repeats the seed variant with coloured noise (white noise three
times as large averaged over 20 samples, as a filtered sensor gives), where the Gauss-Newton intervals are too
narrow and the segment-robust widening takes over. Writes benchmarks/results/identification.md.

    python benchmarks/identification.py [--runs 20] [--segment 2.0]

The machine is shared: the run times are what one run measured, not a promise.
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path
from typing import Any

import casadi
import numpy as np

from mecanum_mpc import MecanumModel, RobotParams, __version__, identify, logs, simulate, trajectory
from mecanum_mpc._util import cpu_model

RESULTS = Path(__file__).resolve().parent / "results" / "identification.md"
NOISE = (0.005, 0.005, 0.005, 0.02, 0.02, 0.05)
FOUR = ("mass", "inertia", "viscous_friction", "rotational_friction")


def drawn(seed: int) -> RobotParams:
    rng = np.random.default_rng(50_000 + seed)
    return RobotParams(mass=rng.uniform(6, 16), inertia=rng.uniform(0.2, 0.8),
                       viscous_friction=rng.uniform(0.5, 2.0), rotational_friction=rng.uniform(0.1, 0.4))


def one(variant: str, seed: int, segment: float, coloured: bool = False) -> tuple[Any, ...]:
    truth = drawn(seed)
    plant = MecanumModel(truth, variant)
    t, u = identify.excitation(20.0, 0.02, truth.torque_max, seed=seed)
    res = simulate(identify.OpenLoop(plant, t, u), trajectory.line(), np.zeros(6), duration=20.0, dt=0.02,
                   plant=plant, noise_std=NOISE, seed=seed, keep_predictions=False)
    log = logs.from_result(res)
    if coloured:
        clean = simulate(identify.OpenLoop(plant, t, u), trajectory.line(), np.zeros(6), duration=20.0, dt=0.02,
                         plant=plant, seed=seed, keep_predictions=False)
        white = np.random.default_rng(seed).normal(size=(len(log) + 19, 6)) * np.array(NOISE) * 3
        noise = np.column_stack([np.convolve(white[:, i], np.ones(20) / np.sqrt(20), "valid") for i in range(6)])
        base = logs.from_result(clean)
        log = logs.RunLog(base.t, base.x + noise, base.u)
    start = time.perf_counter()
    fit = identify.identify(log, variant=variant, segment=segment, known=RobotParams())
    elapsed = time.perf_counter() - start
    err = fit.relative_error(truth)
    z = {n: float(np.log(getattr(fit.params, n) / getattr(truth, n)) * getattr(fit.params, n) / fit.standard_error[n])
         for n in FOUR}
    cover = {n: fit.interval[n][0] <= getattr(truth, n) <= fit.interval[n][1] for n in FOUR}
    # the Gauss-Newton interval alone: the widening undone, the normal quantile
    gn = {n: abs(z[n]) * fit.widened[n] <= 1.959964 for n in FOUR}
    return err, z, cover, elapsed, {n: fit.widened[n] > 1.0 for n in FOUR}, gn


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--segment", type=float, default=2.0)
    args = ap.parse_args()
    lines = [
        "# Identification on synthetic logs",
        "",
        f"mecanum_mpc {__version__}, casadi {casadi.__version__}, {datetime.date.today()}, CPU: {cpu_model()}.",
        f"{args.runs} drawn robots per variant; 20 s at 50 Hz of random piecewise-constant torques (held 0.1-0.5 s, "
        "uniform within the torque limit); white noise on every state column (0.005 m, 0.005 m, 0.005 rad, "
        f"0.02 m/s, 0.02 m/s, 0.05 rad/s); all four parameters fitted from the default robot; segments of "
        f"{args.segment:g} s; 95 % intervals. z = log(fitted / true) / se(log): a calibrated covariance gives "
        "RMS(z) = 1.",
        "",
        "| variant | parameter | median abs. error | max abs. error | RMS z | 95 % interval covers | widened |",
        "|---|---|---|---|---|---|---|",
    ]
    times = []
    for variant in ("seed", "rigid_body"):
        errs, zs, covers, wide = ({n: [] for n in FOUR} for _ in range(4))
        for seed in range(args.runs):
            err, z, cover, elapsed, widened, _ = one(variant, seed, args.segment)
            times.append(elapsed)
            for n in FOUR:
                errs[n].append(abs(err[n]))
                zs[n].append(z[n])
                covers[n].append(cover[n])
                wide[n].append(widened[n])
        for n in FOUR:
            lines.append(f"| {variant} | {n} | {np.median(errs[n]):.2%} | {np.max(errs[n]):.2%} | "
                         f"{np.sqrt(np.mean(np.square(zs[n]))):.2f} | {sum(covers[n])} of {args.runs} | "
                         f"{sum(wide[n])} |")
        total = sum(sum(c) for c in covers.values())
        lines.append(f"| {variant} | all four | | | | {total} of {4 * args.runs} | {sum(sum(w) for w in wide.values())} |")
    lines += ["", "Coloured noise (seed variant): the 95 % intervals as reported (widened where the segments disagree "
              "more than white noise explains) against the Gauss-Newton ones alone.", "",
              "| parameter | median abs. error | widened | covers (reported) | covers (Gauss-Newton alone) |",
              "|---|---|---|---|---|"]
    counts = {n: [0, 0, 0] for n in FOUR}
    errors: dict[str, list[float]] = {n: [] for n in FOUR}
    for seed in range(args.runs):
        err, _, cover, _, widened, gn = one("seed", seed, args.segment, coloured=True)
        for n in FOUR:
            counts[n][0] += widened[n]
            counts[n][1] += cover[n]
            counts[n][2] += gn[n]
            errors[n].append(abs(err[n]))
    for n in FOUR:
        lines.append(f"| {n} | {np.median(errors[n]):.2%} | {counts[n][0]} of {args.runs} | {counts[n][1]} of "
                     f"{args.runs} | {counts[n][2]} of {args.runs} |")
    lines += ["", f"Run time of `identify` (20 s log, 1000 rows): median {np.median(times):.2f} s, "
                  f"max {np.max(times):.2f} s over {len(times)} runs (one process, the machine shared).", ""]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
