"""The preset trajectories: line, circle, lemniscate (the reference problem), square, waypoint splines, S-curve."""

from __future__ import annotations

import math
from typing import Callable, cast

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from .._util import integer
from .base import HeadingFunction, PathFunction, Trajectory, _finite, _heading_arg, _positive, _vector

__all__ = ["TRAJECTORY_NAMES", "line", "circle", "lemniscate", "square", "waypoints", "s_curve", "get"]

#: Names accepted by :func:`get`.
TRAJECTORY_NAMES: tuple[str, ...] = ("lemniscate", "circle", "square", "line", "s_curve")

_TWO_PI = 2.0 * math.pi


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
    laps = integer(laps, "laps", 1)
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
