"""The disturbance observer of the offset-free NMPC: a constant global-frame wrench that explains the mismatch
between each measured velocity and its one-step prediction (equations in docs/nmpc.md)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._casadi import bind
from .ocp import NP, NU, NX


#: The observer gain the benchmarks, the command line and the configuration files use when one is asked for.
DEFAULT_OBSERVER_GAIN = 0.5


def observer_correction(F: ca.Function) -> ca.Function:
    """``(x (6), u (4), p (8), d (3), v (3)) -> delta (3)``: the wrench change that explains a measured velocity.

    ``delta = G^-1 (v - F_v(x, u, p, d))`` with F_v the velocity rows of the discretization F (with a wrench) and
    ``G = dF_v/dd`` at (x, u, p, d), a (3, 3) matrix that is invertible for positive parameters (the wrench
    reaches the velocities through the mass and the inertia). One function, so that the Python observer and
    the generated C solver compute the same update.
    """
    xs, us, ps, ds, vs = (ca.SX.sym(n, k) for n, k in (("x", NX), ("u", NU), ("p", NP), ("d", 3), ("v", 3)))
    v_next = F(xs, us, ps, ds)[3:6]
    delta = ca.solve(ca.jacobian(v_next, ds), vs - v_next)
    return ca.Function("observer_correction", [xs, us, ps, ds, vs], [delta], ["x", "u", "p", "d", "v"], ["delta"])


class DisturbanceObserver:
    """The estimate ``d_hat`` (3, [Fx N, Fy N, T N m], global frame) of a constant wrench on the robot.

    With the previous step's measurement x' and applied input u', ``v_pred = F_v(x', u', p, d_hat)`` (F_v the
    velocity rows of F) and ``G = dF_v/dd`` there (3, 3), an update moves the estimate by
    ``g G^-1 (v_hat - v_pred)`` (:func:`observer_correction`). Built once: a step only evaluates.

    Parameters
    ----------
    F : casadi.Function
        The discretization with a wrench, (x (6), u (4), p (8), d (3)) -> x_next (6).
    gain : float
        g, in (0, 1].
    p : ndarray, shape (8,)
        The robot parameters, read at every update (the caller's array, updated in place).
    """

    def __init__(self, F: ca.Function, gain: float, p: np.ndarray) -> None:
        self.gain = gain
        #: The estimate d_hat, updated in place.
        self.estimate = np.zeros(3)
        self._x = np.zeros(NX)
        self._u = np.zeros(NU)
        self._valid = False  # a previous successful step to predict from
        self._v = np.zeros(3)
        self._delta = np.zeros(3)
        correction = observer_correction(F)
        self._correct = bind(correction, [self._x, self._u, p, self.estimate, self._v], [self._delta])

    def reset(self) -> None:
        """``d_hat = 0``, and no previous step."""
        self.estimate[:] = 0.0
        self._valid = False

    def update(self, x_hat: np.ndarray) -> bool:
        """Update the estimate from the measured state x_hat (6, finite); False when there was nothing to update
        from (no previous successful step) or the correction is not finite."""
        if not self._valid:
            return False
        self._v[:] = x_hat[3:6]
        self._correct[1]()
        if not np.all(np.isfinite(self._delta)):
            return False
        self.estimate += self.gain * self._delta
        return True

    def record(self, success: bool, x_hat: np.ndarray, u: np.ndarray) -> None:
        """The step's outcome: after a successful step, its measurement x_hat (6) and applied input u (4) are the
        next update's starting point; after a failed one there is none."""
        self._valid = success
        if success:
            self._x[:] = x_hat
            self._u[:] = u
