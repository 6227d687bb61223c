"""The real-time iteration: one Gauss-Newton QP of the problem per sample, the dynamics linearized at the
shifted previous solution (docs/nmpc.md); the QP goes to one of the routes of :mod:`.qp`."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, cast

import casadi as ca
import numpy as np

from ..base import BUDGET_STATUS, StepBudget
from ._casadi import bind, constant, sparse_constant
from .ocp import NP, NU, NX, THETA, TrackingOCP
from .problem import Expressions, Layout, Outcome, bounds
from .qp import ConicRoute, OSQPRoute


def stage_linearization(F: ca.Function, options: Mapping[str, Any] | None = None) -> ca.Function:
    """The linearization of one stage's dynamics ``x_{k+1} = F(x_k, u_k, p)``.

    ``(A, B, a) = lin(xbar (6), ubar (4), p (8))`` with ``A = dF/dx`` (6, 6), ``B = dF/du`` (6, 4) at
    (xbar, ubar) and ``a = F(xbar, ubar) - A xbar - B ubar`` (6), so that ``x_{k+1} ~ a + A x_k + B u_k``. When F
    takes a wrench d (3) as its fourth argument: ``(A, B, a, E) = lin(xbar, ubar, p, d)`` with ``E = dF/dd``
    (dense, (6, 3)), with which a new estimate of d corrects the affine term between linearizations.
    ``options`` are the Function's (e.g. JIT) options.
    """
    xs, us, p = ca.SX.sym("xbar", NX), ca.SX.sym("ubar", NU), ca.SX.sym("p", NP)
    d = ca.SX.sym("d", 3) if F.n_in() == 4 else None
    Fk = F(xs, us, p) if d is None else F(xs, us, p, d)
    Ak, Bk = ca.jacobian(Fk, xs), ca.jacobian(Fk, us)
    ak = Fk - ca.mtimes(Ak, xs) - ca.mtimes(Bk, us)
    ins, in_names, outs, out_names = [xs, us, p], ["xbar", "ubar", "p"], [Ak, Bk, ak], ["A", "B", "a"]
    if d is not None:
        ins, in_names = ins + [d], in_names + ["d"]
        outs, out_names = outs + [ca.densify(ca.jacobian(Fk, d))], out_names + ["E"]
    return ca.Function("rti_stage", ins, outs, in_names, out_names, dict(options) if options else {})


class RTIBackend:
    """One Gauss-Newton SQP iteration per sample on the multiple-shooting problem.

    The QP is the problem with the dynamics linearized at the guess zbar (the shifted previous solution), in the
    absolute variables; its cost is the problem's (quadratic) cost, its Hessian constant. The stage
    linearization is one CasADi function mapped over the N stages; its nonzeros are scattered into the QP's
    constraint matrix, whose other entries depend on p only (refreshed by :meth:`set_params`).

    Parameters
    ----------
    ocp, layout, ex
        The problem, its layout and its expressions.
    qp_solver : {"osqp", "hpipm", "daqp"}
    qp_options : mapping
        The route's options: OSQP settings, or ``casadi.conic`` options for HPIPM and DAQP.
    iterations : int
        Gauss-Newton iterations per sample.
    jit : mapping or None
        CasADi's compile options for the stage linearization.
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        layout: Layout,
        ex: Expressions,
        qp_solver: str,
        qp_options: Mapping[str, Any],
        iterations: int,
        jit: Mapping[str, Any] | None,
    ) -> None:
        self.layout = layout
        self.N = N = ocp.horizon
        self.iterations = iterations
        self.has_disturbance = ex.d is not None

        stage = stage_linearization(ex.F, jit)
        self._stage_functions = None if ocp.uniform else self._per_stage(ex.Fs, jit)
        self.spA_k, self.spB_k = stage.sparsity_out(0), stage.sparsity_out(1)
        nA, nB = self.spA_k.nnz(), self.spB_k.nnz()
        self.xbar = np.zeros(NX * N)
        self.ubar = np.zeros(NU * N)
        self.p = np.array(ocp.model.p_nominal, dtype=float)
        self.A_nz = np.zeros(nA * N)
        self.B_nz = np.zeros(nB * N)
        self.a = np.zeros(NX * N)
        self.d = np.zeros(3)
        self.E = np.zeros(NX * 3 * N)
        args, results = [self.xbar, self.ubar, self.p], [self.A_nz, self.B_nz, self.a]
        if self.has_disturbance:
            args, results = args + [self.d], results + [self.E]
        self._stages = bind(self._map_stages(stage, jit), args, results)

        # the linearized rows in terms of placeholder symbols for the A_k, B_k nonzeros
        z = ex.z
        Asym, Bsym = ca.SX.sym("A", nA * N), ca.SX.sym("B", nB * N)
        g = [ex.rows[i] for i in range(layout.ng)]
        for k in range(N):
            A_k = ca.SX(self.spA_k, Asym[k * nA : (k + 1) * nA])
            B_k = ca.SX(self.spB_k, Bsym[k * nB : (k + 1) * nB])
            xk, uk = z[layout.x[k].tolist()], z[layout.u[k].tolist()]
            gap = z[layout.x[k + 1].tolist()] - ca.mtimes(A_k, xk) - ca.mtimes(B_k, uk)
            for i in range(NX):
                g[layout.gap[k, i]] = gap[i]
        A_rows = ca.jacobian(ca.vertcat(*g), z)
        self._placeholders = (Asym, Bsym, ex.p)

        self._setup_cost(ocp, ex)
        self.z_bar = np.zeros(layout.nz)
        self.q_prep = np.zeros(layout.nz)
        self.q_window = np.zeros(layout.nz)  # q without the input reference's term

        self.qp: OSQPRoute | ConicRoute
        if qp_solver == "osqp":
            self.qp = OSQPRoute(layout, self.H, A_rows, qp_options, ocp.has_input_reference)
        else:
            self.qp = ConicRoute(layout, self.H, A_rows, qp_solver, qp_options)
        template, self._positions, self._coefficients = self._scatter_map(self.qp.matrix)
        self.Ax_template = np.zeros(self.qp.Ax.size)
        self._template = bind(ca.Function("rti_template", [ex.p], [ca.densify(template(ex.p))]), [self.p],
                              [self.Ax_template])  # set_params runs every step of an adaptive MPC
        self.set_params(self.p)

    @staticmethod
    def _per_stage(Fs: list[ca.Function], jit: Mapping[str, Any] | None) -> list[ca.Function]:
        """The linearization of each stage's own discretization (one Function per distinct interval)."""
        made: dict[int, ca.Function] = {}
        return [made.setdefault(id(F), stage_linearization(F, jit)) for F in Fs]

    def _map_stages(self, stage: ca.Function, jit: Mapping[str, Any] | None) -> ca.Function:
        """The stage linearization mapped over the N stages: (Xbar (6, N), Ubar (4, N), p[, d]) -> (A, B, a[, E])."""
        N = self.N
        Xs, Us = ca.SX.sym("Xbar", NX, N), ca.SX.sym("Ubar", NU, N)
        p = ca.SX.sym("p", NP)
        sym_ins = [Xs, Us, p, ca.SX.sym("d", 3)] if self.has_disturbance else [Xs, Us, p]
        names = (["Xbar", "Ubar", *stage.name_in()[2:]], stage.name_out())
        if self._stage_functions is not None:  # a non-uniform grid: each stage its own interval
            outs = [f(Xs[:, k], Us[:, k], *sym_ins[2:]) for k, f in enumerate(self._stage_functions)]
            joined = [ca.horzcat(*[o[j] for o in outs]) for j in range(stage.n_out())]
            return ca.Function("rti_stages", sym_ins, joined, *names)
        constant_inputs = [2, 3] if self.has_disturbance else [2]
        mapped = stage.map("rti_stages", "serial", N, constant_inputs, [])
        if jit:
            return mapped
        # flatten into one SX function: fewer virtual-machine instructions than the map
        return ca.Function(
            "rti_stages",
            sym_ins,
            cast("tuple[ca.SX, ...]", mapped(*sym_ins)),  # several outputs: a tuple (casadi's stub says one SX)
            *names,
        )

    def _setup_cost(self, ocp: TrackingOCP, ex: Expressions) -> None:
        """The QP's cost ``1/2 z' H z + q' z`` with ``q = q0 + G_ref ref + G_u u_prev + G_ff u_ff``, u_ff the
        input reference (one call of ``ex.feedforward`` per preparation, bound to ``self.u_ff``)."""
        f, z, ref = ex.f, ex.z, ex.ref
        self.H = sparse_constant(ca.hessian(f, z)[0])
        grad0 = ca.substitute(ca.gradient(f, z), z, ca.DM.zeros(self.layout.nz))
        symbols, zeros = [ref, ex.u_prev], [ca.DM.zeros(ref.shape[0]), ca.DM.zeros(NU)]
        if ex.u_ff is not None:
            symbols, zeros = symbols + [ex.u_ff], zeros + [ca.DM.zeros(ex.u_ff.shape[0])]
        self.q0 = constant(ca.substitute([grad0], symbols, zeros)[0]).ravel()
        self.G_ref = sparse_constant(ca.jacobian(grad0, ref)).tocsr()
        self.G_u = sparse_constant(ca.jacobian(grad0, ex.u_prev)).tocsr() if ocp.has_torque_rate else None
        self.G_ff = None if ex.u_ff is None else sparse_constant(ca.jacobian(grad0, ex.u_ff)).tocsr()
        self.window = np.zeros(ref.shape[0])
        self.u_ff = np.zeros(0 if ex.u_ff is None else ex.u_ff.shape[0])
        self._feedforward = None
        if ex.feedforward is not None:
            args = [self.window, self.p] + ([self.d] if self.has_disturbance else [])
            self._feedforward = bind(ex.feedforward, args, [self.u_ff])
        self.c = np.zeros(NX * self.N)  # the grid correction of the window, in the gaps
        self._correction = None
        if ex.correction is not None:
            args = [self.window, self.p] + ([self.d] if self.has_disturbance else [])
            self._correction = bind(ex.correction, args, [self.c])
        theta_ones = np.zeros(ref.shape[0])
        theta_ones[THETA::NX] = 1.0
        self.dq_theta = self.G_ref @ theta_ones  # q changes by 2 pi m dq_theta when the reference turns by 2 pi m

    def _scatter_map(self, matrix: Any) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        """For a constraint matrix in the placeholders: (template(p) -> nonzeros, positions of the A_k and B_k
        nonzeros among them, their coefficients)."""
        Asym, Bsym, p = self._placeholders
        nzv = ca.vertcat(*matrix.nonzeros())
        AB = ca.vertcat(Asym, Bsym)
        M = ca.jacobian(nzv, AB)
        if ca.depends_on(M, ca.vertcat(AB, p)):
            raise RuntimeError("the constraint matrix is not linear in the stage Jacobians")
        Mv = sparse_constant(M)
        counts = np.diff(Mv.indptr)
        if not np.all(counts == 1):
            raise RuntimeError("a stage Jacobian entry does not appear exactly once in the constraint matrix")
        positions = Mv.indices.copy()
        coefficients = Mv.data.copy()
        template = ca.Function("rti_template", [p], [ca.substitute(nzv, AB, ca.DM.zeros(AB.shape[0]))])
        return template, positions, coefficients

    def set_params(self, p: np.ndarray) -> None:
        """The robot parameters (8) of the next linearizations, the constant matrix entries and the bounds."""
        self.p[:] = p
        self._template[1]()
        self.qp.set_bounds(*bounds(self.layout, self.p))

    def reset(self) -> None:
        """Forget everything learned in a run: multipliers and OSQP's adapted step size rho."""
        self.qp.reset()

    def reset_duals(self) -> None:
        """Forget the multipliers."""
        self.qp.reset_duals()

    def set_disturbance(self, d: np.ndarray) -> None:
        """A new wrench d (3) for the QP: the affine terms of the current linearization move by ``E_k (d - d_lin)``
        (first order; the next preparation linearizes at the new d)."""
        delta = np.asarray(d, dtype=float) - self.d
        if not np.any(delta):
            return
        self.d[:] = d
        E = self.E.reshape(self.N, 3, NX)  # stage k: E_k column-major
        self.a += np.einsum("kji,j->ki", E, delta).ravel()
        self._set_gap()
        if self._feedforward is not None:  # the input reference at the new wrench, exactly
            self._set_input_reference()

    def _set_input_reference(self) -> None:
        """u_ff of the window, p and d, and the linear cost with it."""
        assert self._feedforward is not None and self.G_ff is not None
        self._feedforward[1]()
        self.q_prep = self.q_window + self.G_ff @ self.u_ff
        if self._correction is not None:
            self._correction[1]()
            self._set_gap()

    def _set_gap(self) -> None:
        """The QP's gaps: the linearization's affine terms, with the grid correction when the problem has one."""
        self.qp.set_gap(self.a if self._correction is None else self.a + self.c)

    def _linearize(self) -> None:
        lay = self.layout
        self.xbar[:] = self.z_bar[lay.x[: self.N]].ravel()
        self.ubar[:] = self.z_bar[lay.u].ravel()
        self._stages[1]()
        Ax = self.qp.Ax
        Ax[:] = self.Ax_template
        Ax[self._positions] = self._coefficients * np.concatenate([self.A_nz, self.B_nz])
        self._set_gap()
        self.qp.set_matrix()

    def prepare(self, z_guess: np.ndarray, warm: bool, window: np.ndarray, u_prev: np.ndarray) -> None:
        """Linearize at the guess z_guess (nz) and set up the QP for the reference window (N + 1, 6) and the
        previous input (4); ``warm``: the duals start from the previous solution's, shifted."""
        self.z_bar[:] = z_guess
        self.qp.warm_start(warm)
        self._linearize()
        q = self.q0 + self.G_ref @ window.ravel()
        if self.G_u is not None:
            q += self.G_u @ u_prev
        self.q_prep = q
        if self._feedforward is not None:
            self.q_window = q
            self.window[:] = window.ravel()
            self._set_input_reference()

    def turn_guess(self, turns: float) -> None:
        """Move the guess's headings by ``turns`` (whole turns, rad) and linearize again."""
        self.z_bar[self.layout.x[:, THETA]] += turns
        self._linearize()

    def solve(
        self, x_hat: np.ndarray, turns: float, budget: StepBudget | None = None, start: float | None = None
    ) -> Outcome:
        """The QP(s) for the measured state; ``turns`` = 2 pi m by which the reference was re-anchored.

        ``budget`` bounds the QP iterations of all Gauss-Newton iterations together and the time since
        ``start`` (``time.perf_counter()``); when it runs out the outcome has the status ``"budget_exhausted"``
        and the best iterate (the cut QP's, or the last completed iteration's; None before any)."""
        q = self.q_prep + turns * self.dq_theta if turns else self.q_prep
        bounded = budget is not None and budget.bounded
        t0 = time.perf_counter() if start is None else start
        total_iterations = 0
        status = ""
        z = self.z_bar
        best: np.ndarray | None = None
        for it in range(self.iterations):
            limits = None
            if bounded:
                assert budget is not None
                left_i = None if budget.iterations is None else budget.iterations - total_iterations
                left_t = None if budget.deadline is None else budget.deadline - (time.perf_counter() - t0)
                if (left_i is not None and left_i <= 0) or (left_t is not None and left_t <= 0):
                    return Outcome(False, BUDGET_STATUS, total_iterations, best)
                limits = (left_i, left_t)
            if it > 0:
                self.z_bar[:] = z
                self._linearize()
            ok, status, n, z = self.qp.solve(x_hat, q, self.z_bar, limits)
            total_iterations += n
            if status == BUDGET_STATUS:
                return Outcome(False, status, total_iterations, z if np.all(np.isfinite(z)) else best)
            if not ok:
                return Outcome(False, status, total_iterations, None)
            best = z
        return Outcome(True, status, total_iterations, z)
