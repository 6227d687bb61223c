"""Untimed paths: points (or a CSV file, or a trajectory's geometry) splined and parametrised by arc length.

A :class:`PathGeometry` is the pose ``q(s) = [X, Y, theta](s)`` of a path as a function of its arc length s
(m), with its derivatives in s; :func:`path_geometry` builds one from what a planner gives, and
:func:`rounded_polyline` makes test paths (straight segments joined by circular arcs).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Union, cast

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline, PchipInterpolator, make_lsq_spline

from .._util import integer, positive, real
from .base import Trajectory, _tangent
from .csvfile import read_path_csv

__all__ = ["PathGeometry", "PathInput", "path_geometry", "rounded_polyline"]

logger = logging.getLogger(__name__)

#: What :func:`path_geometry` accepts: points (n, 2) or (n, 3), a CSV file of them, or a finite Trajectory.
PathInput = Union[npt.ArrayLike, str, Path, Trajectory]

#: Consecutive points closer than this (m) are one point.
REPEAT_TOLERANCE = 1e-9
_TWO_PI = 2.0 * math.pi


class PathGeometry:
    """The pose of a path as a function of its arc length s in [0, length].

    Position: quintic splines X(s), Y(s) fitted (least squares) to points of the path spaced uniformly in arc
    length, with knots at the ``intervals + 1`` points of a uniform grid in s: a polynomial on every grid
    interval, derivatives continuous up to the fourth, ``|(X', Y')| = 1`` to within the fit. Heading: the tangent
    ``atan2(Y', X')`` (kept on one continuous branch), a fixed angle, or a quintic fit of given headings
    (unwrapped).

    Parameters
    ----------
    s, xy : ndarray, shapes (m,), (m, 2)
        Arc length (m, from 0, uniform) and positions of the path there; m > 6 (intervals + 1).
    heading : "tangent", float or ndarray, shape (m,)
        The tangent, a fixed angle (rad), or the headings at ``s`` (rad, unwrapped).
    intervals : int
        Polynomial pieces (the grid's intervals), >= 1.

    Attributes
    ----------
    length : float
        m.
    deviation : float
        Largest distance between the fitted path and the given points ``xy`` (same s), m: what the fit on this
        grid smooths away.
    """

    def __init__(self, s: np.ndarray, xy: np.ndarray, heading: str | float | np.ndarray, intervals: int) -> None:
        self.length = float(s[-1])
        knots = np.concatenate([np.zeros(6), np.linspace(0.0, self.length, intervals + 1)[1:-1],
                                np.full(6, self.length)])
        weight = np.ones(s.shape[0])
        weight[[0, -1]] = 1e4  # the path starts and ends where it was given (to ~1e-8 of the fit's deviation)
        self._xy = make_lsq_spline(s, xy, knots, k=5, w=weight, axis=0)
        self.deviation = float(np.max(np.hypot(*(self._xy(s) - xy).T)))
        self._fixed: float | None = None
        self._theta: Any = None
        self._branch: tuple[np.ndarray, np.ndarray] | None = None
        if isinstance(heading, str):
            self.heading = "tangent"
            self._branch = s, np.unwrap(self._tangent(s)[0])
        elif isinstance(heading, np.ndarray):
            self.heading = "given"
            self._theta = make_lsq_spline(s, heading, knots, k=5, w=weight)
        else:
            self.heading = "fixed"
            self._fixed = float(heading)

    def _tangent(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p1, p2, p3 = (self._xy(s, nu) for nu in (1, 2, 3))
        return _tangent(p1, p2, p3, np.zeros(s.shape[0]))

    def evaluate(self, s: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The pose and its first three derivatives in s at arc lengths s (clipped to [0, length]).

        Returns
        -------
        q, q1, q2, q3 : ndarray, each shape (n, 3)
            ``[X, Y, theta]`` (m, rad) and its derivatives d/ds, d2/ds2, d3/ds3 (the heading's third derivative
            is not needed by a trajectory and is returned as 0 for the tangent).
        """
        ss = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        n = ss.shape[0]
        p = [self._xy(ss, nu) for nu in range(4)]
        if self._branch is not None:
            wrapped, d1, d2 = self._tangent(ss)
            reference = np.interp(ss, *self._branch)
            theta = [wrapped + _TWO_PI * np.round((reference - wrapped) / _TWO_PI), d1, d2, np.zeros(n)]
        elif self._theta is not None:
            theta = [self._theta(ss, nu) for nu in range(4)]
        else:
            theta = [np.full(n, self._fixed), np.zeros(n), np.zeros(n), np.zeros(n)]
        q0, q1, q2, q3 = (np.column_stack([pk, tk]) for pk, tk in zip(p, theta))
        return q0, q1, q2, q3


def path_geometry(path: PathInput, heading: str | float | None = "tangent", intervals: int = 199) -> PathGeometry:
    """The arc-length geometry of a path given as points, a CSV file of points, or a trajectory.

    Parameters
    ----------
    path : array_like (n, 2) or (n, 3), str or Path, or Trajectory
        Points ``[x, y]`` (m) or ``[x, y, theta]`` (rad), splined in their order (a not-a-knot cubic in chord
        length, then resampled uniformly in arc length); a CSV file with columns ``x, y[, theta]`` and no ``t``;
        or a Trajectory, whose pose is sampled over ``[t_start, t_end]`` (one period if it is periodic without
        an end).
    heading : "tangent", float or None
        ``"tangent"``: the path's tangent; a float: fixed, rad; None: the path's own headings (the third column,
        or the trajectory's heading). Points or a file with a heading column need ``heading=None`` (any other
        value would discard the given headings: refused); a trajectory always has a heading, which "tangent" or
        a float replace.
    intervals : int
        Polynomial pieces of the fit (the timing grid's intervals), >= 1: detail shorter than about
        ``length / intervals`` is smoothed (see ``PathGeometry.deviation``).

    Raises
    ------
    ValueError
        Non-numeric or mis-shaped points, NaN or inf (the heading column included), fewer than two distinct
        points, a turn on the spot (repeated positions with different headings), a trajectory without an end or
        period, or a heading that contradicts the path. Repeated consecutive points are dropped with a logged
        warning.
    """
    intervals = integer(intervals, "intervals", 1)
    if heading is not None and not isinstance(heading, str):
        heading = real(heading, "heading", unit="rad")
    elif isinstance(heading, str) and heading != "tangent":
        raise ValueError(f"heading={heading!r} is not 'tangent', an angle in rad, or None (the path's own)")
    if isinstance(path, Trajectory):
        points = _trajectory_points(path, with_heading=heading is None)
        source = f"trajectory {path.name!r}"
    elif isinstance(path, (str, Path)):
        points = read_path_csv(path)
        source = str(path)
    else:
        points = _as_points(path)
        source = "points"
    if points.shape[1] == 3 and heading is not None:
        raise ValueError(
            f"heading={heading!r} contradicts the heading column of the {source}: pass heading=None to follow it, "
            "or give (n, 2) points"
        )
    if points.shape[1] == 2 and heading is None:
        raise ValueError(
            f"heading=None follows the path's own headings, but the {source} has no heading column: give (n, 3) "
            "points (or a theta column), heading='tangent' or an angle"
        )
    points = _drop_repeats(points, source)
    s, xy, theta = _resample(points, max(16 * intervals + 1, 2049))
    given: str | float | np.ndarray = heading if heading is not None else cast(np.ndarray, theta)
    return PathGeometry(s, xy, given, intervals)


def _as_points(path: Any) -> np.ndarray:
    try:
        pts = np.asarray(path, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("path must be points of shape (n, 2) or (n, 3), a CSV file or a Trajectory") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"path points must have shape (n, 2) or (n, 3), got {pts.shape}")
    bad = ~np.isfinite(pts)
    if np.any(bad):
        i, j = (int(k) for k in np.argwhere(bad)[0])
        what = ("x", "y", "heading")[j]
        raise ValueError(f"path point {i} has a non-finite {what} ({pts[i, j]!r}): points must be finite")
    return pts


def _trajectory_points(traj: Trajectory, with_heading: bool) -> np.ndarray:
    """Poses of a trajectory on a fine time grid over its span (or one period)."""
    if traj.t_end is not None:
        end = traj.t_end
    elif traj.period is not None:
        end = traj.t_start + traj.period
    else:
        raise ValueError(f"trajectory {traj.name!r} has neither a last time nor a period: it has no finite path")
    pose = traj.sample(np.linspace(traj.t_start, end, 4097)).pose
    return pose if with_heading else pose[:, :2]


def _drop_repeats(points: np.ndarray, source: str) -> np.ndarray:
    """Points without consecutive repeats (a warning says how many were dropped); >= 2 distinct points."""
    if points.shape[0] < 2:
        raise ValueError(f"the {source} has {points.shape[0]} point(s): a path needs at least two distinct points")
    step = np.hypot(*np.diff(points[:, :2], axis=0).T)
    repeat = step <= REPEAT_TOLERANCE
    if points.shape[1] == 3:
        turn = repeat & (np.abs(np.diff(np.unwrap(points[:, 2]))) > REPEAT_TOLERANCE)
        if np.any(turn):
            i = int(np.argmax(turn))
            raise ValueError(
                f"the {source} turns on the spot at points {i} and {i + 1} (same position, headings "
                f"{points[i, 2]!r} and {points[i + 1, 2]!r}): a path in arc length cannot rotate in place"
            )
    if np.all(repeat):
        raise ValueError(f"the {source} has fewer than two distinct points: a path needs at least two")
    if np.any(repeat):
        logger.warning(
            "the %s repeats %d consecutive point(s) (first at index %d); dropped",
            source, int(np.sum(repeat)), int(np.argmax(repeat)) + 1,
        )
        points = points[np.concatenate([[True], ~repeat])]
    return points


def _resample(points: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Arc lengths (uniform), positions and headings (or None) of the chord-length spline through the points."""
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points[:, :2], axis=0).T))])
    columns = points.copy()
    if columns.shape[1] == 3:
        columns[:, 2] = np.unwrap(columns[:, 2])
    spline = CubicSpline(chord, columns, axis=0)  # not-a-knot (a line through two points, a parabola through three)
    dense = np.linspace(0.0, chord[-1], max(16 * points.shape[0], 4 * resolution, 4097))
    speed = np.hypot(*spline(dense, 1)[:, :2].T)
    arc = CubicSpline(dense, speed).antiderivative()(dense)
    s = np.linspace(0.0, arc[-1], resolution)
    sigma = PchipInterpolator(arc, dense)(s)
    values = spline(sigma)
    return s, values[:, :2], (values[:, 2] if columns.shape[1] == 3 else None)


def rounded_polyline(corners: npt.ArrayLike, radius: float, spacing: float = 0.02) -> np.ndarray:
    """Points along a polyline whose corners are rounded by circular arcs: straight segments and turns.

    Parameters
    ----------
    corners : array_like, shape (n, 2)
        The polyline's vertices, m, n >= 2; consecutive vertices distinct, no reversal (a 180 degree corner).
    radius : float
        Arc radius at every inner corner, m, > 0; reduced where a segment is too short to hold it (each arc
        takes at most half of each adjacent segment).
    spacing : float, default 0.02
        Distance between points along the path, m, > 0.

    Returns
    -------
    ndarray, shape (m, 2)
        Points from the first vertex to the last.
    """
    c = _as_points(corners)
    if c.shape[1] != 2 or c.shape[0] < 2:
        raise ValueError(f"corners must have shape (n, 2) with n >= 2, got {c.shape}")
    r = positive(radius, "radius", "m")
    h = positive(spacing, "spacing", "m")
    seg = np.diff(c, axis=0)
    length = np.hypot(*seg.T)
    if np.any(length <= REPEAT_TOLERANCE):
        raise ValueError(f"corners {int(np.argmax(length <= REPEAT_TOLERANCE))} and the next coincide")
    d = seg / length[:, None]
    pieces: list[np.ndarray] = []
    start = c[0]
    for k in range(1, c.shape[0] - 1):
        d1, d2 = d[k - 1], d[k]
        cross, dot = d1[0] * d2[1] - d1[1] * d2[0], float(d1 @ d2)
        turn = math.atan2(cross, dot)  # signed turning angle
        if abs(turn) > math.pi - 1e-6:
            raise ValueError(f"the polyline reverses at corner {k}: a 180 degree turn cannot be rounded")
        if abs(turn) < 1e-12:
            continue
        tangent = min(r * math.tan(abs(turn) / 2), 0.5 * length[k - 1], 0.5 * length[k])
        rk = tangent / math.tan(abs(turn) / 2)
        a = c[k] - d1 * tangent
        pieces.append(_segment(start, a, h))
        normal = np.sign(turn) * np.array([-d1[1], d1[0]])
        center = a + rk * normal
        phi0 = math.atan2(a[1] - center[1], a[0] - center[0])
        m = max(2, int(math.ceil(rk * abs(turn) / h)) + 1)
        phi = phi0 + np.linspace(0.0, turn, m)
        pieces.append(np.column_stack([center[0] + rk * np.cos(phi), center[1] + rk * np.sin(phi)])[1:])
        start = c[k] + d2 * tangent
    pieces.append(_segment(start, c[-1], h))
    points = np.vstack(pieces)
    keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > REPEAT_TOLERANCE])
    return points[keep]


def _segment(a: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    m = max(2, int(math.ceil(float(np.hypot(*(b - a))) / h)) + 1)
    return a + np.linspace(0.0, 1.0, m)[:, None] * (b - a)
