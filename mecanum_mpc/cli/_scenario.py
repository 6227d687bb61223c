"""What a run of `track` and `compare` faces besides its controller: the conditions of the scenario matrix
(measurement noise, actuation delay, a force disturbance, a plant whose parameters differ from the model's),
and how long it lasts when its reference ends in motion.

Every option of the scenario lives here, in :func:`add_options` and :func:`case_fields`, so that a new one is
one entry in each.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from ._common import UsageError, real_number

__all__ = ["PAST_END", "MOVING", "add_options", "case_fields", "conditions", "reference_end", "check_delay"]

#: How long a run goes on past the end of a reference that ends in motion, s (as the scenario matrix's runs do:
#: 23 s on references of 20 s), so that every controller faces the stop the reference makes there.
PAST_END = 3.0
#: A reference "ends in motion" when its speed just before its end exceeds this (m/s, or rad/s for the turn rate).
MOVING = 1e-3


def _numbers(name: str, counts: tuple[int, ...], what: str, nonnegative: bool = False) -> Any:
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be {what}") from None
        if len(values) not in counts or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be {what}")
        if nonnegative and any(v < 0 for v in values):
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be {what}, none negative")
        return values

    return parse


def _seconds(name: str) -> Any:
    return real_number(name, positive=False, what="a number of seconds >= 0")


def add_options(p: argparse.ArgumentParser) -> None:
    """The scenario's conditions (those of the comparison matrix, see benchmarks/compare_mpc_pi.py)."""
    p.add_argument("--noise", type=_numbers("noise", (1, 6), "one standard deviation or six (X m, Y m, theta rad, "
                                            "vx m/s, vy m/s, omega rad/s)", nonnegative=True), default=None,
                   help="white measurement noise on the state the controller sees: one standard deviation for all "
                        "six, or X,Y,THETA,VX,VY,OMEGA (the matrix's: 0.005,0.005,0.005,0.02,0.02,0.05)")
    p.add_argument("--delay", type=_seconds("delay"), default=None,
                   help="actuation delay, s: a multiple of every control period (the matrix's: 0.05)")
    p.add_argument("--disturbance", type=_numbers("disturbance", (5,), "START,LENGTH,FX,FY,T (s, s, N, N, N m)"),
                   default=None, metavar="START,LENGTH,FX,FY,T",
                   help="a force pulse on the plant in the global frame (the matrix's: 6,0.5,8,-8,0.5)")
    p.add_argument("--plant-params", type=Path, default=None, metavar="ROBOT.toml",
                   help="the plant's robot parameters, TOML, when they differ from the model the controllers use "
                        "(--params); default: the plant is the model")


def case_fields(args: argparse.Namespace, params: Any) -> dict[str, Any]:
    """The :class:`~mecanum_mpc.sweep.Case` fields of the conditions given (``params``: the controllers' robot)."""
    from ..params import RobotParams

    fields: dict[str, Any] = {}
    if args.noise is not None:
        fields["noise_std"] = args.noise[0] if len(args.noise) == 1 else tuple(args.noise)
    if args.delay:
        fields["delay"] = float(args.delay)
    if args.disturbance is not None:
        start, length = args.disturbance[:2]
        if length <= 0:
            raise UsageError(f"--disturbance: the pulse's length {length:g} s must be positive")
        fields["pulse"] = tuple(args.disturbance)
    if args.plant_params is not None:
        plant = RobotParams.from_toml(args.plant_params)
        if plant.torque_mapping != params.torque_mapping:
            raise UsageError(f"--plant-params {str(args.plant_params)!r} has torque_mapping "
                             f"{plant.torque_mapping.value!r}, the model {params.torque_mapping.value!r}: the plant "
                             "may differ in its numbers only")
        model, given = dataclasses.asdict(params), dataclasses.asdict(plant)
        fields["plant_scale"] = tuple((name, given[name] / model[name]) for name in model
                                      if isinstance(model[name], float) and given[name] != model[name])
    return fields


def check_delay(delay: float, periods: dict[str, float]) -> None:
    """Refuse a delay that is not a whole number of every controller's period (before any run)."""
    for name, period in periods.items():
        k = round(delay / period)
        if abs(delay / period - k) > 1e-6 * max(1.0, delay / period):
            raise UsageError(f"--delay {delay:g} s is not a multiple of the {name}'s control period {period:g} s")


def conditions(case: Any, plant_params_file: Path | None) -> dict[str, Any]:
    """The conditions of a run, for its JSON record and header."""
    return {
        "noise_std": case.noise_std if case.noise_std else None,
        "delay": case.delay or None,
        "disturbance": list(case.pulse) if case.pulse is not None else None,
        "plant_params": str(plant_params_file) if plant_params_file is not None else None,
        "plant_scale": dict(case.plant_scale) or None,
    }


def reference_end(reference: Any, duration: float | None, preview: float | None) -> tuple[float | None, str | None]:
    """A finite reference that ends in motion: the run's duration (``duration``, else :data:`PAST_END` past its
    end) and a line for stderr; else ``(duration, None)``. ``preview``: the MPC's horizon, s (None without one)."""
    t_end = getattr(reference, "t_end", None)
    if t_end is None:
        return duration, None
    before = reference.sample(float(t_end) - 1e-6)
    speed = float(math.hypot(*before.velocity_global[:2]))
    turn = abs(float(before.velocity_global[2]))
    if speed <= MOVING and turn <= MOVING:
        return duration, None
    motion = f"the reference ends in motion at t={t_end:g} s ({speed:.3g} m/s, {turn:.3g} rad/s) and then stops"
    if duration is None:
        return float(t_end) + PAST_END, (f"note: {motion}: the run goes on {PAST_END:g} s past its end, so that "
                                         "every controller faces the stop (--duration sets another length)")
    if preview is not None and t_end - preview < duration < t_end + PAST_END:
        return duration, (f"warning: {motion}: a run of {duration:g} s ends before the controllers have faced the "
                          f"stop, which the MPC's {preview:g} s preview already sees (a biased comparison); "
                          f"--duration {t_end + PAST_END:g} runs {PAST_END:g} s past it")
    return duration, None
