"""Scenario matrices and Monte Carlo runs, on any ``concurrent.futures.Executor``.

A :class:`Case` is a description (plain data, picklable): which controller, which trajectory,
which plant and which condition. :func:`run_case` builds everything in the worker and returns the
run's metrics, so a case can go to a process pool, a ``dask.distributed`` cluster
(``client.get_executor()``) or anything with ``submit(fn, *args) -> Future``::

    from concurrent.futures import ProcessPoolExecutor
    from mecanum_mpc import sweep
    cases = sweep.matrix(["lemniscate", "circle"], ["nominal", "noise"], ["mpc", "pi"])
    with ProcessPoolExecutor(2) as pool:
        rows = sweep.run(cases, executor=pool)

    from dask.distributed import Client, LocalCluster      # the same cases on a cluster
    with LocalCluster(n_workers=2, processes=True) as cluster, Client(cluster) as client:
        rows = sweep.run(cases, executor=client.get_executor())

Results come back in the order of the cases and do not depend on the executor or the number of
workers (each case is seeded); only the solve-time fields differ between runs.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ._util import ProgressBar, integer, positive
from .control.base import Controller
from .estimation import make_estimator
from .model import MecanumModel
from .params import RobotParams
from .sensing import Sensors, realistic

__all__ = [
    "Case",
    "CONDITIONS",
    "SENSING_CONDITIONS",
    "EXTRA_CONDITIONS",
    "TRAJECTORIES",
    "build_controller",
    "build_reference",
    "run_case",
    "case_row",
    "simulate_case",
    "case_size",
    "run",
    "matrix",
    "monte_carlo",
    "Options",
    "ProgressBar",
]

#: Trajectories of the comparison matrix; "fast_lemniscate" runs near the wheel-speed limit.
TRAJECTORIES: tuple[str, ...] = ("lemniscate", "circle", "square", "fast_lemniscate", "s_curve")

#: Conditions of the comparison matrix: changes applied to a :class:`Case`.
CONDITIONS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "rigid_body_plant": {"plant_variant": "rigid_body"},
    "mass+30%_inertia-20%": {"plant_scale": (("mass", 1.3), ("inertia", 0.8))},
    "noise": {"noise_std": (0.005, 0.005, 0.005, 0.02, 0.02, 0.05)},
    "force_pulse": {"pulse": (6.0, 0.5, 8.0, -8.0, 0.5)},
    "delay_0.05s": {"delay": 0.05},
    "delay_0.05s_compensated": {"delay": 0.05, "compensate_delay": True},
}

#: The state estimators a case can run its controller through.
STATE_ESTIMATORS: tuple[str, ...] = ("ekf", "mhe")

#: The sensing axis of the matrix: the full state (as every condition above), the realistic sensor suite through the
#: EKF (:func:`~mecanum_mpc.sensing.realistic`), and the same on the slip plant. ``matrix`` takes these names too.
SENSING_CONDITIONS: dict[str, dict[str, Any]] = {
    "full_state": {},
    "realistic_sensing": {"sensors": realistic(), "state_estimator": "ekf"},
    "realistic_sensing_slip": {"sensors": realistic(), "state_estimator": "ekf", "plant_variant": "slip"},
}

#: Conditions whose plant needs an optional extra (``mujoco_plant``: ``mecanum_mpc[mujoco]``): :func:`matrix`
#: runs them when asked for by name; they are not in its default.
EXTRA_CONDITIONS: dict[str, dict[str, Any]] = {
    "mujoco_plant": {"plant_variant": "mujoco"},
}

#: Offset of the default start from the reference's first pose: (+0.3 m, -0.3 m, +0.2 rad).
DEFAULT_X0_OFFSET = (0.3, -0.3, 0.2)


class Options(tuple[tuple[str, Any], ...]):
    """Keyword arguments frozen as sorted ``(name, value)`` pairs: hashable and picklable, so a :class:`Case`
    can carry them. Mappings inside become :class:`Options`, sequences and arrays nested tuples.

    ``Options.of({"Q": [1, 2], "osqp_settings": {"eps_abs": 1e-8}})``; ``.to_dict()`` gives the mapping back
    (with mappings restored, sequences as tuples).
    """

    @classmethod
    def of(cls, mapping: Mapping[str, Any] | None = None) -> "Options":
        return cls(sorted((str(k), _freeze(v)) for k, v in (mapping or {}).items()))

    def to_dict(self) -> dict[str, Any]:
        return {k: v.to_dict() if isinstance(v, Options) else v for k, v in self}


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return Options.of(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_freeze(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value))
    return value


@dataclasses.dataclass(frozen=True)
class Case:
    """One closed-loop run, described as data.

    Parameters
    ----------
    controller : {"mpc", "pi"}
    solver : str
        The MPC backend ("ipopt", "sqp", "fatrop", "rti") or "codegen:DIR" for a generated solver.
    trajectory : str
        A builder name (see :func:`build_reference`) or the path of a CSV file.
    duration : float or None
        Simulated time, s; None: 20 s, or a CSV's last time.
    mpc_dt, pi_dt : float
        Control periods of the MPC and the PI, s.
    horizon : int
        MPC horizon N.
    params : RobotParams
        The robot the controller assumes (a generated solver's run-time parameters are set to it) and, unless
        ``plant_scale`` changes it, the plant.
    model_variant : {"seed", "rigid_body"}
    plant_variant : str
        A plant name of :func:`~mecanum_mpc.sim.plant_names`: ``"seed"``, ``"rigid_body"``, ``"mujoco"``.
    plant_scale : tuple of (field, factor)
        The plant's parameters are the controller's with these fields scaled (model mismatch).
    x0 : (X, Y, theta) or None
        Absolute start pose at rest; None: the reference's first pose + ``DEFAULT_X0_OFFSET``.
    noise_std : float or 6 floats
        Measurement noise standard deviation.
    pulse : (start s, duration s, Fx N, Fy N, T N m) or None
        A global-frame force pulse.
    delay : float
        Actuation delay, s.
    compensate_delay : bool
        Wrap the controller in :class:`~mecanum_mpc.control.base.DelayCompensation` for ``delay``.
    record_dt : float
        Recording period, s.
    seed : int
        Seed of the noise.
    label : str
        Free text carried into the results (e.g. the condition's name).
    disturbance_observer : float in (0, 1] or None
        The NMPC's disturbance-observer gain (offset-free MPC, see :class:`~mecanum_mpc.control.nmpc.NMPC`);
        None: none. A generated solver's ``horizon``, ``mpc_dt`` and observer are the ones it was generated with:
        the case must state them (checked when the solver is loaded).
    estimator : {"rls"} or None
        Adaptive MPC: the NMPC's online parameter estimator (``NMPC(..., estimator="rls")``; a generated solver
        is wrapped in :class:`~mecanum_mpc.control.nmpc.Adaptive`). None: fixed parameters.
    ocp_options : Options
        Further :class:`~mecanum_mpc.control.nmpc.TrackingOCP` keywords (weights, slacks, substeps; not
        ``horizon``, ``dt``). Python NMPC only.
    mpc_options : Options
        Further :class:`~mecanum_mpc.control.nmpc.NMPC` keywords (``qp_solver``, ``rti_iterations``, option
        mappings; not ``solver``, ``disturbance_observer``). Python NMPC only.
    pi_options : Options
        Further :class:`~mecanum_mpc.control.pi.CascadedPI` keywords (not ``dt``); ``gains``, a mapping of
        :class:`~mecanum_mpc.control.pi.PIGains` fields, replaces those of the default gains.
    sensors : Sensors or None
        The robot's sensors (:mod:`mecanum_mpc.sensing`); None: the controller is given the state.
    state_estimator : {"ekf", "mhe"} or None
        With ``sensors``: the controller runs on this estimator's estimate (:mod:`mecanum_mpc.estimation`).
    compiled_plant : bool
        A model plant's RK4 compiled to C (``simulate(..., compiled_plant=True)``: the same run, faster).

    ``plant_variant="slip"`` simulates a :class:`~mecanum_mpc.plants.SlipPlant` of the plant's parameters.
    """

    controller: str = "mpc"
    solver: str = "rti"
    trajectory: str = "lemniscate"
    duration: float | None = None
    mpc_dt: float = 0.05
    pi_dt: float = 0.005
    horizon: int = 20
    params: RobotParams = dataclasses.field(default_factory=RobotParams)
    model_variant: str = "seed"
    plant_variant: str = "seed"
    plant_scale: tuple[tuple[str, float], ...] = ()
    x0: tuple[float, float, float] | None = None
    noise_std: float | tuple[float, ...] = 0.0
    pulse: tuple[float, float, float, float, float] | None = None
    delay: float = 0.0
    compensate_delay: bool = False
    record_dt: float = 0.05
    seed: int = 0
    label: str = ""
    disturbance_observer: float | None = None
    estimator: str | None = None
    ocp_options: Options = Options()
    mpc_options: Options = Options()
    pi_options: Options = Options()
    sensors: Sensors | None = None
    state_estimator: str | None = None
    compiled_plant: bool = False

    def __post_init__(self) -> None:
        if self.controller not in ("mpc", "pi"):
            raise ValueError(f"controller={self.controller!r} is not one of: mpc, pi")
        for name in ("mpc_dt", "pi_dt", "record_dt"):
            positive(getattr(self, name), name, "s")
        if self.duration is not None:
            positive(self.duration, "duration", "s")
        integer(self.horizon, "horizon", 1)
        if self.x0 is not None:
            if len(self.x0) != 3 or not all(math.isfinite(float(v)) for v in self.x0):
                raise ValueError(f"x0={self.x0!r} must be 3 finite numbers X,Y,THETA")
        if self.estimator not in (None, "rls"):
            raise ValueError(f"estimator={self.estimator!r} is not one of: None, 'rls'")
        if self.state_estimator not in (None, *STATE_ESTIMATORS):
            raise ValueError(f"state_estimator={self.state_estimator!r} is not one of: None, "
                             + ", ".join(repr(e) for e in STATE_ESTIMATORS))
        if self.sensors is not None and not isinstance(self.sensors, Sensors):
            raise ValueError(f"sensors={self.sensors!r} must be a Sensors or None")
        if self.state_estimator is not None and self.sensors is None:
            raise ValueError(f"state_estimator={self.state_estimator!r} needs sensors")
        for name in ("ocp_options", "mpc_options", "pi_options"):
            value = getattr(self, name)
            if not isinstance(value, Options):
                object.__setattr__(self, name, Options.of(value))
        if self.estimator is not None and "estimator" in self.mpc_options.to_dict():
            raise ValueError("the estimator is given twice: as Case.estimator and in mpc_options")
        if self.solver.startswith("codegen:"):
            for name in ("ocp_options", "mpc_options"):
                if getattr(self, name):
                    raise ValueError(f"{name} is an option of the Python NMPC: a generated solver's problem and "
                                     "solver are fixed when it is generated")
        for field, factor in self.plant_scale:
            if field not in dataclasses.asdict(self.params) or not (factor > 0 and math.isfinite(factor)):
                raise ValueError(f"plant_scale entry ({field!r}, {factor!r}) needs a parameter name and a positive factor")

    @property
    def plant_params(self) -> RobotParams:
        """The plant's parameters (the controller's, scaled by ``plant_scale``)."""
        if not self.plant_scale:
            return self.params
        return self.params.replace(**{f: getattr(self.params, f) * k for f, k in self.plant_scale})

    def describe(self) -> dict[str, Any]:
        """The case's fields as plain values (for result tables)."""
        return {
            "label": self.label,
            "controller": self.controller,
            "disturbance_observer": self.disturbance_observer if self.controller == "mpc" else None,
            "estimator": self.estimator if self.controller == "mpc" else None,
            "solver": self.solver if self.controller == "mpc" else "",
            "trajectory": self.trajectory,
            "plant_variant": self.plant_variant,
            "plant_scale": dict(self.plant_scale),
            "seed": self.seed,
            "sensors": self.sensors is not None,
            "state_estimator": self.state_estimator,
        }


