"""The problem as every backend sees it: the stage-wise variable and row layout, its CasADi expressions (one
source for all backends), its bounds, and the outcome of a solve."""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np

from ... import kinematics
from ..base import interval_inverse_dynamics
from .ocp import NP, NU, NX, TrackingOCP


class Layout:
    """Stage-wise order of the decision variables and of the constraint rows.

    Variables: ``x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N`` (no slacks when the limits
    are hard), the order fatrop's and HPIPM's structure detection expect. Rows (without the initial-state
    constraint): ``gap_0, gap_1, wheel_1, ..., gap_{N-1}, wheel_{N-1}, wheel_N``, where ``gap_k`` is
    ``x_{k+1} - F(x_k, u_k)`` and ``wheel_k`` are the wheel-speed rows of stage k: with slacks
    ``J v_k - s_k <= wmax`` (4 rows) then ``J v_k + s_k >= -wmax`` (4 rows); hard: ``-wmax <= J v_k <= wmax``.

    Attributes
    ----------
    x, u, s : ndarray of int, shapes (N + 1, 6), (N, 4), (N, 4) or None
        Positions of the states, torques and slacks (stages 1..N) in the variable vector.
    gap, wheel : ndarray of int, shapes (N, 6), (N, 4 or 8)
        Positions of the gap rows and of the wheel-speed rows (stages 1..N) among the rows.
    var_shift, row_shift : ndarray of int
        Index maps of a one-stage shift of the variables and of the rows (the last stage keeps its own).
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


@dataclasses.dataclass(frozen=True, eq=False)
class Expressions:
    """The problem in CasADi SX symbols, stage-wise (see :func:`expressions`).

    Attributes
    ----------
    z, ref, p, u_prev, x_hat : SX
        The symbols: variables (nz, :class:`Layout` order), reference (6 (N+1), stage-major), robot parameters
        (8), previously applied input (4), measured state (6).
    f : SX
        The cost, in z, ref, u_prev and the input reference's placeholder ``u_ff``.
    rows : SX
        The constraint rows (ng, :class:`Layout` order; without the initial-state constraint).
    F : Function
        The discretization over the control period dt, (x, u, p) -> x_next, or (x, u, p, d) -> x_next with a
        disturbance.
    Fs : list of Function
        The discretization of each stage k = 0..N-1 over its interval h_k (all F on the uniform grid).
    d : SX or None
        The symbol (3) of a constant global-frame wrench [Fx N, Fy N, T N m] in every stage's prediction.
    u_ff : SX or None
        The placeholder (4 N, stage-major) of the input reference uff_k in ``f`` (None with
        ``input_reference="zero"``).
    feedforward : Function or None
        The input reference's value: ``(ref, p[, d]) -> u_ff`` (4 N), the interval inverse dynamics of every
        stage (:func:`input_reference`).
    correction : Function or None
        The grid correction ``(ref, p[, d]) -> c`` (6 N) in ``rows`` (:func:`grid_correction`); None without one.
    """

    z: ca.SX
    ref: ca.SX
    p: ca.SX
    u_prev: ca.SX
    x_hat: ca.SX
    f: ca.SX
    rows: ca.SX
    F: ca.Function
    d: ca.SX | None
    u_ff: ca.SX | None = None
    feedforward: ca.Function | None = None
    Fs: list[ca.Function] = dataclasses.field(default_factory=list)
    correction: ca.Function | None = None

    def cost(self) -> ca.SX:
        """The cost with the input reference's value in place of its placeholder (the problem's own cost)."""
        if self.u_ff is None or self.feedforward is None:
            return self.f
        args = [self.ref, self.p] + ([self.d] if self.d is not None else [])
        return ca.substitute(self.f, self.u_ff, self.feedforward(*args))


def input_reference(ocp: TrackingOCP, disturbance: bool = False) -> ca.Function:
    """``(ref (6 (N+1)), p (8)[, d (3)]) -> u_ff (4 N)``: the input reference of every stage, stage-major.

    ``uff_k`` solves ``F_k(r_k, uff_k, p[, d])[3:6] = v(r_{k+1})`` with the least-norm, unclipped torques (the
    interval inverse dynamics of the prediction model over the stage's interval h_k,
    :func:`~mecanum_mpc.control.base.interval_inverse_dynamics`): the torques that keep the model on the
    reference's velocities. Unclipped, so that it is smooth in the window, p and d (the torque limits are
    constraints of the problem anyway). One SX function of the whole window: a step evaluates it once.
    """
    N = ocp.horizon
    ref, p = ca.SX.sym("ref", NX * (N + 1)), ca.SX.sym("p", NP)
    extra = [p] + ([ca.SX.sym("d", 3)] if disturbance else [])
    R = ca.reshape(ref, NX, N + 1)
    if ocp.uniform:
        stage, _ = interval_inverse_dynamics(ocp.model, ocp.dt, ocp.substeps, disturbance)
        mapped = stage.map("input_reference_stages", "serial", N, [2, 3] if disturbance else [2], [])
        u = ca.reshape(mapped(R[:, :N], R[3:6, 1:], *extra), NU * N, 1)
    else:
        stages: dict[float, ca.Function] = {}
        parts = []
        for k, h in enumerate(ocp.stage_dt.tolist()):
            if h not in stages:
                stages[h] = interval_inverse_dynamics(ocp.model, h, ocp.substeps, disturbance)[0]
            parts.append(stages[h](R[:, k], R[3:6, k + 1], *extra))
        u = ca.vertcat(*parts)
    names = ["ref", "p"] + (["d"] if disturbance else [])
    return ca.Function("input_reference", [ref, *extra], [u], names, ["u_ff"])


def grid_correction(ocp: TrackingOCP, disturbance: bool = False) -> ca.Function | None:
    """``(ref (6 (N+1)), p (8)[, d (3)]) -> c (6 N)``: the grid correction of every stage's prediction,
    stage-major (zeros on the stages without one; :attr:`TrackingOCP.grid_correction`), or None when no stage
    has one.

    ``c_k = r_{k+1} - F_k(r_k, uff_k) - m_k e`` on a stage of m_k = h_k / dt > 1 periods, with
    ``e = r_{j+1} - F_j(r_j, uff_j)`` the drift of the last stage j of one period. With it the prediction
    ``F_k(x_k, u_k) + c_k`` takes r_k with uff_k where m_k periods of the input reference take it.
    """
    stages = ocp.corrected_stages
    if not stages:
        return None
    N = ocp.horizon
    ref, p = ca.SX.sym("ref", NX * (N + 1)), ca.SX.sym("p", NP)
    extra = [p] + ([ca.SX.sym("d", 3)] if disturbance else [])
    R = ca.reshape(ref, NX, N + 1)
    u_ff = input_reference(ocp, disturbance)(ref, *extra)
    Fs = ocp.stage_discretizations(disturbance)
    steps = ocp.stage_steps.tolist()

    def model_gap(k: int) -> Any:  # r_{k+1} - F_k(r_k, uff_k)
        return R[:, k + 1] - Fs[k](R[:, k], u_ff[NU * k : NU * (k + 1)], *extra)

    j = max(k for k in range(N) if steps[k] == 1)
    drift = model_gap(j)
    parts = [model_gap(k) - steps[k] * drift if k in stages else ca.SX.zeros(NX) for k in range(N)]
    names = ["ref", "p"] + (["d"] if disturbance else [])
    return ca.Function("grid_correction", [ref, *extra], [ca.vertcat(*parts)], names, ["c"])


def expressions(ocp: TrackingOCP, layout: Layout, disturbance: bool = False) -> Expressions:
    """The problem's cost and rows in CasADi SX symbols; with ``disturbance``, a wrench d in every prediction."""
    N = ocp.horizon
    if disturbance:
        F = ocp.model.discretize(ocp.dt, steps=ocp.substeps, parametric=True, disturbance=True)
        d = ca.SX.sym("d", 3)
    else:
        F = ocp.discretization()
        d = None
    Fs = [F] * N if ocp.uniform else ocp.stage_discretizations(disturbance)
    weights = (ocp.stage_dt / ocp.dt).tolist()  # stage cost k times h_k / dt (1 on the uniform grid)
    z = ca.SX.sym("z", layout.nz)
    ref = ca.SX.sym("ref", NX * (N + 1))
    p = ca.SX.sym("p", NP)
    u_prev = ca.SX.sym("u_prev", NU)
    x_hat = ca.SX.sym("x_hat", NX)
    Q, R, Qf = ca.DM(ocp.Q), ca.DM(ocp.R), ca.DM(ocp.Qf)
    S = ca.DM(ocp.S)
    u_ff = ca.SX.sym("u_ff", NU * N) if ocp.has_input_reference else None

    def X(k: int) -> Any:
        return z[layout.x[k].tolist()]

    def U(k: int) -> Any:
        return z[layout.u[k].tolist()]

    def Sl(k: int) -> Any:  # slack of stage k = 1..N
        assert layout.s is not None  # only called when layout.soft
        return z[layout.s[k - 1].tolist()]

    def r(k: int) -> Any:
        return ref[NX * k : NX * (k + 1)]

    f: Any = 0
    for k in range(N):
        e = X(k) - r(k)
        du_ff = U(k) if u_ff is None else U(k) - u_ff[NU * k : NU * (k + 1)]
        stage_cost = ca.bilin(Q, e, e) + ca.bilin(R, du_ff, du_ff)
        f += stage_cost if weights[k] == 1.0 else weights[k] * stage_cost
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
    correction = grid_correction(ocp, disturbance)
    c = None if correction is None else correction(ref, p) if d is None else correction(ref, p, d)
    for k in range(N):
        pred = Fs[k](X(k), U(k), p) if d is None else Fs[k](X(k), U(k), p, d)
        if c is not None and k in ocp.corrected_stages:
            pred = pred + c[NX * k : NX * (k + 1)]
        gap = X(k + 1) - pred  # written x_{k+1} - F(x_k, u_k) so that fatrop detects the gaps
        for i in range(NX):
            g[layout.gap[k, i]] = gap[i]
    for k in range(1, N + 1):
        w = ca.mtimes(J, X(k)[3:6])
        wheel = ca.vertcat(w - Sl(k), w + Sl(k)) if layout.soft else w
        for i in range(layout.n_wheel):
            g[layout.wheel[k - 1, i]] = wheel[i]
    feedforward = input_reference(ocp, disturbance) if u_ff is not None else None
    return Expressions(
        z=z, ref=ref, p=p, u_prev=u_prev, x_hat=x_hat, f=f, rows=ca.vertcat(*g), F=F, d=d, u_ff=u_ff,
        feedforward=feedforward, Fs=Fs, correction=correction,
    )


def bounds(layout: Layout, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


@dataclasses.dataclass
class Outcome:
    """A backend's solve: whether it succeeded, the solver's status and iterations, the variables (or None)."""

    success: bool
    status: str
    iterations: int
    z: np.ndarray | None
