"""The Controller protocol every controller follows, its step records, and the Feedforward controller."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from .._util import Choice, bind, integer, positive
from ..kinematics import global_to_local, inverse_kinematics_matrix

if TYPE_CHECKING:
    from ..model import MecanumModel
    from ..params import RobotParams
    from ..trajectory import Trajectory

__all__ = [
    "Controller",
    "ControlOutput",
    "StepInfo",
    "StepBudget",
    "BUDGET_STATUS",
    "Feedforward",
    "interval_inverse_dynamics",
    "DelayCompensation",
    "check_state",
    "clamp_torques",
    "state_limits",
    "implausible",
    "check_plausible",
    "POSITION_LIMIT",
    "SPEED_FACTOR",
    "fastest_time_constant",
    "check_period",
    "STEPS_PER_TIME_CONSTANT",
    "STEP_FAILURES",
    "braking_function",
    "scale_to_limit",
]

#: |X|, |Y| (m) and |theta| (rad) beyond this are far outside anything a robot drives: refused, never solved for.
POSITION_LIMIT = 1e6
#: Velocities beyond this multiple of the largest each one can have at the wheel-speed limit are refused too.
SPEED_FACTOR = 100.0
#: Control steps per fastest mechanical time constant below which a period is warned about: the usual rule for
#: digital control, which samples a system several times per time constant.
STEPS_PER_TIME_CONSTANT = 10
#: Exceptions a control step turns into a failed step (a status, a safe input, a WARNING with the traceback):
#: what a numerical solver interface raises when it cannot solve (CasADi's and OSQP's RuntimeError, arithmetic
#: errors, a singular matrix). Any other exception (TypeError, AttributeError, IndexError, KeyError, a plain
#: ValueError, ...) is a programming error and propagates (docs/limits.md, "Exceptions in a control step").
STEP_FAILURES: tuple[type[BaseException], ...] = (RuntimeError, ArithmeticError, np.linalg.LinAlgError)
_STATE_NAMES = (("X", "m"), ("Y", "m"), ("theta", "rad"), ("vx", "m/s"), ("vy", "m/s"), ("omega", "rad/s"))


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What happened in one control step.

    Attributes
    ----------
    success : bool
        The controller computed its input as designed (a converged solve, for an optimizer).
    status : str
        The solver's or controller's status text.
    iterations : int
        Solver iterations (0 for controllers without any).
    solve_time_s : float
        Wall time of the step's computation, s.
    x_pred : ndarray, shape (N + 1, 6), or None
        The predicted state trajectory, for predictive controllers.
    fallback : bool
        A safe fallback input was applied instead of the computed one.
    clamped : bool
        The final clamp to the torque limits changed the input by more than 1e-9 N m.
    budget_used : float
        The larger of the fractions of the step's iteration budget and of its deadline the step used (0 without
        a :class:`StepBudget`; >= 1 when it ran out, the status then being ``"budget_exhausted"``).
    """

    success: bool
    status: str
    iterations: int = 0
    solve_time_s: float = 0.0
    x_pred: np.ndarray | None = None
    fallback: bool = False
    clamped: bool = False
    budget_used: float = 0.0


#: The status of a step whose budget ran out before its problem was solved (never a success).
BUDGET_STATUS = "budget_exhausted"


