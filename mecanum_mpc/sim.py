"""The closed loop: any Controller against a plant model, with noise, disturbances and delay."""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, Protocol, overload, runtime_checkable

import casadi as ca
import numpy as np

from . import kinematics
from ._util import all_finite, bind, integer, nonnegative, positive
from .control.base import Controller, StepInfo, check_plausible, implausible, state_limits
from .estimation import Estimator
from .model import MecanumModel
from .runsize import (DEFAULT_MEMORY_LIMIT, MAX_STEPS, MEMORY_SHARE, RunSize, _multiple,  # noqa: F401
                      check_run_size, memory_limit, run_size)
from ._registry import make_plant, plant_names, register_plant
from .params import RobotParams
from .plants import SlipPlant, plant_name
from .sensing import Sensors
from .sensing.rig import SensedPlant, sensed_bytes

if TYPE_CHECKING:
    from .sensing import Reading
    from .trajectory import Trajectory

__all__ = ["simulate", "SimResult", "StepRecord", "force_pulse", "RunSize", "run_size", "check_run_size",
           "memory_limit", "MAX_STEPS", "Plant", "ModelPlant", "compiled_step", "register_plant", "make_plant", "plant_names"]

logger = logging.getLogger(__name__)

#: A disturbance: time (s) -> external wrench [Fx, Fy, T] in the global frame (N, N, N m).
Disturbance = Callable[[float], Any]
#: A progress report: (control steps done, total control steps).
Progress = Callable[[int, int], None]
#: How many progress reports a run makes at most (plus the final one), and the most steps between two.
PROGRESS_REPORTS = 100
PROGRESS_EVERY = 1000
class StepRecord(Sequence[StepInfo]):
    """The :class:`StepInfo` of every control step, stored column-wise in preallocated arrays.

    Indexing gives a :class:`StepInfo`; the arrays ``success``, ``iterations``, ``solve_time_s``,
    ``fallback``, ``clamped``, ``budget_used`` (each (m,)), ``status`` (list of m str) and ``x_pred``
    ((m, N + 1, 6) or None) give the columns.
    """

    def __init__(self, m: int, keep_predictions: bool = True) -> None:
        self._m = m
        self.keep_predictions = keep_predictions
        self.success = np.zeros(m, dtype=bool)
        self.iterations = np.zeros(m, dtype=np.int64)
        self.solve_time_s = np.zeros(m)
        self.fallback = np.zeros(m, dtype=bool)
        self.clamped = np.zeros(m, dtype=bool)
        self.budget_used = np.zeros(m)
        self._status_code = np.zeros(m, dtype=np.int32)
        self._status_names: list[str] = []
        self._status_index: dict[str, int] = {}
        self.x_pred: np.ndarray | None = None

    def record(self, j: int, info: StepInfo) -> None:
        self.success[j] = bool(info.success)
        self.iterations[j] = int(info.iterations)
        self.solve_time_s[j] = float(info.solve_time_s)
        self.fallback[j] = bool(info.fallback)
        self.clamped[j] = bool(info.clamped)
        self.budget_used[j] = float(getattr(info, "budget_used", 0.0))
        code = self._status_index.get(info.status)
        if code is None:
            code = self._status_index[info.status] = len(self._status_names)
            self._status_names.append(info.status)
        self._status_code[j] = code
        if self.keep_predictions and info.x_pred is not None:
            xp = np.asarray(info.x_pred, dtype=float)
            if self.x_pred is None:
                self.x_pred = np.full((self._m, *xp.shape), np.nan)
            if xp.shape == self.x_pred.shape[1:]:
                self.x_pred[j] = xp

    def columns(self) -> tuple[np.ndarray, ...]:
        """The preallocated column arrays."""
        return (self.success, self.iterations, self.solve_time_s, self.fallback, self.clamped, self.budget_used,
                self._status_code)

    @property
    def status(self) -> list[str]:
        return [self._status_names[c] for c in self._status_code]

    def status_counts(self) -> dict[str, int]:
        """How often each status occurred."""
        counts = np.bincount(self._status_code, minlength=len(self._status_names))
        return {name: int(c) for name, c in zip(self._status_names, counts) if c}

    def __len__(self) -> int:
        return self._m

    @overload
    def __getitem__(self, j: int) -> StepInfo: ...

    @overload
    def __getitem__(self, j: slice) -> list[StepInfo]: ...

    def __getitem__(self, j: int | slice) -> StepInfo | list[StepInfo]:
        if isinstance(j, slice):
            return [self[i] for i in range(*j.indices(self._m))]
        if j < 0:
            j += self._m
        if not 0 <= j < self._m:
            raise IndexError(j)
        x_pred = None
        if self.x_pred is not None and not np.isnan(self.x_pred[j, 0, 0]):
            x_pred = self.x_pred[j]
        return StepInfo(
            success=bool(self.success[j]),
            status=self._status_names[self._status_code[j]] if self._status_names else "",
            iterations=int(self.iterations[j]),
            solve_time_s=float(self.solve_time_s[j]),
            x_pred=x_pred,
            fallback=bool(self.fallback[j]),
            clamped=bool(self.clamped[j]),
            budget_used=float(self.budget_used[j]),
        )

    def __iter__(self) -> Iterator[StepInfo]:
        for j in range(self._m):
            yield self[j]


