"""Streams recorded at their own rates, put on one time grid by their stamps (never by row), and the checks that a
bag's wheels are the ones named and turn the way the lecture's do."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["check_stamps", "hold_means", "interpolate", "check_wheels", "check_twist"]

#: A wheel's measured speed must follow the one the odometry implies at least this well (correlation) ...
MIN_CORRELATION = 0.5
#: ... and no worse than another wheel's by more than this (wheels whose speeds the run moves alike, as 1 and 4
#: without rotation, cannot be told apart) ...
TIE = 0.05
#: ... once the implied speeds vary by more than this, rad/s (standard deviation); a robot at rest proves nothing.
MIN_MOTION = 1e-3


def check_stamps(stamps_ns: np.ndarray, what: str) -> None:
    """Header stamps (ns) that strictly increase; ValueError naming the stream and the first bad message."""
    steps = np.diff(stamps_ns)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        kind = "repeats" if steps[k - 1] == 0 else "goes back from"
        hint = " (a zero stamp: its publisher does not fill header.stamp)" if stamps_ns[k] == 0 else ""
        raise ValueError(f"{what}: message {k + 1}'s stamp {int(stamps_ns[k]) * 1e-9:.9f} s {kind} the previous "
                         f"one ({int(stamps_ns[k - 1]) * 1e-9:.9f} s){hint}; stamps must strictly increase")


def hold_means(t_src: np.ndarray, values: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """The mean over each grid interval ``[t_grid[k], t_grid[k + 1])`` of a signal held from each of its samples
    to the next (a torque applied from its stamp on); the last grid point takes the sample in force there.

    Parameters
    ----------
    t_src : ndarray, shape (m,)
        The signal's stamps, s, strictly increasing, with ``t_src[0] <= t_grid[0]``.
    values : ndarray, shape (m, c)
    t_grid : ndarray, shape (n,)
        Strictly increasing, within ``[t_src[0], t_src[-1]]``.

    Returns
    -------
    ndarray, shape (n, c)
    """
    values = np.asarray(values, dtype=float)
    # the integral of the held signal is piecewise linear, exact at every stamp
    integral = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values[:-1] * np.diff(t_src)[:, None], axis=0)])
    index = np.clip(np.searchsorted(t_src, t_grid, side="right") - 1, 0, t_src.shape[0] - 1)
    at_grid = integral[index] + values[index] * (t_grid - t_src[index])[:, None]
    out = np.empty((t_grid.shape[0], values.shape[1]))
    out[:-1] = np.diff(at_grid, axis=0) / np.diff(t_grid)[:, None]
    out[-1] = values[index[-1]]
    return out


def interpolate(t_src: np.ndarray, values: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``values`` (m, c) at ``t_grid`` (n,) inside the stamps' span."""
    values = np.asarray(values, dtype=float)
    return np.column_stack([np.interp(t_grid, t_src, values[:, c]) for c in range(values.shape[1])])


def check_wheels(measured: np.ndarray, implied: np.ndarray, joints: Sequence[str], source: str) -> None:
    """That each named joint turns like its wheel: its measured speed (n, 4), in the order of ``joints``, must
    follow the speed the odometry's body twist implies for wheels 1-4 (n, 4), with the sign the lecture's
    wheels have, better than any other wheel's.

    A joint named for the wrong wheel or whose positive direction rolls its wheel backward gets a ValueError
    naming it and the wheel it does follow.
    """
    wheels = ("1 (front-left)", "2 (front-right)", "3 (rear-left)", "4 (rear-right)")
    if np.min(np.std(implied, axis=0)) < MIN_MOTION or np.min(np.std(measured, axis=0)) < MIN_MOTION:
        return
    corr = np.corrcoef(measured.T, implied.T)[:4, 4:]  # corr[i, j]: joint i against wheel j
    for i, joint in enumerate(joints):
        best = int(np.argmax(np.abs(corr[i])))
        if corr[i, i] >= MIN_CORRELATION and corr[i, i] >= abs(corr[i, best]) - TIE:
            continue
        if best == i and corr[i, i] <= -MIN_CORRELATION:
            why = "turns backward when the wheel rolls forward (its positive velocity must roll it forward)"
        elif abs(corr[i, best]) >= MIN_CORRELATION:
            direction = "" if corr[i, best] > 0 else " with the opposite sign"
            why = f"turns like wheel {wheels[best]}{direction}"
        else:
            why = "does not follow any wheel's speed implied by the odometry"
        raise ValueError(f"{source}: joint {joint!r} named for wheel {wheels[i]} {why} (correlation "
                         f"{corr[i, i]:+.2f} with its wheel, {corr[i, best]:+.2f} with wheel {best + 1}); "
                         "check --wheel-joints (wheels 1-4: front-left, front-right, rear-left, rear-right)")


#: The twist checks compare displacements over windows of this length, s (long against the noise of a pose ...
WINDOW = 0.25
#: ... and of headings that turn by more than this, rad, over the run: without rotation the frames agree).
MIN_TURN = 0.5


def check_twist(t: np.ndarray, x: np.ndarray, source: str) -> None:
    """That the odometry's twist is the body twist the lecture uses: its yaw rate turns the heading the way the
    heading turns, and its velocity, rotated into ``odom``, moves the pose the way the pose moves.

    Over windows of :data:`WINDOW` s, the heading's change is compared with the integral of the yaw rate, and the
    pose's displacement with the integral of the velocity taken as ``base_link``'s (rotated by the heading) and as
    ``odom``'s (not rotated). A yaw rate of the opposite sign, or a velocity that fits as ``odom``'s at least
    twice as well as the body's, is a ValueError naming what is wrong.
    """
    n = t.shape[0]
    step = max(1, int(round(WINDOW / float(np.median(np.diff(t))))))
    if n <= step:
        return
    h = np.diff(t)

    def integral(v: np.ndarray) -> np.ndarray:
        """Trapezoidal integral of v (n, c) from sample 0 to each sample."""
        return np.vstack([np.zeros((1, v.shape[1])), np.cumsum(0.5 * (v[1:] + v[:-1]) * h[:, None], axis=0)])

    def windows(a: np.ndarray) -> np.ndarray:
        return a[step:] - a[:-step]

    turned = windows(x[:, 2:3])
    rate = windows(integral(x[:, 5:6]))
    if np.std(turned) > MIN_MOTION and np.std(rate) > MIN_MOTION and np.corrcoef(turned[:, 0], rate[:, 0])[0, 1] < 0:
        raise ValueError(f"{source}: the yaw rate (the odometry's angular.z, or the IMU's angular_velocity.z) turns "
                         "the heading the other way than the odometry's pose does (it must be positive "
                         "counter-clockwise, about z up)")
    if float(np.ptp(x[:, 2])) < MIN_TURN:
        return
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    body = np.column_stack([c * x[:, 3] - s * x[:, 4], s * x[:, 3] + c * x[:, 4]])
    moved = windows(x[:, :2])
    as_body = float(np.sqrt(np.mean((windows(integral(body)) - moved) ** 2)))
    as_odom = float(np.sqrt(np.mean((windows(integral(x[:, 3:5])) - moved) ** 2)))
    if as_odom < 0.5 * as_body:
        raise ValueError(f"{source}: the odometry's twist moves the pose as a velocity in the odom frame would "
                         f"(rms {as_odom:.3g} m over {step} samples, against {as_body:.3g} m as base_link's); "
                         "the twist must be in the child frame, base_link (REP-105)")