@dataclasses.dataclass(frozen=True)
class StepBudget:
    """A bound on one control step's work, stated before it runs: at most ``iterations`` QP iterations over the
    whole step (every solve of every round) and a ``deadline`` (s) on the step's own clock, checked between QP
    solves. None: no bound of that kind.

    When it binds, the step returns the best input it has (docs/codegen.md: a primal-feasible trajectory when
    there is one, else the last completed solve's, within the torque limits) with the status
    :data:`BUDGET_STATUS`, and the next step continues from it.
    """

    iterations: int | None = None
    deadline: float | None = None

    def __post_init__(self) -> None:
        if self.iterations is not None:
            object.__setattr__(self, "iterations", integer(self.iterations, "budget iterations", 1))
        if self.deadline is not None:
            object.__setattr__(self, "deadline", positive(self.deadline, "budget deadline", "s"))

    @property
    def bounded(self) -> bool:
        """True when some bound is set."""
        return self.iterations is not None or self.deadline is not None

    @classmethod
    def parse(cls, value: "StepBudget | Mapping[str, Any] | None") -> "StepBudget":
        """A StepBudget from itself, None (unbounded) or a mapping with the keys ``iterations``, ``deadline``."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - {"iterations", "deadline"})
            if unknown:
                raise ValueError(f"budget key {unknown[0]!r} is not one of: iterations, deadline")
            return cls(**value)
        raise ValueError(f"budget={value!r} must be a StepBudget, a mapping (iterations, deadline) or None")


@dataclasses.dataclass(frozen=True)
class ControlOutput:
    """A controller's answer: wheel torques ``u`` (4,), N m, and the step's :class:`StepInfo`."""

    u: np.ndarray
    info: StepInfo


@runtime_checkable
class Controller(Protocol):
    """The interface every controller implements; ``sim.simulate`` knows nothing else.

    Attributes ``dt`` (control period, s) and ``model`` (the :class:`MecanumModel` it assumes).
    ``reset(x0)`` starts a new run from state x0 (6,); ``step(t, x, reference)`` returns the
    torques to hold for the next ``dt`` given the time t (s), the measured state x (6,) and the
    reference :class:`~mecanum_mpc.trajectory.Trajectory`. ``step`` never raises on a bad
    measurement or a failed solve: it returns a safe input and says so in ``info``.
    """

    dt: float
    model: "MecanumModel"

    def reset(self, x0: np.ndarray) -> None: ...

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput: ...


def check_state(x: Any, name: str = "x0") -> np.ndarray:
    """x as a float array of shape (6,); a pose (3,) means at rest. ValueError if not finite."""
    try:
        arr = np.asarray(x, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name}={x!r} must be 6 numbers [X, Y, theta, vx, vy, omega]") from None
    if arr.shape == (3,):
        arr = np.concatenate([arr, np.zeros(3)])
    if arr.shape != (6,):
        raise ValueError(f"{name} has {arr.size} entries, expected 6 [X, Y, theta, vx, vy, omega] (or a pose of 3)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={arr.tolist()} must be finite")
    return arr


def state_limits(params: "RobotParams") -> np.ndarray:
    """|x_i| beyond which a state [X, Y, theta, vx, vy, omega] is far outside anything physical, shape (6,):
    :data:`POSITION_LIMIT` for the pose, and for each velocity :data:`SPEED_FACTOR` times the largest it can have
    alone with every wheel within ``wheel_speed_max`` (from the inverse kinematics: 200 m/s and 500 rad/s for the
    reference robot). Solvers lose all accuracy long before (OSQP fails, and prints, on such data)."""
    top = params.wheel_speed_max / np.abs(inverse_kinematics_matrix(params)).max(axis=0)
    return np.concatenate([np.full(3, POSITION_LIMIT), SPEED_FACTOR * top])


def implausible(x: np.ndarray, limits: np.ndarray) -> str | None:
    """Why the state x (6,) is far outside anything physical (its first entry beyond ``limits``), or None."""
    beyond = np.flatnonzero(~(np.abs(x) <= limits))
    if beyond.size == 0:
        return None
    i = int(beyond[0])
    name, unit = _STATE_NAMES[i]
    if not math.isfinite(x[i]):
        return f"{name}={float(x[i])} is not finite"
    return f"{name}={float(x[i]):g} {unit} is far outside anything physical (|{name}| <= {limits[i]:g} {unit})"


def check_plausible(x: Any, params: "RobotParams", name: str = "x0") -> np.ndarray:
    """:func:`check_state`, and a ValueError naming the entry when the state is beyond :func:`state_limits`."""
    arr = check_state(x, name)
    why = implausible(arr, state_limits(params))
    if why is not None:
        raise ValueError(f"{name}: {why}")
    return arr


def fastest_time_constant(params: "RobotParams") -> float:
    """The robot's fastest mechanical time constant min(M/b, I/beta), s: how long its velocities take to settle
    (by 1/e) to a held torque (2 s for the reference robot, its rotation)."""
    return min(params.mass / params.viscous_friction, params.inertia / params.rotational_friction)


def check_period(dt: float, params: "RobotParams", what: str = "control period") -> str | None:
    """Whether the robot can be controlled at the period dt (s): ValueError beyond its fastest time constant
    (between two commands its velocities settle to each held torque: a controller only chooses steady states);
    a warning text beyond a :data:`STEPS_PER_TIME_CONSTANT`-th of it (coarse control); None otherwise."""
    tau = fastest_time_constant(params)
    if dt > tau:
        raise ValueError(f"the {what} {dt:g} s is longer than the robot's fastest mechanical time constant "
                         f"min(M/b, I/beta) = {tau:g} s: between two commands its velocities settle to each held "
                         f"torque, so it cannot be controlled; use at most {tau:g} s "
                         f"({tau / STEPS_PER_TIME_CONSTANT:g} s or less is sensible)")
    if dt > tau / STEPS_PER_TIME_CONSTANT:
        return (f"the {what} {dt:g} s is longer than 1/{STEPS_PER_TIME_CONSTANT} of the robot's fastest "
                f"mechanical time constant ({tau:g} s): fewer than {STEPS_PER_TIME_CONSTANT} control steps per time "
                "constant, expect coarse tracking")
    return None


def clamp_torques(u: np.ndarray, torque_max: float) -> tuple[np.ndarray, bool]:
    """u clipped to [-torque_max, torque_max]; non-finite entries become 0. Returns (u, changed)."""
    u = np.asarray(u, dtype=float).ravel()
    finite = np.where(np.isfinite(u), u, 0.0)
    out = np.clip(finite, -torque_max, torque_max)
    changed = bool(not np.all(np.isfinite(u)) or np.max(np.abs(out - u)) > 1e-9)
    return out, changed


def scale_to_limit(u: np.ndarray, torque_max: float) -> np.ndarray:
    """u scaled down as a whole (direction kept) so that max |u_i| <= torque_max; zeros if u is not finite."""
    u = np.asarray(u, dtype=float).ravel()
    if not np.all(np.isfinite(u)):
        return np.zeros_like(u)
    peak = float(np.max(np.abs(u))) if u.size else 0.0
    return u * (torque_max / peak) if peak > torque_max else u


def braking_function(model: "MecanumModel", dt: float, substeps: int = 1, disturbance: bool = False) -> ca.Function:
    """The braking input of a fallback: ``brake(x (6), p (8)[, d (3)]) -> u (4)``, the least-norm torques that take
    the discretized model from x to rest (zero body velocities) in one period dt, unclipped.

    It is :func:`interval_inverse_dynamics` with a zero target velocity. Scaled down as a whole to the torque
    limit (:func:`scale_to_limit`) the body's wrench still opposes every velocity component, so the kinetic
    energy falls at every step and the wheel speeds go to zero (docs/nmpc.md, "When a solve fails").
    """
    inverse, _ = interval_inverse_dynamics(model, dt, substeps, disturbance)
    x, p = ca.SX.sym("x", 6), ca.SX.sym("p", model.n_params)
    extra = [ca.SX.sym("d", 3)] if disturbance else []
    u = inverse(x, ca.SX.zeros(3), p, *extra)
    return ca.Function("brake", [x, p, *extra], [u], ["x", "p", "d"][: 2 + len(extra)], ["u"])


class FeedforwardMode(Choice, option="mode"):
    """How :class:`Feedforward` inverts the dynamics: over the control interval, or instantaneously."""

    INTERVAL = "interval"
    INSTANTANEOUS = "instantaneous"


class Feedforward:
    """Open-loop inverse dynamics: the torques that make the nominal model follow a reference.

    ``mode="interval"`` (default): the torque held over [t, t + dt] is the one that takes the
    discretized model from the reference state at t to the reference *velocity* at t + dt (a few
    Gauss-Newton steps on ``F(x_ref(t), u)[3:6] = v_ref(t + dt)``). ``mode="instantaneous"``: the
    continuous inverse dynamics at t, ``f(x_ref(t), u)[3:6] = v_ref'(t)``; held over an interval it
    lags by dt/2.

    Both take the least-norm solution (the four torques have one direction, [1, 1, -1, -1] for the
    seed mapping, that moves nothing) and clip it to the torque limits. The measured state is
    ignored: this is a feed-forward, and the simulator's test oracle. :func:`interval_inverse_dynamics`
    is the interval mode's inverse with the robot parameters (and a wrench) left free, as the NMPC's
    input reference uses it.

    Parameters
    ----------
    model : MecanumModel
    dt : float
        Control period, s.
    mode : {"interval", "instantaneous"}
    substeps : int
        RK4 steps of the internal discretization (interval mode).
    """

    name = "feedforward"

    def __init__(self, model: "MecanumModel", dt: float = 0.05, mode: str = "interval", substeps: int = 4) -> None:
        dt = positive(dt, "dt", "s")
        self.mode = FeedforwardMode.parse(mode)
        substeps = integer(substeps, "substeps", 1)
        self.model = model
        self.dt = dt
        x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
        if self.mode is FeedforwardMode.INTERVAL:
            v = model.discretize(dt, steps=substeps)(x, u)[3:6]
        else:
            v = model.dynamics(x, u)[3:6]
        #: casadi.Function (x_ref (6), target (3)) -> u (4), the unclipped torques; ``.map(n)`` for many samples
        self.function, self.iterations = _least_norm_solve(x, u, v)
        self._u_max = model.params.torque_max

    def reset(self, x0: np.ndarray) -> None:
        check_state(x0)

    def torques(self, t: float, reference: "Trajectory") -> tuple[np.ndarray, int]:
        """The unclipped feed-forward torques at time t and the Gauss-Newton iterations used."""
        if self.mode is FeedforwardMode.INTERVAL:
            s = reference.sample(np.array([t, t + self.dt]))
            x_ref, target = s.state[0], s.state[1, 3:6]
        else:
            s = reference.sample(float(t))
            x_ref = s.state
            # robot-frame acceleration of the reference: v_b' = Rot^T a_g - theta_dot S v_b
            w = x_ref[5]
            target = global_to_local(x_ref[2], s.acceleration_global) + np.array([w * x_ref[4], -w * x_ref[3], 0.0])
        return np.asarray(self.function(x_ref, target)).ravel(), self.iterations

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        start = time.perf_counter()
        u, iterations = self.torques(t, reference)
        u, clamped = clamp_torques(u, self._u_max)
        info = StepInfo(
            success=True,
            status="ok",
            iterations=iterations,
            solve_time_s=time.perf_counter() - start,
            clamped=clamped,
        )
        return ControlOutput(u, info)


def interval_inverse_dynamics(
    model: "MecanumModel", dt: float | None, substeps: int = 1, disturbance: bool = False
) -> tuple[ca.Function, int]:
    """The interval inverse dynamics as a function of the robot parameters: the least-norm, unclipped torques
    that take the discretized model from a reference state to a target velocity over dt.

    Returns ``(function, iterations)``: ``function(x_ref (6), target (3), p (8)[, d (3)]) -> u (4)`` solves
    ``F(x_ref, u, p[, d])[3:6] = target`` (``F = model.discretize(dt, steps=substeps, parametric=True[,
    disturbance=True])``, d a global-frame wrench) by ``iterations`` unrolled Gauss-Newton steps (see
    :func:`_least_norm_solve`). It is the torque part of :class:`Feedforward` with p (and d) left free, so that
    a problem built on it follows new parameters without a rebuild. ``dt=None``: the interval is a last input h.
    """
    F = model.discretize(dt, steps=substeps, parametric=True, disturbance=disturbance)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
    extra = [ca.SX.sym("p", model.n_params)] + ([ca.SX.sym("d", 3)] if disturbance else [])
    names = ["p", "d"][: len(extra)]
    if dt is None:  # the interval is an input h after the others
        extra, names = extra + [ca.SX.sym("h")], names + ["h"]
    return _least_norm_solve(x, u, F(x, u, *extra)[3:6], extra, names)


def _least_norm_solve(
    x: Any, u: Any, v: Any, extra: list[Any] | None = None, extra_names: list[str] | None = None
) -> tuple[ca.Function, int]:
    """(x, target[, *extra]) -> u solving v(x, u) = target with the least-norm u, by Gauss-Newton from u = 0.

    Unrolled into one CasADi function (so it maps over many samples): one iteration when v is affine in u
    with a Jacobian independent of x and u (the seed variant without a wrench: exact), four otherwise (the
    rigid-body variant's rotating-frame terms, or a wrench turning with the heading; converged to round-off).
    Starting at 0, every least-norm step stays in the row space of the Jacobian, so the result is the
    least-norm solution. ``extra`` are further symbols v depends on (parameters), inputs after the target, named
    ``extra_names``.
    """
    extra = list(extra or [])
    target = ca.SX.sym("target", v.shape[0])
    jac_u = ca.jacobian(v, u)
    affine = not ca.depends_on(jac_u, ca.vertcat(x, u))
    step = ca.Function("ff_step", [x, u, *extra], [v, jac_u])
    iterations = 1 if affine else 4
    uk: Any = ca.SX.zeros(u.shape[0])
    for _ in range(iterations):
        vk, jac = step(x, uk, *extra)
        uk = uk - jac.T @ ca.solve(jac @ jac.T, vk - target)
    names = ["x_ref", "target", *(extra_names or [])]
    return ca.Function("feedforward", [x, target, *extra], [uk], names, ["u"]), iterations


class DelayCompensation:
    """Any controller, for a plant that applies each command ``delay`` seconds late.

    The commands still in flight are known (this wrapper issued them), so the state at which the next
    command will take effect is predicted from the measurement with the controller's model (RK4,
    ``substeps`` per period), and the wrapped controller is asked for the command at ``t + delay`` from
    that predicted state. With ``delay = 0`` it passes everything through.

    Parameters
    ----------
    controller : Controller
    delay : float
        Actuation delay, s: an integer multiple of ``controller.dt``.
    substeps : int, optional
        RK4 steps per control period of the prediction (default: steps of at most 12.5 ms).
    """

    def __init__(self, controller: Controller, delay: float, substeps: int | None = None) -> None:
        dt = float(controller.dt)
        k = float(delay) / dt
        if not np.isfinite(k) or k < 0 or abs(k - round(k)) > 1e-6 * max(1.0, k):
            raise ValueError(f"delay={delay!r} s must be a non-negative integer multiple of the control period {dt!r} s")
        self.inner = controller
        self.dt = dt
        self.model = controller.model
        self.delay_steps = int(round(k))
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+delay-comp"
        if substeps is None:
            substeps = max(1, int(np.ceil(dt / 0.0125 - 1e-9)))
        step = controller.model.discretize(dt, steps=substeps)
        # (x, [u_1 .. u_k]) -> the k states after them, in one call
        self._predict = step.mapaccum("predict_in_flight", self.delay_steps) if self.delay_steps else None
        # the commands in flight, oldest first: row i is u_i, so the C-ordered (k, 4) array is casadi's
        # column-major (4, k) argument; the (k, 6) result is the (6, k) states. Evaluated in place (a casadi call
        # through Python converts every argument: most of a step's cost)
        k = self.delay_steps
        self._x = np.zeros(6)
        self._in_flight = np.zeros((k, 4))
        self._states = np.zeros((k, 6))
        self._evaluate = bind(self._predict, [self._x, self._in_flight], [self._states]) if k else None

    def reset(self, x0: np.ndarray) -> None:
        self.inner.reset(x0)
        self._in_flight[:] = 0.0

    def predicted_state(self, x: np.ndarray) -> np.ndarray:
        """The state when the next command takes effect, from the measurement x (6,)."""
        xk = np.asarray(x, dtype=float).ravel()
        if self._evaluate is None or self._predict is None:
            return xk
        if xk.shape != (6,):  # the call's own error
            return np.asarray(self._predict(xk, self._in_flight.T))[:, -1].copy()
        self._x[:] = xk
        self._evaluate[1]()
        return self._states[-1].copy()

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        start = time.perf_counter()
        x_ahead = self.predicted_state(x)  # a non-finite measurement stays non-finite: the inner step falls back
        out = self.inner.step(float(t) + self.delay_steps * self.dt, x_ahead, reference)
        if self.delay_steps:
            u = np.asarray(out.u, dtype=float).ravel()
            self._in_flight[:-1] = self._in_flight[1:]
            if u.size == 4:  # else the loop refuses the command
                self._in_flight[-1] = u
        info = dataclasses.replace(out.info, solve_time_s=time.perf_counter() - start)
        return ControlOutput(out.u, info)
