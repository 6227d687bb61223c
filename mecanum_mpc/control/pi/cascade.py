"""Trajectory tracking by the cascaded PI+Sat baseline: a pose loop around global-frame speed control."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..._util import all_finite, integer, positive
from ..base import STEP_FAILURES, ControlOutput, Feedforward, check_state
from .gains import PIGains, default_gains
from .loops import AntiWindup, GlobalSpeedController, _fallback, _measurement, _output, logger

if TYPE_CHECKING:
    from ...model import MecanumModel
    from ...trajectory import Trajectory

__all__ = ["CascadedPI"]

_TWO_PI = 2.0 * math.pi

# -- trajectory tracking ------------------------------------------------------------------------------------------
#: Times within this distance (s) of a control-grid time k dt use the cached reference sample at k dt.
_GRID_TOLERANCE = 1e-9


def _wrap(a: float) -> float:
    """An angle wrapped into [-pi, pi), rad."""
    return (a + math.pi) % _TWO_PI - math.pi


class CascadedPI:
    """Trajectory tracking by the cascaded PI+Sat baseline: pose loop -> global-frame speed control.

    At time t with the measured state ``x = [X, Y, theta, vx, vy, omega]`` and the reference pose
    ``[Xr, Yr, thetar]`` and global velocity ``[Xr', Yr', thetar']``:

    - position: ``e = [Xr - X, Yr - Y]``, velocity command ``v_g = [Xr', Yr'] + c(e) + position_ki int(e)``
      with ``c(e) = position_kp e`` for ``|e| <= accel_limit / position_kp^2`` and the square-root law
      ``sqrt(2 accel_limit (|e| - accel_limit / (2 position_kp^2))) e / |e|`` beyond (see :class:`PIGains`);
    - heading: ``e_theta = wrap(thetar - theta)``, yaw-rate command
      ``thetar' + heading_kp e_theta + heading_ki int(e_theta)``;
    - :class:`GlobalSpeedController`: the measured heading rotates ``v_g`` into the robot frame, the inverse
      kinematics gives the wheel-speed references (scaled to ``wheel_speed_max`` with ``limit_wheel_speed``),
      the wheel PIs (:class:`WheelPI`) give the torques;
    - with ``feedforward``, the torques of the core's :class:`~mecanum_mpc.control.base.Feedforward`
      (``mode="interval"``: the torques that take the nominal discretized model from the reference state at
      t to the reference velocity at t + dt) are added in front of the saturation.

    The pose integrators (``pose_integral=True``) are frozen while the wheel-speed limit scales the command or
    the torques saturate (conditional integration).

    The reference is sampled ``lookahead`` control periods at a time (one vectorized call of the trajectory
    and of the feed-forward) and reused while t stays on the control grid (within 1e-9 s of some ``k dt``,
    which then stands for t); any other t is sampled on its own. The result is the same; the step costs about
    20 microseconds instead of a few hundred.

    Parameters
    ----------
    model : MecanumModel
        The model the controller assumes (gains, feed-forward, kinematics).
    dt : float
        Control period, s (default 0.005: 200 Hz).
    gains : PIGains, optional
        Default: :func:`default_gains` ``(model, dt)``.
    anti_windup : {"back_calculation", "conditional", "none"}
        Of the wheel PIs.
    pose_integral : bool
        Integral action in the pose loop (default False: the wheel integrators and the feed-forward leave no
        steady error on the nominal model).
    feedforward : bool
        Add the inverse-dynamics torques of the reference (default True).
    limit_wheel_speed : bool
        Scale the body-velocity command so that ``max |omega_ref| <= wheel_speed_max`` (default True).
    lookahead : int
        Control periods sampled at once (>= 1).

    Attributes
    ----------
    name : str
        ``"pi"``.
    speed : GlobalSpeedController
        The inner loops (``speed.robot.wheel`` is the :class:`WheelPI`).
    """

    name = "pi"
    #: ``step`` takes the encoders' wheel speeds for its wheel loops (``wheel_speeds=``), as the document builds it.
    takes_wheel_speeds = True

    def __init__(
        self,
        model: "MecanumModel",
        dt: float = 0.005,
        gains: PIGains | None = None,
        anti_windup: AntiWindup | str = AntiWindup.BACK_CALCULATION,
        pose_integral: bool = False,
        feedforward: bool = True,
        limit_wheel_speed: bool = True,
        lookahead: int = 200,
    ) -> None:
        self.model = model
        self.dt = positive(dt, "dt", "s")
        self.gains = default_gains(model, self.dt) if gains is None else gains
        if not isinstance(self.gains, PIGains):
            raise ValueError(f"gains={gains!r} must be a PIGains")
        self.speed = GlobalSpeedController(model, self.dt, self.gains, anti_windup, limit_wheel_speed)
        self.anti_windup = self.speed.robot.wheel.anti_windup
        self.pose_integral = bool(pose_integral)
        self.feedforward = bool(feedforward)
        self.limit_wheel_speed = bool(limit_wheel_speed)
        self.lookahead = integer(lookahead, "lookahead", 1)
        self._torque_max = float(model.params.torque_max)
        g = self.gains
        self._kp, self._kth = g.position_kp, g.heading_kp
        self._kip, self._kith = g.position_ki, g.heading_ki
        self._a = g.accel_limit
        self._d_lin = g.accel_limit / g.position_kp**2 if math.isfinite(g.accel_limit) else math.inf
        self._ff_one: ca.Function | None = None
        self._ff_map: ca.Function | None = None
        if self.feedforward:
            self._ff_one = Feedforward(model, self.dt).function
            self._ff_map = self._ff_one.map(self.lookahead)
        self._cache: tuple[Any, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self.reset()

    def reset(self, x0: Any = None) -> None:
        """Start a new run: clear the integrators and the reference cache (x0, if given, is checked)."""
        if x0 is not None:
            check_state(x0)
        self.speed.reset()
        self._int_pos = np.zeros(2)
        self._int_heading = 0.0
        self._cache = None

    # reference samples
    def _fill(self, reference: "Trajectory", k0: int) -> None:
        n = self.lookahead
        times = self.dt * np.arange(k0, k0 + n + 1, dtype=float)
        s = reference.sample(times)
        u_ff = None
        if self._ff_map is not None:
            state = s.state
            u_ff = np.asarray(self._ff_map(state[:-1].T, state[1:, 3:6].T)).T
        self._cache = (reference, k0, times, s.pose, s.velocity_global, u_ff)

    def reference_at(self, t: float, reference: "Trajectory") -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The reference pose (3,), global velocity (3,) and feed-forward torques (4,) or None at time t."""
        k = round(t / self.dt)
        if abs(t - k * self.dt) <= _GRID_TOLERANCE:
            c = self._cache
            if c is None or c[0] is not reference or not 0 <= k - c[1] < self.lookahead:
                self._fill(reference, k)
                c = self._cache
            assert c is not None
            i = k - c[1]
            return c[3][i], c[4][i], None if c[5] is None else c[5][i]
        s = reference.sample(np.array([t, t + self.dt]))
        u_ff = None
        if self._ff_one is not None:
            state = s.state
            u_ff = np.asarray(self._ff_one(state[0], state[1, 3:6])).ravel()
        return s.pose[0], s.velocity_global[0], u_ff

    # the law
    def command(self, x: np.ndarray, pose_ref: np.ndarray, vel_ref: np.ndarray) -> np.ndarray:
        """The pose loop: the global-frame velocity command [vgx, vgy, theta_dot] (3,) for the state x (6,)."""
        # on Python floats: the same arithmetic as on numpy scalars, without their cost
        (xr, yr, thr), (X, Y, th) = np.asarray(pose_ref, dtype=float).tolist(), np.asarray(x[:3], dtype=float).tolist()
        ex = xr - X
        ey = yr - Y
        eth = _wrap(thr - th)
        e = math.hypot(ex, ey)
        k = self._kp
        if e > self._d_lin:
            k = math.sqrt(2.0 * self._a * (e - 0.5 * self._d_lin)) / e
        vx, vy, vw = np.asarray(vel_ref, dtype=float).tolist()
        vgx = vx + k * ex
        vgy = vy + k * ey
        w = vw + self._kth * eth
        if self.pose_integral:
            vgx += self._kip * self._int_pos[0]
            vgy += self._kip * self._int_pos[1]
            w += self._kith * self._int_heading
            self._pending = (ex, ey, eth)
        return np.array([vgx, vgy, w])

    def step(self, t: float, x: np.ndarray, reference: "Trajectory",
             wheel_speeds: np.ndarray | None = None) -> ControlOutput:
        """Controller protocol: the wheel torques (4,) N m to hold over [t, t + dt].

        ``wheel_speeds`` (4,) rad/s, when given, are what the wheel loops measure (the encoders': the document's
        cascade, the pose loop on the state x, the wheel loops on the wheels); else ``J x[3:6]``. A non-finite
        measured state or wheel speed (or a numerical failure, :data:`~mecanum_mpc.control.base.STEP_FAILURES`)
        gives zero torque with ``success=False``, ``fallback=True``; the integrators are left untouched. Any other
        exception is a programming error and propagates (so does a measurement without 6 entries: ValueError).
        """
        start = time.perf_counter()
        xx = _measurement(x)
        try:
            omega = None if wheel_speeds is None else np.asarray(wheel_speeds, dtype=float).reshape(4)
            if not all_finite(xx) or (omega is not None and not all_finite(omega)):
                return _fallback(start, "invalid measurement")
            pose_ref, vel_ref, u_ff = self.reference_at(float(t), reference)
            v_g = self.command(xx, pose_ref, vel_ref)
            u = self.speed.update(v_g, xx, u_ff, omega)
            if self.pose_integral:
                robot = self.speed.robot
                if robot.scale == 1.0 and not robot.wheel.saturated:
                    ex, ey, eth = self._pending
                    self._int_pos[0] += ex * self.dt
                    self._int_pos[1] += ey * self.dt
                    self._int_heading += eth * self.dt
        except STEP_FAILURES as exc:  # a numerical failure is a failed step; anything else is a bug and propagates
            logger.warning("CascadedPI step at t=%r failed: %s", t, exc, exc_info=True)
            return _fallback(start, f"error: {exc}")
        return _output(start, u, self._torque_max)
