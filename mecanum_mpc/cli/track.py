"""`mecanum-mpc track` and `mecanum-mpc compare`: closed-loop runs of the MPC and the PI, their metrics, logs,
figures and animations.

Settings come from, in order of precedence: the command-line flags (``--horizon``, ``--dt``, ``--solver``,
``--pi-dt``), the ``--config`` file, the built-in defaults.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from ._common import (
    Outputs,
    RunFailed,
    UsageError,
    check_horizon,
    check_output,
    generated_solver,
    horizon,
    load_params,
    positive_float,
    progress_bar,
    write_json,
)
from ..control.base import BUDGET_STATUS
from . import _scenario
from ._report import format_header, format_table, format_verdict, run_metadata, run_warnings

__all__ = ["SOLVERS", "TRAJECTORY_CHOICES", "add_run_options", "add_parsers", "format_table", "log_paths", "run"]

SOLVERS = ("ipopt", "sqp", "fatrop", "rti")
TRAJECTORY_CHOICES = ("lemniscate", "circle", "square", "line", "s_curve", "fast_lemniscate")
RECORD_DT = 0.05
#: Runs of fewer control steps are warned about.
MIN_RUN_STEPS = 10

logger = logging.getLogger("mecanum_mpc.cli")


def _pose(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"x0 {text!r} must be X,Y,THETA (three numbers)") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"x0 {text!r} must be X,Y,THETA (three finite numbers)")
    return values


def _solver(text: str) -> str:
    if text in SOLVERS or (text.startswith("codegen:") and len(text) > len("codegen:")):
        return text
    raise argparse.ArgumentTypeError(f"solver {text!r} is not one of: {', '.join(SOLVERS)}, codegen:DIR")


def _trajectory(text: str) -> str:
    if text in TRAJECTORY_CHOICES:
        return text
    if Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"trajectory {text!r} is a directory, expected a trajectory file PATH.csv")
    if text.lower().endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(
        f"trajectory {text!r} is not one of: {', '.join(TRAJECTORY_CHOICES)}, or a PATH.csv"
    )


def add_run_options(p: argparse.ArgumentParser, with_controller: bool) -> None:
    """The options of a closed-loop run (``track``; ``compare`` has all but ``--controller``)."""
    if with_controller:
        p.add_argument("--controller", choices=("mpc", "pi"), default="mpc", help="controller (default mpc)")
    p.add_argument("--trajectory", type=_trajectory, default="lemniscate",
                   help=f"{', '.join(TRAJECTORY_CHOICES)} or PATH.csv (default lemniscate)")
    p.add_argument("--duration", type=positive_float("duration"), default=None,
                   help="simulated time, s (default 20, or a CSV's last time)")
    p.add_argument("--dt", type=positive_float("dt"), default=None,
                   help="MPC period, s (default 0.05; overrides the config's [ocp] dt)")
    p.add_argument("--pi-dt", type=positive_float("pi-dt"), default=None,
                   help="PI period, s (default 0.005; overrides the config's [pi] dt)")
    p.add_argument("--horizon", type=horizon, default=None,
                   help="MPC horizon N (default 20; overrides the config's [ocp] horizon)")
    p.add_argument("--solver", type=_solver, default=None,
                   help=f"MPC backend: {', '.join(SOLVERS)} or codegen:DIR (default rti; overrides the config's "
                   "[solver] name)")
    p.add_argument("--plant", choices=("seed", "rigid_body", "slip", "mujoco"), default="seed",
                   help="plant: a model variant; slip: rollers that slip beyond the friction limit; mujoco: the robot "
                   "with its rollers in MuJoCo (the mujoco extra); default seed")
    _scenario.add_options(p)
    p.add_argument("--x0", type=_pose, default=None,
                   help="absolute start pose X,Y,THETA at rest (default: reference start + (0.3, -0.3, 0.2))")
    p.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    p.add_argument("--config", type=Path, default=None,
                   help="controller configuration, TOML (mecanum-mpc config --default prints one); flags override it")
    p.add_argument("--json", type=Path, default=None, help="write the metrics and the run's settings as JSON")
    p.add_argument("--plot", type=Path, default=None, help="write a figure (PNG)")
    p.add_argument("--log", type=Path, default=None,
                   help="write the run's log, RUN.csv or RUN.npz, or a ROS 2 bag RUN.mcap, RUN.db3 or a new bag "
                        "folder RUN (compare: RUN-mpc.csv and RUN-pi.csv)")
    p.add_argument("--animate", type=Path, default=None,
                   help="write an animation, RUN.gif (or RUN.mp4 with ffmpeg on the PATH)")
    p.add_argument("--sensors", type=Path, default=None,
                   help="the robot's sensors, a TOML file with a [sensors] table (encoders, gyro, pose)")
    p.add_argument("--estimator", choices=("ekf", "mhe"), default=None,
                   help="run the controllers on this state estimator's estimate from --sensors")
    p.add_argument("--keep-going", action="store_true",
                   help="write the results even when a controller failed every control step (else: exit status 3, "
                   "nothing written)")


def add_parsers(sub: Any) -> None:
    """The ``track`` and ``compare`` subcommands."""
    track = sub.add_parser("track", help="run one controller on a trajectory and report its metrics")
    add_run_options(track, with_controller=True)
    track.set_defaults(handler=lambda args: run(args, [args.controller]))
    compare = sub.add_parser("compare", help="run the MPC and the PI on the same plant and compare them")
    add_run_options(compare, with_controller=False)
    compare.set_defaults(handler=lambda args: run(args, ["mpc", "pi"]))


def _record_dt(periods: Sequence[float]) -> float:
    """0.05 s when it is a multiple of every control period, else the longest period."""
    def divides(base: float, value: float) -> bool:
        k = round(value / base)
        return k >= 1 and abs(value / base - k) < 1e-6 * max(1.0, value / base)

    for candidate in (RECORD_DT, max(periods)):
        if all(divides(p, candidate) for p in periods):
            return candidate
    raise UsageError(
        "control periods " + ", ".join(f"{p:g} s" for p in periods)
        + " have no common recording period: make the longest a multiple of the others"
    )


def _cases(args: argparse.Namespace, controllers: Sequence[str], config: Any) -> tuple[list[Any], list[str]]:
    """One Case a controller (the config file's settings, the flags over them), and the notes on the scenario
    (``note: ...`` or ``warning: ...``) that the command prints once its runs are done."""
    from ..sweep import Case, build_reference

    _check_flags(args, controllers)
    params = load_params(args.params)
    if args.trajectory.lower().endswith(".csv") and not Path(args.trajectory).is_file():
        raise UsageError(f"trajectory file {args.trajectory!r} does not exist")
    fields = config.case_fields() if config is not None else {}
    flags = {"horizon": args.horizon, "mpc_dt": args.dt, "solver": args.solver, "pi_dt": args.pi_dt}
    fields.update({k: v for k, v in flags.items() if v is not None})
    if "mpc" in controllers and str(fields.get("solver", "")).startswith("codegen:"):
        fields, params = _for_generated(args, fields, params, config)
    defaults = Case()
    periods = {c: fields.get("mpc_dt", defaults.mpc_dt) if c == "mpc" else fields.get("pi_dt", defaults.pi_dt)
               for c in controllers}
    conditions = _scenario.case_fields(args, params)
    if conditions.get("delay"):
        _scenario.check_delay(conditions["delay"], periods)
    preview = (fields.get("horizon", defaults.horizon) * periods["mpc"]) if "mpc" in periods else None
    duration, note = _scenario.reference_end(build_reference(args.trajectory), args.duration, preview)
    common = dict(trajectory=args.trajectory, duration=duration, params=params, plant_variant=args.plant,
                  x0=args.x0, record_dt=_record_dt(list(periods.values())), **_sensing(args))
    cases = [Case(controller=c, **common, **conditions, **fields) for c in controllers]
    _check_scenario(args, cases)
    return cases, [note] if note else []


#: The flags of one controller only: given to a run without that controller, they are refused.
CONTROLLER_FLAGS = {"mpc": (("solver", "--solver"), ("horizon", "--horizon"), ("dt", "--dt")),
                    "pi": (("pi_dt", "--pi-dt"),)}


def _check_flags(args: argparse.Namespace, controllers: Sequence[str]) -> None:
    """Refuse flags that apply to no controller of the run (``track --controller pi --horizon 50``)."""
    for owner, flags in CONTROLLER_FLAGS.items():
        given = [f"{flag} {getattr(args, name)}" for name, flag in flags if getattr(args, name) is not None]
        if given and owner not in controllers:
            raise UsageError(f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to the {owner}, not "
                             f"to --controller {controllers[0]}: drop {'it' if len(given) == 1 else 'them'} or use "
                             f"--controller {owner}")


def _sensing(args: argparse.Namespace) -> dict[str, Any]:
    """The case fields of ``--sensors`` and ``--estimator``."""
    from ..sensing import Sensors

    if args.estimator is not None and args.sensors is None:
        raise UsageError(f"--estimator {args.estimator} needs --sensors FILE.toml (the sensors it estimates from)")
    if args.sensors is None:
        return {}
    return {"sensors": Sensors.from_toml(args.sensors), "state_estimator": args.estimator}


def _for_generated(args: argparse.Namespace, fields: dict[str, Any], params: Any,
                   config: Any) -> tuple[dict[str, Any], Any]:
    """The case fields and the robot of a run of a generated solver. Its problem is fixed: ``--horizon`` and
    ``--dt`` must be the compiled ones, and the configuration must agree with it. The robot is ``--params`` (set
    as the solver's run-time parameters, the plant's too), else the one it was generated for."""
    from ..config import checked_controller
    from ..params import RobotParams
    from ..sweep import Case, Options

    manifest = generated_solver(Path(fields["solver"].split(":", 1)[1]), args.horizon, args.dt)
    if args.params is None:
        params = RobotParams(**manifest["params"], torque_mapping=manifest["torque_mapping"])
    elif params.torque_mapping.value != manifest["torque_mapping"]:
        raise UsageError(f"--params {str(args.params)!r} has torque_mapping {params.torque_mapping.value!r}; the "
                         f"solver {fields['solver']} was generated for {manifest['torque_mapping']!r}")
    fields = {**fields, "horizon": int(manifest["horizon"]), "mpc_dt": float(manifest["dt"]),
              "ocp_options": Options(), "mpc_options": Options(),
              "disturbance_observer": manifest.get("disturbance_observer")}
    if config is not None:
        solver = checked_controller(Case(controller="mpc", solver=fields["solver"], params=params,
                                         horizon=fields["horizon"], mpc_dt=fields["mpc_dt"],
                                         disturbance_observer=fields["disturbance_observer"]))
        generated = getattr(solver, "ocp")  # the generated problem, rebuilt from the solver's manifest
        flags = {k: v for k, v in (("horizon", args.horizon), ("dt", args.dt)) if v is not None}
        conflicts = config.generated_conflicts(generated, observer=fields["disturbance_observer"], **flags)
        if conflicts:
            raise UsageError(f"{config.source}: --solver {fields['solver']} runs the problem it was generated for; "
                             f"the configuration differs: {'; '.join(conflicts)}")
    return fields, params


def _check_scenario(args: argparse.Namespace, cases: Sequence[Any]) -> None:
    """Refuse, before anything is built or allocated, a control period the robot cannot be controlled at, a run
    without a control step, a start far outside anything physical and a run too large to record; warn (stderr) of
    coarse periods and of runs of fewer than :data:`MIN_RUN_STEPS` control steps."""
    from ..control.base import check_period, check_plausible
    from ..sim import check_run_size
    from ..sweep import case_size

    if args.x0 is not None:
        check_plausible(args.x0, cases[0].params, "--x0")
    for case in cases:
        if case.controller == "mpc" and not case.solver.startswith("codegen:"):
            check_horizon(case.horizon)
    sizes = [case_size(c, _keeps_predictions(args, c)) for c in cases]
    warnings = []
    for case, size in zip(cases, sizes):
        period = case.mpc_dt if case.controller == "mpc" else case.pi_dt
        flag = "--dt" if case.controller == "mpc" else "--pi-dt"
        warnings.append(check_period(period, case.params, f"{case.controller} control period ({flag})"))
        if size.steps == 0:
            raise UsageError(f"a run of {size.duration:g} s has no control step of the {case.controller}'s "
                             f"{period:g} s: make --duration longer")
        if size.steps < MIN_RUN_STEPS:
            warnings.append(f"the {case.controller} run has {size.steps} control steps: its metrics rest on few "
                            "samples")
    check_run_size(*sizes)
    for warning in filter(None, warnings):
        sys.stderr.write(f"mecanum-mpc: warning: {warning}\n")


def _check_mujoco(cases: Sequence[Any]) -> None:
    """MuJoCo installed, and every control period a multiple of its timestep, before any run."""
    from .mujoco_model import require_mujoco

    timestep = require_mujoco().MujocoOptions().timestep
    for case in cases:
        period = case.mpc_dt if case.controller == "mpc" else case.pi_dt
        k = round(period / timestep)
        if k < 1 or abs(period / timestep - k) > 1e-6 * max(1.0, period / timestep):
            flag = "--dt" if case.controller == "mpc" else "--pi-dt"
            raise UsageError(f"{flag} {period:g} s: on the mujoco plant a control period must be a multiple of "
                             f"its timestep {timestep:g} s")


def _keeps_predictions(args: argparse.Namespace, case: Any) -> bool:
    return args.animate is not None and case.controller == "mpc"  # the animation shows the MPC's plan


def log_paths(path: Path | None, controllers: Sequence[str]) -> dict[str, Path]:
    """Where each run's log goes: ``path`` for one run; for several, the controller's name before the suffix
    (run.csv: run-mpc.csv, run-pi.csv)."""
    if path is None:
        return {}
    if len(controllers) == 1:
        return {controllers[0]: path}
    return {c: path.with_name(f"{path.stem}-{c}{path.suffix}") for c in controllers}


def _declare_outputs(args: argparse.Namespace, controllers: Sequence[str], out: Any) -> dict[str, Path]:
    """Declare every output in ``out`` (:class:`~._common.Outputs`), refusing unwritable ones and two outputs on
    one path before any work; returns the log paths."""
    out.inputs(trajectory=args.trajectory if str(args.trajectory).lower().endswith(".csv") else None,
               params=args.params, config=args.config, plant_params=args.plant_params)
    out.add("json", args.json)
    out.add("plot", args.plot)
    logs = log_paths(args.log, controllers)
    for name, path in logs.items():
        if path.suffix.lower() not in (".csv", ".npz", ".mcap", ".db3", ""):
            raise UsageError(f"--log {str(args.log)!r} must end in .csv or .npz, or .mcap or .db3 for a ROS 2 bag "
                             "(no suffix: a bag folder)")
        if path.suffix == "" and path.exists():
            raise UsageError(f"--log {str(path)!r} already exists (a bag folder is written new)")
        if path.suffix.lower() in (".mcap", ".db3", ""):
            from ..bags import require

            require()  # a missing optional package is refused before the run, not after it
        if path.suffix == "":  # a bag folder: its writer makes it whole under a scratch name, never over another
            check_output(path, "log")
            continue
        out.add("log", path, None if path == args.log else f"--log {str(args.log)!r} (the {name}'s log "
                f"{str(path)!r})")
    if args.animate is not None:
        from ..animation import check_writable  # matplotlib loads only for a run that draws

        check_writable(args.animate)
        out.add("animate", args.animate)
    return logs


# -- commands -------------------------------------------------------------------------------------
def run(args: argparse.Namespace, controllers: Sequence[str]) -> int:
    """Run each controller on the same plant; write what was asked for; print the settings and the table."""
    from .. import logs, metrics
    from ..config import checked_controller, load
    from ..sweep import case_size, simulate_case

    with Outputs() as out:
        log_files = _declare_outputs(args, controllers, out)
        config = load(args.config) if args.config is not None else None
        cases, notes = _cases(args, controllers, config)
        if args.plant == "mujoco":
            _check_mujoco(cases)
        results, summaries, metas = {}, {}, {}
        for case in cases:
            try:
                controller = checked_controller(case, config)  # built once here; the run reuses it
            except MemoryError as exc:  # a generated solver whose mmpc_create finds too little memory
                raise UsageError(f"--solver {case.solver}: the solver cannot be created here ({exc}): generate it "
                                 "with a shorter --horizon") from None
            size = case_size(case, _keeps_predictions(args, case))
            logger.info("%s run: %d control steps of %g s", case.controller, size.steps, size.control_dt)
            start = time.perf_counter()
            with progress_bar(args, f"{case.controller} run") as bar:
                res = simulate_case(case, keep_predictions=_keeps_predictions(args, case), progress=bar)
            logger.info("%s ran in %.1f s", case.controller, time.perf_counter() - start)
            # a step whose budget ran out applied its best input: a degraded step, not a failed one
            failed = res.failures - res.info.status_counts().get(BUDGET_STATUS, 0)
            if failed == res.t_u.size and res.t_u.size and not args.keep_going:
                counts = ", ".join(f"{status}: {n}" for status, n in res.info.status_counts().items())
                raise RunFailed(f"the {case.controller} failed every one of its {res.t_u.size} control steps "
                                f"({counts}); nothing written (--keep-going writes the results anyway)")
            results[case.controller] = res
            metas[case.controller] = {**run_metadata(case, controller, args.params, args.config),
                                      "duration": float(res.t[-1]),
                                      "conditions": _scenario.conditions(case, args.plant_params)}
            warned = run_warnings(res, case.controller, case.plant_params)
            for line in warned:
                sys.stderr.write(f"mecanum-mpc: warning: {line}\n")
            summaries[case.controller] = {**metrics.summarize(res), "controller": case.controller,
                                          "solver": case.solver if case.controller == "mpc" else None,
                                          "warnings": warned, "meta": metas[case.controller]}
        for note in notes:
            sys.stderr.write(f"mecanum-mpc: {note}\n")
        first = results[controllers[0]]
        if args.json is not None:
            write_json(out.staged(args.json), summaries if len(controllers) > 1 else summaries[controllers[0]])
        for name, path in log_files.items():
            robot = next(case.params for case in cases if case.controller == name)
            target = path if path.suffix == "" else out.staged(path)  # a bag folder is written whole by its writer
            logs.write_log(logs.from_result(results[name], meta=metas[name]), target, params=robot)
        if args.plot is not None:
            from .. import plotting

            fig = plotting.comparison_figure(results) if len(controllers) > 1 else plotting.run_figure(first)
            plotting.save_figure(fig, out.staged(args.plot))
        if args.animate is not None:
            from ..animation import animate

            with progress_bar(args, "animation", unit="frame") as bar:
                animate(results if len(results) > 1 else first, out.staged(args.animate), cases[0].params,
                        progress=bar)
        out.commit()
    # printed last: a reader that stops early (``| head``) cannot cost a file
    print(format_header(first, metas))
    print(format_table(summaries))
    if len(summaries) > 1:
        print(format_verdict(summaries))
    return 0
