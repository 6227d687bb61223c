"""The Trajectory: a reference pose, velocity and acceleration defined for every time t.

A :class:`Trajectory` composes a *path* (X(t), Y(t) in the global frame, with analytic derivatives up to the
jerk) with a *heading* (theta(t)): a fixed angle, the path's tangent, or a given function with its derivatives.
:meth:`Trajectory.sample` returns a :class:`ReferenceSample` whose :attr:`~ReferenceSample.state` is the MPC's
reference state ``[X, Y, theta, vx, vy, omega]`` (velocities in the reference's own heading frame).

Every trajectory is defined for all t. ``line``, ``circle`` and ``lemniscate`` have no last time (the circle and
the lemniscate repeat with their period). Finite trajectories (``square``, ``waypoints``, ``s_curve``, CSV files)
hold their first pose at rest before their first time and their last pose at rest beyond their last time.

Headings are continuous (unwrapped) wherever this module can make them so: analytically for the circle, the
square and given headings, and for tangent headings of finite or periodic paths by tracking the branch of
``atan2`` on a fine grid. Only a tangent heading of an infinite, non-periodic path (none of the builders here)
is wrapped into (-pi, pi]. Consumers should still compare headings through a wrapped difference.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np
import numpy.typing as npt

from .._util import integer, positive, real
from ..kinematics import global_to_local

__all__ = ["ReferenceSample", "Trajectory", "PathFunction", "HeadingFunction", "Heading"]

#: Path part: times, shape (n,) -> (position, velocity, acceleration, jerk) of [X, Y], each shape (n, 2), SI units.
PathFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
#: Given heading: times, shape (n,) -> (theta, theta_dot, theta_ddot), each shape (n,), rad, rad/s, rad/s^2.
HeadingFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: A heading: a fixed angle (rad), ``"tangent"``, or a :data:`HeadingFunction`.
Heading = Union[float, str, HeadingFunction]

#: Below this speed (m/s) the tangent is undefined: theta_dot = theta_ddot = 0 and the limiting tangent is kept.
_SPEED_EPS = 1e-9
_TWO_PI = 2.0 * math.pi


# -- the sample ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ReferenceSample:
    """The reference at one time or at n times.

    Attributes
    ----------
    t : float or ndarray, shape (n,)
        Time(s), s.
    pose : ndarray, shape (3,) or (n, 3)
        ``[X, Y, theta]``: position in the global frame (m) and heading (rad).
    velocity_global : ndarray, shape (3,) or (n, 3)
        ``[Xdot, Ydot, theta_dot]`` in the global frame (m/s, rad/s).
    velocity_body : ndarray, shape (3,) or (n, 3)
        ``[vx, vy, theta_dot]``: the global velocity rotated into the reference's own heading frame,
        ``Rot(theta)^T [Xdot, Ydot]`` (m/s), and theta_dot (rad/s).
    acceleration_global : ndarray, shape (3,) or (n, 3)
        ``[Xddot, Yddot, theta_ddot]`` in the global frame (m/s^2, rad/s^2).
    """

    t: float | np.ndarray
    pose: np.ndarray
    velocity_global: np.ndarray
    velocity_body: np.ndarray
    acceleration_global: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """The MPC reference state ``[X, Y, theta, vx, vy, omega]``, shape (6,) or (n, 6)."""
        return np.concatenate([self.pose, self.velocity_body], axis=-1)


# -- the trajectory --------------------------------------------------------------------------------------------
class Trajectory:
    """A reference pose, velocity and acceleration defined for every time t.

    Parameters
    ----------
    name : str
        Short name (used in reports).
    path : PathFunction
        Times, shape (n,) (s) -> position, velocity, acceleration and jerk of ``[X, Y]``, each shape (n, 2),
        in m, m/s, m/s^2, m/s^3. Only called with times in ``[t_start, t_end]`` when ``t_end`` is set.
    heading : float, "tangent" or HeadingFunction
        A fixed heading (rad); ``"tangent"``: ``atan2(Ydot, Xdot)`` with
        ``theta_dot = (Xdot Yddot - Ydot Xddot) / |v|^2`` and theta_ddot its derivative (from the jerk); or a
        function of the times returning ``(theta, theta_dot, theta_ddot)``, each shape (n,).
        Where the speed is below 1e-9 m/s the tangent keeps its limit from the left (from the right at
        ``t_start``), and theta_dot = theta_ddot = 0; a path that never moves has tangent heading 0.
    t_start : float, default 0.0
        First time, s. Before it a finite trajectory holds its first pose at rest.
    t_end : float or None, default None
        Last time, s, beyond which the last pose is held at rest; None: defined forever.
    period : float or None, default None
        Period, s, of a periodic trajectory (information, and used to keep a tangent heading continuous).
    tangent_samples : int, default 4097
        Grid size used to keep a tangent heading continuous (unwrapped) over ``[t_start, t_end]`` or one period.

    Notes
    -----
    A tangent heading of a trajectory with neither ``t_end`` nor ``period`` is wrapped into (-pi, pi].
    """

    def __init__(
        self,
        name: str,
        path: PathFunction,
        heading: Heading,
        *,
        t_start: float = 0.0,
        t_end: float | None = None,
        period: float | None = None,
        tangent_samples: int = 4097,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"name={name!r} must be a non-empty string")
        if not callable(path):
            raise ValueError(f"path={path!r} must be callable")
        self._name = name
        self._path = path
        self._t_start = _finite("t_start", t_start)
        if t_end is not None:
            t_end = _finite("t_end", t_end)
            if t_end <= self._t_start:
                raise ValueError(f"t_end={t_end!r} must be greater than t_start={self._t_start!r}")
        self._t_end = t_end
        self._period = None if period is None else _positive("period", period)
        if isinstance(heading, str):
            if heading != "tangent":
                raise ValueError(f"heading={heading!r} is not 'tangent', a number (rad) or a function")
            self._heading: Heading = "tangent"
        elif callable(heading):
            self._heading = heading
        else:
            self._heading = _finite("heading", heading)
        tangent_samples = integer(tangent_samples, "tangent_samples", 3)
        self._table: tuple[np.ndarray, np.ndarray, float] | None = None
        if self._heading == "tangent":
            self._table = self._build_unwrap_table(tangent_samples)

    # public attributes (read-only: the internals depend on them)
    @property
    def name(self) -> str:
        """Short name of the trajectory."""
        return self._name

    @property
    def t_start(self) -> float:
        """First time, s."""
        return self._t_start

    @property
    def t_end(self) -> float | None:
        """Last time, s, or None if the trajectory has no last time."""
        return self._t_end

    @property
    def period(self) -> float | None:
        """Period, s, or None if the trajectory is not periodic."""
        return self._period

    @property
    def duration(self) -> float | None:
        """``t_end - t_start``, s, or None if the trajectory has no last time."""
        return None if self._t_end is None else self._t_end - self._t_start

    def with_name(self, name: str) -> "Trajectory":
        """The same trajectory under another name."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"name={name!r} must be a non-empty string")
        other = copy.copy(self)
        other._name = name
        return other

    def __repr__(self) -> str:
        return (
            f"Trajectory(name={self._name!r}, t_start={self._t_start!r}, t_end={self._t_end!r}, "
            f"period={self._period!r})"
        )

    # sampling
    def sample(self, t: float | npt.ArrayLike) -> ReferenceSample:
        """The reference at time t.

        Parameters
        ----------
        t : float or array_like, shape (n,)
            Time(s), s; any finite value.

        Returns
        -------
        ReferenceSample
            Arrays of shape (3,) for a scalar t, (n, 3) for n times.
        """
        times, scalar = _times(t)
        pose, vel, acc = self._evaluate(times)
        body = global_to_local(pose[:, 2], vel)
        if scalar:
            return ReferenceSample(float(times[0]), pose[0], vel[0], body[0], acc[0])
        return ReferenceSample(times, pose, vel, body, acc)

    def window(self, t0: float, dt: float, n: int) -> ReferenceSample:
        """The reference at ``t0 + k dt``, k = 0..n-1 (an MPC horizon).

        Parameters
        ----------
        t0 : float
            First time, s.
        dt : float
            Spacing, s, > 0.
        n : int
            Number of samples, >= 1.

        Returns
        -------
        ReferenceSample
            Arrays of shape (n, 3).
        """
        t0 = _finite("t0", t0)
        dt = _positive("dt", dt)
        n = integer(n, "n", 1)
        return self.sample(t0 + dt * np.arange(n, dtype=float))

    # internals
    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = t.shape[0]
        if self._t_end is not None:
            te = np.clip(t, self._t_start, self._t_end)
            hold = (t < self._t_start) | (t > self._t_end)
        else:
            te = t
            hold = np.zeros(n, dtype=bool)
        p, v, a, j = (np.asarray(arr, dtype=float).reshape(n, 2) for arr in self._path(te))
        if self._heading == "tangent":
            side = np.zeros(n)
            if self._t_end is not None:
                side[te <= self._t_start] = 1.0
                side[te >= self._t_end] = -1.0
            theta, theta_dot, theta_ddot = _tangent(v, a, j, side)
            theta = self._unwrap(te, theta)
        elif callable(self._heading):
            theta, theta_dot, theta_ddot = (np.asarray(arr, dtype=float).reshape(n) for arr in self._heading(te))
        else:
            theta = np.full(n, float(self._heading))
            theta_dot = np.zeros(n)
            theta_ddot = np.zeros(n)
        if np.any(hold):
            v = np.where(hold[:, None], 0.0, v)
            a = np.where(hold[:, None], 0.0, a)
            theta_dot = np.where(hold, 0.0, theta_dot)
            theta_ddot = np.where(hold, 0.0, theta_ddot)
        pose = np.column_stack([p, theta])
        vel = np.column_stack([v, theta_dot])
        acc = np.column_stack([a, theta_ddot])
        return pose, vel, acc

    def _build_unwrap_table(self, samples: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Unwrapped tangent on a grid over the finite span or one period: (times, theta, winding per period)."""
        if self._t_end is not None:
            grid = np.linspace(self._t_start, self._t_end, samples)
        elif self._period is not None:
            grid = self._t_start + np.linspace(0.0, self._period, samples)
        else:
            return None
        n = grid.shape[0]
        p, v, a, j = (np.asarray(arr, dtype=float).reshape(n, 2) for arr in self._path(grid))
        side = np.zeros(n)
        if self._t_end is not None:
            side[0], side[-1] = 1.0, -1.0
        theta = np.unwrap(_tangent(v, a, j, side)[0])
        winding = 0.0
        if self._t_end is None:
            winding = _TWO_PI * round((theta[-1] - theta[0]) / _TWO_PI)
        return grid, theta, winding

    def _unwrap(self, t: np.ndarray, wrapped: np.ndarray) -> np.ndarray:
        """Move each wrapped tangent onto the branch of the precomputed continuous one."""
        if self._table is None:
            return wrapped
        grid, theta, winding = self._table
        if self._t_end is not None:
            reference = np.interp(t, grid, theta)
        else:
            assert self._period is not None
            cycles = np.floor((t - self._t_start) / self._period)
            phase = t - self._t_start - cycles * self._period
            reference = np.interp(self._t_start + phase, grid, theta) + winding * cycles
        return wrapped + _TWO_PI * np.round((reference - wrapped) / _TWO_PI)


def _tangent(
    v: np.ndarray, a: np.ndarray, j: np.ndarray, side: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wrapped tangent heading of a path and its first two derivatives, each shape (n,).

    Where |v| < 1e-9 m/s the direction is the limit of v/|v| at the nearby stop, where ``v ~ a dt``: at the
    first time of a finite span (side = +1) the limit from the right, +a; at its last time (side = -1) the
    limit from the left, -a; elsewhere (side = 0) +a while speeding up (v.a > 0), else -a (keeping the tangent
    from before the stop). If the acceleration vanishes too, ``v ~ j dt^2 / 2`` gives +j.
    """
    speed2 = np.einsum("ij,ij->i", v, v)
    regular = speed2 >= _SPEED_EPS**2
    direction = np.where(regular[:, None], v, 0.0)
    singular = ~regular
    if np.any(singular):
        by_acc = singular & (np.hypot(a[:, 0], a[:, 1]) >= _SPEED_EPS)
        approach = np.where(np.einsum("ij,ij->i", v, a) > 0.0, 1.0, -1.0)
        approach = np.where(side == 0.0, approach, side)
        direction[by_acc] = approach[by_acc, None] * a[by_acc]
        by_jerk = singular & ~by_acc & (np.hypot(j[:, 0], j[:, 1]) >= _SPEED_EPS)
        direction[by_jerk] = j[by_jerk]
    theta = np.arctan2(direction[:, 1], direction[:, 0])
    theta = np.where(theta <= -math.pi, theta + _TWO_PI, theta)
    cross = v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]
    cross_dot = v[:, 0] * j[:, 1] - v[:, 1] * j[:, 0]  # the a x a term vanishes
    dot = np.einsum("ij,ij->i", v, a)
    safe = np.where(regular, speed2, 1.0)
    theta_dot = np.where(regular, cross / safe, 0.0)
    theta_ddot = np.where(regular, cross_dot / safe - 2.0 * cross * dot / safe**2, 0.0)
    return theta, theta_dot, theta_ddot


