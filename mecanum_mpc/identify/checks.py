"""What a log can identify: the noise of each measured state, the excitation the fitted parameters need, and the
rank check of the scaled sensitivity matrix, each failure a ValueError that says what and why."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..control.base import fastest_time_constant
from ..params import RobotParams

#: The parameters the dynamics reveal (the wheel radius and half length only scale the torques' effect together
#: with the mass and inertia, so a log cannot separate them).
FITTABLE: tuple[str, ...] = ("mass", "inertia", "viscous_friction", "rotational_friction")
TRANSLATION = ("mass", "viscous_friction")
ROTATION = ("inertia", "rotational_friction")
#: Fewest rows of a log worth fitting.
MIN_ROWS = 20
#: An interval longer than this many times the median is a gap in the log.
GAP_FACTOR = 10.0
#: A velocity counts as moving above this many noise standard deviations (and 1e-3 m/s or rad/s).
MOTION_SIGMAS = 5.0
MOTION_FLOOR = 1e-3
#: A direction of the log-parameters is unidentified when its standard error exceeds this (a factor e)...
LOG_SE_LIMIT = 1.0
#: ... or its singular value is this small relative to the largest (numerically rank deficient).
RANK_TOL = 1e-8
_FIX = "leave them out of the fit (their values then come from known=, --known on the command line)"


def check_fit(fit: Sequence[str]) -> tuple[str, ...]:
    """The fitted names, checked: a non-empty subset of :data:`FITTABLE` without repeats."""
    if isinstance(fit, str):
        fit = [name.strip() for name in fit.split(",") if name.strip()]
    names = tuple(fit)
    if not names:
        raise ValueError(f"fit={fit!r} is empty: name one or more of {', '.join(FITTABLE)}")
    for name in names:
        if name not in FITTABLE:
            raise ValueError(
                f"fit entry {name!r} is not one of: {', '.join(FITTABLE)} (a log cannot separate the wheel radius "
                "or half length from the mass and inertia, nor does it show the limits)"
            )
    if len(set(names)) != len(names):
        raise ValueError(f"fit={fit!r} names a parameter twice")
    return tuple(n for n in FITTABLE if n in names)


def noise_std(y: np.ndarray) -> np.ndarray:
    """A robust estimate of each column's white measurement noise, shape (6,): the median absolute deviation of
    the second differences (``var(y_{k+1} - 2 y_k + y_{k-1}) = 6 sigma^2`` for white noise; the medians ignore
    the few kinks where torques switch)."""
    d2 = np.diff(y, 2, axis=0)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return 1.4826 * mad / np.sqrt(6.0)


def check_rows(n: int, source: str) -> None:
    if n < MIN_ROWS:
        raise ValueError(f"{source}: {n} rows; identification needs at least {MIN_ROWS}")


def check_intervals(t: np.ndarray, source: str) -> None:
    """ValueError for a gap: an interval more than ``GAP_FACTOR`` times the median (a dropout, across which the
    torques would be taken as held)."""
    h = np.diff(t)
    median = float(np.median(h))
    k = int(np.argmax(h))
    if h[k] > GAP_FACTOR * median:
        raise ValueError(
            f"{source}: the interval from t = {t[k]:.6g} s to {t[k + 1]:.6g} s is {h[k]:.3g} s, more than "
            f"{GAP_FACTOR:g} times the median {median:.3g} s: a gap in the log (the torques would be taken as held "
            "across it); cut the log there"
        )


def dropped_rows(t: np.ndarray, source: str) -> str | None:
    """A warning when a log sampled uniformly (90 % of its intervals within 1 % of the median) has intervals of
    1.5 times the median or more: rows dropped, across which the torques are taken as held; None otherwise."""
    h = np.diff(t)
    median = float(np.median(h))
    if float(np.percentile(np.abs(h / median - 1.0), 90)) > 0.01:
        return None
    long = np.flatnonzero(h >= 1.5 * median)
    if long.size == 0:
        return None
    k = int(long[0])
    return (f"{source}: {long.size} interval(s) of 1.5 times the median {median:.3g} s or more (the first from t = "
            f"{t[k]:.6g} s to {t[k + 1]:.6g} s) in a log sampled uniformly: rows dropped? The torques are taken as "
            "held across them, which biases the fit there; restore the rows or cut the log")


def check_sampling(t: np.ndarray, known: RobotParams, source: str) -> None:
    """ValueError when the log's median interval exceeds the robot's fastest mechanical time constant
    min(M/b, I/beta) (of ``known``): between two rows the velocities would settle to each held torque, so the log
    shows the frictions' steady states but not the masses, and a typical cause is a time column in milliseconds."""
    median = float(np.median(np.diff(t)))
    tau = fastest_time_constant(known)
    if median > tau:
        raise ValueError(
            f"{source}: the median interval between rows is {median:.3g} s, longer than the robot's fastest "
            f"mechanical time constant min(M/b, I/beta) = {tau:.3g} s: its velocities settle between rows, so the "
            f"log cannot show the mass or inertia; t must be in seconds (milliseconds? divide by 1000), sampled "
            f"well within {tau:.3g} s"
        )