# -- building blocks, cached per process (build once, call many) ----------------------------------
def build_reference(name: str) -> Any:
    """A trajectory by builder name, "fast_lemniscate", or a CSV path (see :mod:`.trajectory`)."""
    from . import trajectory

    if name == "fast_lemniscate":
        # period 12 s: following the path exactly needs 44 rad/s at the wheels, 10 % above the limit
        return trajectory.lemniscate(period=12.0).with_name("fast_lemniscate")
    if name.lower().endswith(".csv") or os.sep in name:
        return trajectory.from_csv(name)
    return trajectory.get(name)


@functools.lru_cache(maxsize=16)
def _cached_controller(
    kind: str,
    solver: str,
    horizon: int,
    dt: float,
    params: RobotParams,
    variant: str,
    disturbance_observer: float | None = None,
    estimator: str | None = None,
    ocp_options: Options = Options(),
    mpc_options: Options = Options(),
    pi_options: Options = Options(),
) -> Controller:
    model = MecanumModel(params, variant)
    if kind == "pi":
        from .control.pi import CascadedPI, default_gains

        kwargs = pi_options.to_dict()
        if "gains" in kwargs:
            kwargs["gains"] = default_gains(model, dt).replace(**kwargs["gains"])
        return CascadedPI(model, dt=dt, **kwargs)
    if solver.startswith("codegen:"):
        from . import codegen

        compiled = codegen.load(solver.split(":", 1)[1])
        given = (compiled.horizon, compiled.dt, compiled.disturbance_observer)
        if given[0] != horizon or not math.isclose(given[1], dt, rel_tol=1e-12) or given[2] != disturbance_observer:
            raise ValueError(
                f"{solver} was generated for horizon={given[0]}, dt={given[1]:g} s, disturbance_observer={given[2]}; "
                f"the case asks for horizon={horizon}, dt={dt:g} s, disturbance_observer={disturbance_observer}"
            )
        compiled.set_params(params)  # the robot the case's controller assumes, as for the Python NMPC
        if estimator is None:
            return compiled
        from .control.nmpc import Adaptive

        return Adaptive(compiled, estimator)
    from .control.nmpc import NMPC, TrackingOCP

    ocp = TrackingOCP(model, horizon=horizon, dt=dt, **ocp_options.to_dict())
    return NMPC(ocp, solver=solver, disturbance_observer=disturbance_observer, estimator=estimator,
                **mpc_options.to_dict())