# -- validation helpers ----------------------------------------------------------------------------------------
def _finite(name: str, value: object) -> float:
    return real(value, name)


def _positive(name: str, value: object) -> float:
    return positive(value, name)






def _vector(name: str, value: object, size: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be {size} numbers") from None
    if arr.shape != (size,):
        raise ValueError(f"{name}={value!r} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={value!r} must be finite")
    return arr


def _heading_arg(value: object, allow_none: bool = False) -> float | str | None:
    """A builder's heading argument: "tangent", a finite angle (rad), or (if allowed) None."""
    if value is None and allow_none:
        return None
    if isinstance(value, str):
        if value == "tangent":
            return value
    elif not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)):
        if math.isfinite(float(value)):
            return float(value)
    allowed = "'tangent', a finite angle in rad" + (" or None" if allow_none else "")
    raise ValueError(f"heading={value!r} is not {allowed}")


def _times(t: float | npt.ArrayLike) -> tuple[np.ndarray, bool]:
    try:
        arr = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"t={t!r} must be a number or a 1-D array of numbers (s)") from None
    if arr.ndim > 1:
        raise ValueError(f"t must be a scalar or 1-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = arr.reshape(-1)[~np.isfinite(arr.reshape(-1))][0]
        raise ValueError(f"t must be finite, got {bad!r}")
    return arr.reshape(-1), arr.ndim == 0