def check_motion(y: np.ndarray, sigma: np.ndarray, fit: Sequence[str], source: str) -> None:
    """ValueError when a fitted group has no motion to show it: no rotation (inertia, rotational friction) or no
    translation (mass, viscous friction)."""
    problems = []
    w_limit = max(MOTION_FLOOR, MOTION_SIGMAS * float(sigma[5]))
    if any(n in fit for n in ROTATION) and float(np.max(np.abs(y[:, 5]))) <= w_limit:
        names = [n for n in ROTATION if n in fit]
        problems.append((names, f"the robot never rotates (|omega| <= {_limit(w_limit, 'rad/s')})", "excite the yaw"))
    v_limit = max(MOTION_FLOOR, MOTION_SIGMAS * float(max(sigma[3], sigma[4])))
    if any(n in fit for n in TRANSLATION) and float(np.max(np.abs(y[:, 3:5]))) <= v_limit:
        names = [n for n in TRANSLATION if n in fit]
        problems.append((names, f"the robot never translates (|vx|, |vy| <= {_limit(v_limit, 'm/s')})", "drive it"))
    if problems:
        raise ValueError(_message(problems, source))


def _limit(limit: float, unit: str) -> str:
    if limit > MOTION_FLOOR:
        return f"{limit:.2g} {unit} throughout, within {MOTION_SIGMAS:g} times its noise"
    return f"{limit:g} {unit} throughout"


def _message(problems: list[tuple[list[str], str, str]], source: str) -> str:
    names = [n for names, _, _ in problems for n in names]
    reasons = "; ".join(reason for _, reason, _ in problems)
    remedies = " and ".join(dict.fromkeys(remedy for _, _, remedy in problems))
    return f"{', '.join(names)} cannot be identified from {source}: {reasons}; {_FIX}, or {remedies}"


def weak_directions(sensitivity: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(singular value, unit direction) of every direction of the log-parameters the scaled sensitivity matrix
    (residuals over noise, with respect to log-parameters, segment states eliminated) cannot resolve."""
    _, s, vt = np.linalg.svd(sensitivity, full_matrices=False)
    top = float(s[0]) if s.size and np.isfinite(s[0]) else 0.0
    weak = []
    for value, direction in zip(s, vt):
        if not np.isfinite(value) or value <= RANK_TOL * top or 1.0 / value > LOG_SE_LIMIT:
            weak.append((float(value), direction))
    return weak


def check_rank(sensitivity: np.ndarray, y: np.ndarray, sigma: np.ndarray, fit: Sequence[str], source: str) -> None:
    """ValueError naming the parameters of every unresolved direction of the scaled sensitivity matrix and why
    (a constant speed or yaw rate, or effects the log does not separate)."""
    weak = weak_directions(sensitivity)
    if not weak:
        return
    involved: list[str] = []
    for _, direction in weak:
        involved += [fit[int(i)] for i in np.flatnonzero(np.abs(direction) > 0.3) if fit[int(i)] not in involved]
    involved = [n for n in fit if n in involved]
    problems = []
    smallest = min(value for value, _ in weak)
    for group, column, what, unit, remedy in ((TRANSLATION, (3, 4), "speed", "m/s", "drive it with changing torques"),
                                              (ROTATION, (5,), "yaw rate", "rad/s", "turn it with changing torques")):
        names = [n for n in involved if n in group]
        if not names:
            continue
        v = y[:, list(column)]
        spread = float(np.max(np.std(v, axis=0)))
        noise = float(np.max(sigma[list(column)]))
        if spread <= max(MOTION_FLOOR, MOTION_SIGMAS * noise):
            mean = ", ".join(f"{m:.3g}" for m in np.mean(v, axis=0))
            reason = (f"the {what} never changes ({mean} {unit}, spread {spread:.2g}): the torques only balance "
                      f"the friction, so the {'mass' if group is TRANSLATION else 'inertia'} has no effect")
        else:
            reason = (f"the log does not separate their effects (the scaled sensitivity's smallest singular value "
                      f"is {smallest:.2g}: they would be uncertain by more than a factor e)")
        problems.append((names, reason, remedy))
    raise ValueError(_message(problems, source))
