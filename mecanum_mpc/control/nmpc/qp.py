"""The QP routes of the real-time iteration: OSQP (the osqp package), or HPIPM or DAQP through ``casadi.conic``.

A route owns its QP solver and the QP's data in the solver's own numbering: the constraint matrix's nonzeros
``Ax`` (written by the iteration), the bounds, the dual warm start. The cost Hessian is constant, the rows are the
linearized problem's (:class:`~mecanum_mpc.control.nmpc.rti.RTIBackend`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..base import BUDGET_STATUS
from .ocp import NU
from .problem import Layout

#: OSQP's status values of a solve cut by its iteration or time limit (SolverStatus MAX_ITER / TIME_LIMIT_REACHED).
_OSQP_LIMIT_STATUS = (7, 8)
#: OSQP's default time limit, s (OSQP takes none as "no limit": it must be positive)
_OSQP_NO_TIME_LIMIT = 1e10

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
# OSQP's relative tolerance scales with |q|, which the absolute variables make |Q r| (the reference's positions, a
# few metres): at 1e-6 it leaves a settled error of about 1e-6 m. The torque cost u'Ru settles near 1e-5 m anyway;
# with the input reference the model allows 3e-7 m, which 1e-7 reaches
_OSQP_EPS_REL_INPUT_REFERENCE = 1e-7
# the tightest residuals HPIPM reaches here (its complementarity stalls near 1e-8 with the 1e8 it puts for infinite
# bounds); the torques then agree with DAQP's exact active-set solution to ~1e-8
_HPIPM_DEFAULTS: dict[str, Any] = {
    "res_g_max": 1e-10,
    "res_b_max": 1e-10,
    "res_d_max": 1e-8,
    "res_m_max": 1e-7,
    "iter_max": 100,
}


class OSQPRoute:
    """The QP with the rows ``[A(zbar); E]``, E selecting the bounded variables (x_0, u, s), solved by OSQP with
    its matrices updated in place and a primal and dual warm start.

    Parameters
    ----------
    layout : Layout
    H : scipy.sparse matrix, shape (nz, nz)
        The constant cost Hessian.
    A_rows : SX, shape (ng, nz)
        The linearized rows (in the iteration's placeholders for the stage Jacobians).
    settings : mapping
        OSQP settings over the defaults above.
    input_reference : bool
        The problem has an input reference: the default relative tolerance is 1e-7 instead of 1e-6.
    """

    def __init__(
        self, layout: Layout, H: sp.csc_matrix, A_rows: Any, settings: Mapping[str, Any], input_reference: bool
    ) -> None:
        self.layout = layout
        nz, ng = layout.nz, layout.ng
        bounded = [layout.x[0], layout.u.ravel()]
        if layout.s is not None:
            bounded.append(layout.s.ravel())
        self.bounded = np.sort(np.concatenate(bounded))
        nb = self.bounded.size
        E = ca.SX(nb, nz)
        for r, j in enumerate(self.bounded):
            E[r, int(j)] = 1.0
        self.matrix = ca.vertcat(A_rows, E)
        spA = self.matrix.sparsity()
        self.m = ng + nb
        self.Ax = np.zeros(spA.nnz())
        self.gap_rows = layout.gap.ravel()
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
        if input_reference:
            opts["eps_rel"] = _OSQP_EPS_REL_INPUT_REFERENCE
        opts.update(settings)
        self._setup = (sp.triu(H, format="csc"), A0, opts)
        self._capped = False  # the last solve ran with the budget's limits in OSQP's settings
        self._new_osqp()

    def _new_osqp(self) -> None:
        """A freshly set-up OSQP (its step size rho adapts during a run: a new run starts from scratch)."""
        import osqp

        P, A0, opts = self._setup
        self.osqp = osqp.OSQP()
        self.osqp.setup(P, np.zeros(P.shape[0]), A0, -np.ones(self.m), np.ones(self.m), **opts)

    def set_bounds(self, lbz: np.ndarray, ubz: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> None:
        """The problem's variable and row bounds (:func:`~mecanum_mpc.control.nmpc.problem.bounds`)."""
        ng = self.layout.ng
        self.l[:ng], self.u[:ng] = lbg, ubg
        self.l[ng:], self.u[ng:] = lbz[self.bounded], ubz[self.bounded]

    def set_gap(self, a: np.ndarray) -> None:
        """The affine terms a (6 N) of the linearized dynamics, the gap rows' right-hand side."""
        self.l[self.gap_rows] = a
        self.u[self.gap_rows] = a

    def set_matrix(self) -> None:
        """Hand the new nonzeros ``Ax`` to OSQP."""
        self.osqp.update(Ax=self.Ax)

    def warm_start(self, warm: bool) -> None:
        """The duals of the next solve: the previous solution's shifted by one stage (``warm``) or zeros."""
        if warm:
            self.y[:] = self.y_sol[self.y_shift]
        else:
            self.y[:] = 0.0

    def reset(self) -> None:
        """Forget the multipliers and OSQP's adapted step size rho."""
        self.reset_duals()
        self._new_osqp()

    def reset_duals(self) -> None:
        self.y_sol[:] = 0.0

    def solve(
        self, x_hat: np.ndarray, q: np.ndarray, z_bar: np.ndarray, limits: tuple[int | None, float | None] | None = None
    ) -> tuple[bool, str, int, np.ndarray]:
        """The QP with ``x_0 = x_hat`` and the linear cost q, warm started at z_bar: (ok, status, iterations, z).

        ``limits``: what is left of the step's budget, (iterations or None, seconds or None); the solve is cut
        there, with the status ``"budget_exhausted"`` and ADMM's last iterate."""
        self.l[self.x0_rows] = x_hat
        self.u[self.x0_rows] = x_hat
        self.osqp.update(q=q, l=self.l, u=self.u)
        self.osqp.warm_start(x=z_bar, y=self.y)
        capped = False
        if limits is not None or self._capped:
            max_iter, time_limit = self._setup[2]["max_iter"], _OSQP_NO_TIME_LIMIT
            if limits is not None and limits[0] is not None and limits[0] < max_iter:
                max_iter, capped = int(limits[0]), True
            if limits is not None and limits[1] is not None:
                time_limit, capped = max(float(limits[1]), 1e-9), True
            self.osqp.update_settings(max_iter=max_iter, time_limit=time_limit)
            self._capped = capped
        res = self.osqp.solve(raise_error=False)
        status = str(res.info.status)
        if capped and int(res.info.status_val) in _OSQP_LIMIT_STATUS:
            z = np.array(res.x, dtype=float)
            self.y_sol[:] = 0.0
            return False, BUDGET_STATUS, int(res.info.iter), z
        # only "solved": "solved inaccurate" (tolerances not met) is a failed step with that status of its own
        ok = res.info.status_val == 1
        z = np.array(res.x, dtype=float)
        if ok and np.all(np.isfinite(z)):
            self.y_sol = np.array(res.y, dtype=float)
            self.y[:] = self.y_sol
            return True, status, int(res.info.iter), z
        self.y_sol[:] = 0.0
        return False, status, int(res.info.iter), z


class ConicRoute:
    """The QP solved by HPIPM or DAQP through ``casadi.conic``, with a primal and dual warm start.

    HPIPM wants stages ``[x_k, u_k]`` with only a state at the last stage: with slacks, the terminal slacks
    s_N become part of an augmented terminal state, set by an extra control sigma of stage N-1 (gap row
    ``s_N - sigma = 0``). The QP is the same; sigma only carries s_N across the last gap.

    Parameters
    ----------
    layout, H, A_rows
        As :class:`OSQPRoute`.
    qp_solver : {"hpipm", "daqp"}
    options : mapping
        ``casadi.conic`` options over the defaults.
    """

    def __init__(
        self, layout: Layout, H: sp.csc_matrix, A_rows: Any, qp_solver: str, options: Mapping[str, Any]
    ) -> None:
        self.layout = layout
        self.qp_solver = qp_solver
        N, nz, ng = layout.N, layout.nz, layout.ng
        self.augment = qp_solver == "hpipm" and layout.soft
        n_aug = NU if self.augment else 0
        nzh, ngh = nz + n_aug, ng + n_aug
        if self.augment:
            insert_at = int(layout.x[N, 0])  # sigma goes right before x_N
            self.z_pos = np.array([j if j < insert_at else j + n_aug for j in range(nz)])
            self.sigma_pos = np.arange(insert_at, insert_at + n_aug)
            row_insert = int(layout.gap[N - 1, -1]) + 1  # the s_N rows follow gap_{N-1}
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
        self.matrix = ca.jacobian(ca.vertcat(*parts), zh)
        Hc = H.tocoo()
        Hh_csc = sp.csc_matrix((Hc.data, (self.z_pos[Hc.row], self.z_pos[Hc.col])), shape=(nzh, nzh))
        Hh_csc.sum_duplicates()
        Hh_csc.sort_indices()
        sparsity = ca.Sparsity(nzh, nzh, Hh_csc.indptr.tolist(), Hh_csc.indices.tolist())
        self.Hh = ca.DM(sparsity, Hh_csc.data)
        self.nzh, self.ngh = nzh, ngh
        self.spA_h = self.matrix.sparsity()
        self.Ax = np.zeros(self.spA_h.nnz())
        self.gap_rows = self.row_pos[layout.gap.ravel()]
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if qp_solver == "hpipm":
            opts["hpipm"] = dict(_HPIPM_DEFAULTS)
        opts.update(options)
        self.conic = ca.conic("rti_qp", qp_solver, {"h": self.Hh.sparsity(), "a": self.spA_h}, opts)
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

    def set_bounds(self, lbz: np.ndarray, ubz: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> None:
        """The problem's variable and row bounds (:func:`~mecanum_mpc.control.nmpc.problem.bounds`)."""
        self.lba[:] = 0.0
        self.uba[:] = 0.0
        self.lba[self.row_pos], self.uba[self.row_pos] = lbg, ubg
        self.lbx[:] = -np.inf
        self.ubx[:] = np.inf
        self.lbx[self.z_pos], self.ubx[self.z_pos] = lbz, ubz

    def set_gap(self, a: np.ndarray) -> None:
        """The affine terms a (6 N) of the linearized dynamics, the gap rows' right-hand side."""
        self.lba[self.gap_rows] = a
        self.uba[self.gap_rows] = a

    def set_matrix(self) -> None:
        """Nothing to do: ``Ax`` goes to the solver with each solve."""

    def warm_start(self, warm: bool) -> None:
        """The duals of the next solve: the previous solution's shifted by one stage (``warm``) or zeros."""
        if warm:
            self.lam_a_guess = self.lam_a[self.ah_shift]
            self.lam_x_guess = self.lam_x[self.xh_shift]
        else:
            self.lam_a_guess = np.zeros(self.ngh)
            self.lam_x_guess = np.zeros(self.nzh)

    def reset_duals(self) -> None:
        self.lam_a[:] = 0.0
        self.lam_x[:] = 0.0

    reset = reset_duals

    def solve(
        self, x_hat: np.ndarray, q: np.ndarray, z_bar: np.ndarray, limits: tuple[int | None, float | None] | None = None
    ) -> tuple[bool, str, int, np.ndarray]:
        """The QP with ``x_0 = x_hat`` and the linear cost q, warm started at z_bar: (ok, status, iterations, z).

        ``limits`` (the step's budget) is not passed on: casadi's conic interface fixes its options at
        construction; the budget is checked between Gauss-Newton iterations."""
        del limits
        x0_pos = self.z_pos[self.layout.x[0]]
        self.lbx[x0_pos] = x_hat
        self.ubx[x0_pos] = x_hat
        g = np.zeros(self.nzh)
        g[self.z_pos] = q
        x0 = np.zeros(self.nzh)
        x0[self.z_pos] = z_bar
        if self.augment:
            assert self.layout.s is not None  # augment implies layout.soft
            x0[self.sigma_pos] = z_bar[self.layout.s[-1]]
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
        status = f"{stats.get('unified_return_status', '')} ({self.qp_solver} {stats.get('return_status', '')})"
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
