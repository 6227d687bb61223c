"""The tracking NMPC: the optimal control problem (multiple shooting, RK4, soft wheel-speed limits) and its
solver backends (IPOPT, CasADi's SQP method, fatrop, and a real-time iteration with OSQP, HPIPM or DAQP).

The problem, for a measured state ``x_hat`` at time t and the reference states ``r_k`` at ``t + k dt``
(``Trajectory.window(t, dt, N + 1).state``: pose and robot-frame velocity)::

    min   sum_{k=0}^{N-1} [ (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k + (u_k - u_{k-1})' S (u_k - u_{k-1}) ]
          + (x_N - r_N)' Qf (x_N - r_N) + sum_{k=1}^{N} [ rho1 1' s_k + rho2 s_k' s_k ]
    s.t.  x_0 = x_hat,   x_{k+1} = F(x_k, u_k, p)                      (RK4, ``MecanumModel.discretize``)
          -Tmax <= u_k <= Tmax                                        (hard)
          -wmax - s_k <= J(p) v_k <= wmax + s_k,  s_k >= 0,  k = 1..N   (soft; J the inverse kinematics)

``u_{-1}`` is the previously applied input, ``p`` the robot's parameter vector (``RobotParams.to_vector()``,
``Tmax = p[6]``, ``wmax = p[7]``). The reference headings are re-anchored to the measured heading before the
problem is built (:func:`anchor_reference`), so references that spin through many turns, or arrive wrapped,
need no special care; the cost then uses plain differences. Every backend solves this same problem; the
``"rti"`` backend solves one Gauss-Newton QP of it per sample (see :class:`NMPC`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, cast

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .. import kinematics
from .._util import Choice
from ..model import MecanumModel
from ..params import RobotParams
from .base import ControlOutput, StepInfo, check_state, clamp_torques

if TYPE_CHECKING:
    from typing_extensions import Buffer

    from ..trajectory import Trajectory

__all__ = [
    "TrackingOCP",
    "NMPC",
    "SolverName",
    "QPSolverName",
    "Plan",
    "anchor_reference",
    "DEFAULT_Q",
    "DEFAULT_R",
]

logger = logging.getLogger(__name__)

NX = MecanumModel.nx
NU = MecanumModel.nu
NP = MecanumModel.n_params
_TWO_PI = 2.0 * math.pi
_THETA = 2  # index of the heading in the state

#: Default state weight on the error of [X, Y, theta, vx, vy, omega].
DEFAULT_Q: tuple[float, ...] = (100.0, 100.0, 50.0, 1.0, 1.0, 1.0)
#: Default torque weight (times the identity).
DEFAULT_R: float = 0.1


# -- the problem ------------------------------------------------------------------------------------
def _weight(value: Any, n: int, name: str, *, definite: bool) -> np.ndarray:
    """A weight as a symmetric (n, n) matrix; a vector (n,) means a diagonal. ValueError naming the value."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be a ({n}, {n}) matrix or a vector of {n} diagonal entries") from None
    if arr.ndim == 1 and arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"{name} has shape {arr.shape}, expected ({n}, {n}) (or ({n},) for a diagonal)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={arr.tolist()} must be finite")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if np.max(np.abs(arr - arr.T)) > 1e-12 * scale:
        raise ValueError(f"{name}={arr.tolist()} must be symmetric")
    arr = 0.5 * (arr + arr.T)
    smallest = float(np.min(np.linalg.eigvalsh(arr)))
    if definite and smallest <= 1e-12 * scale:
        raise ValueError(f"{name}={arr.tolist()} must be positive definite (smallest eigenvalue {smallest:.3g})")
    if not definite and smallest < -1e-12 * scale:
        raise ValueError(f"{name}={arr.tolist()} must be positive semidefinite (smallest eigenvalue {smallest:.3g})")
    arr.setflags(write=False)
    return arr


def _nonnegative(value: Any, name: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}={value!r} must be a number")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name}={value!r} must be {'positive' if positive else 'non-negative'} and finite")
    return v


def _integer(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name}={value!r} must be an integer >= {minimum}")
    return int(value)


@dataclasses.dataclass(frozen=True, eq=False)
class TrackingOCP:
    """The tracking optimal control problem (see the module docstring for the formulas).

    A description: it holds data only; :class:`NMPC` builds a solver from it.

    Parameters
    ----------
    model : MecanumModel
        The prediction model; its parameters are the default robot parameters p of the problem.
    horizon : int, default 20
        N, the number of intervals.
    dt : float, default 0.05
        Interval (and control period), s.
    Q : array_like, shape (6, 6) or (6,), optional
        State weight on the error of [X, Y, theta, vx, vy, omega] (default diag(100, 100, 50, 1, 1, 1));
        symmetric positive semidefinite; a vector is a diagonal.
    R : array_like, shape (4, 4) or (4,), optional
        Torque weight (default 0.1 I); symmetric positive definite.
    Qf : array_like, shape (6, 6) or (6,), optional
        Terminal weight (default 10 Q); symmetric positive semidefinite.
    torque_rate_weight : array_like, shape (4, 4) or (4,), optional
        S, weight on ``u_k - u_{k-1}``, ``u_{-1}`` being the previously applied input (default: none, S = 0).
    soft_wheel_speed : bool, default True
        Wheel-speed limits on stages 1..N with slacks (the problem is always feasible); False: hard limits.
    slack_l1 : float, default 1e3
        rho1, the exact-penalty (L1) weight of the slacks, (rad/s)^-1. Above the largest multiplier of a
        wheel-speed constraint the slacks are zero whenever the hard limits can be met.
    slack_l2 : float, default 1e2
        rho2, the quadratic weight of the slacks, (rad/s)^-2, > 0.
    substeps : int, default 1
        RK4 steps per interval.

    Attributes
    ----------
    Q, R, Qf, S : ndarray
        The validated weights as read-only matrices (S is zeros when no torque-rate weight is given).
    """

    model: MecanumModel
    horizon: int = 20
    dt: float = 0.05
    Q: Any = None
    R: Any = None
    Qf: Any = None
    torque_rate_weight: Any = None
    soft_wheel_speed: bool = True
    slack_l1: float = 1e3
    slack_l2: float = 1e2
    substeps: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.model, MecanumModel):
            raise ValueError(f"model={self.model!r} must be a MecanumModel")
        object.__setattr__(self, "horizon", _integer(self.horizon, "horizon", 1))
        object.__setattr__(self, "substeps", _integer(self.substeps, "substeps", 1))
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float, np.integer, np.floating)):
            raise ValueError(f"dt={self.dt!r} must be a positive number of seconds")
        dt = float(self.dt)
        if not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt={self.dt!r} must be a positive, finite number of seconds")
        object.__setattr__(self, "dt", dt)
        Q = _weight(DEFAULT_Q if self.Q is None else self.Q, NX, "Q", definite=False)
        R = _weight(np.full(NU, DEFAULT_R) if self.R is None else self.R, NU, "R", definite=True)
        Qf = _weight(10.0 * Q if self.Qf is None else self.Qf, NX, "Qf", definite=False)
        S = None if self.torque_rate_weight is None else _weight(
            self.torque_rate_weight, NU, "torque_rate_weight", definite=False
        )
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "Qf", Qf)
        object.__setattr__(self, "torque_rate_weight", S)
        if not isinstance(self.soft_wheel_speed, (bool, np.bool_)):
            raise ValueError(f"soft_wheel_speed={self.soft_wheel_speed!r} must be a bool")
        object.__setattr__(self, "soft_wheel_speed", bool(self.soft_wheel_speed))
        object.__setattr__(self, "slack_l1", _nonnegative(self.slack_l1, "slack_l1"))
        object.__setattr__(self, "slack_l2", _nonnegative(self.slack_l2, "slack_l2", positive=True))

    @property
    def S(self) -> np.ndarray:
        """The torque-rate weight, shape (4, 4) (zeros when none was given)."""
        if self.torque_rate_weight is None:
            return np.zeros((NU, NU))
        return np.asarray(self.torque_rate_weight)

    @property
    def has_torque_rate(self) -> bool:
        """True when a torque-rate weight was given."""
        return self.torque_rate_weight is not None

    def discretization(self) -> ca.Function:
        """F: (x (6), u (4), p (8)) -> x_next (6), ``substeps`` RK4 steps over dt."""
        return self.model.discretize(self.dt, steps=self.substeps, parametric=True)

    def reference_window(self, t: float, reference: "Trajectory", theta: float) -> np.ndarray:
        """The reference states at ``t + k dt``, k = 0..N, re-anchored to the heading ``theta``.

        Returns
        -------
        ndarray, shape (N + 1, 6)
        """
        window = np.array(reference.window(float(t), self.dt, self.horizon + 1).state, dtype=float)
        return anchor_reference(window, theta)

    def __repr__(self) -> str:
        def weight(name: str, m: np.ndarray) -> str:
            d = np.diag(m)
            return f"{name}=diag({d.tolist()})" if np.array_equal(m, np.diag(d)) else f"{name}={m.tolist()}"

        parts = [f"model={self.model!r}", f"horizon={self.horizon}", f"dt={self.dt}", weight("Q", self.Q),
                 weight("R", self.R), weight("Qf", self.Qf)]
        if self.has_torque_rate:
            parts.append(weight("torque_rate_weight", self.S))
        parts += [f"soft_wheel_speed={self.soft_wheel_speed}", f"slack_l1={self.slack_l1}",
                  f"slack_l2={self.slack_l2}", f"substeps={self.substeps}"]
        return f"TrackingOCP({', '.join(parts)})"


