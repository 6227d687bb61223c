"""The disturbance observer of the offset-free NMPC: a constant global-frame wrench that explains the mismatch
between each measured velocity and its one-step prediction (equations in docs/nmpc.md)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._casadi import bind
from .ocp import NP, NU, NX


class DisturbanceObserver:
    """The estimate ``d_hat`` (3, [Fx N, Fy N, T N m], global frame) of a constant wrench on the robot.

    With the previous step's measurement x' and applied input u', ``v_pred = F_v(x', u', p, d_hat)`` (F_v the
    velocity rows of F) and ``G = dF_v/dd`` there (3, 3), an update moves the estimate by
    ``g * argmin_delta |G delta - (v_hat - v_pred)|^2``. Built once: a step only evaluates.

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
        self._G = np.zeros(9)
        xs, us, ps, ds = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP), ca.SX.sym("d", 3)
        v_next = F(xs, us, ps, ds)[3:6]
        predict = ca.Function(
            "disturbance_observer",
            [xs, us, ps, ds],
            [v_next, ca.densify(ca.jacobian(v_next, ds))],
            ["x", "u", "p", "d"],
            ["v_next", "G"],
        )
        self._predict = bind(predict, [self._x, self._u, p, self.estimate], [self._v, self._G])

    def reset(self) -> None:
        """``d_hat = 0``, and no previous step."""
        self.estimate[:] = 0.0
        self._valid = False

    def update(self, x_hat: np.ndarray) -> bool:
        """Update the estimate from the measured state x_hat (6, finite); False when there was nothing to update
        from (no previous successful step) or the correction is not finite."""
        if not self._valid:
            return False
        self._predict[1]()
        G = self._G.reshape(3, 3, order="F")
        delta = np.linalg.lstsq(G, x_hat[3:6] - self._v, rcond=None)[0]
        if not np.all(np.isfinite(delta)):
            return False
        self.estimate += self.gain * delta
        return True

    def record(self, success: bool, x_hat: np.ndarray, u: np.ndarray) -> None:
        """The step's outcome: after a successful step, its measurement x_hat (6) and applied input u (4) are the
        next update's starting point; after a failed one there is none."""
        self._valid = success
        if success:
            self._x[:] = x_hat
            self._u[:] = u
