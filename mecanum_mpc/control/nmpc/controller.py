"""The NMPC controller: builds a backend for a :class:`TrackingOCP` once, then runs the control step (guess,
warm start, heading turns, fallback) on it."""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ..._util import Choice, integer, real
from ...params import RobotParams
from ..base import (
    BUDGET_STATUS,
    STEP_FAILURES,
    ControlOutput,
    StepBudget,
    StepInfo,
    braking_function,
    check_plausible,
    clamp_torques,
    implausible,
    scale_to_limit,
    state_limits,
)
from ._casadi import bind, jit_options, last_line
from .estimator import ParameterEstimator, resolve_estimator
from .nlp import NLPBackend
from .observer import DisturbanceObserver
from .ocp import NU, NX, THETA, TWO_PI, TrackingOCP, unwrap
from .problem import Layout, Outcome, expressions
from .rti import RTIBackend

if TYPE_CHECKING:
    from ...trajectory import Trajectory

__all__ = ["NMPC", "SolverName", "QPSolverName", "Plan"]

logger = logging.getLogger(__name__)


class SolverName(Choice, option="solver"):
    """The NMPC backends."""

    IPOPT = "ipopt"
    SQP = "sqp"
    FATROP = "fatrop"
    RTI = "rti"


class QPSolverName(Choice, option="qp_solver"):
    """QP solvers of the ``"rti"`` backend: OSQP (the osqp package), or HPIPM or DAQP through ``casadi.conic``."""

    OSQP = "osqp"
    HPIPM = "hpipm"
    DAQP = "daqp"


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """The latest solution of the NMPC.

    Attributes
    ----------
    x : ndarray, shape (N + 1, 6)
        Predicted states (the first is the measured state).
    u : ndarray, shape (N, 4)
        Planned torques, N m (before the final clamp).
    slack : ndarray, shape (N, 4), or None
        Wheel-speed slacks of stages 1..N, rad/s (None for hard limits).
    reference : ndarray, shape (N + 1, 6)
        The anchored reference window the problem used.
    """

    x: np.ndarray
    u: np.ndarray
    slack: np.ndarray | None
    reference: np.ndarray


