"""Time-optimal timing of a geometric path under the wheel-speed and torque limits (docs/planning.md).

In the path coordinate s (arc length) the least-norm torques are ``alpha(s) sddot + beta(s) sdot^2 +
gamma(s) sdot`` (:mod:`.path_dynamics`). With ``b = sdot^2`` on a grid and ``sddot`` constant on each interval
(``b`` linear), the limits at sub-points of every interval are linear in b except for viscous friction's
``gamma sqrt(b)``. A sequence of linear programs (HiGHS), each with ``sqrt(b)`` replaced by its tangent at the
previous solution, converges to the exact problem's solution (at the fixed point the tangent is exact); the
limits are then checked on a finer grid and tightened where they are exceeded between sub-points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import scipy.sparse as sparse
from scipy.optimize import linprog

from .._util import Choice, integer, real
from ..model import ModelVariant
from ..params import RobotParams
from .base import Trajectory
from .path_dynamics import normalised_coefficients, torque_velocity_limit
from .paths import PathGeometry, PathInput, path_geometry

__all__ = ["Limit", "TimingProfile", "TimedPath", "time_optimal"]

logger = logging.getLogger(__name__)

#: Sub-intervals of every grid interval at whose ends the limits are imposed in each linear program.
CONSTRAINED_SUBINTERVALS = 4
#: Sub-intervals of every grid interval at whose ends the solution is checked (and the limits tightened).
CHECKED_SUBINTERVALS = 40
#: The largest torque and wheel speed the timing may use, as a fraction of the (1 - margin) limits, on the
#: checked grid (peaks between checked points estimated by parabolas): room for what the check cannot see.
TARGET_RATIO = 1.0 - 1e-5
#: A limit "binds" at a grid point where the timing uses at least this fraction of it.
BINDING_RATIO = 0.99
#: Linear programs at most; each updates the friction tangents and the tightening.
MAX_ROUNDS = 30
#: Friction tangents are converged when sqrt(b) moves less than this (relative to its largest value).
FRICTION_TOLERANCE = 1e-9
#: The linear programs' feasibility tolerance (their rows are normalised to 1).
_LP_TOLERANCE = 1e-9


class Limit(Choice, option="limit"):
    """Which limit binds at a point of the timing."""

    WHEEL_SPEED = "wheel_speed"
    TORQUE = "torque"
    NONE = "none"


@dataclass(frozen=True, eq=False)
class TimingProfile:
    """The timing of a path: the profile on the grid, which limit binds, and the limit curves.

    Attributes
    ----------
    s, t, sdot : ndarray, shape (n,)
        Grid points: arc length (m, uniform), time (s), path speed (m/s); ``sdot`` is 0 at both ends.
    sddot : ndarray, shape (n,)
        Path acceleration, m/s^2, constant on each interval: ``sddot[i]`` holds on ``[s[i], s[i+1]]``; the last
        entry repeats the last interval's.
    binding : tuple of str, length n
        ``"wheel_speed"``, ``"torque"`` or ``"none"`` at each grid point: the limit of which the timing uses at
        least ``BINDING_RATIO`` (the larger share if both), torques taken on both sides of the point.
    sdot_wheel_limit : ndarray, shape (n,)
        The wheel-speed limit's bound on sdot, m/s: ``(1 - margin) wheel_speed_max / max_i |J c(s)|_i``.
    sdot_torque_limit : ndarray, shape (n,)
        The largest sdot at which some sddot keeps every torque within ``(1 - margin) torque_max`` (the torque
        limit's velocity curve), m/s; ``inf`` where the torques never bind it.
    duration, length, margin : float
        s, m, and the margin used.
    variant : str
        The model variant of the inverse dynamics.
    rounds : int
        Linear programs solved (friction tangents and tightening, see :func:`time_optimal`).
    """

    s: np.ndarray
    t: np.ndarray
    sdot: np.ndarray
    sddot: np.ndarray
    binding: tuple[str, ...]
    sdot_wheel_limit: np.ndarray
    sdot_torque_limit: np.ndarray
    duration: float
    length: float
    margin: float
    variant: str
    rounds: int

    def fraction(self, limit: Limit | str) -> float:
        """The share of the path length (0..1) on which ``limit`` binds (each grid point weighs its spacing)."""
        which = Limit.parse(limit).value
        weight = np.full(self.s.shape[0], 1.0)
        weight[[0, -1]] = 0.5
        hit = np.array([b == which for b in self.binding])
        return float(np.sum(weight[hit]) / np.sum(weight))


class TimedPath(Trajectory):
    """A path with its time-optimal timing: a finite :class:`Trajectory` (at rest at both ends).

    ``timing`` is its :class:`TimingProfile`; ``geometry`` the :class:`~.paths.PathGeometry` it follows. The
    pose is ``q(s(t))``; within each grid interval ``s(t)`` is quadratic (constant sddot), so the velocity is
    continuous and the acceleration steps at the grid times.
    """

    def __init__(self, name: str, geometry: PathGeometry, timing: TimingProfile) -> None:
        self.geometry = geometry
        self.timing = timing
        self._a = np.asarray(timing.sddot[:-1])
        self._last: tuple[np.ndarray, tuple[np.ndarray, ...]] | None = None  # the path and heading share a call

        def path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            q, v, a, j = self._pose_derivatives(t)
            return q[:, :2], v[:, :2], a[:, :2], j[:, :2]

        def heading(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            q, v, a, _ = self._pose_derivatives(t)
            return q[:, 2], v[:, 2], a[:, 2]

        super().__init__(name, path, heading, t_start=0.0, t_end=timing.duration)

    def path_state(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length (m), path speed (m/s) and path acceleration (m/s^2) at times t, each shape (n,)."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.timing.duration)
        grid = self.timing
        i = np.clip(np.searchsorted(grid.t, tt, side="right") - 1, 0, grid.t.shape[0] - 2)
        tau = tt - grid.t[i]
        a = self._a[i]
        sdot = np.maximum(grid.sdot[i] + a * tau, 0.0)
        s = np.clip(grid.s[i] + grid.sdot[i] * tau + 0.5 * a * tau**2, grid.s[i], grid.s[i + 1])
        end = tt >= grid.duration
        return np.where(end, grid.length, s), np.where(end, 0.0, sdot), a

    def sample_times(self, per_interval: int = 16) -> np.ndarray:
        """Times that split every grid interval into ``per_interval`` equal parts, from 0 to the duration (s).

        The grid times are among them (the acceleration steps there), so a spline through samples at these
        times (as :func:`~.csvfile.from_csv` builds) stays close to this trajectory: with the default, its
        inverse-dynamics torques stay within about 0.1 % of this one's (``docs/planning.md``).
        """
        per_interval = integer(per_interval, "per_interval", 1)
        t = self.timing.t
        tau = np.linspace(0.0, 1.0, per_interval + 1)[:-1]
        return np.concatenate([(t[:-1, None] + tau[None, :] * np.diff(t)[:, None]).ravel(), t[-1:]])

    def _pose_derivatives(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Pose, velocity, acceleration and jerk of [X, Y, theta] at times t, each (n, 3); the last call's
        result is kept, since the trajectory asks for its path and its heading at the same times in turn."""
        if self._last is not None and self._last[0] is t:
            return self._last[1]
        s, v, a = self.path_state(t)
        q, q1, q2, q3 = self.geometry.evaluate(s)
        v, a = v[:, None], a[:, None]
        out = (q, q1 * v, q2 * v**2 + q1 * a, q3 * v**3 + 3.0 * q2 * v * a)
        self._last = (t, out)
        return out


def time_optimal(
    path: PathInput,
    params: RobotParams = RobotParams(),
    *,
    variant: ModelVariant | str = "seed",
    margin: float = 0.1,
    heading: str | float | None = "tangent",
    grid: int = 200,
) -> TimedPath:
    """The fastest timing of a path that keeps the wheel speeds and torques within ``(1 - margin)`` of the limits.

    Parameters
    ----------
    path : array_like (n, 2) or (n, 3), str or Path, or Trajectory
        Points ``[x, y]`` or ``[x, y, theta]`` (m, rad), a CSV file of them (columns ``x, y[, theta]``, no
        ``t``), or a trajectory whose geometry is retimed (see :func:`~.paths.path_geometry`).
    params : RobotParams
        The robot: its limits and the parameters of the inverse dynamics.
    variant : {"seed", "rigid_body"}
        The model variant of the inverse dynamics.
    margin : float, default 0.1
        In [0, 1): the timing uses at most ``(1 - margin) wheel_speed_max`` and ``(1 - margin) torque_max``,
        leaving the rest to the feedback that tracks it.
    heading : "tangent", float or None, default "tangent"
        The path's tangent, a fixed angle (rad), or None: the path's own headings (a heading column, the
        trajectory's heading). Points with a heading column need None.
    grid : int, default 200
        Grid points along the path, >= 3.

    Returns
    -------
    TimedPath
        Starts at t = 0 at rest and ends at ``timing.duration`` at rest.

    Raises
    ------
    ValueError
        A bad path (see :func:`~.paths.path_geometry`), margin or grid.
    RuntimeError
        The linear programs failed or did not converge to a timing within the limits.
    """
    if not isinstance(params, RobotParams):
        raise ValueError(f"params={params!r} must be a RobotParams")
    model_variant = ModelVariant.parse(variant)
    margin = real(margin, "margin", low=0.0, high=1.0, high_open=True)
    grid = integer(grid, "grid", 3)
    geometry = path_geometry(path, heading, intervals=grid - 1)
    name = _name(path)
    n = grid - 1  # intervals
    ds = geometry.length / n
    s = np.linspace(0.0, geometry.length, grid)
    k, m = CONSTRAINED_SUBINTERVALS, CHECKED_SUBINTERVALS

    def coefficients(points: np.ndarray) -> np.ndarray:
        return normalised_coefficients(geometry, points.ravel(), params, model_variant.value, margin)

    at_grid = coefficients(s)
    con = coefficients(_subpoints(s, k)).reshape(n, k + 1, -1)
    chk = coefficients(_subpoints(s, m)).reshape(n, m + 1, -1)
    sdot_wheel = 1.0 / np.sqrt(np.maximum(at_grid[:, 12], 1e-300))
    sdot_torque = torque_velocity_limit(at_grid)
    start = np.minimum(sdot_wheel, sdot_torque) ** 2
    start[[0, -1]] = 0.0
    w, rounds = _solve(ds, con, chk, start)
    torque, wheel = _ratios(w, ds, chk)
    profile = _profile(s, w, ds, torque, wheel, sdot_wheel, sdot_torque, margin, model_variant.value, rounds)
    return TimedPath(name, geometry, profile)


def _name(path: PathInput) -> str:
    if isinstance(path, Trajectory):
        return f"{path.name}_time_optimal"
    if isinstance(path, (str, Path)):
        return f"{Path(path).stem or 'path'}_time_optimal"
    return "time_optimal"


def _subpoints(s: np.ndarray, k: int) -> np.ndarray:
    """Arc lengths of the k + 1 ends of the k equal sub-intervals of every grid interval, shape (n, k + 1)."""
    tau = np.linspace(0.0, 1.0, k + 1)
    return s[:-1, None] + tau[None, :] * np.diff(s)[:, None]


def _solve(ds: float, con: np.ndarray, chk: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, int]:
    """The speeds at the grid points (n + 1,) of the fastest timing, and the linear programs it took.

    ``con``, ``chk``: normalised coefficients at the constrained and the checked sub-points, shapes
    (n, k + 1, 13) and (n, m + 1, 13); ``start``: the first point of tangency, b at the grid points (n + 1,).
    Each round solves the linear program at the current tangents and tightening, then checks the exact limits
    at the checked points; an interval whose peak exceeds ``TARGET_RATIO`` while its constrained points reach
    ``c`` gets its limits scaled by ``c / peak`` in the next round.
    """
    n = con.shape[0]
    scale = np.ones((n, 2)) / TARGET_RATIO  # per interval: torque rows, wheel-speed rows
    tangent = start
    for rounds in range(1, MAX_ROUNDS + 1):
        b = _linear_program(ds, con, scale, tangent)
        w = np.sqrt(b)
        settled = float(np.max(np.abs(w - np.sqrt(tangent)))) <= FRICTION_TOLERANCE * max(float(np.max(w)), 1e-12)
        peak = np.column_stack([_peak(r) for r in _ratios(w, ds, chk, per_wheel=True)])
        over = peak > TARGET_RATIO + _LP_TOLERANCE
        if settled and not np.any(over):
            return w, rounds
        reached = np.column_stack([r.max(axis=1) for r in _ratios(w, ds, con)])
        needed = peak / (np.maximum(reached, 1e-12) * TARGET_RATIO)
        scale = np.where(over, np.maximum(scale, needed), scale)
        tangent = b
    raise RuntimeError(
        f"time_optimal: no timing within the limits after {MAX_ROUNDS} linear programs (largest torque "
        f"{peak[:, 0].max():.6g}, wheel speed {peak[:, 1].max():.6g} of the limits)"
    )


def _linear_program(ds: float, c: np.ndarray, scale: np.ndarray, tangent: np.ndarray) -> np.ndarray:
    """max sum(b) over b at the grid points (b = 0 at both ends) subject to the limits at the constrained
    sub-points, ``sqrt(b)`` replaced by its tangent at ``tangent`` (n + 1,); returns b (n + 1,).

    At sub-point tau of interval i, ``b = (1 - tau) b_i + tau b_(i+1)`` and ``sddot = (b_(i+1) - b_i) / (2 ds)``:
    torque rows ``|alpha sddot + beta b + gamma (v + (b - v^2) / (2 v))| <= 1`` with v = sqrt of the tangent's b
    there (exact where v = 0: then b = 0 too), wheel rows ``zeta b <= 1``; each interval's rows scaled by
    ``scale[i]`` (torque, wheel speed).
    """
    n, points, _ = c.shape
    tau = np.linspace(0.0, 1.0, points)[None, :]
    at = (1.0 - tau) * tangent[:-1, None] + tau * tangent[1:, None]
    v = np.sqrt(at)[:, :, None]
    safe = np.where(v > 0.0, v, 1.0)
    alpha, beta, gamma = (c[:, :, j:j + 4] * scale[:, 0, None, None] for j in (0, 4, 8))
    slope = beta + np.where(v > 0.0, gamma / (2.0 * safe), 0.0)
    offset = np.where(v > 0.0, 0.5 * gamma * v, 0.0)
    t3 = tau[:, :, None]
    left = -alpha / (2.0 * ds) + slope * (1.0 - t3)
    right = alpha / (2.0 * ds) + slope * t3
    zeta = (c[:, :, 12] * scale[:, 1, None] ** 2)[:, :, None]  # bounds the squared wheel speed
    coef_left = np.concatenate([left, -left, zeta * (1.0 - t3)], axis=2).reshape(n, -1)
    coef_right = np.concatenate([right, -right, zeta * t3], axis=2).reshape(n, -1)
    rhs = np.concatenate([1.0 - offset, 1.0 + offset, np.ones_like(zeta)], axis=2).reshape(n, -1)
    # b_0 = b_n = 0; b_1 .. b_(n-1) are the variables 0 .. n - 2, each at most its own (unscaled) wheel-speed limit
    upper = np.concatenate([[0.0], 1.0 / np.maximum(c[1:, 0, 12], 1e-300), [0.0]])
    # rows that the bounds alone satisfy are left out (the same program, a smaller one)
    needed = (np.maximum(coef_left, 0.0) * upper[:-1, None] + np.maximum(coef_right, 0.0) * upper[1:, None]
              > rhs)
    interval, _ = np.nonzero(needed)
    row = np.arange(interval.shape[0])
    left, right = coef_left[needed], coef_right[needed]
    has_left, has_right = interval >= 1, interval <= n - 2
    A = sparse.csr_matrix(
        (np.concatenate([left[has_left], right[has_right]]),
         (np.concatenate([row[has_left], row[has_right]]),
          np.concatenate([interval[has_left] - 1, interval[has_right]]))),
        shape=(row.shape[0], n - 1),
    )
    result = linprog(
        -np.ones(n - 1), A_ub=A, b_ub=rhs[needed], bounds=np.column_stack([np.zeros(n - 1),
        upper[1:-1]]), method="highs",
        options={"primal_feasibility_tolerance": 0.1 * _LP_TOLERANCE, "dual_feasibility_tolerance": 1e-10},
    )
    if result.status != 0 or result.x is None:
        raise RuntimeError(f"time_optimal: the linear program failed ({result.message})")
    return np.concatenate([[0.0], np.maximum(result.x, 0.0), [0.0]])


def _ratios(w: np.ndarray, ds: float, c: np.ndarray, per_wheel: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """|torque| and wheel speed over their (1 - margin) limits at the sub-points of every interval.

    ``c``: normalised coefficients, shape (n, k + 1, 13); returns two arrays of shape (n, k + 1): the largest
    over the wheels, or with ``per_wheel`` the torques' of shape (n, k + 1, 4).
    """
    b0, b1 = w[:-1, None] ** 2, w[1:, None] ** 2
    tau = np.linspace(0.0, 1.0, c.shape[1])[None, :]
    b = b0 + tau * (b1 - b0)
    a = (b1 - b0) / (2.0 * ds)
    v = np.sqrt(b)
    u = np.abs(c[:, :, 0:4] * a[:, :, None] + c[:, :, 4:8] * b[:, :, None] + c[:, :, 8:12] * v[:, :, None])
    return (u if per_wheel else np.max(u, axis=2)), np.sqrt(c[:, :, 12] * b)


def _peak(r: np.ndarray) -> np.ndarray:
    """Per interval, the largest value of samples r (n, m + 1[, ...]) at equal spacing, each interior local
    maximum refined by the parabola through it and its two neighbours."""
    mid, left, right = r[:, 1:-1], r[:, :-2], r[:, 2:]
    curvature = 2.0 * mid - left - right
    local = (mid >= left) & (mid >= right) & (curvature > 0.0)
    vertex = mid + (right - left) ** 2 / (8.0 * np.where(local, curvature, 1.0))
    best = np.maximum(np.max(r, axis=1), np.max(np.where(local, vertex, -np.inf), axis=1))
    return best.reshape(r.shape[0], -1).max(axis=1)


def _profile(
    s: np.ndarray, w: np.ndarray, ds: float, torque: np.ndarray, wheel: np.ndarray, sdot_wheel: np.ndarray,
    sdot_torque: np.ndarray, margin: float, variant: str, rounds: int,
) -> TimingProfile:
    """The grid record of a solution (torque and wheel ratios at the checked sub-points, shape (n, m + 1))."""
    if not np.all(w[:-1] + w[1:] > 0.0):
        i = int(np.argmin(w[:-1] + w[1:]))
        raise RuntimeError(f"time_optimal: the timing stops on [{s[i]:.6g}, {s[i + 1]:.6g}] m of the path")
    dt = 2.0 * ds / (w[:-1] + w[1:])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    a = (w[1:] ** 2 - w[:-1] ** 2) / (2.0 * ds)
    point_torque = np.maximum(np.concatenate([torque[:, 0], [0.0]]), np.concatenate([[0.0], torque[:, -1]]))
    point_wheel = np.concatenate([wheel[:, 0], wheel[-1:, -1]])
    binding = tuple(
        Limit.NONE.value if max(tq, wh) < BINDING_RATIO
        else (Limit.WHEEL_SPEED.value if wh >= tq else Limit.TORQUE.value)
        for tq, wh in zip(point_torque, point_wheel)
    )
    return TimingProfile(
        s=s, t=t, sdot=w, sddot=np.concatenate([a, a[-1:]]), binding=binding, sdot_wheel_limit=sdot_wheel,
        sdot_torque_limit=sdot_torque, duration=float(t[-1]), length=float(s[-1]), margin=margin,
        variant=variant, rounds=rounds,
    )
