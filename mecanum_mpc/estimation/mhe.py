"""Moving-horizon estimation on the model: the last readings fitted by a CasADi NLP, the arrival cost from an EKF."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .._util import integer, positive
from ..model import MecanumModel
from ..sensing.config import Sensors
from .base import Estimate
from .ekf import EKF
from .models import encoder_model, gyro_model, pose_model, process_step

__all__ = ["MHE"]

logger = logging.getLogger(__name__)

_TOL = 1e-9
#: Reading slots per interval and sensor (a reading beyond them is left out of the window's fit).
_SLOTS = {"encoders": 8, "gyro": 8, "pose": 3}


def _pseudo_huber(r2: Any, delta: float) -> Any:
    """2 delta^2 (sqrt(1 + r2 / delta^2) - 1): r2 near zero, growing like 2 delta |r| beyond delta."""
    return 2 * delta**2 * (ca.sqrt(1 + r2 / delta**2) - 1)


class MHE:
    """Moving-horizon estimation: the states at the ``intervals + 1`` nodes of the last ``intervals * interval``
    seconds that best explain every reading in that window, under the model.

    The fit minimizes the arrival cost ``||z_0 - z_bar||^2`` weighted by the inverse of the EKF covariance at the
    window's start (``z_bar`` the EKF's state there: the filter summarizes what came before), the process noise
    ``||z_{k+1} - F(z_k, u_k, h)||^2`` weighted by the EKF's process noise over an interval, and each reading's
    normalized residual squared ``||y - H F(z_k, u_k, tau)||^2_R`` with the reading at ``tau`` into its interval
    (every reading at the time it was taken; the pose residuals through a pseudo-Huber loss of width
    ``huber`` standard deviations, so that an outlier pulls linearly, not quadratically). F is the EKF's process
    (the controllers' RK4 step), H the same measurement models. The NLP is built once; each solve (IPOPT, warm
    started) sets its parameters. Between solves, and before the window has filled, the estimate is the EKF's
    propagated from the last solution. The covariance reported is the companion EKF's.

    Parameters
    ----------
    model : MecanumModel
    sensors : Sensors
    intervals : int
        N, intervals of the window.
    interval : float
        Their length, s (also how often the window is solved).
    huber : float
        Width of the pose loss's quadratic region, in standard deviations.
    max_iter : int
        IPOPT iterations per solve (a solve that stops there keeps its iterate; a failed one the EKF's).
    ekf_options
        Passed to the companion :class:`EKF` (its history is made to cover the window).
    """

    name = "mhe"

    def __init__(self, model: MecanumModel, sensors: Sensors, intervals: int = 8, interval: float = 0.05,
                 huber: float = 3.0, max_iter: int = 20, **ekf_options: Any) -> None:
        self.intervals = integer(intervals, "intervals", 1)
        self.interval = positive(interval, "interval", "s")
        self.huber = positive(huber, "huber")
        self.max_iter = integer(max_iter, "max_iter", 1)
        window = self.intervals * self.interval
        ekf_options.setdefault("history", max(0.5, window + 0.2))
        if ekf_options.get("slip_states"):
            raise ValueError("slip_states=True is the EKF's alone: the MHE has no slip states")
        self.ekf = EKF(model, sensors, **ekf_options)
        self.model, self.sensors = model, sensors
        self.layout = self.ekf.layout
        self._build()
        self.reset(np.zeros(6))

    @property
    def rejected(self) -> dict[str, int]:
        return self.ekf.rejected

    def _build(self) -> None:
        lay, N, nz = self.layout, self.intervals, self.layout.nz
        z, u, h, z_next = process_step(self.model, lay)
        step = ca.Function("F", [z, u, h], [z_next])
        Z = ca.MX.sym("Z", nz, N + 1)
        U = ca.MX.sym("U", 4, N)
        z_bar = ca.MX.sym("z_bar", nz)
        L0 = ca.MX.sym("L0", nz, nz)  # arrival weight: inverse-covariance factor (upper), cost ||L0 (z0 - z_bar)||^2
        q_inv = 1.0 / np.maximum(np.diag(self.ekf._Qc) * self.interval, 1e-14)
        params = [z_bar, L0, U]
        cost = ca.sumsqr(L0 @ (Z[:, 0] - z_bar))
        for k in range(N):
            defect = Z[:, k + 1] - step(Z[:, k], U[:, k], self.interval)
            cost += ca.sum1(ca.DM(q_inv) * defect**2)
        H = {"encoders": _matrix(encoder_model(z), z), "gyro": _matrix(gyro_model(z), z), "pose": _matrix(pose_model(z), z)}
        self._H = H
        slots: dict[str, list[Any]] = {}
        for kind, count in _SLOTS.items():
            m = H[kind].shape[0]
            Y = ca.MX.sym(f"Y_{kind}", m, N * count)      # readings
            T = ca.MX.sym(f"T_{kind}", 1, N * count)      # times into their interval
            W = ca.MX.sym(f"W_{kind}", m, N * count)      # 1 / sigma per entry; 0 for an empty slot
            params += [Y, T, W]
            slots[kind] = [Y, T, W]
            for k in range(N):
                for j in range(count):
                    c = k * count + j
                    pred = ca.DM(H[kind]) @ step(Z[:, k], U[:, k], T[0, c])
                    r = Y[:, c] - pred
                    if kind == "pose":
                        r = ca.vertcat(r[0:2], ca.atan2(ca.sin(r[2]), ca.cos(r[2])))
                        cost += _pseudo_huber(ca.sumsqr(W[:, c] * r), self.huber)
                    else:
                        cost += ca.sumsqr(W[:, c] * r)
        p = ca.vertcat(*[ca.vec(v) for v in params])
        self._param_shapes = [v.shape for v in params]
        nlp: dict[str, Any] = {"x": ca.vec(Z), "f": cost, "p": p}
        opts: dict[str, Any] = {"expand": True, "ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": self.max_iter,
                "ipopt.sb": "yes", "ipopt.tol": 1e-8, "ipopt.hessian_approximation": "exact"}
        self._solver = ca.nlpsol("mhe", "ipopt", nlp, opts)

    def reset(self, x0: Any, t0: float = 0.0) -> None:
        """Start at the state x0 (6,) at time t0 (s)."""
        self.ekf.reset(x0, t0)
        self._t0 = float(t0)
        self._last_solve = -math.inf
        self._solution: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, z at t, u held)
        self._warm: np.ndarray | None = None
        self.solves = 0
        self.failed_solves = 0

    def update(self, t: float, measurements: Sequence[Any]) -> Estimate:
        """Fuse the readings that arrived by ``t`` (s); the estimate at t. Never raises on bad data."""
        est = self.ekf.update(t, measurements)
        t = est.t
        if t - self._t0 >= self.intervals * self.interval - _TOL and t - self._last_solve >= self.interval - _TOL:
            z = self._solve(t)
            if z is not None:
                self._solution = (t, z, self.ekf._u.copy())
                self._last_solve = t
        if self._solution is None:
            return est
        t_s, z_s, u_s = self._solution
        z, _ = self.ekf._propagate(z_s, np.zeros_like(est.P), u_s, t - t_s, t_s)
        return Estimate(t=t, x=z[0:6].copy(), covariance=est.covariance, z=z.copy(), P=est.P, names=est.names,
                        gyro_bias=float(z[self.layout.bias]),
                        disturbance=z[11:14].copy() if self.layout.disturbance else None, rejected=est.rejected)

    def _prior(self, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """The EKF's state and covariance at t0, from its history."""
        ekf = self.ekf
        best = None
        for entry in ekf._before:
            if entry[0] <= t0 + _TOL:
                best = entry
        if best is None:
            best = ekf._before[0] if ekf._before else (ekf._t, ekf._z, ekf._P, ekf._u)
        tb, zb, Pb, ub = best
        return ekf._propagate(zb, Pb, ub, t0 - tb, tb)

    def _solve(self, t: float) -> np.ndarray | None:
        N, h = self.intervals, self.interval
        t0 = t - N * h
        z_bar, P0 = self._prior(t0)
        try:
            L0 = np.linalg.cholesky(np.linalg.inv(P0 + 1e-12 * np.eye(P0.shape[0]))).T
        except np.linalg.LinAlgError:
            return None
        U = np.zeros((4, N))
        events = list(self.ekf._events)
        befores = list(self.ekf._before)
        for k in range(N):
            tk = t0 + k * h
            u = befores[0][3] if befores else np.zeros(4)
            for (s, kind, payload), before in zip(events, befores):
                if kind == "torques" and s <= tk + _TOL:
                    u = payload
            U[:, k] = u
        data = {}
        for kind, count in _SLOTS.items():
            m = self._H[kind].shape[0]
            Y, T, W = np.zeros((m, N * count)), np.zeros((1, N * count)), np.zeros((m, N * count))
            used = [0] * N
            for s, ev_kind, payload in events:
                if ev_kind != kind or not (t0 - _TOL <= s <= t + _TOL):
                    continue
                k = min(N - 1, int((s - t0) / h + _TOL))
                if used[k] >= count:
                    continue
                c = k * count + used[k]
                used[k] += 1
                if kind == "pose":
                    if not payload[1]:  # the EKF's gate refused it
                        continue
                    y, sd = payload[0], np.sqrt(np.diag(self.ekf._R_pose))
                elif kind == "gyro":
                    y, sd = np.array([payload[0]]), np.array([math.sqrt(payload[1])])
                else:
                    y, sd = payload[0], np.full(4, math.sqrt(payload[1]))
                Y[:, c], T[0, c], W[:, c] = y, s - (t0 + k * h), 1.0 / sd
            data[kind] = (Y, T, W)
        p = np.concatenate([z_bar, L0.ravel(order="F"), U.ravel(order="F")]
                           + [a.ravel(order="F") for kind in _SLOTS for a in data[kind]])
        x_init = self._initial_guess(z_bar, U)
        try:
            sol = self._solver(x0=x_init, p=p)
        except RuntimeError as exc:
            logger.warning("MHE solve at t=%g failed: %s", t, exc)
            self.failed_solves += 1
            return None
        self.solves += 1
        status = self._solver.stats().get("return_status", "")
        Z = np.asarray(sol["x"]).reshape((self.layout.nz, N + 1), order="F")
        if not np.all(np.isfinite(Z)) or status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level",
                                                          "Maximum_Iterations_Exceeded"):
            self.failed_solves += 1
            return None
        self._warm = Z
        return Z[:, N].copy()

    def _initial_guess(self, z_bar: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The prior propagated through the window (the previous solution's shift is no better at these rates)."""
        N = self.intervals
        Z = np.zeros((self.layout.nz, N + 1))
        Z[:, 0] = z_bar
        for k in range(N):
            zz, _ = self.ekf._predict(Z[:, k], U[:, k], self.interval)
            Z[:, k + 1] = np.asarray(zz).ravel()
        return Z.ravel(order="F")


def _matrix(h: Any, z: Any) -> np.ndarray:
    return np.asarray(ca.Function("H", [z], [ca.jacobian(h, z)])(np.zeros(z.shape[0])), dtype=float)
