"""Tracking errors, effort, saturation and solve-time statistics of a closed-loop run.

Definitions (the fields of the command line's JSON output, see the README):

- ``rmse_position = sqrt(mean_k((X_k - Xref_k)^2 + (Y_k - Yref_k)^2))`` over every recorded sample
  k = 0..n (the initial one included); ``rmse_heading`` the same with ``wrap(theta - theta_ref)``
  in (-pi, pi]; ``*_settled`` the same over t_k >= 5 s (``SETTLE_TIME``).
- Pose metrics use the recorded grid. Torque, effort, energy, saturation and solve-time metrics use
  every control step: ``effort = sum_j sum_i T_ij^2 dt_c`` and ``energy = sum_j sum_i |T_ij w_ij| dt_c``
  with the torques the plant received and its wheel speeds at the step; ``saturation_fraction`` is
  the fraction of control steps in which some commanded torque is within 0.1 % of the limit.
- Wheel speeds are taken on both grids: ``max_abs_wheel_speed`` and ``wheel_speed_violation``
  (the largest excess over the limit, 0 if none).
- ``solve_time_ms`` is each step's time as the controller reports it (``StepInfo.solve_time_s``: a generated
  solver's own C clock, the wall time of the whole step for the Python controllers); ``step_time_ms`` is the
  wall time of each ``controller.step`` call through Python as the simulator measures it, the same clock for
  every controller (``None`` for a result without it).
- ``steps_over_budget`` counts the steps whose budget ran out before their problem was solved (status
  ``"budget_exhausted"``), ``steps_over_period`` those whose ``solve_time_s`` exceeded the control period.
- With a state estimator (``simulate(..., sensors=, estimator=)``): ``estimation_rmse_position_settled`` is the
  RMS distance between the estimated and the true position over the control steps with t >= 5 s (m);
  ``nees_mean`` the mean over them of the normalized estimation error squared ``e' C^-1 e`` of the estimated
  state x (6,) with its covariance C (heading error wrapped), ``nees_dim`` its dimension (6): a consistent
  estimator's NEES is chi-squared with ``nees_dim`` degrees of freedom. ``rmse_position_settled`` stays the
  true tracking error. Without an estimator the three are ``None``.
- A metric with no samples is ``None``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .control.base import BUDGET_STATUS

if TYPE_CHECKING:
    from .sim import SimResult

__all__ = [
    "SETTLE_TIME",
    "SATURATION_TOLERANCE",
    "wrap_angle",
    "position_errors",
    "heading_errors",
    "position_rmse",
    "heading_rmse",
    "summarize",
    "estimation_metrics",
    "FIELDS",
]

SETTLE_TIME = 5.0
SATURATION_TOLERANCE = 1e-3

#: Every field :func:`summarize` returns, in order.
FIELDS: tuple[str, ...] = (
    "controller",
    "trajectory",
    "rmse_position",
    "rmse_heading",
    "max_position_error",
    "rmse_position_settled",
    "rmse_heading_settled",
    "max_abs_torque",
    "max_abs_wheel_speed",
    "wheel_speed_violation",
    "saturation_fraction",
    "effort",
    "energy",
    "solve_time_ms",
    "step_time_ms",
    "failures",
    "fallbacks",
    "clamps",
    "steps_over_budget",
    "steps_over_period",
    "steps",
    "duration",
    "control_dt",
    "plant",
    "estimation_rmse_position_settled",
    "nees_mean",
    "nees_dim",
)


def wrap_angle(a: Any) -> Any:
    """Angles wrapped into (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def position_errors(result: "SimResult") -> np.ndarray:
    """Euclidean position error at every recorded sample, m, shape (n + 1,)."""
    return np.hypot(result.x[:, 0] - result.reference[:, 0], result.x[:, 1] - result.reference[:, 1])


def heading_errors(result: "SimResult") -> np.ndarray:
    """Wrapped heading error at every recorded sample, rad, shape (n + 1,)."""
    return wrap_angle(result.x[:, 2] - result.reference[:, 2])


def _rms(values: np.ndarray) -> float | None:
    return float(math.sqrt(np.mean(values**2))) if values.size else None


def position_rmse(result: "SimResult", t_min: float = 0.0) -> float | None:
    """Position RMSE over recorded samples with t >= t_min, m."""
    return _rms(position_errors(result)[result.t >= t_min - 1e-12])


def heading_rmse(result: "SimResult", t_min: float = 0.0) -> float | None:
    """Wrapped heading RMSE over recorded samples with t >= t_min, rad."""
    return _rms(heading_errors(result)[result.t >= t_min - 1e-12])


def _max(values: np.ndarray) -> float | None:
    return float(np.max(values)) if values.size else None


def _time_stats(seconds: np.ndarray | None) -> dict[str, float | None]:
    """Median, 95th and 99th percentiles and maximum of per-step times, ms (None each without samples)."""
    if seconds is None or not seconds.size:
        return {"median": None, "p95": None, "p99": None, "max": None}
    ms = seconds * 1e3
    return {
        "median": float(np.median(ms)),
        "p95": float(np.percentile(ms, 95)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(np.max(ms)),
    }


def estimation_metrics(result: "SimResult", t_min: float = SETTLE_TIME) -> dict[str, Any]:
    """``estimation_rmse_position_settled`` (m), ``nees_mean`` and ``nees_dim`` over the control steps with
    t >= t_min (see the module docstring); None each for a run without an estimator."""
    x_est, x_true, cov = result.x_estimated, result.x_true_u, result.estimate_covariance
    if x_est is None or x_true is None or cov is None:
        return {"estimation_rmse_position_settled": None, "nees_mean": None, "nees_dim": None}
    k = result.t_u >= t_min - 1e-12
    e = x_true[k] - x_est[k]
    e[:, 2] = wrap_angle(e[:, 2])
    values = []
    for ej, cj in zip(e, cov[k]):
        try:
            values.append(float(ej @ np.linalg.solve(cj, ej)))
        except np.linalg.LinAlgError:
            values.append(math.inf)
    return {
        "estimation_rmse_position_settled": _rms(np.hypot(e[:, 0], e[:, 1])),
        "nees_mean": float(np.mean(values)) if values else None,
        "nees_dim": int(x_est.shape[1]),
    }


def summarize(result: "SimResult") -> dict[str, Any]:
    """Every metric of the JSON contract, as plain Python values (see the module docstring)."""
    pos = position_errors(result)
    dt_c = result.control_dt
    u = result.u
    wheel = np.concatenate([np.abs(result.wheel_speeds).ravel(), np.abs(result.wheel_speeds_u).ravel()])
    max_wheel = _max(wheel)
    at_limit = np.abs(u) >= result.torque_max * (1.0 - SATURATION_TOLERANCE)
    return {
        "controller": result.controller,
        "trajectory": result.trajectory,
        "rmse_position": _rms(pos),
        "rmse_heading": heading_rmse(result),
        "max_position_error": _max(pos),
        "rmse_position_settled": position_rmse(result, SETTLE_TIME),
        "rmse_heading_settled": heading_rmse(result, SETTLE_TIME),
        "max_abs_torque": _max(np.abs(u)),
        "max_abs_wheel_speed": max_wheel,
        "wheel_speed_violation": None if max_wheel is None else max(0.0, max_wheel - result.wheel_speed_max),
        "saturation_fraction": float(np.mean(np.any(at_limit, axis=1))) if u.size else None,
        "effort": float(np.sum(result.u_applied**2) * dt_c) if u.size else None,
        "energy": float(np.sum(np.abs(result.u_applied * result.wheel_speeds_u)) * dt_c) if u.size else None,
        "solve_time_ms": _time_stats(np.asarray(result.info.solve_time_s)),
        "step_time_ms": _time_stats(None if result.step_time_s is None else np.asarray(result.step_time_s)),
        "failures": int(result.failures),
        "fallbacks": int(result.fallbacks),
        "clamps": int(result.clamps),
        "steps_over_budget": int(sum(status == BUDGET_STATUS for status in result.info.status)),
        "steps_over_period": int(np.count_nonzero(np.asarray(result.info.solve_time_s) > dt_c)),
        "steps": int(u.shape[0]),
        "duration": float(result.t[-1]),
        "control_dt": float(dt_c),
        "plant": result.plant_variant,
        **estimation_metrics(result),
    }