@dataclasses.dataclass
class SimResult:
    """A closed-loop run.

    On the recorded grid (every ``dt``): ``t`` (n+1,), ``x`` (n+1, 6) the true plant state,
    ``reference`` (n+1, 6) the reference state [pose, robot-frame velocity], ``wheel_speeds``
    (n+1, 4) rad/s. On the control grid (every ``control_dt``): ``t_u`` (m,), ``u`` (m, 4) the
    commanded torques, ``u_applied`` (m, 4) the torques the plant received (after the delay),
    ``x_measured`` (m, 6) the state the controller was given (after noise and the measurement hook),
    ``reference_u`` (m, 6) the reference state at each control time, ``wheel_speeds_u`` (m, 4) the
    plant's wheel speeds when each command was computed, ``info`` (m StepInfo), ``step_time_s`` (m,) the wall
    time of each ``controller.step`` call as the simulator measures it (the same clock for every controller,
    where ``info.solve_time_s`` is the controller's own account: a generated solver's C clock, for one).
    ``failures`` counts unsuccessful steps, ``fallbacks`` and ``clamps`` the steps where the controller fell
    back or its final clamp acted. ``torque_max`` and ``wheel_speed_max`` are the plant's limits.
    """

    t: np.ndarray
    x: np.ndarray
    reference: np.ndarray
    wheel_speeds: np.ndarray
    t_u: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    wheel_speeds_u: np.ndarray
    info: StepRecord
    failures: int
    fallbacks: int
    clamps: int
    dt: float
    control_dt: float
    torque_max: float
    wheel_speed_max: float
    controller: str = ""
    trajectory: str = ""
    plant_variant: str = ""
    x_measured: np.ndarray | None = None
    reference_u: np.ndarray | None = None
    step_time_s: np.ndarray | None = None
    # with sensors and an estimator (see :func:`simulate`): on the control grid, the true state ``x_true_u``
    # (m, 6), the estimate ``x_estimated`` (m, 6) the controller was given and its covariance
    # ``estimate_covariance`` (m, 6, 6); the raw streams ``sensor_log`` (every reading made, in order); the
    # estimator's ``rejected`` counts (reason -> count).
    x_true_u: np.ndarray | None = None
    x_estimated: np.ndarray | None = None
    estimate_covariance: np.ndarray | None = None
    sensor_log: "list[Reading] | None" = None
    rejected: dict[str, int] | None = None
    estimator: str = ""