def anchor_reference(window: np.ndarray, theta: float) -> np.ndarray:
    """The reference window with its heading column unwrapped along k and anchored to ``theta``.

    ``theta_ref_0 += 2 pi round((theta - theta_ref_0) / 2 pi)``, the rest following by ``np.unwrap``, so that
    plain differences ``theta_k - theta_ref_k`` are the wrapped heading errors near the measured heading.

    Parameters
    ----------
    window : ndarray, shape (n, 6)
        Reference states [X, Y, theta, vx, vy, omega].
    theta : float
        The measured heading, rad.

    Returns
    -------
    ndarray, shape (n, 6)
        A new array.
    """
    out = np.array(window, dtype=float)
    th = _unwrap(out[:, _THETA])
    th += _TWO_PI * np.round((float(theta) - th[0]) / _TWO_PI)
    out[:, _THETA] = th
    return out


def _unwrap(theta: np.ndarray) -> np.ndarray:
    """``np.unwrap`` (period 2 pi) of a short vector, without its overhead (equal except at jumps of exactly pi)."""
    out = np.array(theta, dtype=float)
    if out.size > 1:
        jumps = _TWO_PI * np.round(np.diff(out) / _TWO_PI)
        out[1:] -= np.cumsum(jumps)
    return out


# -- variable and row layout, shared by every backend -----------------------------------------------------
class _Layout:
    """Stage-wise order of the decision variables and of the constraint rows.

    Variables: ``x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N`` (no slacks when the limits
    are hard), the order fatrop's and HPIPM's structure detection expect. Rows (without the initial-state
    constraint): ``gap_0, gap_1, wheel_1, ..., gap_{N-1}, wheel_{N-1}, wheel_N``, where ``gap_k`` is
    ``x_{k+1} - F(x_k, u_k)`` and ``wheel_k`` are the wheel-speed rows of stage k: with slacks
    ``J v_k - s_k <= wmax`` (4 rows) then ``J v_k + s_k >= -wmax`` (4 rows); hard: ``-wmax <= J v_k <= wmax``.
    """

    def __init__(self, N: int, soft: bool) -> None:
        self.N, self.soft = N, soft
        keys: list[tuple[str, int, int]] = []
        for k in range(N + 1):
            keys += [("x", k, i) for i in range(NX)]
            if k < N:
                keys += [("u", k, i) for i in range(NU)]
            if soft and k >= 1:
                keys += [("s", k, i) for i in range(NU)]
        self.nz = len(keys)
        pos = {key: j for j, key in enumerate(keys)}
        self.x = np.array([[pos[("x", k, i)] for i in range(NX)] for k in range(N + 1)])
        self.u = np.array([[pos[("u", k, i)] for i in range(NU)] for k in range(N)])
        self.s = np.array([[pos[("s", k, i)] for i in range(NU)] for k in range(1, N + 1)]) if soft else None
        self.var_shift = self._shift(keys, pos)

        self.n_wheel = 2 * NU if soft else NU
        rows: list[tuple[str, int, int]] = []
        for k in range(N):
            rows += [("gap", k, i) for i in range(NX)]
            if k >= 1:
                rows += [("wheel", k, i) for i in range(self.n_wheel)]
        rows += [("wheel", N, i) for i in range(self.n_wheel)]
        self.ng = len(rows)
        rpos = {key: j for j, key in enumerate(rows)}
        self.gap = np.array([[rpos[("gap", k, i)] for i in range(NX)] for k in range(N)])
        self.wheel = np.array([[rpos[("wheel", k, i)] for i in range(self.n_wheel)] for k in range(1, N + 1)])
        self.row_shift = self._shift(rows, rpos)

    @staticmethod
    def _shift(keys: list[tuple[str, int, int]], pos: dict[tuple[str, int, int], int]) -> np.ndarray:
        """Index map of a one-stage shift: entry (kind, k, i) takes (kind, k + 1, i), the last stage keeps its own."""
        return np.array([pos.get((kind, k + 1, i), pos[(kind, k, i)]) for kind, k, i in keys])

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(x (N+1, 6), u (N, 4), s (N, 4) or None) from a variable vector."""
        return z[self.x], z[self.u], (z[self.s] if self.s is not None else None)


def _problem_expressions(ocp: TrackingOCP, layout: _Layout, disturbance: bool = False) -> dict[str, Any]:
    """The problem in CasADi SX symbols, stage-wise (one source for every backend).

    Returns a dict with the symbols ``z`` (nz), ``ref`` (6 (N+1), stage-major), ``p`` (8), ``u_prev`` (4),
    ``x_hat`` (6), the cost ``f`` and the row expressions ``rows`` (ng, in :class:`_Layout` order), plus
    ``F``, the discretization Function, and ``d``: None, or with ``disturbance`` the symbol (3) of a constant
    global-frame wrench [Fx N, Fy N, T N m] in every stage's prediction ``F(x_k, u_k, p, d)`` (then ``F`` takes d
    as its last argument).
    """
    N = ocp.horizon
    if disturbance:
        F = ocp.model.discretize(ocp.dt, steps=ocp.substeps, parametric=True, disturbance=True)
        d = ca.SX.sym("d", 3)
    else:
        F = ocp.discretization()
        d = None
    z = ca.SX.sym("z", layout.nz)
    ref = ca.SX.sym("ref", NX * (N + 1))
    p = ca.SX.sym("p", NP)
    u_prev = ca.SX.sym("u_prev", NU)
    x_hat = ca.SX.sym("x_hat", NX)
    Q, R, Qf = ca.DM(ocp.Q), ca.DM(ocp.R), ca.DM(ocp.Qf)
    S = ca.DM(ocp.S)

    def X(k: int) -> Any:
        return z[layout.x[k].tolist()]

    def U(k: int) -> Any:
        return z[layout.u[k].tolist()]

    def Sl(k: int) -> Any:  # slack of stage k = 1..N
        assert layout.s is not None  # only called when layout.soft
        return z[layout.s[k - 1].tolist()]

    def r(k: int) -> Any:
        return ref[NX * k : NX * (k + 1)]

    f = 0
    for k in range(N):
        e = X(k) - r(k)
        f += ca.bilin(Q, e, e) + ca.bilin(R, U(k), U(k))
        if ocp.has_torque_rate:
            du = U(k) - (u_prev if k == 0 else U(k - 1))
            f += ca.bilin(S, du, du)
    e = X(N) - r(N)
    f += ca.bilin(Qf, e, e)
    if layout.soft:
        for k in range(1, N + 1):
            f += ocp.slack_l1 * ca.sum1(Sl(k)) + ocp.slack_l2 * ca.sumsqr(Sl(k))

    J = kinematics.inverse_kinematics_matrix(ocp.model.symbolic_params(p))
    g: list[Any] = [None] * layout.ng
    for k in range(N):
        pred = F(X(k), U(k), p) if d is None else F(X(k), U(k), p, d)
        gap = X(k + 1) - pred  # written x_{k+1} - F(x_k, u_k) so that fatrop detects the gaps
        for i in range(NX):
            g[layout.gap[k, i]] = gap[i]
    for k in range(1, N + 1):
        w = ca.mtimes(J, X(k)[3:6])
        wheel = ca.vertcat(w - Sl(k), w + Sl(k)) if layout.soft else w
        for i in range(layout.n_wheel):
            g[layout.wheel[k - 1, i]] = wheel[i]
    rows = ca.vertcat(*g)
    return {"z": z, "ref": ref, "p": p, "u_prev": u_prev, "x_hat": x_hat, "f": f, "rows": rows, "F": F, "d": d}


def _bounds(layout: _Layout, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lbz, ubz, lbg, ubg) for the robot parameters p; the initial state is left free (set per solve)."""
    tmax, wmax = float(p[6]), float(p[7])
    lbz = np.full(layout.nz, -np.inf)
    ubz = np.full(layout.nz, np.inf)
    lbz[layout.u] = -tmax
    ubz[layout.u] = tmax
    if layout.s is not None:
        lbz[layout.s] = 0.0
    lbg = np.zeros(layout.ng)
    ubg = np.zeros(layout.ng)
    if layout.soft:
        upper, lower = layout.wheel[:, :NU], layout.wheel[:, NU:]
        lbg[upper], ubg[upper] = -np.inf, wmax
        lbg[lower], ubg[lower] = -wmax, np.inf
    else:
        lbg[layout.wheel], ubg[layout.wheel] = -wmax, wmax
    return lbz, ubz, lbg, ubg


# -- names and results ----------------------------------------------------------------------------------------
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


@dataclasses.dataclass
class _Outcome:
    success: bool
    status: str
    iterations: int
    z: np.ndarray | None