class NMPC:
    """Nonlinear model predictive control of a mecanum-drive robot along a global-frame reference.

    Solves the :class:`TrackingOCP` at every step from the measured state and applies the first input. All
    CasADi functions and solvers are built here, once; a step only sets parameters and warm starts. Every
    backend solves the same problem. A failed solve never raises in :meth:`step`: the previous plan's next
    input (or zero torque) is applied, with ``success=False, fallback=True``. docs/nmpc.md explains the
    backends, the real-time iteration, the failure handling and the disturbance observer.

    Parameters
    ----------
    ocp : TrackingOCP
    solver : {"rti", "ipopt", "sqp", "fatrop"}
        The backend: the real-time iteration (one QP per sample), or an NLP solved to convergence.
    qp_solver : {"osqp", "hpipm", "daqp"}
        QP solver of the ``"rti"`` backend.
    ipopt_options, sqp_options, fatrop_options : mapping, optional
        Raw options of IPOPT (``"tol"`` or ``"ipopt.tol"``), of ``sqpmethod`` (e.g. ``{"qpsol": "qpoases"}``) or
        of fatrop (and its interface's ``convexify_strategy``, ``convexify_margin``, ``debug``; checked by one
        trial solve), for that solver only.
    osqp_settings, qp_options : mapping, optional
        OSQP settings, or ``casadi.conic`` options for HPIPM and DAQP, for ``solver="rti"``.
    rti_iterations : int, default 1
        Gauss-Newton iterations per sample of ``"rti"`` (more: full-step SQP, converging to the NLP's solution).
    jit : bool, default False
        Compile the CasADi functions with the system C compiler in a temporary directory removed after the
        build. The NLP backends build with that directory as the working directory: construct them outside of
        threads that depend on it.
    disturbance_observer : float in (0, 1], optional
        Offset-free MPC: the gain of an estimated constant global-frame wrench (3, [Fx N, Fy N, T N m]) in the
        predictions. None (default): none. Not supported by the generated C solver.
    estimator : None, "rls" or ParameterEstimator
        Adaptive MPC: each step feeds the measurement and the previous torques to a ParameterEstimator ("rls":
        one with its defaults) and uses its estimate from the next step on, through set_params (nothing is
        rebuilt); reset starts it again from the model's parameters. docs/identification.md explains it.
    budget : StepBudget or mapping, optional
        ``"rti"`` only: a bound on each step's work, QP iterations over the step's Gauss-Newton iterations and
        a deadline on the step's clock (:class:`~mecanum_mpc.control.base.StepBudget`). With OSQP both cap
        every QP solve (its ``max_iter`` and ``time_limit``); with HPIPM and DAQP (through casadi) they are
        checked between the Gauss-Newton iterations. A step whose budget runs out returns the best iterate
        it has, clamped to the torque limits, with the status ``"budget_exhausted"``. None: unbounded.

    Raises
    ------
    ValueError
        An unknown solver name, options for another backend, an option a solver rejects, a torque-rate weight
        with a stage-wise solver (fatrop, HPIPM), ``jit=True`` without a C compiler, or a
        ``disturbance_observer`` gain outside (0, 1].

    Attributes
    ----------
    dt : float
        Control period, s (``ocp.dt``).
    model : MecanumModel
    ocp : TrackingOCP
    name : str
        ``"mpc-<solver>"`` (``"mpc-rti-hpipm"`` and ``"mpc-rti-daqp"`` for the other QP solvers).
    params : RobotParams
        The robot parameters the problem currently uses (see :meth:`set_params`).
    solution : Plan or None
        The latest successful solution.
    disturbance_estimate : ndarray, shape (3,)
        The current wrench estimate [Fx N, Fy N, T N m], global frame (zeros without an observer).
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        solver: SolverName | str = "rti",
        *,
        qp_solver: QPSolverName | str = "osqp",
        ipopt_options: Mapping[str, Any] | None = None,
        sqp_options: Mapping[str, Any] | None = None,
        fatrop_options: Mapping[str, Any] | None = None,
        osqp_settings: Mapping[str, Any] | None = None,
        qp_options: Mapping[str, Any] | None = None,
        rti_iterations: int = 1,
        jit: bool = False,
        disturbance_observer: float | None = None,
        estimator: ParameterEstimator | str | None = None,
        budget: StepBudget | Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(ocp, TrackingOCP):
            raise ValueError(f"ocp={ocp!r} must be a TrackingOCP")
        self.estimator = resolve_estimator(estimator, ocp.model)
        self.disturbance_observer = None if disturbance_observer is None else real(
            disturbance_observer, "disturbance_observer", low=0.0, high=1.0, low_open=True
        )
        self.solver = SolverName.parse(solver)
        self.qp_solver = QPSolverName.parse(qp_solver)
        self._check_options(
            ocp,
            {
                "ipopt_options": (ipopt_options, SolverName.IPOPT),
                "sqp_options": (sqp_options, SolverName.SQP),
                "fatrop_options": (fatrop_options, SolverName.FATROP),
                "osqp_settings": (osqp_settings, SolverName.RTI),
                "qp_options": (qp_options, SolverName.RTI),
            },
        )
        self.rti_iterations = integer(rti_iterations, "rti_iterations", 1)
        self.budget = StepBudget.parse(budget)
        if self.budget.bounded and self.solver is not SolverName.RTI:
            raise ValueError(f"budget applies to solver='rti', not solver={self.solver.value!r}")
        if self.solver is not SolverName.RTI and (self.qp_solver is not QPSolverName.OSQP or self.rti_iterations != 1):
            raise ValueError(f"qp_solver and rti_iterations apply to solver='rti', not solver={self.solver.value!r}")
        if not isinstance(jit, (bool, np.bool_)):
            raise ValueError(f"jit={jit!r} must be a bool")
        self.jit = bool(jit)
        jit_dir = tempfile.mkdtemp(prefix="mecanum_mpc_jit_") if jit else None
        try:
            options = {
                SolverName.IPOPT: ipopt_options,
                SolverName.SQP: sqp_options,
                SolverName.FATROP: fatrop_options,
                SolverName.RTI: osqp_settings if self.qp_solver is QPSolverName.OSQP else qp_options,
            }
            self._build(ocp, options[self.solver] or {}, None if jit_dir is None else jit_options(jit_dir))
        except RuntimeError as exc:  # CasADi refusing an option, mostly
            raise ValueError(f"solver={self.solver.value!r} could not be built: {last_line(exc)}") from None
        finally:
            if jit_dir is not None:
                shutil.rmtree(jit_dir, ignore_errors=True)

    def _check_options(self, ocp: TrackingOCP, given: dict[str, tuple[Any, SolverName]]) -> None:
        """ValueError for option mappings of another backend, and for a torque-rate weight a solver cannot take."""
        for key, (value, owner) in given.items():
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise ValueError(f"{key}={value!r} must be a mapping of option names to values")
            if owner is not self.solver:
                raise ValueError(f"{key} apply to solver={owner.value!r}, not solver={self.solver.value!r}")
        if given["osqp_settings"][0] is not None and self.qp_solver is not QPSolverName.OSQP:
            raise ValueError(f"osqp_settings apply to qp_solver='osqp', not qp_solver={self.qp_solver.value!r}")
        if given["qp_options"][0] is not None and self.qp_solver is QPSolverName.OSQP:
            raise ValueError("qp_options apply to qp_solver='hpipm' or 'daqp'; use osqp_settings for OSQP")
        if ocp.has_torque_rate and (
            self.solver is SolverName.FATROP or (self.solver is SolverName.RTI and self.qp_solver is QPSolverName.HPIPM)
        ):
            which = "solver='fatrop'" if self.solver is SolverName.FATROP else "qp_solver='hpipm'"
            raise ValueError(
                f"{which} cannot take a torque_rate_weight: it couples u_k and u_(k-1) across stages, which the "
                "stage-wise structure does not allow; use solver='ipopt', 'sqp' or 'rti' with 'osqp' or 'daqp'"
            )

    def _build(self, ocp: TrackingOCP, options: Mapping[str, Any], jit: dict[str, Any] | None) -> None:
        self.ocp = ocp
        self.model = ocp.model
        self.dt = ocp.dt
        self.horizon = ocp.horizon
        name = f"mpc-{self.solver.value}"
        if self.solver is SolverName.RTI and self.qp_solver is not QPSolverName.OSQP:
            name += f"-{self.qp_solver.value}"
        self.name = name
        self.params = ocp.model.params
        self._limits = state_limits(self.params)  # states beyond these never reach the solver
        self._p = ocp.model.p_nominal.copy()
        self._layout = Layout(ocp.horizon, ocp.soft_wheel_speed)
        ex = expressions(ocp, self._layout, disturbance=self.disturbance_observer is not None)
        self._backend: NLPBackend | RTIBackend
        if self.solver is SolverName.RTI:
            self._backend = RTIBackend(ocp, self._layout, ex, self.qp_solver.value, options, self.rti_iterations, jit)
        else:
            self._backend = NLPBackend(ocp, self._layout, ex, self.solver.value, options, jit)
        self._F = ex.F
        self._brake = braking_function(ocp.model, ocp.dt, ocp.substeps, disturbance=self.disturbance_observer is not None)
        self._observer = (
            None if self.disturbance_observer is None else DisturbanceObserver(ex.F, self.disturbance_observer, self._p)
        )
        # the shift's last state F(x*_N, u*_{N-1}) (with the current wrench estimate when there is an observer)
        self._shift_x = np.zeros(NX)
        self._shift_u = np.zeros(NU)
        self._shift_out = np.zeros(NX)
        shift_args = [self._shift_x, self._shift_u, self._p]
        if self._observer is not None:
            shift_args.append(self._observer.estimate)
        self._shift_buf = bind(self._F, shift_args, [self._shift_out])
        self._x_start: np.ndarray | None = None
        self._z: np.ndarray | None = None
        self._plan: Plan | None = None
        self._plan_u: np.ndarray | None = None
        self._plan_index = 0
        self._u_prev = np.zeros(NU)
        self._pending: dict[str, Any] | None = None
        self._offsets = ocp.stage_times
        self._shift_map = None if ocp.uniform else shift_map(ocp.stage_times, ocp.dt)
        # the stage whose interval holds each control period of the plan (the fallback walks the plan by them)
        self._stage_of_period = np.repeat(np.arange(self.horizon), ocp.stage_steps)

    # -- configuration --------------------------------------------------------------------------------------
    def set_params(self, params: RobotParams) -> None:
        """Use other robot parameters in the problem from the next step on (nothing is rebuilt).

        The torque mapping is part of the problem's structure and must stay the model's.
        """
        if not isinstance(params, RobotParams):
            raise ValueError(f"params={params!r} must be a RobotParams")
        if params.torque_mapping is not self.model.params.torque_mapping:
            raise ValueError(
                f"params.torque_mapping={params.torque_mapping.value!r} differs from the model's "
                f"{self.model.params.torque_mapping.value!r}; build a new NMPC for another mapping"
            )
        self.params = params
        self._limits = state_limits(params)
        self._p[:] = params.to_vector()
        self._backend.set_params(self._p)

    def reset(self, x0: np.ndarray) -> None:
        """Start a new run from x0 (6,): clears the warm starts; the first guess is x0 with zero torques.

        ValueError if x0 is not finite or far outside anything physical (:func:`~mecanum_mpc.control.base.state_limits`).
        """
        self._x_start = check_plausible(x0, self.params, "x0")
        self._z = None
        self._plan = None
        self._plan_u = None
        self._plan_index = 0
        self._u_prev = np.zeros(NU)
        self._pending = None
        if self.estimator is not None:
            self.estimator.reset()
            self.set_params(self.estimator.params)
        if self._observer is not None:
            self._observer.reset()
            self._backend.set_disturbance(self._observer.estimate)
        self._backend.reset()

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The wrench estimate d_hat, shape (3,), [Fx N, Fy N, T N m] in the global frame (a copy; zeros without
        an observer)."""
        return np.zeros(3) if self._observer is None else self._observer.estimate.copy()

    @property
    def solution(self) -> Plan | None:
        """The latest successful solution (None before the first one, or after :meth:`reset`)."""
        return self._plan

    # -- the step -------------------------------------------------------------------------------------------
    def _implausible(self, states: np.ndarray) -> str | None:
        """Why a (k, 6) array of states is far outside anything physical (its first such row), or None."""
        rows = np.flatnonzero(np.any(~(np.abs(states) <= self._limits), axis=1))
        return None if rows.size == 0 else implausible(states[rows[0]], self._limits)

    def _cold_guess(self, x: np.ndarray) -> np.ndarray:
        z = np.zeros(self._layout.nz)
        z[self._layout.x] = x
        return z

    def _shifted_guess(self, z: np.ndarray) -> np.ndarray:
        lay = self._layout
        out = z[lay.var_shift]
        self._shift_x[:] = z[lay.x[self.horizon]]
        self._shift_u[:] = z[lay.u[self.horizon - 1]]
        self._shift_buf[1]()
        if self._shift_map is not None:  # a non-uniform grid: the plan one period later, interpolated
            j, w, ju = self._shift_map
            xs = np.vstack([z[lay.x], self._shift_out])  # old stages 0..N and the state one period past N
            out[lay.x] = (1.0 - w)[:, None] * xs[j] + w[:, None] * xs[j + 1]
            out[lay.u] = z[lay.u][ju]
            return out
        out[lay.x[self.horizon]] = self._shift_out
        return out

    def prepare(self, t: float, reference: Trajectory) -> None:
        """The preparation phase for time t (s): reference window ``reference.window(t, dt, N + 1)``, shifted
        guess and, for ``"rti"``, the linearization and the QP matrices. Call :meth:`feedback` next.

        A non-finite reference, or one far outside anything physical (:func:`~mecanum_mpc.control.base.state_limits`), makes the
        next feedback a failed step; a non-finite t is a ValueError.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t={t!r} must be finite")
        window = np.array(reference.sample(t + self._offsets).state, dtype=float)  # = reference.window(t, dt, N+1)
        pending: dict[str, Any] = {"window": window, "error": None, "z": None}
        self._pending = pending
        if window.shape != (self.horizon + 1, NX) or not np.all(np.isfinite(window)):
            pending["error"] = "the reference window is not finite"
        elif (why := self._implausible(window)) is not None:
            pending["error"] = f"the reference window: {why}"
        else:
            window[:, THETA] = unwrap(window[:, THETA])
            if self._z is not None or self._x_start is not None:
                self._prepare_backend(pending)

    def _prepare_backend(self, pending: dict[str, Any]) -> None:
        if self._z is not None:
            z, warm = self._shifted_guess(self._z), True
        else:
            assert self._x_start is not None
            z, warm = self._cold_guess(self._x_start), False
        pending["z"] = z
        try:
            self._backend.prepare(z, warm, pending["window"], self._u_prev)
        except STEP_FAILURES as exc:  # a solver interface failing must not stop the loop; anything else is a bug
            logger.warning("NMPC preparation failed", exc_info=True)
            pending["error"] = f"preparation failed: {type(exc).__name__}: {exc}"

    def feedback(self, x: np.ndarray) -> ControlOutput:
        """The feedback phase: solve for the measured state x (6,) and return the torques to apply.

        Returns a :class:`ControlOutput` whose ``info.solve_time_s`` is the feedback's own time
        (:meth:`step` reports preparation and feedback). RuntimeError without a preparation; ValueError if x
        does not have 6 entries.
        """
        return self._feedback(x, time.perf_counter())

    def _feedback(self, x: np.ndarray, start: float) -> ControlOutput:
        pending = self._pending
        if pending is None:
            raise RuntimeError("feedback(x) needs a preparation first: call prepare(t, reference)")
        pending["start"] = start
        self._pending = None
        x_hat = np.asarray(x, dtype=float).ravel()
        if x_hat.shape != (NX,):
            raise ValueError(f"x has {x_hat.size} entries, expected 6 [X, Y, theta, vx, vy, omega]")
        finite = bool(np.all(np.isfinite(x_hat)))
        adapted = self.estimator is not None and self.estimator.update(x_hat, self._u_prev, self.dt)
        plausible = finite and implausible(x_hat, self._limits) is None
        if plausible and self._observer is not None and self._observer.update(x_hat):
            self._backend.set_disturbance(self._observer.estimate)
        if pending["error"] is not None:
            outcome = Outcome(False, pending["error"], 0, None)
        elif not finite:
            outcome = Outcome(False, f"the measured state is not finite: {x_hat.tolist()}", 0, None)
        elif (why := implausible(x_hat, self._limits)) is not None:
            outcome = Outcome(False, f"the measured state: {why}", 0, None)
        else:
            if pending["z"] is None:  # no reset(): start from the measurement
                self._x_start = x_hat.copy()
                self._prepare_backend(pending)
            if pending["error"] is not None:
                outcome = Outcome(False, pending["error"], 0, None)
            else:
                outcome = self._solve(x_hat, pending)

        tmax = float(self._p[6])
        degraded = outcome.status == BUDGET_STATUS and outcome.z is not None and bool(np.all(np.isfinite(outcome.z)))
        if outcome.success or degraded:  # solved, or the budget's best: the next step continues from it
            self._accept(outcome, pending)
            assert self._plan_u is not None
            u = self._plan_u[0].copy()
            # an interior-point solution may sit up to its tolerance beyond a bound: not a clamp
            u = np.where(np.abs(u) <= tmax * (1.0 + 1e-6), np.clip(u, -tmax, tmax), u)
            fallback = False
        else:
            u = self._reject(pending, x_hat)
            fallback = True
        u, clamped = clamp_torques(u, tmax)
        self._u_prev = u
        if adapted:  # after the solve: the new parameters take effect at the next preparation
            assert self.estimator is not None
            self.set_params(self.estimator.params)
        if self._observer is not None:
            self._observer.record(outcome.success, x_hat, u)
        info = StepInfo(
            success=outcome.success,
            status=outcome.status,
            iterations=outcome.iterations,
            solve_time_s=time.perf_counter() - start,
            x_pred=self._plan.x.copy() if (outcome.success or degraded) and self._plan is not None else None,
            fallback=fallback,
            clamped=clamped,
            budget_used=self._budget_used(outcome.iterations, time.perf_counter() - start),
        )
        return ControlOutput(u, info)

    def _budget_used(self, iterations: int, elapsed: float) -> float:
        """The larger fraction of the step's budget used (0 without one)."""
        b = self.budget
        used = 0.0 if b.iterations is None else iterations / b.iterations
        return used if b.deadline is None else max(used, elapsed / b.deadline)

    def _solve(self, x_hat: np.ndarray, pending: dict[str, Any]) -> Outcome:
        lay = self._layout
        window = pending["window"]
        turns = float(TWO_PI * np.round((x_hat[THETA] - window[0, THETA]) / TWO_PI))
        anchored = window.copy()
        anchored[:, THETA] += turns
        pending["reference"] = anchored
        z_guess = pending["z"]
        guess_turns = float(TWO_PI * np.round((x_hat[THETA] - z_guess[lay.x[0, THETA]]) / TWO_PI))
        try:
            if guess_turns:  # a measurement that jumped by whole turns (a wrapped heading): follow it
                z_guess[lay.x[:, THETA]] += guess_turns
                self._backend.turn_guess(guess_turns)
            if isinstance(self._backend, RTIBackend):
                return self._backend.solve(x_hat, turns, self.budget, pending.get("start"))
            return self._backend.solve(x_hat, anchored)
        except STEP_FAILURES as exc:  # a solver interface failing must not stop the loop; anything else is a bug
            logger.warning("NMPC solve failed", exc_info=True)
            return Outcome(False, f"solver raised {type(exc).__name__}: {exc}", 0, None)

    def _accept(self, outcome: Outcome, pending: dict[str, Any]) -> None:
        assert outcome.z is not None
        self._z = outcome.z
        xs, us, ss = self._layout.split(outcome.z)
        self._plan = Plan(x=xs, u=us, slack=ss, reference=pending["reference"])
        self._plan_u = us
        self._plan_index = 0

    def _reject(self, pending: dict[str, Any], x_hat: np.ndarray) -> np.ndarray:
        """Bookkeeping of a failed step; returns the fallback input: the previous plan's next one, else (the plan
        used up, or none yet) the braking input at x_hat, else (x_hat not finite or not plausible) zero."""
        if self._z is not None and pending.get("z") is not None:
            self._z = pending["z"]  # the next step shifts the guess once more
        elif self._z is None and np.all(np.isfinite(x_hat)) and implausible(x_hat, self._limits) is None:
            self._x_start = x_hat.copy()  # cold start again, from the latest plausible measurement
        self._backend.reset_duals()
        self._plan_index += 1
        if self._plan_u is not None and self._plan_index < self._stage_of_period.size:
            return self._plan_u[self._stage_of_period[self._plan_index]].copy()
        return self.braking_input(x_hat)

    def braking_input(self, x: np.ndarray) -> np.ndarray:
        """The torques (4,) N m that take the model from the state x (6,) to rest in one period, scaled down as a
        whole to the torque limit (:func:`~mecanum_mpc.control.base.braking_function`); zeros for a state that is
        not finite or beyond :func:`~mecanum_mpc.control.base.state_limits` (nothing to brake from)."""
        x = np.asarray(x, dtype=float).ravel()
        if x.shape != (NX,) or not np.all(np.isfinite(x)) or implausible(x, self._limits) is not None:
            return np.zeros(NU)
        args = [x, self._p] + ([self._observer.estimate] if self._observer is not None else [])
        u = np.asarray(self._brake(*args), dtype=float).ravel()
        return scale_to_limit(u, float(self._p[6]))

    def step(self, t: float, x: np.ndarray, reference: Trajectory) -> ControlOutput:
        """One control step: :meth:`prepare` then :meth:`feedback`.

        Parameters
        ----------
        t : float
            Time, s.
        x : ndarray, shape (6,)
            The measured state [X, Y, theta, vx, vy, omega] (a non-finite entry, or one beyond
            :func:`~mecanum_mpc.control.base.state_limits`, makes a failed step: the solver never sees it).
        reference : Trajectory
            Anything with ``sample(times) -> ReferenceSample``.

        Returns
        -------
        ControlOutput
            ``u`` (4,) torques, N m, within the limits; ``info`` the :class:`StepInfo` (``solve_time_s``:
            preparation and feedback).
        """
        start = time.perf_counter()
        self.prepare(t, reference)
        return self._feedback(x, start)

    def __repr__(self) -> str:
        observer = "" if self.disturbance_observer is None else f", disturbance_observer={self.disturbance_observer!r}"
        if self.estimator is not None:
            observer += f", estimator={self.estimator!r}"
        return f"NMPC({self.ocp!r}, solver={self.solver.value!r}, qp_solver={self.qp_solver.value!r}{observer})"


