"""A path that follows its waypoints: the polyline through them with every corner rounded by an arc that stays
within a tolerance of the segments, distances to a polyline, and the reversals (cusps) no path in arc length can
take (docs/planning.md, "Waypoints")."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from .._util import positive

__all__ = ["CornerPlan", "polyline_distance", "plan_corners", "check_reversals", "TOLERANCE", "ARC_SHARE"]

#: Default largest distance of a planned path from the polyline through its points, m.
TOLERANCE = 0.05
#: Share of the tolerance the corner arcs may use; the rest is left to the smoothing of the planner's spline.
ARC_SHARE = 0.8
#: A turn sharper than this between consecutive segments (rad) is a reversal: out and back along one line.
REVERSAL = math.pi - math.radians(1.0)
#: Spacing of the points along the rounded polyline, m (at most; finer on short segments).
SPACING = 0.01


@dataclasses.dataclass(frozen=True)
class CornerPlan:
    """The rounded polyline through waypoints.

    Attributes
    ----------
    points : ndarray, shape (m, 2)
        Points along it (straight pieces and arcs), m, from the first waypoint to the last.
    radii : ndarray, shape (n - 2,)
        The arc radius at each inner waypoint, m (0 where the polyline runs straight on).
    cut : ndarray, shape (n - 2,)
        How far each arc passes from its waypoint, ``r (1 / cos(phi / 2) - 1)``, m.
    along : ndarray, shape (m,)
        Where each point stands along the polyline, m of its arc length: linear on the straight pieces, and
        across each arc from one tangent point to the other (what carries values given at the waypoints, such
        as headings, over to the rounded path: :meth:`carry`).
    knots : ndarray, shape (n,)
        The waypoints' arc lengths along the polyline, m.
    """

    points: np.ndarray
    radii: np.ndarray
    cut: np.ndarray
    along: np.ndarray
    knots: np.ndarray

    def carry(self, values: npt.ArrayLike) -> np.ndarray:
        """Values given at the waypoints (n,), linearly interpolated in arc length to every point (m,)."""
        return np.interp(self.along, self.knots, np.asarray(values, dtype=float))


def _segments(polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = polyline[:-1]
    d = np.diff(polyline, axis=0)
    return a, d, np.einsum("ij,ij->i", d, d)


def polyline_distance(points: npt.ArrayLike, polyline: npt.ArrayLike, chunk: int = 2048) -> np.ndarray:
    """The distance of each point (m, 2) to the nearest segment of the polyline (n, 2), shape (m,), m."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    a, d, dd = _segments(np.atleast_2d(np.asarray(polyline, dtype=float)))
    dd = np.where(dd > 0, dd, 1.0)
    out = np.empty(p.shape[0])
    for i in range(0, p.shape[0], chunk):
        q = p[i : i + chunk, None, :] - a[None, :, :]  # (c, segments, 2)
        tau = np.clip(np.einsum("csk,sk->cs", q, d) / dd, 0.0, 1.0)
        out[i : i + chunk] = np.min(np.hypot(*(q - tau[..., None] * d[None]).transpose(2, 0, 1)), axis=1)
    return out


