"""Excitation for identification: random piecewise-constant torques within the limits, played open loop."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .._util import integer, positive, real
from ..control.base import ControlOutput, StepInfo
from ..model import MecanumModel

if TYPE_CHECKING:
    from ..trajectory import Trajectory

__all__ = ["excitation", "OpenLoop"]


def excitation(
    duration: float,
    dt: float,
    torque_max: float,
    *,
    hold: tuple[float, float] = (0.1, 0.5),
    level: float = 1.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Random piecewise-constant wheel torques: each wheel's torque drawn uniformly from
    ``[-level torque_max, level torque_max]`` and held for a time drawn uniformly from ``hold`` (s).

    The four wheels switch together, so every combination of translation and yaw shows up, at changing speeds:
    what separates the masses from the frictions.

    Returns
    -------
    t : ndarray, shape (n,)
        The control times ``k dt``, ``n = floor(duration / dt)``.
    u : ndarray, shape (n, 4)
        The torque held from each time to the next, N m.
    """
    duration = positive(duration, "duration", "s")
    dt = positive(dt, "dt", "s")
    torque_max = positive(torque_max, "torque_max", "N m")
    level = real(level, "level", low=0.0, high=1.0, low_open=True)
    lo, hi = (positive(v, "hold", "s") for v in hold)
    if hi < lo:
        raise ValueError(f"hold={hold!r} must be (shortest, longest) hold, s")
    rng = np.random.default_rng(integer(seed, "seed", 0))
    n = int(np.floor(duration / dt + 1e-9))
    t = np.arange(n) * dt
    u = np.zeros((n, 4))
    k = 0
    while k < n:
        steps = max(1, int(round(rng.uniform(lo, hi) / dt)))
        u[k : k + steps] = rng.uniform(-level * torque_max, level * torque_max, 4)
        k += steps
    return t, u


class OpenLoop:
    """A controller that plays a torque table (zero-order hold), ignoring the measurements: the robot's
    excitation run for a log (``simulate(OpenLoop(model, t, u), reference, x0, ...)``; the reference is not
    used).

    Parameters
    ----------
    model : MecanumModel
    t : ndarray, shape (n,)
        Times, s, from 0 at the control period ``t[1] - t[0]``.
    u : ndarray, shape (n, 4)
        The torques from each time on, N m; after the last time, zero.
    """

    def __init__(self, model: MecanumModel, t: Any, u: Any) -> None:
        times = np.asarray(t, dtype=float).ravel()
        torques = np.asarray(u, dtype=float)
        if times.shape[0] < 2 or torques.shape != (times.shape[0], 4) or not np.all(np.isfinite(torques)):
            raise ValueError(f"t (n,) and u (n, 4) finite with n >= 2 expected, got {times.shape}, {torques.shape}")
        steps = np.diff(times)
        if not np.allclose(steps, steps[0], rtol=1e-9, atol=0.0) or steps[0] <= 0:
            raise ValueError("t must be uniformly spaced and increasing")
        self.model = model
        self.dt = float(steps[0])
        self.name = "open-loop"
        self._t0 = float(times[0])
        self._u = torques

    def reset(self, x0: np.ndarray) -> None:
        """Nothing to reset: the table plays from its start."""

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        start = time.perf_counter()
        k = int(round((float(t) - self._t0) / self.dt))
        u = self._u[k].copy() if 0 <= k < self._u.shape[0] else np.zeros(4)
        return ControlOutput(u, StepInfo(True, "open loop", solve_time_s=time.perf_counter() - start))