def build_controller(case: Case) -> Controller:
    """The case's controller; built once per process and reused (``reset`` starts each run)."""
    dt = case.mpc_dt if case.controller == "mpc" else case.pi_dt
    return _cached_controller(
        case.controller,
        case.solver,
        case.horizon,
        float(dt),
        case.params,
        case.model_variant,
        case.disturbance_observer,
        case.estimator if case.controller == "mpc" else None,
        case.ocp_options if case.controller == "mpc" else Options(),
        case.mpc_options if case.controller == "mpc" else Options(),
        case.pi_options if case.controller == "pi" else Options(),
    )


@functools.lru_cache(maxsize=16)
def _model_plant(variant: str, params: RobotParams) -> MecanumModel:
    """A model plant (no state of its own): built once per process, with its discretization."""
    return MecanumModel(params, variant)


def _plant(variant: str, params: RobotParams) -> Any:
    """The case's plant: the model plants ("seed", "rigid_body") from the cache, any other made anew (it may keep
    state: the slip plant's wheels, MuJoCo's data)."""
    if variant in ("seed", "rigid_body"):
        return _model_plant(variant, params)
    from .sim import make_plant

    return make_plant(variant, params)


def _initial_state(case: Case, reference: Any) -> np.ndarray:
    if case.x0 is not None:
        pose = np.asarray(case.x0, dtype=float)
    else:
        pose = reference.sample(0.0).pose + np.asarray(DEFAULT_X0_OFFSET)
    return np.concatenate([pose, np.zeros(3)])


