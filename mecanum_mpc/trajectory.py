"""Reference trajectories for tracking: pose, velocity and acceleration at any time t (line, circle, lemniscate,
square, waypoint splines, CSV files).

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
import csv
import io
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Union, cast

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from .kinematics import global_to_local

__all__ = [
    "ReferenceSample",
    "Trajectory",
    "PathFunction",
    "HeadingFunction",
    "TRAJECTORY_NAMES",
    "line",
    "circle",
    "lemniscate",
    "square",
    "waypoints",
    "s_curve",
    "from_csv",
    "to_csv",
    "get",
]

#: Path part: times, shape (n,) -> (position, velocity, acceleration, jerk) of [X, Y], each shape (n, 2), SI units.
PathFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
#: Given heading: times, shape (n,) -> (theta, theta_dot, theta_ddot), each shape (n,), rad, rad/s, rad/s^2.
HeadingFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: A heading: a fixed angle (rad), ``"tangent"``, or a :data:`HeadingFunction`.
Heading = Union[float, str, HeadingFunction]

#: Names accepted by :func:`get`.
TRAJECTORY_NAMES: tuple[str, ...] = ("lemniscate", "circle", "square", "line", "s_curve")

#: Below this speed (m/s) the tangent is undefined: theta_dot = theta_ddot = 0 and the limiting tangent is kept.
_SPEED_EPS = 1e-9
_TWO_PI = 2.0 * math.pi

# CSV contract
_CSV_REQUIRED = ("t", "x", "y", "theta")
_CSV_VELOCITY = ("vx", "vy", "omega")
_CSV_LIMITS = {  # column: (largest magnitude, unit)
    "t": (1e9, "s"),
    "x": (1e6, "m"),
    "y": (1e6, "m"),
    "theta": (1e6, "rad"),
    "vx": (1e3, "m/s"),
    "vy": (1e3, "m/s"),
    "omega": (1e3, "rad/s"),
}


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
        # cast: mypy holds that an int is never a numbers.Integral, and would skip the rest of the function
        if not isinstance(cast(object, tangent_samples), numbers.Integral) or tangent_samples < 3:
            raise ValueError(f"tangent_samples={tangent_samples!r} must be an integer >= 3")
        self._table: tuple[np.ndarray, np.ndarray, float] | None = None
        if self._heading == "tangent":
            self._table = self._build_unwrap_table(int(tangent_samples))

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
        # cast: mypy holds that an int is never a numbers.Integral, and would skip the rest of the function
        if isinstance(n, bool) or not isinstance(cast(object, n), numbers.Integral) or n < 1:
            raise ValueError(f"n={n!r} must be an integer >= 1")
        return self.sample(t0 + dt * np.arange(int(n), dtype=float))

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
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ValueError(f"{name}={value!r} must be a finite number")
    return float(value)


def _positive(name: str, value: object) -> float:
    x = _finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name}={value!r} must be positive")
    return x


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
    elif isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value)):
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


def _constant_path(start: np.ndarray, velocity: np.ndarray) -> PathFunction:
    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = t.shape[0]
        return (
            start[None, :] + t[:, None] * velocity[None, :],
            np.tile(velocity, (n, 1)),
            np.zeros((n, 2)),
            np.zeros((n, 2)),
        )

    return path


def _spline_path(spline: CubicSpline | CubicHermiteSpline) -> PathFunction:
    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return spline(t), spline(t, 1), spline(t, 2), spline(t, 3)

    return path


def _spline_heading(spline: CubicSpline | CubicHermiteSpline) -> HeadingFunction:
    def heading(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return spline(t), spline(t, 1), spline(t, 2)

    return heading


# -- builders --------------------------------------------------------------------------------------------------
def line(
    start: npt.ArrayLike = (0.0, 0.0, 0.0),
    velocity: npt.ArrayLike = (0.2, 0.0),
    heading: str | None = None,
    yaw_rate: float = 0.0,
) -> Trajectory:
    """A straight line at constant velocity, defined for all t (no last time).

    ``X = x0 + vx t``, ``Y = y0 + vy t``.

    Parameters
    ----------
    start : array_like, shape (3,), default (0, 0, 0)
        Pose ``[x0 (m), y0 (m), theta0 (rad)]`` at t = 0.
    velocity : array_like, shape (2,), default (0.2, 0)
        Constant global-frame velocity ``[vx, vy]``, m/s.
    heading : None or "tangent", default None
        None: ``theta = theta0 + yaw_rate t``; ``"tangent"``: the direction of ``velocity`` (0 if it is zero),
        ``theta0`` being ignored.
    yaw_rate : float, default 0.0
        rad/s, with ``heading=None`` only.
    """
    p0 = _vector("start", start, 3)
    v = _vector("velocity", velocity, 2)
    mode = _heading_arg(heading, allow_none=True)
    if isinstance(mode, float):
        raise ValueError(f"heading={heading!r} is not 'tangent' or None (use start[2] for a fixed heading)")
    rate = _finite("yaw_rate", yaw_rate)
    path = _constant_path(p0[:2].copy(), v)
    if mode == "tangent":
        if rate != 0.0:
            raise ValueError(f"yaw_rate={yaw_rate!r} conflicts with heading='tangent' (a line's tangent is fixed)")
        return Trajectory("line", path, "tangent")
    theta0 = float(p0[2])

    def given(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return theta0 + rate * t, np.full(t.shape, rate), np.zeros(t.shape)

    return Trajectory("line", path, given)


def circle(
    radius: float = 1.0,
    period: float = 20.0,
    center: npt.ArrayLike | None = None,
    heading: float | str = "tangent",
    clockwise: bool = False,
) -> Trajectory:
    """A circle at constant speed, periodic, defined for all t.

    Counter-clockwise: ``X = cx + r sin(w t)``, ``Y = cy - r cos(w t)``, ``w = 2 pi / period``; clockwise:
    ``Y = cy + r cos(w t)``. With the default centre, (0, r) (clockwise: (0, -r)), it starts at the origin moving
    in +x.

    Parameters
    ----------
    radius : float, default 1.0
        m, > 0.
    period : float, default 20.0
        Time of one lap, s, > 0.
    center : array_like, shape (2,), optional
        Centre, m; the start point is ``center - (0, r)`` (clockwise: ``center + (0, r)``).
    heading : "tangent" or float, default "tangent"
        ``"tangent"``: ``theta = w t`` (clockwise ``-w t``), continuous: one full turn per lap; a float: fixed, rad.
    clockwise : bool, default False
        Direction of travel.
    """
    r = _positive("radius", radius)
    T = _positive("period", period)
    if not isinstance(clockwise, (bool, np.bool_)):
        raise ValueError(f"clockwise={clockwise!r} must be a bool")
    mode = cast("float | str", _heading_arg(heading))  # not None: allow_none is False
    s = -1.0 if clockwise else 1.0
    c = np.array([0.0, s * r]) if center is None else _vector("center", center, 2)
    w = _TWO_PI / T

    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        sn, cs = np.sin(w * t), np.cos(w * t)
        unit = np.column_stack([sn, -s * cs])  # position relative to the centre, / r
        unit_dot = np.column_stack([cs, s * sn])
        return c + r * unit, r * w * unit_dot, -r * w**2 * unit, -r * w**3 * unit_dot

    if mode == "tangent":

        def given(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            return s * w * t, np.full(t.shape, s * w), np.zeros(t.shape)

        return Trajectory("circle", path, given, period=T)
    return Trajectory("circle", path, mode, period=T)


def lemniscate(
    amplitude: float = 2.0,
    period: float = 20.0,
    heading_amplitude: float = 0.5,
    heading: float | str | None = None,
) -> Trajectory:
    """The figure-eight reference problem, periodic, defined for all t.

    ``X = A sin(a t)``, ``Y = (A/2) sin(2 a t)``, ``theta = h sin(a t)``, ``a = 2 pi / period``; the defaults give
    ``X = 2 sin(a t)``, ``Y = sin(2 a t)``, ``theta = 0.5 sin(a t)``, ``a = 2 pi / 20``.

    Parameters
    ----------
    amplitude : float, default 2.0
        A, m, > 0.
    period : float, default 20.0
        s, > 0.
    heading_amplitude : float, default 0.5
        h, rad (with ``heading=None``).
    heading : None, "tangent" or float, default None
        None: ``h sin(a t)``; ``"tangent"``: the path's tangent (kept continuous); a float: fixed, rad.
    """
    A = _positive("amplitude", amplitude)
    T = _positive("period", period)
    h = _finite("heading_amplitude", heading_amplitude)
    mode = _heading_arg(heading, allow_none=True)
    a = _TWO_PI / T

    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s1, c1 = np.sin(a * t), np.cos(a * t)
        s2, c2 = np.sin(2 * a * t), np.cos(2 * a * t)
        return (
            np.column_stack([A * s1, 0.5 * A * s2]),
            np.column_stack([A * a * c1, A * a * c2]),
            np.column_stack([-A * a**2 * s1, -2.0 * A * a**2 * s2]),
            np.column_stack([-A * a**3 * c1, -4.0 * A * a**3 * c2]),
        )

    if mode is None:

        def given(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            return h * np.sin(a * t), h * a * np.cos(a * t), -h * a**2 * np.sin(a * t)

        return Trajectory("lemniscate", path, given, period=T)
    return Trajectory("lemniscate", path, mode, period=T)


def square(side: float = 2.0, speed: float = 0.4, laps: int = 1, heading: float | str = 0.0) -> Trajectory:
    """A square at constant speed with sharp corners, counter-clockwise from the origin: +x, +y, -x, -y.

    The velocity is piecewise constant (the acceleration is 0 between corners); ``t_end = laps 4 side / speed``,
    after which the robot rests at the origin (before t = 0 it rests there too).

    Parameters
    ----------
    side : float, default 2.0
        m, > 0.
    speed : float, default 0.4
        m/s, > 0.
    laps : int, default 1
        Number of laps, >= 1.
    heading : float or "tangent", default 0.0
        A fixed heading, rad; ``"tangent"``: piecewise constant 0, pi/2, pi, 3 pi/2, 2 pi, ... (continuous
        count of quarter turns), jumping at the corners.
    """
    L = _positive("side", side)
    u = _positive("speed", speed)
    # cast: mypy holds that an int is never a numbers.Integral, and would skip the rest of the function
    if isinstance(laps, bool) or not isinstance(cast(object, laps), numbers.Integral) or laps < 1:
        raise ValueError(f"laps={laps!r} must be an integer >= 1")
    mode = cast("float | str", _heading_arg(heading))  # not None: allow_none is False
    n_segments = 4 * int(laps)
    t_end = n_segments * L / u
    corners = np.array([[0.0, 0.0], [L, 0.0], [L, L], [0.0, L]])
    directions = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])

    def segment(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        distance = u * t
        k = np.clip(np.floor(distance / L), 0, n_segments - 1).astype(int)
        return k, distance - k * L

    def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k, along = segment(t)
        d = directions[k % 4]
        n = t.shape[0]
        return corners[k % 4] + along[:, None] * d, u * d, np.zeros((n, 2)), np.zeros((n, 2))

    if mode == "tangent":

        def given(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            k, _ = segment(t)
            return 0.5 * math.pi * k, np.zeros(t.shape), np.zeros(t.shape)

        return Trajectory("square", path, given, t_end=t_end)
    return Trajectory("square", path, mode, t_end=t_end)


def waypoints(
    times: npt.ArrayLike,
    points: npt.ArrayLike,
    heading: float | str = "tangent",
    name: str = "waypoints",
) -> Trajectory:
    """A smooth path through timed points: a clamped cubic spline (at rest at both ends).

    Parameters
    ----------
    times : array_like, shape (n,)
        s, strictly increasing, n >= 2.
    points : array_like, shape (n, 2) or (n, 3)
        ``[X, Y]`` (m) or ``[X, Y, theta]`` (rad). With a heading column the heading is a clamped spline of the
        unwrapped column, and ``heading`` must be left at ``"tangent"``.
    heading : "tangent" or float, default "tangent"
        Without a heading column: the path's tangent (kept continuous) or a fixed heading, rad.
    name : str, default "waypoints"

    Returns
    -------
    Trajectory
        Finite: ``t_start = times[0]``, ``t_end = times[-1]``; the first and last poses are held at rest outside.
    """
    try:
        t = np.asarray(times, dtype=float)
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("times and points must be numeric arrays") from None
    if t.ndim != 1 or t.shape[0] < 2:
        raise ValueError(f"times must be 1-D with at least 2 entries, got shape {t.shape}")
    if pts.ndim != 2 or pts.shape[0] != t.shape[0] or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape ({t.shape[0]}, 2) or ({t.shape[0]}, 3), got {pts.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"times must be finite, got {t.tolist()!r}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        raise ValueError(
            f"times must be strictly increasing: times[{i}]={t[i]!r} follows times[{i - 1}]={t[i - 1]!r}"
        )
    mode = cast("float | str", _heading_arg(heading))  # not None: allow_none is False
    spline = CubicSpline(t, pts[:, :2], bc_type="clamped", axis=0)
    samples = max(4097, 64 * t.shape[0] + 1)
    if pts.shape[1] == 3:
        if mode != "tangent":
            raise ValueError(f"heading={heading!r} conflicts with the heading column of points")
        theta_spline = CubicSpline(t, np.unwrap(pts[:, 2]), bc_type="clamped")
        return Trajectory(
            name, _spline_path(spline), _spline_heading(theta_spline), t_start=float(t[0]), t_end=float(t[-1])
        )
    return Trajectory(
        name, _spline_path(spline), mode, t_start=float(t[0]), t_end=float(t[-1]), tangent_samples=samples
    )


def s_curve(length: float = 4.0, width: float = 1.5, duration: float = 20.0) -> Trajectory:
    """A preset S-shaped waypoint path along +x, heading along its tangent.

    Seven points ``(k L / 6, (w / 2) sin(2 pi k / 6))``, k = 0..6 (a left bend then a right bend), timed in
    proportion to the distance between them, through :func:`waypoints` (at rest at both ends).

    Parameters
    ----------
    length : float, default 4.0
        Extent along x, m, > 0.
    width : float, default 1.5
        Peak-to-peak extent along y, m, >= 0.
    duration : float, default 20.0
        s, > 0.
    """
    L = _positive("length", length)
    w = _finite("width", width)
    if w < 0.0:
        raise ValueError(f"width={width!r} must be >= 0")
    T = _positive("duration", duration)
    k = np.arange(7, dtype=float)
    pts = np.column_stack([k * L / 6.0, 0.5 * w * np.sin(_TWO_PI * k / 6.0)])
    distance = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return waypoints(T * distance / distance[-1], pts, heading="tangent", name="s_curve")


# -- CSV -------------------------------------------------------------------------------------------------------
def from_csv(path: str | Path) -> Trajectory:
    """A trajectory from a CSV file.

    The file is UTF-8 text with a header row naming the columns (any order, case-insensitive): ``t, x, y, theta``
    required (s, m, m, rad; t strictly increasing), ``vx, vy, omega`` optional (all three or none; global frame,
    m/s, rad/s). Rows are numbered as the file's lines (the header is row 1). At least 4 data rows.
    ``theta`` is unwrapped (``np.unwrap``) first, so it may be given wrapped provided consecutive rows differ by
    less than pi.

    With velocity columns, each channel is a cubic Hermite spline through the values and velocities (the
    accelerations are their derivatives, piecewise linear). Without, each channel is a not-a-knot cubic spline
    and the velocities and accelerations are its derivatives.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    Trajectory
        Named after the file's stem; finite: it holds its first pose before the first t and its last pose at rest
        beyond the last t.

    Raises
    ------
    ValueError
        Naming the file and the problem: missing file, a directory, undecodable bytes, empty file, missing or
        unknown or duplicated column, a row with the wrong number of cells, a non-numeric or non-finite cell (row,
        column), a value out of range (|t| > 1e9 s, |x|, |y| > 1e6 m, |theta| > 1e6 rad, |vx|, |vy|, |omega| > 1e3),
        fewer than 4 data rows, a non-increasing or duplicated t (row).
    """
    p = Path(path)
    columns, rows = _read_csv(p)
    data = {name: np.array([row[i] for _, row in rows]) for i, name in enumerate(columns)}
    t = data["t"]
    theta = np.unwrap(data["theta"])
    xy = np.column_stack([data["x"], data["y"]])
    if "vx" in data:
        position = CubicHermiteSpline(t, xy, np.column_stack([data["vx"], data["vy"]]), axis=0)
        heading = CubicHermiteSpline(t, theta, data["omega"])
    else:
        position = CubicSpline(t, xy, bc_type="not-a-knot", axis=0)
        heading = CubicSpline(t, theta, bc_type="not-a-knot")
    return Trajectory(
        p.stem or "csv", _spline_path(position), _spline_heading(heading), t_start=float(t[0]), t_end=float(t[-1])
    )


def _read_csv(p: Path) -> tuple[list[str], list[tuple[int, list[float]]]]:
    """Validated header (column names) and data rows (row number, values) of a CSV trajectory file."""
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a CSV file")
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ValueError(f"{p}: cannot be read ({err.strerror or err})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(
            f"{p}: is not UTF-8 text (cannot decode byte 0x{raw[err.start]:02x} at offset {err.start})"
        ) from None
    if not text.strip():
        raise ValueError(f"{p}: empty file (expected a header row t,x,y,theta[,vx,vy,omega] and data rows)")
    records: list[tuple[int, list[str]]] = []
    reader = csv.reader(io.StringIO(text))
    try:
        for cells in reader:
            if any(c.strip() for c in cells):  # blank lines are skipped
                records.append((reader.line_num, [c.strip() for c in cells]))
    except csv.Error as err:
        raise ValueError(f"{p}: row {reader.line_num}: not valid CSV ({err})") from None
    if not records:
        raise ValueError(f"{p}: no header row (expected t,x,y,theta[,vx,vy,omega] and data rows)")
    header_line, header = records[0]
    columns = [c.lower() for c in header]
    if all(_is_number(c) for c in header):
        raise ValueError(
            f"{p}: missing column(s) {', '.join(map(repr, _CSV_REQUIRED))}: the first row must be a header "
            f"naming the columns (required: {', '.join(_CSV_REQUIRED)}; optional: {', '.join(_CSV_VELOCITY)})"
        )
    for i, name in enumerate(columns):
        if not name:
            raise ValueError(f"{p}: row {header_line} (header): column {i + 1} has no name")
    duplicated = sorted({c for c in columns if columns.count(c) > 1})
    if duplicated:
        raise ValueError(f"{p}: duplicated column(s) {', '.join(map(repr, duplicated))}")
    known = _CSV_REQUIRED + _CSV_VELOCITY
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise ValueError(
            f"{p}: unknown column(s) {', '.join(map(repr, unknown))} (known: {', '.join(known)})"
        )
    missing = [c for c in _CSV_REQUIRED if c not in columns]
    if missing:
        raise ValueError(
            f"{p}: missing column(s) {', '.join(map(repr, missing))} (required: {', '.join(_CSV_REQUIRED)}; "
            f"optional: {', '.join(_CSV_VELOCITY)})"
        )
    velocity = [c for c in _CSV_VELOCITY if c in columns]
    if velocity and len(velocity) < len(_CSV_VELOCITY):
        absent = [c for c in _CSV_VELOCITY if c not in columns]
        raise ValueError(
            f"{p}: velocity columns come together: has {', '.join(map(repr, velocity))} but not "
            f"{', '.join(map(repr, absent))}"
        )
    rows: list[tuple[int, list[float]]] = []
    for line, cells in records[1:]:
        if len(cells) != len(columns):
            raise ValueError(f"{p}: row {line} has {len(cells)} cells, the header has {len(columns)}")
        values = []
        for name, cell in zip(columns, cells):
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(f"{p}: row {line}, column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise ValueError(f"{p}: row {line}, column {name!r}: {cell!r} is not finite (NaN or inf)")
            limit, unit = _CSV_LIMITS[name]
            if abs(value) > limit:
                raise ValueError(
                    f"{p}: row {line}, column {name!r}: {value!r} is out of range (|{name}| <= {limit:g} {unit})"
                )
            values.append(value)
        rows.append((line, values))
    if len(rows) < 4:
        raise ValueError(f"{p}: {len(rows)} data row(s), at least 4 are needed")
    it = columns.index("t")
    for (prev_line, prev), (line, row) in zip(rows, rows[1:]):
        if row[it] == prev[it]:
            raise ValueError(
                f"{p}: row {line}: duplicated t = {row[it]!r} (as in row {prev_line}); t must be strictly increasing"
            )
        if row[it] < prev[it]:
            raise ValueError(
                f"{p}: row {line}: t = {row[it]!r} is less than t = {prev[it]!r} in row {prev_line}; "
                "t must be strictly increasing"
            )
    return columns, rows


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def to_csv(trajectory: Trajectory, path: str | Path, times: npt.ArrayLike) -> Path:
    """Write a trajectory sampled at ``times`` as a CSV file that :func:`from_csv` reads back.

    Columns ``t, x, y, theta, vx, vy, omega`` (s, m, m, rad, global-frame m/s, m/s, rad/s), each float written
    with ``repr`` (exact round trip of the sampled values).

    Parameters
    ----------
    trajectory : Trajectory
    path : str or Path
        The file to write (overwritten if it exists).
    times : array_like, shape (n,)
        s, finite, strictly increasing.

    Returns
    -------
    Path
        The file written.
    """
    if not isinstance(trajectory, Trajectory):
        raise ValueError(f"trajectory={trajectory!r} is not a Trajectory")
    t, scalar = _times(times)
    if scalar or t.shape[0] < 1:
        raise ValueError(f"times must be a non-empty 1-D array, got {times!r}")
    if np.any(np.diff(t) <= 0.0):
        i = int(np.argmax(np.diff(t) <= 0.0)) + 1
        raise ValueError(f"times must be strictly increasing: times[{i}]={t[i]!r} follows {t[i - 1]!r}")
    s = trajectory.sample(t)
    table = np.column_stack([t, s.pose, s.velocity_global])
    out = Path(path)
    with out.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t", "x", "y", "theta", "vx", "vy", "omega"])
        writer.writerows([[repr(float(v)) for v in row] for row in table])
    return out


# -- by name ---------------------------------------------------------------------------------------------------
def get(name: str) -> Trajectory:
    """The named preset with its default arguments (for the command line).

    Parameters
    ----------
    name : str
        One of ``"lemniscate"``, ``"circle"``, ``"square"``, ``"line"``, ``"s_curve"``.
    """
    builders: dict[str, Callable[[], Trajectory]] = {
        "lemniscate": lemniscate,
        "circle": circle,
        "square": square,
        "line": line,
        "s_curve": s_curve,
    }
    if not isinstance(name, str) or name not in builders:
        raise ValueError(f"trajectory name {name!r} is not one of: {', '.join(TRAJECTORY_NAMES)}")
    return builders[name]()
