"""`mecanum-mpc identify`: robot parameters from a run log or a ROS 2 bag, written as a TOML file that ``--params``
reads."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

from .._util import atomic_write
from ._bag import add_bag_options, read_run
from ._common import UsageError, check_output, load_params, positive_float, write_json

__all__ = ["add_parser", "run"]

logger = logging.getLogger("mecanum_mpc.cli")


def add_parser(sub: Any) -> None:
    """The ``identify`` subcommand."""
    p = sub.add_parser("identify", help="fit mass, inertia and frictions to a run log")
    p.add_argument("log", type=Path, metavar="LOG",
                   help="run log, .csv or .npz (t,x,y,theta,vx,vy,omega,T1..T4), a sensor log (.npz: T1..T4 and the "
                        "encoder, gyro and pose streams: fitted from them), or a ROS 2 bag (.mcap, .db3, folder)")
    p.add_argument("--variant", choices=("seed", "rigid_body"), default="seed", help="model to fit (default seed)")
    p.add_argument("--known", type=Path, default=None,
                   help="robot TOML: the values of the parameters not fitted (default: the robot the log records; "
                        "without either, refused unless --assume-reference)")
    p.add_argument("--assume-reference", action="store_true",
                   help="take the parameters not fitted from the reference robot when neither --known nor the log "
                        "gives them (the wheel radius and half length scale the fitted mass and inertia)")
    p.add_argument("--fit", default="mass,inertia,viscous_friction,rotational_friction",
                   help="comma-separated parameters to fit (default: all four)")
    p.add_argument("--segment", type=positive_float("segment"), default=2.0,
                   help="multiple-shooting segment length, s (default 2)")
    p.add_argument("--out", type=Path, required=True, help="write the fitted robot as TOML")
    p.add_argument("--plot", type=Path, default=None, help="write measured vs predicted velocities (PNG)")
    p.add_argument("--json", type=Path, default=None, help="write the fit (values, errors, intervals) as JSON")
    add_bag_options(p)
    p.set_defaults(handler=run)


def known_robot(args: argparse.Namespace, log: Any) -> tuple[Any, str, list[str]]:
    """(robot, where it came from, warnings): ``--known``, else the log's record, else (with
    ``--assume-reference``) the reference robot; without any of them a UsageError."""
    from ..identify.record import differences, recorded_robot
    from ..params import RobotParams

    recorded = recorded_robot(log)
    if args.known is not None:
        known = RobotParams.from_toml(args.known)
        notes = []
        if recorded is not None:  # the fields the file leaves out come from the log's record, not the reference
            given = set(_toml_keys(args.known))
            known = recorded.replace(**{name: getattr(known, name) for name in given})
        if recorded is not None and differences(known, recorded):
            notes.append(f"--known {args.known} and the robot {log.source} records differ "
                         f"({'; '.join(differences(known, recorded))}): --known is used")
        return known, f"--known {args.known}", notes
    if recorded is not None:
        return recorded, f"the robot {log.source} records", []
    if args.assume_reference:
        ref = RobotParams()
        return ref, "the reference robot (--assume-reference)", [
            f"assumed the reference robot's wheel_radius {ref.wheel_radius:g} m and half_length {ref.half_length:g} m: "
            "the fitted mass and viscous friction scale with 1/wheel_radius, the inertia and rotational friction with "
            "half_length/wheel_radius, and the intervals do not include that"]
    raise UsageError(
        f"{log.source} records no robot (no 'params' in its meta) and --known is not given: the parameters not "
        "fitted (wheel_radius, half_length, the limits, any not in --fit) would be guesses, and a wrong wheel radius "
        "or half length biases the fitted mass and inertia; give --known ROBOT.toml, or --assume-reference to take "
        "the reference robot's"
    )


def _toml_keys(path: Path) -> list[str]:
    """The field names a robot TOML sets (at its top level or in a ``[robot]`` table)."""
    from .._util import read_toml

    data = read_toml(path, "parameter file")
    if set(data) == {"robot"} and isinstance(data["robot"], dict):
        data = data["robot"]
    return list(data)


def run(args: argparse.Namespace) -> int:
    """Identify, write the TOML (and the figure and JSON when asked), then print the table."""
    from ..identify import identify
    from ..logs import SensorLog, load_log

    for path, what in ((args.out, "out"), (args.plot, "plot"), (args.json, "json")):
        check_output(path, what)
    if args.out.suffix.lower() != ".toml":
        raise UsageError(f"--out {str(args.out)!r} must end in .toml")
    fit = [name.strip() for name in args.fit.split(",") if name.strip()]
    log = read_run(args, args.log, None if args.known is None else load_params(args.known))
    if isinstance(log, Path):  # a CSV or NPZ log, or a sensor log (a bag is read by read_run with its topic names)
        log = load_log(log)
    known, known_text, notes = known_robot(args, log)
    plant = log.meta.get("plant")
    if plant in ("seed", "rigid_body") and plant != args.variant:
        notes.append(f"{log.source} records a {plant} plant; fitting the {args.variant} model (--variant {plant} "
                     "fits the other)")
    if not isinstance(log, SensorLog) and log.meta.get("state_estimator"):
        notes.append(f"the states of {log.source} are the {log.meta['state_estimator']} estimate, made with the "
                     "model's parameters, so the fit leans toward them; write the log as .npz to keep the raw "
                     "sensor streams, which identify then fits instead")
    start = time.perf_counter()
    result = identify(log, variant=args.variant, fit=fit, known=known, segment=args.segment)
    logger.info("identified in %.2f s", time.perf_counter() - start)
    figure = None
    if args.plot is not None:
        figure = result.figure()  # before any file is written: a failure here leaves nothing behind
    text = result.params.to_toml()

    def write_toml(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")

    atomic_write(args.out, write_toml)
    if figure is not None:
        from ..plotting import save_figure

        save_figure(figure, args.plot)
    if args.json is not None:
        write_json(args.json, result.to_dict() | {"known_source": known_text})
    for note in notes + list(result.warnings):
        sys.stderr.write(f"mecanum-mpc: warning: {note}\n")
    # printed last: a reader that stops early (``| head``) cannot cost a file
    if isinstance(log, SensorLog):
        print(f"{result.source}: sensor streams ({', '.join(result.sensed['sensors'])}) over "
              f"{log.t[-1] - log.t[0]:.3g} s, {result.variant} model, {result.segment_starts.shape[0]} segments")
    else:
        print(f"{result.source}: {result.t.shape[0]} rows, {result.t[-1] - result.t[0]:.3g} s, "
              f"{result.variant} model, {result.segment_starts.shape[0]} segments")
    print(f"parameters not fitted from {known_text}")
    print(result.summary())
    print(f"wrote {args.out}")
    return 0
