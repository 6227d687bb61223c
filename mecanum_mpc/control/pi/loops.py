"""The inner loops of the PI+Sat baseline, each usable on its own, as the document's "Control" slides build them.

1. :class:`WheelPI`: four wheel-speed PI controllers with saturation (PI+Sat) and anti-windup.
2. :class:`RobotSpeedController`: the inverse kinematics ``omega_ref = J [vx, vy, theta_dot]`` in front of
   them (speed control in the robot frame).
3. :class:`GlobalSpeedController`: the global-to-local rotation ``Rot(theta)^T`` in front of that (speed
   control in the global frame).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ... import kinematics
from ..._util import Choice, all_finite, all_within, positive
from ..base import STEP_FAILURES, ControlOutput, StepInfo, check_state, clamp_torques
from .gains import PIGains, default_gains, wheel_modes

if TYPE_CHECKING:
    from ...model import MecanumModel

__all__ = ["AntiWindup", "WheelPI", "RobotSpeedController", "GlobalSpeedController"]

logger = logging.getLogger(__name__)


class AntiWindup(Choice, option="anti_windup"):
    """How the wheel PIs' integrators behave while the torques saturate.

    ``BACK_CALCULATION``: the integrator is driven back by ``tracking_gain * (u_sat - u)``, the part of the
    torque the saturation removed (Astrom and Hagglund). ``CONDITIONAL``: the integrator is frozen in any step
    in which the output saturates and the increment would push it further into saturation (clamping).
    ``NONE``: plain integration, to show what windup does.
    """

    BACK_CALCULATION = "back_calculation"
    CONDITIONAL = "conditional"
    NONE = "none"


# -- the wheel PIs ------------------------------------------------------------------------------------------------
class WheelPI:
    """Four wheel-speed PI controllers with torque saturation (PI+Sat) and anti-windup.

    Discrete PI in torque units, at the control period dt (measured wheel speeds ``omega = J x[3:6]``, the
    model's ``wheel_speeds``)::

        e = omega_ref - omega
        u = u_ff + Kp e + z                         (unsaturated)
        u_sat = sat(u)                              (peak-reducing reallocation, then clip to +-torque_max)
        z <- z + dt (Ki e + tracking_gain P (u_sat - u))     (back-calculation)
        z <- z + dt Ki e, unless the output clipped and the increment points away from u_sat   (conditional)

    with the modal gain matrices ``Kp = Q diag(kp) Q^T``, ``Ki = Q diag(ki) Q^T`` (:class:`WheelModes`) and
    ``P = Q Q^T``, the projector that keeps the integrator out of the zero mode. ``sat`` first uses the zero
    mode, which changes no force, to bring every torque within the limit when the four torques allow it (the
    smallest shift along ``[1, 1, -1, -1]`` that does); only if no shift suffices are the torques clipped,
    after the shift that minimizes the peak torque.

    Parameters
    ----------
    model : MecanumModel
    dt : float
        Control period, s.
    gains : PIGains, optional
        Default: :func:`default_gains` (only the wheel gains and tracking gain are used here).
    anti_windup : {"back_calculation", "conditional", "none"}

    ``step(t, x, reference)`` makes it a :class:`~mecanum_mpc.control.base.Controller` for a wheel-speed
    command: ``reference`` is the wheel speeds (4,) rad/s, a function of t returning them, or a
    :class:`~mecanum_mpc.trajectory.Trajectory` (its robot-frame velocity through J).
    """

    name = "wheel_pi"

    def __init__(
        self,
        model: "MecanumModel",
        dt: float = 0.005,
        gains: PIGains | None = None,
        anti_windup: AntiWindup | str = AntiWindup.BACK_CALCULATION,
    ) -> None:
        self.model = model
        self.dt = positive(dt, "dt", "s")
        self.gains = default_gains(model, self.dt) if gains is None else gains
        if not isinstance(self.gains, PIGains):
            raise ValueError(f"gains={gains!r} must be a PIGains")
        self.anti_windup = AntiWindup.parse(anti_windup)
        if self.gains.tracking_gain * self.dt > 1.0 + 1e-12:
            raise ValueError(
                f"tracking_gain={self.gains.tracking_gain!r} exceeds 1/dt={1.0 / self.dt!r}: the back-calculation "
                "would overshoot the saturation"
            )
        p = model.params
        self.torque_max = float(p.torque_max)
        self.J = np.asarray(kinematics.inverse_kinematics_matrix(p), dtype=float)
        self.modes = wheel_modes(model)
        Q = self.modes.vectors
        self.Kp = Q @ np.diag(self.gains.wheel_kp) @ Q.T
        self.Ki = Q @ np.diag(self.gains.wheel_ki) @ Q.T
        self._Ki_dt = self.Ki * self.dt
        self._kt_dt = self.gains.tracking_gain * self.dt
        self.P = Q @ Q.T
        # zero-mode direction with entries +-1 (for the reallocation)
        n = self.modes.zero_mode
        self._n = n / np.max(np.abs(n))
        self._n_is_sign = bool(np.allclose(np.abs(self._n), 1.0))
        self.z = np.zeros(4)
        self.saturated = False

    # state
    def reset(self, x0: Any = None) -> None:
        """Clear the integrators (x0, if given, is only checked)."""
        if x0 is not None:
            check_state(x0)
        self.z = np.zeros(4)
        self.saturated = False

    @property
    def integrator(self) -> np.ndarray:
        """The integral terms, torque units (N m), shape (4,)."""
        return self.z.copy()

    # the law
    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """The torques within +-torque_max that the wheels apply for the requested u (4,), and whether the
        body wrench had to change (True: clipped).

        A shift along the zero mode (no change of the wrench) comes first: the smallest one that brings every
        torque within the limit, or, if none does, the one that minimizes the peak torque before clipping.
        """
        tmax = self.torque_max
        if all_within(u, tmax):
            return u, False
        if not self._n_is_sign:
            return np.clip(u, -tmax, tmax), True
        n = self._n
        y = (u * n).tolist()  # a shift c n moves each u_i n_i to y_i + c
        y_max, y_min = (math.nan, math.nan) if any(map(math.isnan, y)) else (max(y), min(y))  # numpy's NaN
        lo, hi = -tmax - y_min, tmax - y_max
        if lo <= hi:
            c = min(max(0.0, lo), hi)
            return _clip(u + c * n, tmax), False
        c = -0.5 * (y_max + y_min)
        return _clip(u + c * n, tmax), True

    def update(self, omega_ref: np.ndarray, omega: np.ndarray, u_ff: np.ndarray | None = None) -> np.ndarray:
        """One PI step: the torques (4,) N m for the wheel-speed references and measurements (4,) rad/s.

        ``u_ff`` (4,) N m is added before the saturation (and seen by the anti-windup). Afterwards
        ``saturated`` says whether the saturation changed the body wrench in this step.
        """
        e = omega_ref - omega
        u = self.Kp @ e + self.z
        if u_ff is not None:
            u += u_ff
        u_sat, clipped = self.saturate(u)
        self.saturated = clipped
        dz = self._Ki_dt @ e
        if clipped:
            excess = self.P @ (u_sat - u)  # the wrench-changing part of what the saturation removed
            aw = self.anti_windup
            if aw is AntiWindup.BACK_CALCULATION:
                dz += self._kt_dt * excess
            elif aw is AntiWindup.CONDITIONAL and float(dz @ excess) < 0.0:
                return u_sat  # the increment would push further into saturation: hold the integrator
        self.z = self.z + dz
        return u_sat

    def wheel_speeds(self, x: np.ndarray) -> np.ndarray:
        """The wheel speeds (4,) rad/s of the state x (6,): ``J x[3:6]``, as ``model.wheel_speeds``."""
        return self.J @ x[3:6]

    def _command(self, t: float, x: np.ndarray, reference: Any) -> np.ndarray:
        if hasattr(reference, "sample"):
            return self.J @ np.asarray(reference.sample(float(t)).velocity_body, dtype=float)
        if callable(reference):
            return np.asarray(reference(t), dtype=float).reshape(4)
        return np.asarray(reference, dtype=float).reshape(4)

    def step(self, t: float, x: np.ndarray, reference: Any) -> ControlOutput:
        """Controller protocol: wheel torques for the wheel-speed command ``reference`` (see the class)."""
        return _guarded(self, t, x, lambda xx: self.update(self._command(t, xx, reference), self.wheel_speeds(xx)))


# -- speed controllers --------------------------------------------------------------------------------------------
class RobotSpeedController:
    """Robot-frame speed control: the inverse kinematics in front of :class:`WheelPI`.

    ``omega_ref = J [vx, vy, theta_dot]``; with ``limit_wheel_speed`` the body-velocity command is scaled
    (direction kept) so that ``max |omega_ref| <= wheel_speed_max``.

    Parameters
    ----------
    model, dt, gains, anti_windup
        As :class:`WheelPI`.
    limit_wheel_speed : bool
        Scale the command to the wheel-speed limit (default True).

    ``step(t, x, reference)``: ``reference`` is the robot-frame command ``[vx, vy, theta_dot]`` (3,)
    (m/s, m/s, rad/s), a function of t returning it, or a Trajectory (its ``velocity_body``).
    """

    name = "robot_speed_pi"

    def __init__(
        self,
        model: "MecanumModel",
        dt: float = 0.005,
        gains: PIGains | None = None,
        anti_windup: AntiWindup | str = AntiWindup.BACK_CALCULATION,
        limit_wheel_speed: bool = True,
    ) -> None:
        self.wheel = WheelPI(model, dt, gains, anti_windup)
        self.model = model
        self.dt = self.wheel.dt
        self.gains = self.wheel.gains
        self.limit_wheel_speed = bool(limit_wheel_speed)
        self.wheel_speed_max = float(model.params.wheel_speed_max)
        self.J = self.wheel.J
        self.scale = 1.0

    def reset(self, x0: Any = None) -> None:
        self.wheel.reset(x0)
        self.scale = 1.0

    def wheel_references(self, v_body: np.ndarray) -> np.ndarray:
        """``J v_body`` (4,) rad/s, scaled to the wheel-speed limit if enabled (the factor in ``self.scale``)."""
        omega_ref = self.J @ v_body
        self.scale = 1.0
        if self.limit_wheel_speed:
            w = omega_ref.tolist()
            peak = math.nan if any(map(math.isnan, w)) else max(max(w), -min(w))  # NaN as numpy's max gives
            if peak > self.wheel_speed_max:
                self.scale = self.wheel_speed_max / peak
                omega_ref *= self.scale
        return omega_ref

    def update(self, v_body: np.ndarray, x: np.ndarray, u_ff: np.ndarray | None = None,
               wheel_speeds: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) N m for the robot-frame velocity command v_body (3,) at the measured state x (6,); the wheel
        loops act on ``wheel_speeds`` (4,) rad/s when given (the encoders'), else on ``J x[3:6]``."""
        omega = self.J @ x[3:6] if wheel_speeds is None else wheel_speeds
        return self.wheel.update(self.wheel_references(v_body), omega, u_ff)

    def step(self, t: float, x: np.ndarray, reference: Any) -> ControlOutput:
        """Controller protocol for a robot-frame velocity command (see the class)."""
        return _guarded(self, t, x, lambda xx: self.update(_velocity(reference, t, "velocity_body"), xx))


class GlobalSpeedController:
    """Global-frame speed control: the global-to-local rotation in front of :class:`RobotSpeedController`.

    ``[vx, vy] = Rot(theta)^T [vgx, vgy]`` with the *measured* heading theta; theta_dot passes through.

    ``step(t, x, reference)``: ``reference`` is the global-frame command ``[vgx, vgy, theta_dot]`` (3,), a
    function of t returning it, or a Trajectory (its ``velocity_global``). Other parameters as
    :class:`RobotSpeedController`.
    """

    name = "global_speed_pi"

    def __init__(
        self,
        model: "MecanumModel",
        dt: float = 0.005,
        gains: PIGains | None = None,
        anti_windup: AntiWindup | str = AntiWindup.BACK_CALCULATION,
        limit_wheel_speed: bool = True,
    ) -> None:
        self.robot = RobotSpeedController(model, dt, gains, anti_windup, limit_wheel_speed)
        self.model = model
        self.dt = self.robot.dt
        self.gains = self.robot.gains

    def reset(self, x0: Any = None) -> None:
        self.robot.reset(x0)

    @staticmethod
    def to_body(theta: float, v_global: np.ndarray) -> np.ndarray:
        """``Rot(theta)^T`` applied to ``[vgx, vgy]``; theta_dot passes through. Shape (3,)."""
        return kinematics.global_to_local(theta, v_global)

    def update(self, v_global: np.ndarray, x: np.ndarray, u_ff: np.ndarray | None = None,
               wheel_speeds: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) N m for the global-frame command v_global (3,) at the measured state x (6,) (the wheel
        loops on ``wheel_speeds`` (4,) rad/s when given)."""
        return self.robot.update(self.to_body(float(x[2]), v_global), x, u_ff, wheel_speeds)

    def step(self, t: float, x: np.ndarray, reference: Any) -> ControlOutput:
        """Controller protocol for a global-frame velocity command (see the class)."""
        return _guarded(self, t, x, lambda xx: self.update(_velocity(reference, t, "velocity_global"), xx))


def _clip(v: np.ndarray, bound: float) -> np.ndarray:
    """``np.clip(v, -bound, bound)`` in place of the new array v, as two ufuncs (np.clip's own checks cost more than
    its work on four entries)."""
    np.maximum(v, -bound, out=v)
    return np.minimum(v, bound, out=v)


def _velocity(reference: Any, t: float, attribute: str) -> np.ndarray:
    if hasattr(reference, "sample"):
        return np.asarray(getattr(reference.sample(float(t)), attribute), dtype=float)
    if callable(reference):
        return np.asarray(reference(t), dtype=float).reshape(3)
    return np.asarray(reference, dtype=float).reshape(3)


def _measurement(x: Any) -> np.ndarray:
    """The measured state as a float array (6,); ValueError (a programming error, as in the NMPC) for another
    number of entries."""
    xx = np.asarray(x, dtype=float).ravel()
    if xx.size != 6:
        raise ValueError(f"x has {xx.size} entries, expected 6 [X, Y, theta, vx, vy, omega]")
    return xx


def _guarded(controller: Any, t: float, x: Any, law: Callable[[np.ndarray], np.ndarray]) -> ControlOutput:
    """Run ``law(x)`` with the Controller protocol's guarantees: a non-finite x or a numerical failure
    (:data:`~mecanum_mpc.control.base.STEP_FAILURES`) gives zero torque; any other exception propagates."""
    start = time.perf_counter()
    xx = _measurement(x)
    try:
        if not all_finite(xx):
            return _fallback(start, "invalid measurement")
        u = law(xx)
    except STEP_FAILURES as exc:  # a numerical failure is a failed step; anything else is a bug and propagates
        logger.warning("%s step at t=%r failed: %s", type(controller).__name__, t, exc, exc_info=True)
        return _fallback(start, f"error: {exc}")
    return _output(start, u, controller.model.params.torque_max)


def _output(start: float, u: np.ndarray, torque_max: float) -> ControlOutput:
    """The step's ControlOutput; the final clamp only acts on torques the saturation did not bound (NaN)."""
    clamped = False
    if not all_within(u, torque_max):
        u, clamped = clamp_torques(u, torque_max)
    return ControlOutput(u, StepInfo(True, "ok", 0, time.perf_counter() - start, clamped=clamped))


def _fallback(start: float, status: str) -> ControlOutput:
    return ControlOutput(
        np.zeros(4), StepInfo(False, status, 0, time.perf_counter() - start, fallback=True)
    )