@runtime_checkable
class Plant(Protocol):
    """What :func:`simulate` runs a controller against: a robot stepped one control period at a time.

    ``params`` gives the limits the run reports (``torque_max``, ``wheel_speed_max``) and ``name`` the plant's
    label in results. :meth:`reset` starts the plant at ``x0`` (6,) for a control period ``dt`` (s);
    :meth:`step` holds the wheel torques ``u`` (4,) N m and the world-frame wrench [Fx, Fy, T] over one period
    (zero-order hold; the plant integrates at whatever rate it likes inside) and returns the new state (6,);
    :meth:`wheel_speeds` gives the wheel speeds (4,) rad/s now. The model plant is :class:`ModelPlant`; a
    physics engine's plant lives in a room above this one and may register a name (:func:`register_plant`).
    """

    params: RobotParams
    name: str

    def reset(self, x0: np.ndarray, dt: float) -> None: ...

    def step(self, u: np.ndarray, wrench: np.ndarray) -> np.ndarray: ...

    def wheel_speeds(self) -> np.ndarray: ...


#: The model plants' steps compiled to C, by the model's fingerprint and the substeps (:func:`compiled_step`).
_COMPILED: dict[tuple[str, int], Any] = {}


def compiled_step(model: MecanumModel, substeps: int) -> Any:
    """The model plant's step ``(x, u, d, h) -> x_next`` of ``model.discretize(None, steps=substeps,
    disturbance=True)`` compiled to C, for any period h: the operations of ``discretize(h, ...)`` in the same order
    (the same numbers, bit for bit), about twenty times faster than casadi's virtual machine. Built once per process
    and model (a fraction of a second, in a temporary directory removed right after; the library stays loaded);
    ValueError without a C compiler."""
    key = (model.fingerprint(), int(substeps))
    if key not in _COMPILED:
        from .control.nmpc._casadi import jit_options  # the NMPC's compiler options (and its error without one)

        F = model.discretize(None, steps=substeps, disturbance=True)
        directory = tempfile.mkdtemp(prefix="mecanum_mpc_plant_")
        try:
            options = jit_options(directory)
            options["jit_options"]["flags"] = ["-O1"]  # as fast as -O2 on this code, compiled in half the time
            args = [F.sx_in(i) for i in range(F.n_in())]
            _COMPILED[key] = ca.Function(F.name(), args, F.call(args), F.name_in(), F.name_out(), options)
        finally:
            shutil.rmtree(directory, ignore_errors=True)
    return _COMPILED[key]


