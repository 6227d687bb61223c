"""The tracking optimal control problem: its description (:class:`TrackingOCP`) and the re-anchored reference.

For a measured state ``x_hat`` at time t and the reference states ``r_k`` at ``t + k dt``
(``Trajectory.window(t, dt, N + 1).state``: pose and robot-frame velocity)::

    min   sum_{k=0}^{N-1} [ (x_k - r_k)' Q (x_k - r_k) + (u_k - uff_k)' R (u_k - uff_k)
                            + (u_k - u_{k-1})' S (u_k - u_{k-1}) ]
          + (x_N - r_N)' Qf (x_N - r_N) + sum_{k=1}^{N} [ rho1 1' s_k + rho2 s_k' s_k ]
    s.t.  x_0 = x_hat,   x_{k+1} = F(x_k, u_k, p)                      (RK4, ``MecanumModel.discretize``)
          -Tmax <= u_k <= Tmax                                        (hard)
          -wmax - s_k <= J(p) v_k <= wmax + s_k,  s_k >= 0,  k = 1..N   (soft; J the inverse kinematics)

``u_{-1}`` is the previously applied input, ``p`` the robot's parameter vector (``RobotParams.to_vector()``,
``Tmax = p[6]``, ``wmax = p[7]``). ``uff_k`` is the input reference: with ``input_reference="feedforward"`` (the
default) the least-norm torques that take F from ``r_k`` to the velocity of ``r_{k+1}``
(:func:`~mecanum_mpc.control.base.interval_inverse_dynamics`, a function of the window and of p), with
``"zero"`` zero (the torque cost ``u_k' R u_k`` of the reference problem). The reference headings are re-anchored to the measured heading
(:func:`anchor_reference`), so that the cost can use plain differences. docs/nmpc.md explains the rest.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import casadi as ca
import numpy as np

from ..._util import Choice, integer, nonnegative, positive
from ...model import MecanumModel

__all__ = ["TrackingOCP", "InputReference", "anchor_reference", "preview_grid", "DEFAULT_Q", "DEFAULT_R"]

NX = MecanumModel.nx
NU = MecanumModel.nu
NP = MecanumModel.n_params
TWO_PI = 2.0 * math.pi
THETA = 2  # index of the heading in the state

#: Default state weight on the error of [X, Y, theta, vx, vy, omega].
DEFAULT_Q: tuple[float, ...] = (100.0, 100.0, 50.0, 1.0, 1.0, 1.0)
#: Default torque weight (times the identity).
DEFAULT_R: float = 0.1


class InputReference(Choice, option="input_reference"):
    """What the torque cost weights: the distance to the reference's feed-forward torques, or the torques."""

    FEEDFORWARD = "feedforward"
    ZERO = "zero"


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