def _bind(function: ca.Function, args: list[np.ndarray], results: list[np.ndarray]) -> Any:
    """A zero-copy evaluator of ``function`` reading ``args`` and writing ``results`` (numpy arrays kept alive)."""
    buf, evaluate = function.buffer()
    for i, a in enumerate(args):
        if a.size != function.nnz_in(i) or a.dtype != np.float64 or not a.flags.c_contiguous:
            raise RuntimeError(f"argument {i} of {function.name()} does not match its {function.nnz_in(i)} nonzeros")
        # casadi's stub wants a size argument that SWIG takes from the buffer itself; numpy's stub declares
        # ndarray.__buffer__ only for Python >= 3.12
        buf.set_arg(i, memoryview(cast("Buffer", a)))  # type: ignore[call-arg]
    for i, r in enumerate(results):
        if r.size != function.nnz_out(i) or r.dtype != np.float64 or not r.flags.c_contiguous:
            raise RuntimeError(f"result {i} of {function.name()} does not match its {function.nnz_out(i)} nonzeros")
        buf.set_res(i, memoryview(cast("Buffer", r)))  # type: ignore[call-arg]
    return buf, evaluate


def _last_line(exc: BaseException) -> str:
    """The telling line of a CasADi exception (its messages carry a trail of C++ source locations)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    lines = [line.split(": ", 1)[1] if ".cpp:" in line.split(": ", 1)[0] and ": " in line else line for line in lines]
    for line in lines:
        if "option" in line.lower() and not line.startswith("Use print_options"):
            return line
    return lines[-1] if lines else type(exc).__name__


def _constant(expr: Any) -> np.ndarray:
    """The numeric value of a constant SX expression, dense."""
    return np.array(ca.evalf(expr), dtype=float)


# -- NLP backends: ipopt, sqp, fatrop ----------------------------------------------------------------------------
_IPOPT_DEFAULTS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "max_iter": 200,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-3,
}
_SQP_DEFAULTS: dict[str, Any] = {
    "qpsol": "piqp",
    "max_iter": 50,
    "tol_pr": 1e-6,
    "tol_du": 1e-6,
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    # the exact Lagrangian Hessian: Gauss-Newton ("gauss-newton", the constant cost Hessian through hess_lag) needs
    # tens of iterations when the slacks' large multipliers (rho1 = 1e3) put curvature into the constraints
    "hessian_approximation": "exact",
}
# fatrop stalls (dual infeasibility ~1e-3, growing regularization) when all four wheels saturate together: the four
# wheel-speed rows are linearly dependent there (w1 + w2 = w3 + w4), LICQ fails. An acceptable point (absolute dual
# infeasibility 1e-2 on an objective of order 1e3) counts as success, like IPOPT's Solved_To_Acceptable_Level.
_FATROP_DEFAULTS: dict[str, Any] = {
    "print_level": 0,
    "tol": 1e-8,
    "max_iter": 200,
    "tol_acceptable": 1e-2,
    "acceptable_iter": 15,
}
#: Options of CasADi's fatrop interface itself (the others go to fatrop).
_FATROP_INTERFACE_OPTIONS = frozenset({"convexify_strategy", "convexify_margin", "debug"})


class _NLPBackend:
    """The multiple-shooting NLP handed to ``casadi.nlpsol`` (IPOPT, sqpmethod or fatrop).

    Parameters of the NLP: ``[x_hat (6), ref (6 (N+1)), p (8), u_prev (4)]``, followed by the wrench
    ``d (3)`` when the problem has one. The constraints are ``x_0 - x_hat = 0`` followed by the :class:`_Layout`
    rows.
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        layout: _Layout,
        ex: dict[str, Any],
        solver: SolverName,
        options: Mapping[str, Any],
        jit: Mapping[str, Any] | None,
    ) -> None:
        self.layout = layout
        z = ex["z"]
        init = z[layout.x[0].tolist()] - ex["x_hat"]
        g = ca.vertcat(init, ex["rows"])
        P = ca.vertcat(ex["x_hat"], ex["ref"], ex["p"], ex["u_prev"])
        self.has_disturbance = ex["d"] is not None
        if self.has_disturbance:
            P = ca.vertcat(P, ex["d"])
        self.d = np.zeros(3)
        nlp = {"x": z, "f": ex["f"], "g": g, "p": P}
        self.ng = NX + layout.ng
        opts: dict[str, Any] = {"print_time": False}
        if jit:
            opts.update(jit)
        if solver is SolverName.IPOPT:
            raw = dict(_IPOPT_DEFAULTS)
            raw.update({k.removeprefix("ipopt."): v for k, v in options.items()})
            opts["ipopt"] = raw
            plugin = "ipopt"
        elif solver is SolverName.FATROP:
            raw = dict(_FATROP_DEFAULTS)
            interface = {k: v for k, v in options.items() if k in _FATROP_INTERFACE_OPTIONS}
            raw.update({k.removeprefix("fatrop."): v for k, v in options.items() if k not in interface})
            _, _, lbg, ubg = self._row_bounds(ocp.model.p_nominal)
            opts.update({"structure_detection": "auto", "equality": [bool(e) for e in lbg == ubg], "fatrop": raw})
            self.max_iter = int(raw["max_iter"])
            opts.update(interface)
            plugin = "fatrop"
        else:
            raw = dict(_SQP_DEFAULTS)
            raw.update(options)
            if raw.get("hessian_approximation") == "gauss-newton":
                raw.pop("hessian_approximation")
                raw["hess_lag"] = self._gauss_newton_hessian(ex, P)
            qp_opts = {"print_time": False, "error_on_fail": False}
            qp_opts.update(raw.pop("qpsol_options", {}))
            raw["qpsol_options"] = qp_opts
            opts.update(raw)
            plugin = "sqpmethod"
        self.plugin = plugin
        # CasADi writes the generated source of a compiled NLP into the working directory (not into the jit
        # directory): build it from inside the private temporary directory
        where = contextlib.chdir(jit["jit_options"]["directory"]) if jit else contextlib.nullcontext()
        with where:
            self.solver = ca.nlpsol(f"nmpc_{solver.value}", plugin, nlp, opts)
            if plugin == "fatrop" and options:
                self._check_fatrop_options(ocp, layout)
        self.lam_x = np.zeros(layout.nz)
        self.lam_g = np.zeros(self.ng)
        self.lam_x_guess = self.lam_x.copy()
        self.lam_g_guess = self.lam_g.copy()
        self.var_shift = layout.var_shift
        # initial-state rows keep their own multipliers; the rest shift like their stage
        self.row_shift = np.concatenate([np.arange(NX), NX + layout.row_shift])
        self.set_params(ocp.model.p_nominal)
        self.z_guess = np.zeros(layout.nz)
        self.window = np.zeros((ocp.horizon + 1, NX))
        self.u_prev = np.zeros(NU)

    def _check_fatrop_options(self, ocp: TrackingOCP, layout: _Layout) -> None:
        """fatrop reads its options at the first solve: try one, so that a bad option is an error now."""
        _, _, lbg, ubg = self._row_bounds(ocp.model.p_nominal)
        lbz, ubz, _, _ = self._row_bounds(ocp.model.p_nominal)
        P = np.concatenate([np.zeros(NX), np.zeros(NX * (ocp.horizon + 1)), ocp.model.p_nominal, np.zeros(NU)])
        if self.has_disturbance:
            P = np.concatenate([P, self.d])
        try:
            self.solver(x0=np.zeros(layout.nz), p=P, lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:
            raise ValueError(f"fatrop_options were rejected: {_last_line(exc)}") from None

    def _gauss_newton_hessian(self, ex: dict[str, Any], P: Any) -> ca.Function:
        """The Gauss-Newton Hessian: the Lagrangian's replaced by the (constant, convex) cost Hessian."""
        z = ex["z"]
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.ng)
        H = ca.hessian(ex["f"], z)[0]
        return ca.Function(
            "nlp_hess_l", [z, P, lam_f, lam_g], [lam_f * H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
        )

    def _row_bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        lbz, ubz, lbg, ubg = _bounds(self.layout, p)
        return lbz, ubz, np.concatenate([np.zeros(NX), lbg]), np.concatenate([np.zeros(NX), ubg])

    def set_params(self, p: np.ndarray) -> None:
        self.p = np.array(p, dtype=float)
        self.lbz, self.ubz, self.lbg, self.ubg = self._row_bounds(self.p)

    def reset_duals(self) -> None:
        self.lam_x[:] = 0.0
        self.lam_g[:] = 0.0

    reset = reset_duals

    def set_disturbance(self, d: np.ndarray) -> None:
        """The wrench (3) of the next solve (a problem with a disturbance parameter only)."""
        self.d[:] = d

    def prepare(self, z_guess: np.ndarray, warm: bool, window: np.ndarray, u_prev: np.ndarray) -> None:
        self.z_guess = z_guess
        if warm:
            self.lam_x_guess = self.lam_x[self.var_shift]
            self.lam_g_guess = self.lam_g[self.row_shift]
        else:
            self.lam_x_guess = np.zeros_like(self.lam_x)
            self.lam_g_guess = np.zeros_like(self.lam_g)
        self.window = window
        self.u_prev = u_prev

    def solve(self, x_hat: np.ndarray, window: np.ndarray) -> _Outcome:
        P = np.concatenate([x_hat, window.ravel(), self.p, self.u_prev])
        if self.has_disturbance:
            P = np.concatenate([P, self.d])
        sol = self.solver(
            x0=self.z_guess,
            p=P,
            lbx=self.lbz,
            ubx=self.ubz,
            lbg=self.lbg,
            ubg=self.ubg,
            lam_x0=self.lam_x_guess,
            lam_g0=self.lam_g_guess,
        )
        stats = self.solver.stats()
        success = bool(stats.get("success", False))
        status = stats.get("return_status", "")
        iterations = int(stats.get("iter_count", 0) or 0)
        if self.plugin == "fatrop":
            flag = int(status) if isinstance(status, (int, float)) else -1
            if flag == 0:
                status = "Solve_Succeeded"
            elif flag == 1 and iterations < self.max_iter:
                # fatrop returns flag 1 both for "converged to an acceptable point" and "maximum iterations"
                success, status = True, "Solved_To_Acceptable_Level"
            else:
                status = f"{stats.get('unified_return_status', '')} (fatrop return flag {status})"
        z = np.asarray(sol["x"], dtype=float).ravel()
        if not np.all(np.isfinite(z)):
            success, status = False, f"{status} (non-finite solution)"
        if success:
            self.lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
            self.lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
        else:
            self.lam_x[:] = 0.0
            self.lam_g[:] = 0.0
        return _Outcome(success, status, iterations, z if success else None)

    def turn_guess(self, turns: float) -> None:
        """Move the guess's headings by ``turns`` (whole turns, rad)."""
        self.z_guess = self.z_guess.copy()
        self.z_guess[self.layout.x[:, _THETA]] += turns


# -- the real-time iteration ------------------------------------------------------------------------------------
_OSQP_DEFAULTS: dict[str, Any] = {
    "verbose": False,
    "eps_abs": 1e-6,
    "eps_rel": 1e-6,
    "polishing": False,
    "warm_starting": True,
    "max_iter": 10000,
    "check_termination": 5,
    "adaptive_rho_interval": 25,  # iteration-based (the default adapts on timings: not reproducible)
    # OSQP re-equilibrates the matrices at every update of A: 3 Ruiz passes instead of 10 cost half the
    # update and no more ADMM iterations here
    "scaling": 3,
}


class _RTIBackend:
    """One Gauss-Newton SQP iteration per sample on the multiple-shooting problem.

    The QP is the problem with the dynamics linearized at the guess (zbar = shifted previous solution):
    ``x_{k+1} = a_k + A_k x_k + B_k u_k``, ``A_k = dF/dx``, ``B_k = dF/du`` at (xbar_k, ubar_k),
    ``a_k = F(xbar_k, ubar_k) - A_k xbar_k - B_k ubar_k``, in the absolute variables; its cost is the
    problem's (quadratic) cost, its Hessian constant. The solution is the next iterate.

    The stage linearization is one CasADi function mapped over the N stages; its nonzeros are scattered into
    the QP's constraint matrix (whose other entries depend on p only and are refreshed by ``set_params``).
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        layout: _Layout,
        ex: dict[str, Any],
        qp_solver: QPSolverName,
        osqp_settings: Mapping[str, Any],
        conic_options: Mapping[str, Any],
        iterations: int,
        jit: Mapping[str, Any] | None,
    ) -> None:
        self.layout = layout
        self.N = N = ocp.horizon
        self.qp_solver = qp_solver
        self.iterations = iterations
        z, p, ref, u_prev, F, d = ex["z"], ex["p"], ex["ref"], ex["u_prev"], ex["F"], ex["d"]
        nz, ng = layout.nz, layout.ng
        self.has_disturbance = d is not None

        # the stage linearization (A_k, B_k, a_k) = lin(xbar_k, ubar_k, p), mapped over the stages; with a
        # disturbance parameter d: lin(xbar_k, ubar_k, p, d), also giving E_k = dF/dd (dense, 6 x 3), with which a
        # new estimate of d corrects the affine terms between linearizations
        xs, us = ca.SX.sym("xbar", NX), ca.SX.sym("ubar", NU)
        Fk = F(xs, us, p) if d is None else F(xs, us, p, d)
        Ak, Bk = ca.jacobian(Fk, xs), ca.jacobian(Fk, us)
        ak = Fk - ca.mtimes(Ak, xs) - ca.mtimes(Bk, us)
        stage_opts: dict[str, Any] = dict(jit) if jit else {}
        ins, in_names, outs, out_names = [xs, us, p], ["xbar", "ubar", "p"], [Ak, Bk, ak], ["A", "B", "a"]
        if d is not None:
            ins, in_names = ins + [d], in_names + ["d"]
            outs, out_names = outs + [ca.densify(ca.jacobian(Fk, d))], out_names + ["E"]
        stage = ca.Function("rti_stage", ins, outs, in_names, out_names, stage_opts)
        constant_inputs = [2] if d is None else [2, 3]
        mapped = stage.map("rti_stages", "serial", N, constant_inputs, [])
        if not jit:  # flatten into one SX function: fewer virtual-machine instructions than the map
            Xs, Us = ca.SX.sym("Xbar", NX, N), ca.SX.sym("Ubar", NU, N)
            sym_ins = [Xs, Us, p] if d is None else [Xs, Us, p, d]
            mapped = ca.Function(
                "rti_stages",
                sym_ins,
                cast("tuple[ca.SX, ...]", mapped(*sym_ins)),  # several outputs: a tuple (casadi's stub says one SX)
                ["Xbar", "Ubar", *in_names[2:]],
                out_names,
            )
        self.spA_k, self.spB_k = Ak.sparsity(), Bk.sparsity()
        nA, nB = self.spA_k.nnz(), self.spB_k.nnz()
        self.xbar = np.zeros(NX * N)
        self.ubar = np.zeros(NU * N)
        self.p = np.array(ocp.model.p_nominal, dtype=float)
        self.A_nz = np.zeros(nA * N)
        self.B_nz = np.zeros(nB * N)
        self.a = np.zeros(NX * N)
        self.d = np.zeros(3)
        self.E = np.zeros(NX * 3 * N)
        if d is None:
            self._stages = _bind(mapped, [self.xbar, self.ubar, self.p], [self.A_nz, self.B_nz, self.a])
        else:
            self._stages = _bind(
                mapped, [self.xbar, self.ubar, self.p, self.d], [self.A_nz, self.B_nz, self.a, self.E]
            )
        self._lin_function = mapped

        # the linearized rows in terms of placeholder symbols for the A_k, B_k nonzeros
        Asym, Bsym = ca.SX.sym("A", nA * N), ca.SX.sym("B", nB * N)
        g = [ex["rows"][i] for i in range(ng)]
        for k in range(N):
            A_k = ca.SX(self.spA_k, Asym[k * nA : (k + 1) * nA])
            B_k = ca.SX(self.spB_k, Bsym[k * nB : (k + 1) * nB])
            xk, uk = z[layout.x[k].tolist()], z[layout.u[k].tolist()]
            gap = z[layout.x[k + 1].tolist()] - ca.mtimes(A_k, xk) - ca.mtimes(B_k, uk)
            for i in range(NX):
                g[layout.gap[k, i]] = gap[i]
        A_rows = ca.jacobian(ca.vertcat(*g), z)
        self._placeholders = (Asym, Bsym, p)

        # cost: 1/2 z' H z + q' z with q = q0 + G_ref ref + G_u u_prev
        f = ex["f"]
        self.H = sp.csc_matrix(_constant(ca.hessian(f, z)[0]))
        grad0 = ca.substitute(ca.gradient(f, z), z, ca.DM.zeros(nz))
        zeros = [ca.DM.zeros(ref.shape[0]), ca.DM.zeros(NU)]
        self.q0 = _constant(ca.substitute([grad0], [ref, u_prev], zeros)[0]).ravel()
        self.G_ref = sp.csr_matrix(_constant(ca.jacobian(grad0, ref)))
        self.G_u = sp.csr_matrix(_constant(ca.jacobian(grad0, u_prev))) if ocp.has_torque_rate else None
        theta_ones = np.zeros(ref.shape[0])
        theta_ones[_THETA::NX] = 1.0
        self.dq_theta = self.G_ref @ theta_ones  # q changes by 2 pi m dq_theta when the reference turns by 2 pi m

        self.z_bar = np.zeros(nz)
        self.gap_rows = layout.gap.ravel()
        self.q_prep = np.zeros(nz)

        if qp_solver is QPSolverName.OSQP:
            self._setup_osqp(layout, A_rows, osqp_settings)
        else:
            self._setup_conic(layout, A_rows, qp_solver, conic_options)
        self.set_params(self.p)

    def _scatter_map(self, matrix: Any) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        """For a constraint matrix in the placeholders: (template(p) -> nonzeros, positions of the A_k and B_k
        nonzeros among them, their coefficients)."""
        Asym, Bsym, p = self._placeholders
        nzv = ca.vertcat(*matrix.nonzeros())
        AB = ca.vertcat(Asym, Bsym)
        M = ca.jacobian(nzv, AB)
        if ca.depends_on(M, ca.vertcat(AB, p)):
            raise RuntimeError("the constraint matrix is not linear in the stage Jacobians")
        Mv = sp.csc_matrix(_constant(M))
        counts = np.diff(Mv.indptr)
        if not np.all(counts == 1):
            raise RuntimeError("a stage Jacobian entry does not appear exactly once in the constraint matrix")
        positions = Mv.indices.copy()
        coefficients = Mv.data.copy()
        template = ca.Function("rti_template", [p], [ca.substitute(nzv, AB, ca.DM.zeros(AB.shape[0]))])
        return template, positions, coefficients

    # -- OSQP: rows [A(zbar); E] with E selecting the bounded variables (x_0, u, s) ------------------------------
    def _setup_osqp(self, layout: _Layout, A_rows: Any, settings: Mapping[str, Any]) -> None:

        nz, ng = layout.nz, layout.ng
        bounded = [layout.x[0], layout.u.ravel()]
        if layout.s is not None:
            bounded.append(layout.s.ravel())
        self.bounded = np.sort(np.concatenate(bounded))
        nb = self.bounded.size
        E = ca.SX(nb, nz)
        for r, j in enumerate(self.bounded):
            E[r, int(j)] = 1.0
        A_full = ca.vertcat(A_rows, E)
        spA = A_full.sparsity()
        self.m = ng + nb
        self._template, self._positions, self._coefficients = self._scatter_map(A_full)
        self.Ax_template = np.zeros(spA.nnz())
        self.Ax = np.zeros(spA.nnz())
        row_of_var = {int(j): ng + r for r, j in enumerate(self.bounded)}
        self.x0_rows = np.array([row_of_var[int(j)] for j in layout.x[0]])
        # dual shift: A rows like their stage; bound rows like their variable; x_0's rows take gap_0's multipliers
        # (the initial-state multiplier of the shifted problem is the costate of x_1 in the previous one)
        x0_set = set(layout.x[0].tolist())
        y_shift = np.empty(self.m, dtype=int)
        y_shift[:ng] = layout.row_shift
        for r, j in enumerate(self.bounded):
            y_shift[ng + r] = -1 if int(j) in x0_set else row_of_var[int(layout.var_shift[j])]
        y_shift[self.x0_rows] = layout.gap[0]
        self.y_shift = y_shift
        self.y = np.zeros(self.m)
        self.y_sol = np.zeros(self.m)
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        # set up with unit values so that no entry of the pattern is dropped as an explicit zero
        A0 = sp.csc_matrix((np.ones(spA.nnz()), np.array(spA.row()), np.array(spA.colind())), shape=(self.m, nz))
        opts = dict(_OSQP_DEFAULTS)
        opts.update(settings)
        self._osqp_setup = (sp.triu(self.H, format="csc"), A0, opts)
        self._new_osqp()

    def _new_osqp(self) -> None:
        """A freshly set-up OSQP (its step size rho adapts during a run: a new run starts from scratch)."""
        import osqp

        P, A0, opts = self._osqp_setup
        self.osqp = osqp.OSQP()
        self.osqp.setup(P, np.zeros(P.shape[0]), A0, -np.ones(self.m), np.ones(self.m), **opts)

    # -- HPIPM / DAQP through casadi.conic ---------------------------------------------------------------------
    def _setup_conic(self, layout: _Layout, A_rows: Any, qp_solver: QPSolverName, options: Mapping[str, Any]) -> None:
        nz, ng = layout.nz, layout.ng
        # HPIPM wants stages [x_k, u_k] with only a state at the last stage: the terminal slacks s_N become part
        # of an augmented terminal state, set by an extra control sigma of stage N-1 (gap row s_N - sigma = 0).
        # The QP is the same; sigma only carries s_N across the last gap.
        self.augment = qp_solver is QPSolverName.HPIPM and layout.soft
        n_aug = NU if self.augment else 0
        nzh, ngh = nz + n_aug, ng + n_aug
        if self.augment:
            insert_at = int(layout.x[self.N, 0])  # sigma goes right before x_N
            self.z_pos = np.array([j if j < insert_at else j + n_aug for j in range(nz)])
            self.sigma_pos = np.arange(insert_at, insert_at + n_aug)
            row_insert = int(layout.gap[self.N - 1, -1]) + 1  # the s_N rows follow gap_{N-1}
            self.row_pos = np.array([i if i < row_insert else i + n_aug for i in range(ng)])
            extra_rows = np.arange(row_insert, row_insert + n_aug)
        else:
            self.z_pos = np.arange(nz)
            self.sigma_pos = np.arange(0)
            self.row_pos = np.arange(ng)
            extra_rows = np.arange(0)
        zh = ca.SX.sym("zh", nzh)
        zc = zh[self.z_pos.tolist()]
        rows_lin = ca.mtimes(A_rows, zc)
        parts: list[Any] = [None] * ngh
        for i in range(ng):
            parts[int(self.row_pos[i])] = rows_lin[i]
        if self.augment:
            assert layout.s is not None  # augment implies layout.soft
            sN = zc[layout.s[-1].tolist()]
            sigma = zh[self.sigma_pos.tolist()]
            for i in range(n_aug):
                parts[int(extra_rows[i])] = sN[i] - sigma[i]
        Ah = ca.jacobian(ca.vertcat(*parts), zh)
        Hh = np.zeros((nzh, nzh))
        Hh[np.ix_(self.z_pos, self.z_pos)] = self.H.toarray()
        Hh_csc = sp.csc_matrix(Hh)
        Hh_csc.sort_indices()
        sparsity = ca.Sparsity(nzh, nzh, Hh_csc.indptr.tolist(), Hh_csc.indices.tolist())
        self.Hh = ca.DM(sparsity, Hh_csc.data)
        self.nzh, self.ngh = nzh, ngh
        self.spA_h = Ah.sparsity()
        self._template, self._positions, self._coefficients = self._scatter_map(Ah)
        self.Ax_template = np.zeros(self.spA_h.nnz())
        self.Ax = np.zeros(self.spA_h.nnz())
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if qp_solver is QPSolverName.HPIPM:
            # the tightest residuals HPIPM reaches here (its complementarity stalls near 1e-8 with the 1e8 it puts
            # for infinite bounds); the torques then agree with DAQP's exact active-set solution to ~1e-8
            opts["hpipm"] = {
                "res_g_max": 1e-10,
                "res_b_max": 1e-10,
                "res_d_max": 1e-8,
                "res_m_max": 1e-7,
                "iter_max": 100,
            }
        opts.update(options)
        self.conic = ca.conic("rti_qp", qp_solver.value, {"h": self.Hh.sparsity(), "a": self.spA_h}, opts)
        self.lam_a = np.zeros(ngh)
        self.lam_x = np.zeros(nzh)
        self.lam_a_guess = np.zeros(ngh)
        self.lam_x_guess = np.zeros(nzh)
        # shifts in the augmented numbering (sigma keeps its own)
        self.xh_shift = np.arange(nzh)
        self.xh_shift[self.z_pos] = self.z_pos[layout.var_shift]
        self.ah_shift = np.arange(ngh)
        self.ah_shift[self.row_pos] = self.row_pos[layout.row_shift]
        self.lba = np.zeros(ngh)
        self.uba = np.zeros(ngh)
        self.lbx = np.zeros(nzh)
        self.ubx = np.zeros(nzh)

    # -- common ----------------------------------------------------------------------------------------------
    def set_params(self, p: np.ndarray) -> None:
        self.p[:] = p
        self.Ax_template[:] = np.asarray(self._template(self.p), dtype=float).ravel()
        lbz, ubz, lbg, ubg = _bounds(self.layout, self.p)
        if self.qp_solver is QPSolverName.OSQP:
            ng = self.layout.ng
            self.l[:ng], self.u[:ng] = lbg, ubg
            self.l[ng:], self.u[ng:] = lbz[self.bounded], ubz[self.bounded]
        else:
            self.lba[:] = 0.0
            self.uba[:] = 0.0
            self.lba[self.row_pos], self.uba[self.row_pos] = lbg, ubg
            self.lbx[:] = -np.inf
            self.ubx[:] = np.inf
            self.lbx[self.z_pos], self.ubx[self.z_pos] = lbz, ubz

    def reset(self) -> None:
        """Forget everything learned in a run: multipliers and OSQP's adapted step size rho."""
        self.reset_duals()
        if self.qp_solver is QPSolverName.OSQP:
            self._new_osqp()

    def reset_duals(self) -> None:
        if self.qp_solver is QPSolverName.OSQP:
            self.y_sol[:] = 0.0
        else:
            self.lam_a[:] = 0.0
            self.lam_x[:] = 0.0

    def linearization(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (N, 6, 6), B (N, 6, 4), a (N, 6)) of the dynamics at the stages of the variable vector z."""
        lay = self.layout
        X = np.asarray(z, dtype=float)[lay.x[: self.N]]
        U = np.asarray(z, dtype=float)[lay.u]
        args = [X.T, U.T, self.p] if not self.has_disturbance else [X.T, U.T, self.p, self.d]
        A, B, a = self._lin_function(*args)[:3]
        A, B = np.asarray(ca.densify(A)), np.asarray(ca.densify(B))
        return (
            A.reshape(NX, self.N, NX).transpose(1, 0, 2),
            B.reshape(NX, self.N, NU).transpose(1, 0, 2),
            np.asarray(a).T.copy(),
        )

    def set_disturbance(self, d: np.ndarray) -> None:
        """A new wrench d (3) for the QP: the affine terms of the current linearization move by ``E_k (d - d_lin)``
        (first order; the next preparation linearizes at the new d)."""
        delta = np.asarray(d, dtype=float) - self.d
        if not np.any(delta):
            return
        self.d[:] = d
        E = self.E.reshape(self.N, 3, NX)  # stage k: E_k column-major
        self.a += np.einsum("kji,j->ki", E, delta).ravel()
        self._set_gap_rhs()

    def _set_gap_rhs(self) -> None:
        if self.qp_solver is QPSolverName.OSQP:
            self.l[self.gap_rows] = self.a
            self.u[self.gap_rows] = self.a
        else:
            rows = self.row_pos[self.gap_rows]
            self.lba[rows] = self.a
            self.uba[rows] = self.a

    def _linearize(self) -> None:
        lay = self.layout
        self.xbar[:] = self.z_bar[lay.x[: self.N]].ravel()
        self.ubar[:] = self.z_bar[lay.u].ravel()
        self._stages[1]()
        Ax = self.Ax
        Ax[:] = self.Ax_template
        Ax[self._positions] = self._coefficients * np.concatenate([self.A_nz, self.B_nz])
        if self.qp_solver is QPSolverName.OSQP:
            self.l[self.gap_rows] = self.a
            self.u[self.gap_rows] = self.a
            self.osqp.update(Ax=Ax)
        else:
            rows = self.row_pos[self.gap_rows]
            self.lba[rows] = self.a
            self.uba[rows] = self.a

    def prepare(self, z_guess: np.ndarray, warm: bool, window: np.ndarray, u_prev: np.ndarray) -> None:
        self.z_bar[:] = z_guess
        if self.qp_solver is QPSolverName.OSQP:
            if warm:
                self.y[:] = self.y_sol[self.y_shift]
            else:
                self.y[:] = 0.0
        elif warm:
            self.lam_a_guess = self.lam_a[self.ah_shift]
            self.lam_x_guess = self.lam_x[self.xh_shift]
        else:
            self.lam_a_guess = np.zeros(self.ngh)
            self.lam_x_guess = np.zeros(self.nzh)
        self._linearize()
        q = self.q0 + self.G_ref @ window.ravel()
        if self.G_u is not None:
            q += self.G_u @ u_prev
        self.q_prep = q

    def turn_guess(self, turns: float) -> None:
        """Move the guess's headings by ``turns`` (whole turns, rad) and linearize again."""
        self.z_bar[self.layout.x[:, _THETA]] += turns
        self._linearize()

    def solve(self, x_hat: np.ndarray, turns: float) -> _Outcome:
        """The QP(s) for the measured state; ``turns`` = 2 pi m by which the reference was re-anchored."""
        q = self.q_prep + turns * self.dq_theta if turns else self.q_prep
        total_iterations = 0
        status = ""
        z = self.z_bar
        for it in range(self.iterations):
            if it > 0:
                self.z_bar[:] = z
                self._linearize()
            if self.qp_solver is QPSolverName.OSQP:
                ok, status, n, z = self._solve_osqp(x_hat, q)
            else:
                ok, status, n, z = self._solve_conic(x_hat, q)
            total_iterations += n
            if not ok:
                return _Outcome(False, status, total_iterations, None)
        return _Outcome(True, status, total_iterations, z)

    def _solve_osqp(self, x_hat: np.ndarray, q: np.ndarray) -> tuple[bool, str, int, np.ndarray]:
        self.l[self.x0_rows] = x_hat
        self.u[self.x0_rows] = x_hat
        self.osqp.update(q=q, l=self.l, u=self.u)
        self.osqp.warm_start(x=self.z_bar, y=self.y)
        res = self.osqp.solve(raise_error=False)
        status = str(res.info.status)
        ok = res.info.status_val in (1, 2)  # solved, solved inaccurate
        z = np.array(res.x, dtype=float)
        if ok and np.all(np.isfinite(z)):
            self.y_sol = np.array(res.y, dtype=float)
            self.y[:] = self.y_sol
            return True, status, int(res.info.iter), z
        self.y_sol[:] = 0.0
        return False, status, int(res.info.iter), z

    def _solve_conic(self, x_hat: np.ndarray, q: np.ndarray) -> tuple[bool, str, int, np.ndarray]:
        x0_pos = self.z_pos[self.layout.x[0]]
        self.lbx[x0_pos] = x_hat
        self.ubx[x0_pos] = x_hat
        g = np.zeros(self.nzh)
        g[self.z_pos] = q
        x0 = np.zeros(self.nzh)
        x0[self.z_pos] = self.z_bar
        if self.augment:
            assert self.layout.s is not None  # augment implies layout.soft
            x0[self.sigma_pos] = self.z_bar[self.layout.s[-1]]
        sol = self.conic(
            h=self.Hh,
            g=g,
            a=ca.DM(self.spA_h, self.Ax),
            lba=self.lba,
            uba=self.uba,
            lbx=self.lbx,
            ubx=self.ubx,
            x0=x0,
            lam_x0=self.lam_x_guess,
            lam_a0=self.lam_a_guess,
        )
        stats = self.conic.stats()
        ok = bool(stats.get("success", False))
        status = f"{stats.get('unified_return_status', '')} ({self.qp_solver.value} {stats.get('return_status', '')})"
        zh = np.asarray(sol["x"], dtype=float).ravel()
        z = zh[self.z_pos]
        n = max(int(stats.get("iter_count", 0) or 0), 0)
        if ok and np.all(np.isfinite(z)):
            self.lam_a = np.asarray(sol["lam_a"], dtype=float).ravel()
            self.lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
            self.lam_a_guess, self.lam_x_guess = self.lam_a, self.lam_x
            return True, status, n, z
        self.lam_a[:] = 0.0
        self.lam_x[:] = 0.0
        return False, status, n, z


# -- the controller ------------------------------------------------------------------------------------------
def _observer_gain(value: Any) -> float | None:
    """The disturbance observer's gain: None, or a number in (0, 1]. ValueError naming the value."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"disturbance_observer={value!r} must be a gain in (0, 1] or None")
    g = float(value)
    if not (math.isfinite(g) and 0.0 < g <= 1.0):
        raise ValueError(f"disturbance_observer={value!r} must be a gain in (0, 1] or None")
    return g


class NMPC:
    """Nonlinear model predictive control of a mecanum-drive robot along a global-frame reference.

    Solves the :class:`TrackingOCP` at every step from the measured state and applies the first input.
    All CasADi functions and solvers are built here, once; a step only sets parameters and warm starts.
    Every backend solves the same NLP (same variables, constraints and re-anchored reference window).

    Backends (``solver``):

    - ``"ipopt"``: IPOPT to convergence (tol 1e-8, monotone barrier from mu = 1e-3), warm started from the
      shifted previous primal and dual solution: the accuracy reference.
    - ``"sqp"``: CasADi's ``sqpmethod`` (exact Hessian, line search, tol 1e-6) with PIQP, an interior-point QP
      solver. The other QP solvers in the casadi wheel, on this problem (``benchmarks/results/solve_time.md``):
      qrqp and DAQP (active set) stall on the four wheel-speed rows per stage, which are linearly dependent in
      the three body velocities (w1 + w2 = w3 + w4), and end in "search direction too small"; OSQP is too
      inexact for the SQP's convergence test; ProxQP and HiGHS stop early the same way; qpOASES converges,
      10-50 times slower; HPIPM's structure detection cannot place the terminal slacks. The Gauss-Newton
      Hessian (``sqp_options={"hessian_approximation": "gauss-newton"}``, the constant cost Hessian) needs
      tens of iterations after a hard start, where the slacks' large multipliers bend the constraints.
    - ``"fatrop"``: CasADi's fatrop interface with structure detection (stage-wise variables, gaps written
      ``x_{k+1} - F(x_k, u_k)``). Where all four wheels saturate together the wheel-speed rows are dependent and
      fatrop's dual infeasibility stalls near 1e-3; an acceptable point (fatrop's ``tol_acceptable`` = 1e-2,
      absolute, on an objective of order 1e3, held for 15 iterations) counts as success, status
      ``"Solved_To_Acceptable_Level"``, as IPOPT's does.
    - ``"rti"``: the real-time iteration (below).

    The real-time iteration, at time t with measurement x_hat: *preparation* (``prepare(t, reference)``):
    shift the previous solution by one stage (``xbar_k = x*_{k+1}``, ``ubar_k = u*_{k+1}``, the last state
    ``F(x*_N, u*_{N-1})``, the last input repeated; slacks and multipliers shifted alike), linearize the
    dynamics there (one CasADi function for all stages, scattered into the constraint matrix), and update the
    QP matrices in place; *feedback* (``feedback(x)``): fix ``x_0 = x_hat``, re-anchor the reference
    headings, solve the QP once (one full Gauss-Newton step in absolute variables) and apply ``u_0``; the QP's
    primal and dual solution is kept for the next shift. **The first step after** ``reset(x0)`` **starts from**
    ``x0`` **repeated along the horizon with zero torques**, zero slacks and zero multipliers (no feed-forward);
    without a ``reset`` the first measurement takes the place of x0. A measured heading that jumped by whole
    turns (a wrapped measurement) moves the guess's headings by the same turns before the solve.
    The QP solver is OSQP (matrices updated in place, primal and dual warm start; defaults eps_abs = eps_rel =
    1e-6, no polishing, 3 scaling passes, rho adapted every 25 iterations), or HPIPM or DAQP through
    ``casadi.conic``, which solve the QP exactly (for checks against the generated C solver).
    ``StepInfo.iterations`` counts the QP solver's iterations (OSQP's ADMM iterations; DAQP reports none).

    A failed solve (also a solver exception, a non-finite measured state or reference) never raises in
    ``step``: the previous plan's next input is applied (zero torque when there is none), ``success=False``,
    ``fallback=True``, ``x_pred=None``, and the status says why; the next step starts from that plan shifted
    once more. The applied torques are always clamped to the limits; ``StepInfo.clamped`` says when the clamp
    acted (an interior-point solution up to 1e-6 relative beyond a bound is clipped without counting).

    Parameters
    ----------
    ocp : TrackingOCP
    solver : {"rti", "ipopt", "sqp", "fatrop"}
    qp_solver : {"osqp", "hpipm", "daqp"}
        QP solver of the ``"rti"`` backend.
    ipopt_options : mapping, optional
        Raw IPOPT options (``"tol"`` or ``"ipopt.tol"``), for ``solver="ipopt"``.
    sqp_options : mapping, optional
        ``sqpmethod`` options (e.g. ``{"qpsol": "qpoases"}``, ``{"hessian_approximation": "gauss-newton"}``),
        for ``solver="sqp"``.
    fatrop_options : mapping, optional
        Raw fatrop options (and the interface's ``convexify_strategy``, ``convexify_margin``, ``debug``), for
        ``solver="fatrop"``; checked by one trial solve at construction.
    osqp_settings : mapping, optional
        OSQP settings (``eps_abs``, ``eps_rel``, ``polishing``, ...), for ``solver="rti"`` with OSQP.
    qp_options : mapping, optional
        ``casadi.conic`` options, for ``solver="rti"`` with HPIPM or DAQP.
    rti_iterations : int, default 1
        Gauss-Newton iterations per sample of the ``"rti"`` backend (1: the real-time iteration; more: SQP
        with full steps, which converges to the NLP's solution).
    jit : bool, default False
        Compile the CasADi functions with the system C compiler (gcc, cc or clang) in a temporary directory,
        removed right after the build: the RTI's linearization (0.2 s) or the whole NLP (15-30 s). For the NLP
        backends the build runs with that directory as the working directory (CasADi writes the NLP's source
        into the working directory), so construct them outside of threads that depend on it.
    disturbance_observer : float in (0, 1], optional
        Offset-free MPC: the gain g of a disturbance estimate. None (default): no estimate, the problem above.
        With a gain, the problem gets a constant global-frame wrench ``d_hat`` (3, [Fx N, Fy N, T N m], as
        ``MecanumModel.discretize(..., disturbance=True)``) in every stage's prediction
        ``x_{k+1} = F(x_k, u_k, p, d_hat)``, estimated from each new measurement x_hat: with the previous
        (successful) step's measurement x' and applied input u', the predicted velocity
        ``v_pred = F_v(x', u', p, d_hat)`` (F_v the velocity rows of F) and ``G = dF_v/dd`` there (3 x 3),
        ``d_hat <- d_hat + g * argmin_delta |G delta - (v_hat - v_pred)|^2``: the wrench that explains the velocity
        mismatch, filtered. The update is skipped (``d_hat`` kept) when the measurement is not finite, the previous
        step failed, or there is no previous step; ``reset`` sets ``d_hat = 0``. The ``"rti"`` backend, whose
        preparation precedes the measurement, moves its linearization's affine terms by ``E_k (d_new - d_old)``
        (``E_k = dF/dd`` at the guess) and linearizes at the new estimate from the next preparation on. Not
        supported by the generated C solver (:mod:`mecanum_mpc.codegen`).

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
        The current wrench estimate ``d_hat`` [Fx N, Fy N, T N m], global frame (zeros without an observer).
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
    ) -> None:
        if not isinstance(ocp, TrackingOCP):
            raise ValueError(f"ocp={ocp!r} must be a TrackingOCP")
        self.disturbance_observer = _observer_gain(disturbance_observer)
        self.solver = SolverName.parse(solver)
        self.qp_solver = QPSolverName.parse(qp_solver)
        given = {
            "ipopt_options": (ipopt_options, SolverName.IPOPT),
            "sqp_options": (sqp_options, SolverName.SQP),
            "fatrop_options": (fatrop_options, SolverName.FATROP),
            "osqp_settings": (osqp_settings, SolverName.RTI),
            "qp_options": (qp_options, SolverName.RTI),
        }
        for key, (value, owner) in given.items():
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise ValueError(f"{key}={value!r} must be a mapping of option names to values")
            if owner is not self.solver:
                raise ValueError(f"{key} apply to solver={owner.value!r}, not solver={self.solver.value!r}")
        if osqp_settings is not None and self.qp_solver is not QPSolverName.OSQP:
            raise ValueError(f"osqp_settings apply to qp_solver='osqp', not qp_solver={self.qp_solver.value!r}")
        if qp_options is not None and self.qp_solver is QPSolverName.OSQP:
            raise ValueError("qp_options apply to qp_solver='hpipm' or 'daqp'; use osqp_settings for OSQP")
        if ocp.has_torque_rate and (
            self.solver is SolverName.FATROP or (self.solver is SolverName.RTI and self.qp_solver is QPSolverName.HPIPM)
        ):
            which = "solver='fatrop'" if self.solver is SolverName.FATROP else "qp_solver='hpipm'"
            raise ValueError(
                f"{which} cannot take a torque_rate_weight: it couples u_k and u_(k-1) across stages, which the "
                "stage-wise structure does not allow; use solver='ipopt', 'sqp' or 'rti' with 'osqp' or 'daqp'"
            )
        self.rti_iterations = _integer(rti_iterations, "rti_iterations", 1)
        if self.solver is not SolverName.RTI and (self.qp_solver is not QPSolverName.OSQP or rti_iterations != 1):
            raise ValueError(f"qp_solver and rti_iterations apply to solver='rti', not solver={self.solver.value!r}")
        if not isinstance(jit, (bool, np.bool_)):
            raise ValueError(f"jit={jit!r} must be a bool")
        self.jit = bool(jit)
        jit_dir = tempfile.mkdtemp(prefix="mecanum_mpc_jit_") if jit else None
        try:
            self._build(
                ocp,
                solver_options=(ipopt_options, sqp_options, fatrop_options, osqp_settings, qp_options),
                jit_options=None if jit_dir is None else self._jit_options(jit_dir),
            )
        except RuntimeError as exc:  # CasADi refusing an option, mostly
            raise ValueError(f"solver={self.solver.value!r} could not be built: {_last_line(exc)}") from None
        finally:
            if jit_dir is not None:
                shutil.rmtree(jit_dir, ignore_errors=True)

    def _build(
        self, ocp: TrackingOCP, solver_options: tuple[Mapping[str, Any] | None, ...], jit_options: dict[str, Any] | None
    ) -> None:
        ipopt_options, sqp_options, fatrop_options, osqp_settings, qp_options = solver_options

        self.ocp = ocp
        self.model = ocp.model
        self.dt = ocp.dt
        self.horizon = ocp.horizon
        name = f"mpc-{self.solver.value}"
        if self.solver is SolverName.RTI and self.qp_solver is not QPSolverName.OSQP:
            name += f"-{self.qp_solver.value}"
        self.name = name
        self.params = ocp.model.params
        self._p = ocp.model.p_nominal.copy()
        self._layout = _Layout(ocp.horizon, ocp.soft_wheel_speed)
        observer = self.disturbance_observer is not None
        ex = _problem_expressions(ocp, self._layout, disturbance=observer)
        self._backend: _NLPBackend | _RTIBackend
        if self.solver is SolverName.RTI:
            self._backend = _RTIBackend(
                ocp,
                self._layout,
                ex,
                self.qp_solver,
                osqp_settings or {},
                qp_options or {},
                self.rti_iterations,
                jit_options,
            )
        else:
            options = {SolverName.IPOPT: ipopt_options, SolverName.SQP: sqp_options, SolverName.FATROP: fatrop_options}
            self._backend = _NLPBackend(ocp, self._layout, ex, self.solver, options[self.solver] or {}, jit_options)
        self._F = ex["F"]
        self._shift_x = np.zeros(NX)
        self._shift_u = np.zeros(NU)
        self._shift_out = np.zeros(NX)
        self._d_hat = np.zeros(3)
        shift_args = [self._shift_x, self._shift_u, self._p] + ([self._d_hat] if observer else [])
        self._shift_buf = _bind(self._F, shift_args, [self._shift_out])
        # the observer's one-step prediction of the velocity and its Jacobian in d, at the previous step's
        # measurement and applied input (valid only after a successful step)
        self._obs_x = np.zeros(NX)
        self._obs_u = np.zeros(NU)
        self._obs_valid = False
        self._obs_v = np.zeros(3)
        self._obs_G = np.zeros(9)
        self._obs_buf: Any = None
        if observer:
            xs, us, ps, ds = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP), ca.SX.sym("d", 3)
            v_next = self._F(xs, us, ps, ds)[3:6]
            predict = ca.Function(
                "disturbance_observer",
                [xs, us, ps, ds],
                [v_next, ca.densify(ca.jacobian(v_next, ds))],
                ["x", "u", "p", "d"],
                ["v_next", "G"],
            )
            observer_args = [self._obs_x, self._obs_u, self._p, self._d_hat]
            self._obs_buf = _bind(predict, observer_args, [self._obs_v, self._obs_G])
        self._x_start: np.ndarray | None = None
        self._z: np.ndarray | None = None
        self._plan: Plan | None = None
        self._plan_u: np.ndarray | None = None
        self._plan_index = 0
        self._u_prev = np.zeros(NU)
        self._pending: dict[str, Any] | None = None
        self._offsets = self.dt * np.arange(self.horizon + 1, dtype=float)

    @staticmethod
    def _jit_options(directory: str) -> dict[str, Any]:
        """CasADi options that compile the functions with the system C compiler into ``directory``."""
        compiler = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
        if compiler is None:
            raise ValueError("jit=True needs a C compiler (gcc, cc or clang) on the PATH")
        return {
            "jit": True,
            "compiler": "shell",
            "jit_temp_suffix": True,
            "jit_cleanup": False,  # the directory is removed right after the build (the libraries stay loaded)
            "jit_options": {
                "compiler": compiler,
                "flags": ["-O2"],
                "directory": directory + "/",
                "verbose": False,
                "cleanup": False,
            },
        }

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
        self._p[:] = params.to_vector()
        self._backend.set_params(self._p)

    def reset(self, x0: np.ndarray) -> None:
        """Start a new run from x0 (6,): clears the warm starts; the first guess is x0 with zero torques."""
        self._x_start = check_state(x0, "x0")
        self._z = None
        self._plan = None
        self._plan_u = None
        self._plan_index = 0
        self._u_prev = np.zeros(NU)
        self._pending = None
        self._d_hat[:] = 0.0
        self._obs_valid = False
        if self.disturbance_observer is not None:
            self._backend.set_disturbance(self._d_hat)
        self._backend.reset()

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The wrench estimate d_hat, shape (3,), [Fx N, Fy N, T N m] in the global frame (a copy; zeros without
        an observer)."""
        return self._d_hat.copy()

    def _update_disturbance(self, x_hat: np.ndarray) -> None:
        """``d_hat += g * delta``, delta the least-squares wrench change explaining the velocity mismatch between
        x_hat (finite) and its one-step prediction from the previous successful step."""
        gain = self.disturbance_observer
        if gain is None or not self._obs_valid:
            return
        self._obs_buf[1]()
        G = self._obs_G.reshape(3, 3, order="F")
        delta = np.linalg.lstsq(G, x_hat[3:6] - self._obs_v, rcond=None)[0]
        if np.all(np.isfinite(delta)):
            self._d_hat += gain * delta
            self._backend.set_disturbance(self._d_hat)

    @property
    def solution(self) -> Plan | None:
        """The latest successful solution (None before the first one, or after :meth:`reset`)."""
        return self._plan

    # -- the step -------------------------------------------------------------------------------------------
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
        out[lay.x[self.horizon]] = self._shift_out
        return out

    def prepare(self, t: float, reference: "Trajectory") -> None:
        """The preparation phase for time t (s): reference window ``reference.window(t, dt, N + 1)``, shifted
        guess and, for ``"rti"``, the linearization and the QP matrices. Call :meth:`feedback` next.

        A non-finite reference makes the next feedback a failed step; a non-finite t is a ValueError.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t={t!r} must be finite")
        window = np.array(reference.sample(t + self._offsets).state, dtype=float)  # = reference.window(t, dt, N+1)
        pending: dict[str, Any] = {"t": t, "window": window, "error": None, "z": None}
        self._pending = pending
        if window.shape != (self.horizon + 1, NX) or not np.all(np.isfinite(window)):
            pending["error"] = "the reference window is not finite"
        else:
            window[:, _THETA] = _unwrap(window[:, _THETA])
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
        except Exception as exc:  # a solver interface failing must not stop the loop
            logger.debug("preparation failed", exc_info=True)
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
        self._pending = None
        x_hat = np.asarray(x, dtype=float).ravel()
        if x_hat.shape != (NX,):
            raise ValueError(f"x has {x_hat.size} entries, expected 6 [X, Y, theta, vx, vy, omega]")
        finite = bool(np.all(np.isfinite(x_hat)))
        if finite:
            self._update_disturbance(x_hat)
        if pending["error"] is not None:
            outcome = _Outcome(False, pending["error"], 0, None)
        elif not finite:
            outcome = _Outcome(False, f"the measured state is not finite: {x_hat.tolist()}", 0, None)
        else:
            if pending["z"] is None:  # no reset(): start from the measurement
                self._x_start = x_hat.copy()
                self._prepare_backend(pending)
            if pending["error"] is not None:
                outcome = _Outcome(False, pending["error"], 0, None)
            else:
                outcome = self._solve(x_hat, pending)

        tmax = float(self._p[6])
        if outcome.success:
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
        if self.disturbance_observer is not None:
            self._obs_valid = outcome.success
            if outcome.success:
                self._obs_x[:] = x_hat
                self._obs_u[:] = u
        info = StepInfo(
            success=outcome.success,
            status=outcome.status,
            iterations=outcome.iterations,
            solve_time_s=time.perf_counter() - start,
            x_pred=self._plan.x.copy() if outcome.success and self._plan is not None else None,
            fallback=fallback,
            clamped=clamped,
        )
        return ControlOutput(u, info)

    def _solve(self, x_hat: np.ndarray, pending: dict[str, Any]) -> _Outcome:
        lay = self._layout
        window = pending["window"]
        turns = float(_TWO_PI * np.round((x_hat[_THETA] - window[0, _THETA]) / _TWO_PI))
        anchored = window.copy()
        anchored[:, _THETA] += turns
        pending["reference"] = anchored
        z_guess = pending["z"]
        guess_turns = float(_TWO_PI * np.round((x_hat[_THETA] - z_guess[lay.x[0, _THETA]]) / _TWO_PI))
        try:
            if guess_turns:  # a measurement that jumped by whole turns (a wrapped heading): follow it
                z_guess[lay.x[:, _THETA]] += guess_turns
                self._backend.turn_guess(guess_turns)
            if isinstance(self._backend, _RTIBackend):
                return self._backend.solve(x_hat, turns)
            return self._backend.solve(x_hat, anchored)
        except Exception as exc:  # a solver interface failing must not stop the loop
            logger.debug("solve failed", exc_info=True)
            return _Outcome(False, f"solver raised {type(exc).__name__}: {exc}", 0, None)

    def _accept(self, outcome: _Outcome, pending: dict[str, Any]) -> None:
        assert outcome.z is not None
        self._z = outcome.z
        xs, us, ss = self._layout.split(outcome.z)
        self._plan = Plan(x=xs, u=us, slack=ss, reference=pending["reference"])
        self._plan_u = us
        self._plan_index = 0

    def _reject(self, pending: dict[str, Any], x_hat: np.ndarray) -> np.ndarray:
        """Bookkeeping of a failed step; returns the fallback input (the previous plan's next one, or zero)."""
        if self._z is not None and pending.get("z") is not None:
            self._z = pending["z"]  # the next step shifts the guess once more
        elif self._z is None and np.all(np.isfinite(x_hat)):
            self._x_start = x_hat.copy()  # cold start again, from the latest measurement
        self._backend.reset_duals()
        self._plan_index += 1
        if self._plan_u is not None and self._plan_index < self._plan_u.shape[0]:
            return self._plan_u[self._plan_index].copy()
        return np.zeros(NU)

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        """One control step: :meth:`prepare` then :meth:`feedback`.

        Parameters
        ----------
        t : float
            Time, s.
        x : ndarray, shape (6,)
            The measured state [X, Y, theta, vx, vy, omega] (a non-finite entry makes a failed step).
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
        return f"NMPC({self.ocp!r}, solver={self.solver.value!r}, qp_solver={self.qp_solver.value!r}{observer})"