def shift_map(stage_times: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each stage of the next step's guess lies on the current plan, one period dt later.

    The new stage k sits at ``tau_k + dt`` of the current plan: between its stages ``j`` and ``j + 1`` with
    weight ``w`` (``x = (1 - w) x_j + w x_{j+1}``; ``j = N`` and ``w = 1`` stand for the state one period past the
    plan's end), and its input is that of the current interval ``ju`` holding ``tau_k + dt``. On a uniform grid
    this is the one-stage shift.

    Returns
    -------
    (j, w, ju) : ndarray of int (N + 1,), ndarray of float (N + 1,), ndarray of int (N,)
    """
    tau = np.asarray(stage_times, dtype=float)
    N = tau.size - 1
    steps = np.round(tau / dt).astype(int)  # stage times in periods (exact multiples of dt)
    target = steps + 1
    j = np.searchsorted(steps, target, side="right") - 1
    j = np.minimum(j, N)
    w = np.zeros(N + 1)
    inside = j < N
    w[inside] = (target[inside] - steps[j[inside]]) / (steps[j[inside] + 1] - steps[j[inside]])
    past = target > steps[N]
    j[past], w[past] = N, 1.0  # the state one period past the plan's end (row N + 1 of the stack)
    ju = np.minimum(np.searchsorted(steps, target[:N], side="right") - 1, N - 1)
    return j, w, ju