@dataclasses.dataclass(frozen=True, eq=False)
class TrackingOCP:
    """The tracking optimal control problem (see the module docstring for the formulas).

    A description: it holds data only; :class:`~mecanum_mpc.control.nmpc.NMPC` builds a solver from it.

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
    intervals : sequence of float, optional
        A non-uniform time grid: the N interval lengths h_0..h_{N-1}, s, each a whole multiple of dt, the first
        equal to dt (the control period; the plan shifts by it). None (default): every interval is dt. The stage
        costs are weighted by h_k / dt (a Riemann sum of the same integral), so a grid of a few dozen intervals
        previews as far as a uniform one of hundreds (:func:`preview_grid`).
    grid_correction : bool, default True
        On a non-uniform grid with the input reference: an interval of h_k > dt predicts what h_k / dt control
        periods that follow the input reference would do, not what holding one input over it would do. The
        loop re-plans every period, so the held input is an artefact of the coarse grid; it moves the prediction
        off the reference even when the plan follows it, and the closed loop pays for that in settled error.
        The correction adds ``c_k = r_{k+1} - F_k(r_k, uff_k) - (h_k / dt) e`` to the interval's prediction,
        e = r_{j+1} - F_j(r_j, uff_j) the drift of the last dt interval j (what following the reference one
        period at a time really does: the input held over a period). It is a constant of the window and p.
        No effect on a uniform grid or with ``input_reference="zero"``.
    input_reference : {"feedforward", "zero"}
        uff_k of the torque cost ``(u_k - uff_k)' R (u_k - uff_k)``: the model's interval feed-forward of the
        reference window (default; least-norm, unclipped, with the current parameters and, with a disturbance
        observer, the estimated wrench), so that following the reference costs no torque penalty; or zero,
        the torque cost ``u_k' R u_k`` (the reference problem's), which trades tracking error for torque.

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
    input_reference: InputReference | str = InputReference.FEEDFORWARD
    intervals: Any = None
    grid_correction: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.model, MecanumModel):
            raise ValueError(f"model={self.model!r} must be a MecanumModel")
        object.__setattr__(self, "horizon", integer(self.horizon, "horizon", 1))
        object.__setattr__(self, "substeps", integer(self.substeps, "substeps", 1))
        object.__setattr__(self, "dt", positive(self.dt, "dt", unit="s"))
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
        object.__setattr__(self, "slack_l1", nonnegative(self.slack_l1, "slack_l1"))
        object.__setattr__(self, "slack_l2", positive(self.slack_l2, "slack_l2"))
        object.__setattr__(self, "input_reference", InputReference.parse(self.input_reference))
        object.__setattr__(self, "intervals", _intervals(self.intervals, self.horizon, self.dt))
        if not isinstance(self.grid_correction, (bool, np.bool_)):
            raise ValueError(f"grid_correction={self.grid_correction!r} must be a bool")
        object.__setattr__(self, "grid_correction", bool(self.grid_correction))

    @property
    def uniform(self) -> bool:
        """True when every interval is dt."""
        return self.intervals is None

    @property
    def stage_dt(self) -> np.ndarray:
        """The interval lengths h_0..h_{N-1}, s, shape (N,)."""
        if self.intervals is None:
            return np.full(self.horizon, self.dt)
        return np.array(self.intervals, dtype=float)

    @property
    def stage_steps(self) -> np.ndarray:
        """Each interval in control periods, h_k / dt, shape (N,) of int."""
        if self.intervals is None:
            return np.ones(self.horizon, dtype=int)
        return np.array([round(h / self.dt) for h in self.intervals], dtype=int)

    @property
    def stage_times(self) -> np.ndarray:
        """The stage times relative to the measurement, 0 = tau_0 < tau_1 < ... < tau_N, s, shape (N + 1,).

        On the uniform grid ``dt * arange(N + 1)``; else ``dt`` times the cumulative sum of the periods per
        interval (exact multiples of dt, so that the reference can be sampled on the control grid)."""
        if self.intervals is None:
            return self.dt * np.arange(self.horizon + 1, dtype=float)
        return self.dt * np.concatenate([[0], np.cumsum(self.stage_steps)]).astype(float)

    @property
    def corrected_stages(self) -> tuple[int, ...]:
        """The stages whose prediction carries the grid correction (``grid_correction``): those longer than dt,
        on a non-uniform grid with the input reference; () otherwise."""
        if not (self.grid_correction and self.has_input_reference) or self.intervals is None:
            return ()
        return tuple(k for k, m in enumerate(self.stage_steps.tolist()) if m > 1)

    @property
    def preview(self) -> float:
        """How far the horizon looks ahead, s (tau_N)."""
        return float(self.stage_times[-1])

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

    @property
    def has_input_reference(self) -> bool:
        """True when the torque cost is the distance to the feed-forward torques (``input_reference="feedforward"``)."""
        return InputReference.parse(self.input_reference) is InputReference.FEEDFORWARD

    def discretization(self) -> ca.Function:
        """F: (x (6), u (4), p (8)) -> x_next (6), ``substeps`` RK4 steps over dt."""
        return self.model.discretize(self.dt, steps=self.substeps, parametric=True)

    def stage_discretizations(self, disturbance: bool = False) -> list[ca.Function]:
        """F_k for k = 0..N-1: ``substeps`` RK4 steps over h_k, (x, u, p[, d]) -> x_next (one Function per
        distinct interval, shared by the stages that have it)."""
        by_length: dict[int, ca.Function] = {}
        out = []
        for m, h in zip(self.stage_steps.tolist(), self.stage_dt.tolist()):
            if m not in by_length:
                by_length[m] = self.model.discretize(h, steps=self.substeps, parametric=True,
                                                     disturbance=disturbance)
            out.append(by_length[m])
        return out

    def __repr__(self) -> str:
        def weight(name: str, m: np.ndarray) -> str:
            d = np.diag(m)
            return f"{name}=diag({d.tolist()})" if np.array_equal(m, np.diag(d)) else f"{name}={m.tolist()}"

        parts = [f"model={self.model!r}", f"horizon={self.horizon}", f"dt={self.dt}", weight("Q", self.Q),
                 weight("R", self.R), weight("Qf", self.Qf)]
        if self.has_torque_rate:
            parts.append(weight("torque_rate_weight", self.S))
        parts += [f"soft_wheel_speed={self.soft_wheel_speed}", f"slack_l1={self.slack_l1}",
                  f"slack_l2={self.slack_l2}", f"substeps={self.substeps}",
                  f"input_reference={InputReference.parse(self.input_reference).value!r}"]
        if self.intervals is not None:
            parts.append(f"intervals={list(self.intervals)}")
            if not self.grid_correction:
                parts.append("grid_correction=False")
        return f"TrackingOCP({', '.join(parts)})"


def _intervals(value: Any, horizon: int, dt: float) -> tuple[float, ...] | None:
    """The validated interval lengths (a tuple of N floats, each k dt exactly) or None for the uniform grid."""
    if value is None:
        return None
    try:
        h = np.array(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"intervals={value!r} must be a sequence of {horizon} interval lengths (s)") from None
    if h.shape != (horizon,):
        raise ValueError(f"intervals has {h.size} entries, expected horizon={horizon}")
    if not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ValueError(f"intervals={h.tolist()} must be positive and finite")
    m = np.round(h / dt)
    if np.any(m < 1) or np.any(np.abs(h - m * dt) > 1e-9 * np.maximum(1.0, h)):
        bad = float(h[np.argmax((m < 1) | (np.abs(h - m * dt) > 1e-9 * np.maximum(1.0, h)))])
        raise ValueError(f"intervals: {bad!r} s is not a whole multiple of dt={dt!r} s")
    if m[0] != 1:
        raise ValueError(f"intervals[0]={float(h[0])!r} s must be dt={dt!r} s, the control period the plan shifts by")
    if np.all(m == 1):
        return None
    return tuple(float(k * dt) for k in m)


def preview_grid(dt: float, preview: float, fine: int = 10, block: int = 5, max_ratio: int = 10) -> tuple[float, ...]:
    """A non-uniform grid that looks ``preview`` seconds ahead with a few dozen intervals.

    ``fine`` intervals of dt first (the control period: the fast feedback and the shift), then blocks of
    ``block`` intervals, each block's intervals twice the previous block's, up to ``max_ratio`` dt or a tenth of
    the preview, whichever is shorter; the last interval is cut so that the grid ends at the preview (rounded to
    a whole number of periods). For dt = 0.01 and a 1 s preview: 10 x 0.01, 5 x 0.02, 5 x 0.04, 5 x 0.08 and
    2 x 0.1 s, 27 in all.

    Returns
    -------
    tuple of float
        The interval lengths (s), for ``TrackingOCP(..., horizon=len(grid), intervals=grid)``.
    """
    dt = positive(dt, "dt", unit="s")
    preview = positive(preview, "preview", unit="s")
    fine, block, max_ratio = integer(fine, "fine", 1), integer(block, "block", 1), integer(max_ratio, "max_ratio", 1)
    total = int(round(preview / dt))
    if total < 1:
        raise ValueError(f"preview={preview!r} s is shorter than dt={dt!r} s")
    cap = max(1, min(max_ratio, total // 10))
    steps: list[int] = []
    m, count = 1, 0
    while sum(steps) < total:
        steps.append(min(m, total - sum(steps)))
        count += 1
        if count == (fine if m == 1 else block) and m < cap:
            m, count = min(2 * m, cap), 0
    return tuple(float(k * dt) for k in steps)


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
    th = unwrap(out[:, THETA])
    th += TWO_PI * np.round((float(theta) - th[0]) / TWO_PI)
    out[:, THETA] = th
    return out


def unwrap(theta: np.ndarray) -> np.ndarray:
    """``np.unwrap`` (period 2 pi) of a short vector, without its overhead (equal except at jumps of exactly pi)."""
    out = np.array(theta, dtype=float)
    if out.size > 1:
        jumps = TWO_PI * np.round(np.diff(out) / TWO_PI)
        out[1:] -= np.cumsum(jumps)
    return out
