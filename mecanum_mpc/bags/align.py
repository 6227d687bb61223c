"""Streams recorded at their own rates, put on one time grid by their stamps (never by row), and the checks that a
bag's wheels are the ones named and turn the way the lecture's do."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["check_stamps", "hold_means", "interpolate", "check_wheels"]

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
        raise ValueError(f"{what}: message {k + 1}'s stamp {int(stamps_ns[k]) * 1e-9:.9f} s {kind} the previous "
                         f"one ({int(stamps_ns[k - 1]) * 1e-9:.9f} s); stamps must strictly increase")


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
