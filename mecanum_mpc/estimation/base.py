"""The Estimator protocol every state estimator follows, and the estimate it returns."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..sensing.readings import Reading

__all__ = ["Estimator", "Estimate", "REJECTION_REASONS", "nees", "initial_state"]

#: Why a reading can be rejected (the keys of an estimator's ``rejected`` counts).
REJECTION_REASONS: tuple[str, ...] = (
    "non_finite",     # a NaN or infinite value or time stamp
    "malformed",      # the wrong shape
    "future",         # taken after the time of the update that received it
    "non_monotone",   # not later than the previous reading of the same sensor (or an update back in time)
    "too_old",        # taken before the estimator's history begins: it cannot be fused at its time
    "outlier",        # a pose outside the Mahalanobis gate
    "slip",           # encoder counts the wheels' kinematics cannot have (the slip residual beyond its gate)
    "numerical",      # an update that would have made the estimate non-finite
)


def initial_state(x0: Any) -> np.ndarray:
    """An estimator's start x0 as 6 floats [X, Y, theta, vx, vy, omega] (a pose (3,): at rest); ValueError
    naming x0 when it is neither or not finite."""
    x = np.asarray(x0, dtype=float).ravel()
    if x.shape == (3,):
        x = np.concatenate([x, np.zeros(3)])
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0={x0!r} must be 6 finite numbers [X, Y, theta, vx, vy, omega]")
    return x


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A state estimate at time ``t`` (s).

    ``x`` (6,) is [X, Y, theta, vx, vy, omega] (the controllers' state), ``covariance`` (6, 6) its covariance;
    ``z`` (nz,) and ``P`` (nz, nz) are the estimator's whole state and covariance (``names`` says what each
    entry is: the gyro bias, a disturbance wrench); ``gyro_bias`` (rad/s) and ``disturbance`` ((3,) global
    wrench N, N, N m, or None) are read from it. ``rejected`` is the number of readings rejected so far.
    """

    t: float
    x: np.ndarray
    covariance: np.ndarray
    z: np.ndarray
    P: np.ndarray
    names: tuple[str, ...]
    gyro_bias: float
    disturbance: np.ndarray | None
    rejected: int = 0


@runtime_checkable
class Estimator(Protocol):
    """The interface every state estimator implements; the simulator knows nothing else.

    ``reset(x0, t0)`` starts from the state x0 (6,) at time t0 (s). ``update(t, measurements)`` takes the
    readings that arrived since the previous update (any order; each carries the time it was taken, and the
    :class:`~mecanum_mpc.sensing.AppliedTorques` say which torques were held from when) and returns the estimate
    at ``t``. ``update`` never raises on bad data and never returns a non-finite estimate: a reading it cannot use
    is rejected and counted in ``rejected`` (a dict, reason -> count, reasons of :data:`REJECTION_REASONS`).
    """

    @property
    def rejected(self) -> dict[str, int]: ...

    def reset(self, x0: Any, t0: float = 0.0) -> None: ...

    def update(self, t: float, measurements: Sequence[Reading]) -> Estimate: ...


def nees(x_true: np.ndarray, estimate: Estimate) -> float:
    """The normalized estimation error squared ``e' C^-1 e`` of the estimate's x (heading error wrapped) against the
    true state x_true (6,): chi-squared with 6 degrees of freedom for a consistent estimator."""
    e = np.asarray(x_true, dtype=float) - estimate.x
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    try:
        return float(e @ np.linalg.solve(estimate.covariance, e))
    except np.linalg.LinAlgError:
        return float("nan")