class ModelPlant:
    """A :class:`~mecanum_mpc.model.MecanumModel` as a :class:`Plant`: ``substeps`` RK4 steps a control period
    (``compiled``: evaluated by :func:`compiled_step`, the same numbers faster)."""

    def __init__(self, model: MecanumModel, substeps: int = 10, compiled: bool = False) -> None:
        self.model = model
        self.params = model.params
        self.name = model.variant.value
        self.substeps = integer(substeps, "substeps", 1)
        self.compiled = bool(compiled)
        self._J = kinematics.inverse_kinematics_matrix(model.params)
        self._step: Any = None
        self._built: tuple[float, int] | None = None
        self._x = np.zeros(6)
        # the step's arguments and result, evaluated in place (a casadi call through Python converts every
        # argument: most of a step's cost)
        self._args = [np.zeros(6), np.zeros(4), np.zeros(3)]
        self._h = np.zeros(1)  # the period, an argument of the compiled step
        self._next = np.zeros(6)

    def reset(self, x0: np.ndarray, dt: float) -> None:
        if self._built != (dt, self.substeps):  # built once per period and substeps, before the loop
            if self.compiled:
                self._h[0] = dt
                F, args = compiled_step(self.model, self.substeps), [*self._args, self._h]
            else:
                F, args = self.model.discretize(dt, steps=self.substeps, disturbance=True), self._args
            self._step = bind(F, args, [self._next])  # (buffer, evaluate): the buffer must stay alive
            self._built = (dt, self.substeps)
        self._x = np.array(x0, dtype=float)

    def step(self, u: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        x, uu, d = self._args
        x[:], uu[:], d[:] = self._x, u, wrench
        self._step[1]()
        self._x = self._next.copy()
        return self._x

    def wheel_speeds(self) -> np.ndarray:
        return np.asarray(self._J @ self._x[3:6])


def _model_plant(variant: str) -> Any:
    def build(params: RobotParams) -> MecanumModel:
        return MecanumModel(params, variant)

    return build


for _variant in ("seed", "rigid_body"):
    register_plant(_variant, _model_plant(_variant))
register_plant("slip", SlipPlant)


def _wheels(J: np.ndarray, x: np.ndarray, sensed: Any, generic: Any) -> np.ndarray:
    """The wheel speeds now (4,) rad/s: the plant's own when it has them, else the kinematics of its state."""
    if sensed is not None:
        return np.asarray(sensed.wheel_speeds())
    if generic is not None:
        return np.asarray(generic.wheel_speeds())
    return np.asarray(J @ x[3:6])



def force_pulse(
    start: float, duration: float, wrench: Sequence[float] = (5.0, 0.0, 0.0)
) -> Callable[[float], np.ndarray]:
    """A disturbance: the global-frame wrench ``wrench`` [Fx N, Fy N, T N m] during [start, start + duration)."""
    w = np.asarray(wrench, dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wrench={wrench!r} must be 3 finite numbers [Fx, Fy, T]")
    if not (math.isfinite(start) and math.isfinite(duration)) or duration <= 0:
        raise ValueError(f"force pulse start={start!r}, duration={duration!r}: need finite values, duration > 0")
    zero = np.zeros(3)

    def disturbance(t: float) -> np.ndarray:
        return w if start <= t < start + duration else zero

    return disturbance


def _check_reference(t: np.ndarray, states: np.ndarray, limits: np.ndarray) -> None:
    """ValueError at the first recorded time where the reference state is not finite or far outside anything
    physical."""
    bad = np.flatnonzero(np.any(~(np.abs(states) <= limits), axis=1))
    if bad.size:
        k = int(bad[0])
        why = implausible(states[k], limits)
        raise ValueError(f"the reference at t={t[k]:g} s: {why}")


class _EstimateRecord:
    """The true state, the estimate and its covariance at every control step."""

    def __init__(self, m: int) -> None:
        self.x_true = np.zeros((m, 6))
        self.x = np.zeros((m, 6))
        self.P = np.zeros((m, 6, 6))

    def record(self, j: int, x_true: np.ndarray, estimate: Any) -> np.ndarray:
        self.x_true[j] = x_true
        self.x[j] = estimate.x
        self.P[j] = estimate.covariance
        return np.asarray(estimate.x, dtype=float).copy()


def simulate(
    controller: Controller,
    reference: "Trajectory",
    x0: Any,
    duration: float = 20.0,
    dt: float = 0.05,
    plant: MecanumModel | SlipPlant | Plant | str | None = None,
    substeps: int = 10,
    keep_predictions: bool = True,
    *,
    noise_std: float | Sequence[float] = 0.0,
    disturbance: Disturbance | None = None,
    delay: float = 0.0,
    measurement: Callable[[float, np.ndarray], np.ndarray] | None = None,
    seed: int | None = 0,
    progress: Progress | None = None,
    max_steps: int = MAX_STEPS,
    max_memory: int | None = None,
    sensors: Sensors | None = None,
    estimator: Estimator | None = None,
    compiled_plant: bool = False,
) -> SimResult:
    """Run ``controller`` in closed loop on ``plant`` along ``reference``.

    The controller is stepped every ``controller.dt`` seconds and its torques are held (zero-order
    hold) over the period, integrated by ``substeps`` RK4 steps of the plant. The state is recorded
    every ``dt``, which must be an integer multiple of ``controller.dt``.

    Parameters
    ----------
    controller : Controller
    reference : Trajectory
    x0 : array_like, shape (6,) (or a pose (3,), at rest)
        Initial plant state.
    duration : float
        Simulated time, s; the run records ``n = floor(duration / dt)`` intervals.
    dt : float
        Recording period, s.
    plant : MecanumModel, SlipPlant, Plant or str, optional
        The simulated robot (default: the controller's model). It may differ from the
        controller's in parameters and variant; a :class:`~mecanum_mpc.plants.SlipPlant`'s wheels slip. Another
        :class:`Plant` object (e.g. :class:`mecanum_mpc.mujoco.MujocoPlant`) is stepped as it is; a name
        (``"seed"``, ``"rigid_body"``, ``"slip"``, ``"mujoco"``: :func:`plant_names`) builds that plant with the
        controller's parameters.
    substeps : int
        RK4 steps per control period (of a model plant).
    keep_predictions : bool
        Keep each step's predicted trajectory (``info[j].x_pred``); off saves memory in long runs.
    noise_std : float or (6,) array
        Standard deviation of white Gaussian noise added to the measured state.
    disturbance : callable, optional
        t -> external wrench [Fx, Fy, T] in the global frame, held over each control period
        (see :func:`force_pulse`).
    delay : float
        Actuation delay, s (an integer multiple of ``controller.dt``); the plant receives zero
        torque until the first command arrives.
    measurement : callable, optional
        (t, x_measured) -> x passed to the controller, applied after the noise (fault injection).
    seed : int or None
        Seed of the noise generator.
    progress : callable, optional
        Called as ``progress(steps_done, total_steps)`` about every hundredth of the run (and at least every
        1000 steps) and once at its end (e.g. to drive a progress bar; the simulator itself never prints).
    max_steps, max_memory : int, optional
        The run is refused (ValueError, before anything is allocated) beyond ``max_steps`` control steps
        (:data:`MAX_STEPS`) or when its record needs more than ``max_memory`` bytes (default:
        :func:`memory_limit`); see :func:`check_run_size`.
    sensors : Sensors, optional
        The robot's sensors: their streams are made from the plant at each sensor's own times (the plant is
        integrated to each sample time, in steps of at most a ``substeps``-th of the control period) and kept in
        ``sensor_log``.
    estimator : Estimator, optional
        With ``sensors``: before each control step the estimator gets the readings that arrived since the
        previous one and the torques applied since, and the controller gets its estimate instead of the true state
        (``noise_std`` must be 0: the sensors' own noise applies). The result keeps the true and the estimated
        state.
    compiled_plant : bool
        Evaluate a model plant's RK4 (a MecanumModel without sensors) compiled to C (:func:`compiled_step`: the same
        states, bit for bit, about twenty times faster; needs a C compiler, ValueError without one).

    Raises
    ------
    ValueError
        Bad arguments; an x0 that is not finite or far outside anything physical, or a reference that is
        (:func:`~mecanum_mpc.control.base.state_limits`); a run too large to record.
    """
    if not isinstance(controller, Controller):
        raise ValueError(f"controller={controller!r} does not implement reset/step/dt/model")
    if not isinstance(compiled_plant, (bool, np.bool_)):
        raise ValueError(f"compiled_plant={compiled_plant!r} must be a bool")
    ctrl_dt = positive(controller.dt, "controller.dt", "s")
    size = run_size(duration, dt, ctrl_dt, int(getattr(controller, "horizon", 0) or 0), keep_predictions)
    if isinstance(sensors, Sensors):  # the streams' readings, and the estimate and its covariance a step
        size = dataclasses.replace(size, nbytes=size.nbytes + sensed_bytes(sensors, size.duration, size.steps,
                                                                            estimator is not None))
    check_run_size(size, max_steps=max_steps, max_memory=max_memory)
    dt = float(dt)
    substeps = integer(substeps, "substeps", 1)
    ratio = int(round(dt / ctrl_dt))
    delay_steps = _multiple(nonnegative(delay, "delay", "s"), ctrl_dt, "delay")
    noise = np.broadcast_to(np.asarray(noise_std, dtype=float), (6,)).copy()
    if not np.all(np.isfinite(noise)) or np.any(noise < 0):
        raise ValueError(f"noise_std={noise_std!r} must be non-negative and finite")
    plant = controller.model if plant is None else plant
    if isinstance(plant, str):
        plant = make_plant(plant, controller.model.params)
    if not isinstance(plant, (MecanumModel, SlipPlant, Plant)):
        raise ValueError(f"plant={plant!r} must be a MecanumModel, a SlipPlant, a Plant or one of: "
                         f"{', '.join(plant_names())}")
    generic = None if isinstance(plant, (MecanumModel, SlipPlant)) else plant  # a plant of its own (MuJoCo's)
    model = plant if isinstance(plant, (MecanumModel, SlipPlant)) else None
    if sensors is not None and not isinstance(sensors, Sensors):
        raise ValueError(f"sensors={sensors!r} must be a Sensors")
    if sensors is not None and generic is not None:
        raise ValueError(f"sensors need a model plant (seed, rigid_body, slip), not plant {generic.name!r}")
    if estimator is not None and not isinstance(estimator, Estimator):
        raise ValueError(f"estimator={estimator!r} does not implement reset/update")
    if estimator is not None and sensors is None:
        raise ValueError("an estimator needs sensors: simulate(..., sensors=Sensors(...), estimator=...)")
    if estimator is not None and np.any(noise):
        raise ValueError(f"noise_std={noise_std!r} with an estimator: the sensors' own noise applies (give 0)")
    x0 = check_plausible(x0, plant.params, "x0")

    n, m = size.samples - 1, size.steps
    sensed = SensedPlant(model, sensors, ctrl_dt, substeps) if model is not None and (
        sensors is not None or isinstance(model, SlipPlant)) else None
    step_plant: ModelPlant | None = None
    if sensed is None and generic is None:
        assert isinstance(plant, MecanumModel)
        step_plant = ModelPlant(plant, substeps, compiled_plant)  # the same RK4, evaluated in place
        step_plant.reset(x0, ctrl_dt)
    J = kinematics.inverse_kinematics_matrix(plant.params)
    rng = np.random.default_rng(seed)
    zero_wrench = np.zeros(3)

    # The whole record is allocated, and its pages written, before the first step: a long run's memory does
    # not grow as it fills (benchmarks/soak.py measures that).
    t_rec = np.arange(n + 1) * dt
    ref = reference.sample(t_rec).state
    _check_reference(t_rec, ref, state_limits(plant.params))
    x_rec = np.zeros((n + 1, 6))
    w_rec = np.zeros((n + 1, 4))
    t_u = np.arange(m) * ctrl_dt
    u_cmd = np.zeros((m, 4))
    u_app = np.zeros((m, 4))
    w_u = np.zeros((m, 4))
    x_seen = np.zeros((m, 6))
    step_time = np.zeros(m)
    record = StepRecord(m, keep_predictions)
    for arr in (x_rec, w_rec, u_cmd, u_app, w_u, x_seen, step_time, *record.columns()):
        arr.fill(0)
    ref_u = reference.sample(t_u).state if m else np.zeros((0, 6))
    pending = [np.zeros(4)] * delay_steps
    report_every = max(1, min(m // PROGRESS_REPORTS, PROGRESS_EVERY))
    next_report = report_every if progress is not None else m + 1  # one comparison a step when there is none

    estimated = _EstimateRecord(m) if estimator is not None else None
    wheel_loops = bool(getattr(controller, "takes_wheel_speeds", False)) and sensors is not None and (
        sensors.encoders is not None)
    controller.reset(x0)
    if sensed is not None:
        sensed.start(x0)
    if generic is not None:
        generic.reset(x0, ctrl_dt)
    if estimator is not None:
        estimator.reset(x0, 0.0)
    x = x0.copy()
    noisy = bool(np.any(noise))
    checked = measurement is not None or estimated is not None  # else x_meas is x, a (6,) array
    step = controller.step
    for j in range(m):
        t = float(t_u[j])
        if step_plant is not None:
            np.matmul(J, x[3:6], out=w_u[j])
        else:
            w_u[j] = _wheels(J, x, sensed, generic)
        if j % ratio == 0:
            x_rec[j // ratio] = x
            w_rec[j // ratio] = w_u[j]
        if estimated is not None:
            assert sensed is not None and estimator is not None
            x_meas = estimated.record(j, x, estimator.update(t, sensed.delivered(t, t_u[j - 1] if j else None,
                                                                                  u_app[j - 1] if j else None)))
        else:
            x_meas = x + noise * rng.standard_normal(6) if noisy else x.copy()
        if measurement is not None:
            x_meas = np.asarray(measurement(t, x_meas), dtype=float)
        if checked:
            x_seen[j] = x_meas if np.shape(x_meas) == (6,) else np.nan  # a bad hook: the controller says so
        else:
            x_seen[j] = x_meas
        started = time.perf_counter()
        if estimated is not None and wheel_loops:  # the PI's wheel loops on the encoders' speeds
            assert sensed is not None
            pi_step: Any = controller.step
            out = pi_step(t, x_meas, reference, wheel_speeds=sensed.encoder_speeds(J @ x_meas[3:6]))
        else:
            out = step(t, x_meas, reference)
        step_time[j] = time.perf_counter() - started
        u = np.asarray(out.u, dtype=float).ravel()
        if u.shape != (4,) or not all_finite(u):
            raise RuntimeError(f"controller {type(controller).__name__} returned u={u!r} at t={t}: need 4 finite torques")
        u_cmd[j] = u
        record.record(j, out.info)
        if delay_steps:
            pending.append(u)
            u = pending.pop(0)
        u_app[j] = u
        d = zero_wrench if disturbance is None else np.asarray(disturbance(t), dtype=float)
        if step_plant is not None:
            x = step_plant.step(u, d)
        elif generic is not None:
            x = np.asarray(generic.step(u, d), dtype=float).ravel()
        else:
            assert sensed is not None
            x = sensed.advance(t, ctrl_dt, u, d)
        if not all_finite(x):
            raise RuntimeError(f"the plant state became non-finite at t={t + ctrl_dt}: {x.tolist()}")
        if j + 1 >= next_report:
            assert progress is not None
            progress(j + 1, m)
            next_report += report_every
    if progress is not None and m % report_every:
        progress(m, m)
    x_rec[n] = x
    w_rec[n] = _wheels(J, x, sensed, generic)

    failures = int(np.count_nonzero(~record.success))
    result = SimResult(
        t=t_rec,
        x=x_rec,
        reference=ref,
        wheel_speeds=w_rec,
        t_u=t_u,
        u=u_cmd,
        u_applied=u_app,
        wheel_speeds_u=w_u,
        info=record,
        failures=failures,
        fallbacks=int(np.count_nonzero(record.fallback)),
        clamps=int(np.count_nonzero(record.clamped)),
        dt=dt,
        control_dt=ctrl_dt,
        torque_max=plant.params.torque_max,
        wheel_speed_max=plant.params.wheel_speed_max,
        controller=str(getattr(controller, "name", type(controller).__name__)),
        trajectory=str(getattr(reference, "name", "")),
        plant_variant=plant_name(model) if model is not None else str(getattr(generic, "name", "")),
        x_measured=x_seen,
        reference_u=ref_u,
        step_time_s=step_time,
    )
    if sensed is not None and sensed.streams is not None:
        result.sensor_log = sensed.streams.log
    if estimated is not None:
        assert estimator is not None
        result.x_true_u, result.x_estimated, result.estimate_covariance = estimated.x_true, estimated.x, estimated.P
        result.rejected = dict(estimator.rejected)
        result.estimator = str(getattr(estimator, "name", type(estimator).__name__))
    if failures:
        logger.info("%d of %d control steps failed (%s)", failures, m, record.status_counts())
    return result