def _duration(case: Case, reference: Any) -> float:
    """The case's duration; by default 20 s, or a CSV trajectory's last time."""
    if case.duration is not None:
        return float(case.duration)
    t_end = getattr(reference, "t_end", None)
    if case.trajectory.lower().endswith(".csv") and t_end is not None:
        return float(t_end)
    return 20.0


def case_size(case: Case, keep_predictions: bool = False) -> Any:
    """The :class:`~mecanum_mpc.sim.RunSize` of the case's record, known before anything is built or allocated
    (check it with :func:`~mecanum_mpc.sim.check_run_size`)."""
    from .sim import run_size

    dt = case.mpc_dt if case.controller == "mpc" else case.pi_dt
    horizon = case.horizon if case.controller == "mpc" else 0
    duration = _duration(case, build_reference(case.trajectory))
    return run_size(duration, case.record_dt, dt, horizon, keep_predictions)


def simulate_case(
    case: Case, keep_predictions: bool = False, progress: Callable[[int, int], None] | None = None
) -> Any:
    """Run one case and return its :class:`~mecanum_mpc.sim.SimResult` (``progress``: see :func:`~.sim.simulate`)."""
    from .sim import force_pulse, simulate

    reference = build_reference(case.trajectory)
    controller = build_controller(case)
    if case.compensate_delay:
        from .control.base import DelayCompensation

        controller = DelayCompensation(controller, case.delay)
    plant = _plant(case.plant_variant, case.plant_params)
    estimator = None
    if case.state_estimator is not None:
        assert case.sensors is not None
        estimator = make_estimator(case.state_estimator, MecanumModel(case.params, case.model_variant), case.sensors)
    disturbance = None
    if case.pulse is not None:
        start, length, fx, fy, tz = case.pulse
        disturbance = force_pulse(start, length, (fx, fy, tz))
    return simulate(
        controller,
        reference,
        _initial_state(case, reference),
        duration=_duration(case, reference),
        dt=case.record_dt,
        plant=plant,
        keep_predictions=keep_predictions,
        noise_std=case.noise_std,
        disturbance=disturbance,
        delay=case.delay,
        seed=case.seed,
        progress=progress,
        sensors=case.sensors,
        estimator=estimator,
        compiled_plant=case.compiled_plant,
    )