def turns(polyline: np.ndarray) -> np.ndarray:
    """Signed turning angle at each inner vertex, rad, shape (n - 2,)."""
    d = np.diff(polyline, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    return np.arctan2(cross, np.einsum("ij,ij->i", d[:-1], d[1:]))


def check_reversals(polyline: np.ndarray, source: str) -> None:
    """ValueError at the first vertex where the path turns back on itself (a turn above 179 degrees): the robot
    would have to stop there, and a path in arc length has no speed to stop with at a point inside it."""
    if polyline.shape[0] < 3:
        return
    angle = np.abs(turns(polyline))
    if np.any(angle > REVERSAL):
        k = int(np.argmax(angle > REVERSAL)) + 1
        x, y = polyline[k]
        raise ValueError(
            f"{source} reverses at point {k} ({x:.6g}, {y:.6g}): it turns back by {math.degrees(angle[k - 1]):.1f}"
            " degrees, out and back along one line, where the robot would have to stop and turn; split the path "
            "there into two files and plan each (the first ends at rest)"
        )


def plan_corners(
    waypoints: npt.ArrayLike, tolerance: float = TOLERANCE, corner_radius: float | None = None
) -> CornerPlan:
    """The polyline through the waypoints, each inner corner rounded by a circular arc tangent to both segments.

    An arc of radius r at a turn phi passes ``r (1 - cos(phi / 2))`` from the segments: each radius is the
    largest that keeps this within ``ARC_SHARE * tolerance`` (or ``corner_radius`` when smaller), and no arc takes
    more than half of a segment next to it (the radius shrinks on short segments).

    Parameters
    ----------
    waypoints : array_like, shape (n, 2)
        m, n >= 2, consecutive points distinct, no reversal.
    tolerance : float, default :data:`TOLERANCE`
        m, > 0.
    corner_radius : float, optional
        Largest arc radius, m, > 0 (default: as large as the tolerance allows).
    """
    c = np.asarray(waypoints, dtype=float)
    tol = positive(tolerance, "tolerance", "m")
    limit = math.inf if corner_radius is None else positive(corner_radius, "corner_radius", "m")
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (n, 2) with n >= 2, got {c.shape}")
    check_reversals(c, "the path")
    seg = np.diff(c, axis=0)
    length = np.hypot(*seg.T)
    phi = np.abs(turns(c)) if c.shape[0] > 2 else np.zeros(0)
    radii, cut = np.zeros(phi.shape[0]), np.zeros(phi.shape[0])
    knots = np.concatenate([[0.0], np.cumsum(length)])
    pieces, along = [c[:1]], [knots[:1]]
    start, s_start = c[0], 0.0
    spacing = min(SPACING, tol)
    for k in range(1, c.shape[0] - 1):
        angle = float(phi[k - 1])
        if angle < 1e-9:
            continue
        d1, d2 = seg[k - 1] / length[k - 1], seg[k] / length[k]
        r = min(limit, ARC_SHARE * tol / (1.0 - math.cos(angle / 2.0)))
        tangent = min(r * math.tan(angle / 2.0), 0.5 * length[k - 1], 0.5 * length[k])
        r = tangent / math.tan(angle / 2.0)
        radii[k - 1], cut[k - 1] = r, r * (1.0 / math.cos(angle / 2.0) - 1.0)
        a = c[k] - d1 * tangent
        line = _line(start, a, spacing)
        pieces.append(line[1:])
        along.append(np.linspace(s_start, knots[k] - tangent, line.shape[0])[1:])
        sign = 1.0 if d1[0] * d2[1] - d1[1] * d2[0] > 0 else -1.0
        centre = a + r * sign * np.array([-d1[1], d1[0]])
        phi0 = math.atan2(a[1] - centre[1], a[0] - centre[0])
        m = max(2, int(math.ceil(r * angle / spacing)) + 1)
        arc = phi0 + sign * np.linspace(0.0, angle, m)
        pieces.append(np.column_stack([centre[0] + r * np.cos(arc), centre[1] + r * np.sin(arc)])[1:])
        along.append(np.linspace(knots[k] - tangent, knots[k] + tangent, m)[1:])
        start, s_start = c[k] + d2 * tangent, knots[k] + tangent
    line = _line(start, c[-1], spacing)
    pieces.append(line[1:])
    along.append(np.linspace(s_start, knots[-1], line.shape[0])[1:])
    points, where = np.vstack(pieces), np.concatenate(along)
    keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-9])
    return CornerPlan(points[keep], radii, cut, where[keep], knots)


def _line(a: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    m = max(2, int(math.ceil(float(np.hypot(*(b - a))) / h)) + 1)
    return a + np.linspace(0.0, 1.0, m)[:, None] * (b - a)
