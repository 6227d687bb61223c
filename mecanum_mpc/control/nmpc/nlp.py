"""The NLP backends: the multiple-shooting problem handed to ``casadi.nlpsol`` (IPOPT, sqpmethod or fatrop), warm
started from the shifted previous primal and dual solution (docs/nmpc.md says why each solver is set up so)."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from ._casadi import last_line
from .ocp import NU, NX, THETA, TrackingOCP
from .problem import Expressions, Layout, Outcome, bounds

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


class NLPBackend:
    """The multiple-shooting NLP handed to ``casadi.nlpsol`` (IPOPT, sqpmethod or fatrop).

    Parameters of the NLP: ``[x_hat (6), ref (6 (N+1)), p (8), u_prev (4)]``, followed by the wrench
    ``d (3)`` when the problem has one. The constraints are ``x_0 - x_hat = 0`` followed by the :class:`Layout`
    rows. ``solver`` is ``"ipopt"``, ``"sqp"`` or ``"fatrop"``; ``options`` are its raw options over the defaults
    above; ``jit`` CasADi's compile options.
    """

    def __init__(
        self,
        ocp: TrackingOCP,
        layout: Layout,
        ex: Expressions,
        solver: str,
        options: Mapping[str, Any],
        jit: Mapping[str, Any] | None,
    ) -> None:
        self.layout = layout
        init = ex.z[layout.x[0].tolist()] - ex.x_hat
        g = ca.vertcat(init, ex.rows)
        P = ca.vertcat(ex.x_hat, ex.ref, ex.p, ex.u_prev)
        self.has_disturbance = ex.d is not None
        if ex.d is not None:
            P = ca.vertcat(P, ex.d)
        self.d = np.zeros(3)
        nlp = {"x": ex.z, "f": ex.cost(), "g": g, "p": P}
        self.ng = NX + layout.ng
        opts: dict[str, Any] = {"print_time": False}
        if jit:
            opts.update(jit)
        if solver == "ipopt":
            raw = dict(_IPOPT_DEFAULTS)
            raw.update({k.removeprefix("ipopt."): v for k, v in options.items()})
            opts["ipopt"] = raw
            plugin = "ipopt"
        elif solver == "fatrop":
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
            self.solver = ca.nlpsol(f"nmpc_{solver}", plugin, nlp, opts)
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
        self.u_prev = np.zeros(NU)

    def _check_fatrop_options(self, ocp: TrackingOCP, layout: Layout) -> None:
        """fatrop reads its options at the first solve: try one, so that a bad option is an error now."""
        lbz, ubz, lbg, ubg = self._row_bounds(ocp.model.p_nominal)
        P = np.concatenate([np.zeros(NX), np.zeros(NX * (ocp.horizon + 1)), ocp.model.p_nominal, np.zeros(NU)])
        if self.has_disturbance:
            P = np.concatenate([P, self.d])
        try:
            self.solver(x0=np.zeros(layout.nz), p=P, lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:
            raise ValueError(f"fatrop_options were rejected: {last_line(exc)}") from None

    def _gauss_newton_hessian(self, ex: Expressions, P: Any) -> ca.Function:
        """The Gauss-Newton Hessian: the Lagrangian's replaced by the (constant, convex) cost Hessian."""
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.ng)
        H = ca.hessian(ex.f, ex.z)[0]
        return ca.Function(
            "nlp_hess_l", [ex.z, P, lam_f, lam_g], [lam_f * H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
        )

    def _row_bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        lbz, ubz, lbg, ubg = bounds(self.layout, p)
        return lbz, ubz, np.concatenate([np.zeros(NX), lbg]), np.concatenate([np.zeros(NX), ubg])

    def set_params(self, p: np.ndarray) -> None:
        """The robot parameters (8) of the next solves (bounds included)."""
        self.p = np.array(p, dtype=float)
        self.lbz, self.ubz, self.lbg, self.ubg = self._row_bounds(self.p)

    def reset_duals(self) -> None:
        """Forget the multipliers (the next warm start is primal only)."""
        self.lam_x[:] = 0.0
        self.lam_g[:] = 0.0

    reset = reset_duals

    def set_disturbance(self, d: np.ndarray) -> None:
        """The wrench (3) of the next solve (a problem with a disturbance parameter only)."""
        self.d[:] = d

    def prepare(self, z_guess: np.ndarray, warm: bool, window: np.ndarray, u_prev: np.ndarray) -> None:
        """The guess, the shifted multipliers (``warm``) or zeros, and the previous input (the window comes with
        :meth:`solve`, anchored). The guess is copied: the caller's array stays the caller's."""
        self.z_guess = np.array(z_guess, dtype=float)
        if warm:
            self.lam_x_guess = self.lam_x[self.var_shift]
            self.lam_g_guess = self.lam_g[self.row_shift]
        else:
            self.lam_x_guess = np.zeros_like(self.lam_x)
            self.lam_g_guess = np.zeros_like(self.lam_g)
        self.u_prev = u_prev

    def solve(self, x_hat: np.ndarray, window: np.ndarray) -> Outcome:
        """The NLP for the measured state x_hat (6) and the anchored reference window (N + 1, 6)."""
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
        return Outcome(success, status, iterations, z if success else None)

    def turn_guess(self, turns: float) -> None:
        """Move the guess's headings by ``turns`` (whole turns, rad)."""
        self.z_guess[self.layout.x[:, THETA]] += turns