def run_case(case: Case) -> dict[str, Any]:
    """Run one case; its description merged with :func:`~mecanum_mpc.metrics.summarize`."""
    return case_row(case, simulate_case(case))


def case_row(case: Case, result: Any) -> dict[str, Any]:
    """The row of :func:`run_case` for the case's run ``result`` (a :class:`~mecanum_mpc.sim.SimResult`)."""
    from .metrics import summarize

    row = case.describe()
    row.update(summarize(result))
    row["controller"] = case.controller
    return row


# -- many cases -------------------------------------------------------------------------------------
def run(
    cases: Iterable[Case],
    executor: concurrent.futures.Executor | Any | None = None,
    progress: Callable[[int, int], None] | bool | None = None,
    fn: Callable[[Case], Any] = run_case,
) -> list[Any]:
    """Run every case and return ``fn(case)`` for each, in the order of ``cases``.

    Parameters
    ----------
    cases : iterable of Case
    executor : Executor, optional
        Anything with ``submit(fn, case) -> Future``: a ``ProcessPoolExecutor`` (the default, with
        one worker per core), a ``ThreadPoolExecutor``, ``dask.distributed.Client.get_executor()``.
        The default pool is shut down on return; a given executor is left open.
    progress : callable or bool, optional
        Called as ``progress(done, total)`` as cases finish; True: a :class:`ProgressBar` (tqdm, on stderr,
        shown after 2 s when stderr is a terminal). Default: nothing is shown.
    fn : callable
        What to run per case (picklable for process pools); default :func:`run_case`.
    """
    cases = list(cases)
    for c in cases:
        if not isinstance(c, Case):
            raise ValueError(f"{c!r} is not a sweep.Case")
    if progress is True:
        progress = ProgressBar("cases", unit="case")
    report = progress if callable(progress) else None
    own = executor is None
    if own:
        executor = concurrent.futures.ProcessPoolExecutor(max_workers=min(len(cases), os.cpu_count() or 1) or 1)
    assert executor is not None
    try:
        futures = [executor.submit(fn, c) for c in cases]
        index = {id(f): i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(cases)
        done = 0
        for f in concurrent.futures.as_completed(futures):
            results[index[id(f)]] = f.result()
            done += 1
            if report is not None:
                report(done, len(cases))
        return results
    finally:
        if own:
            executor.shutdown()


def matrix(
    trajectories: Sequence[str] = TRAJECTORIES,
    conditions: Sequence[str] = tuple(CONDITIONS),
    controllers: Sequence[str] = ("mpc", "pi"),
    **common: Any,
) -> list[Case]:
    """The scenario matrix: every trajectory x condition x controller, each a :class:`Case`.

    A condition is a name of :data:`CONDITIONS` or of :data:`SENSING_CONDITIONS`. ``common`` fields (e.g.
    ``duration=10.0``, ``solver="rti"``) apply to every case.
    """
    table = {**CONDITIONS, **SENSING_CONDITIONS, **EXTRA_CONDITIONS}
    cases = []
    for traj in trajectories:
        for cond in conditions:
            if cond not in table:
                raise ValueError(f"condition {cond!r} is not one of: {', '.join(table)}")
            for ctrl in controllers:
                fields = {**common, **table[cond]}
                cases.append(Case(controller=ctrl, trajectory=traj, label=cond, **fields))
    return cases


def monte_carlo(
    base: Case,
    n: int,
    spread: float = 0.3,
    fields: Sequence[str] = ("mass", "inertia", "viscous_friction", "rotational_friction"),
    seed: int = 0,
) -> list[Case]:
    """``n`` copies of ``base`` whose plant parameters are scaled by factors drawn uniformly from
    [1 - spread, 1 + spread] (seeded), each with its own noise seed."""
    integer(n, "n", 1)
    if not 0 <= spread < 1:
        raise ValueError(f"spread={spread!r} must be in [0, 1)")
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        factors = rng.uniform(1 - spread, 1 + spread, size=len(fields))
        scale = tuple((f, float(k)) for f, k in zip(fields, factors))
        cases.append(dataclasses.replace(base, plant_scale=scale, seed=int(seed * 100003 + i), label=f"mc{i}"))
    return cases

