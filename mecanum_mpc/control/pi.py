"""The cascaded PI+Sat baseline: wheel-speed PIs with anti-windup, robot- and global-frame speed control, pose loop.

The document's "Control" slides build the baseline in three layers, each usable on its own:

1. :class:`WheelPI`: four wheel-speed PI controllers with saturation (PI+Sat) and anti-windup.
2. :class:`RobotSpeedController`: the inverse kinematics ``omega_ref = J [vx, vy, theta_dot]`` in front of
   them (speed control in the robot frame).
3. :class:`GlobalSpeedController`: the global-to-local rotation ``Rot(theta)^T`` in front of that (speed
   control in the global frame).

:class:`CascadedPI` closes a pose loop around the last one for trajectory tracking, with the reference's
velocity and (optionally) its inverse-dynamics torques as feed-forward. :func:`default_gains` derives every
gain from the model; :func:`tune_pi` refines them in closed loop on a training trajectory.

The wheel loops are coupled through the body: ``omega' = J diag(1/M, 1/M, 1/I) B T + ...`` has three modes,
the wheel-speed patterns of pure ``vx``, ``vy`` and yaw motion (the columns of J), with gains of about
160, 160 and 452 rad/s^2 per N m for the reference robot, and a zero mode ``[1, 1, -1, -1]`` that moves
nothing (:func:`wheel_modes`). The four PIs therefore use *modal* gain matrices
``K = Q diag(k_vx, k_vy, k_yaw) Q^T`` (Q the normalized mode vectors, 4 x 3): each mode gets its own poles,
and neither the proportional nor the integral action ever acts on the zero mode.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import numbers
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, cast

import casadi as ca
import numpy as np

from .. import kinematics
from .._util import Choice
from .base import ControlOutput, Feedforward, StepInfo, check_state, clamp_torques

if TYPE_CHECKING:
    from ..model import MecanumModel
    from ..trajectory import Trajectory

__all__ = [
    "AntiWindup",
    "WheelModes",
    "wheel_modes",
    "PIGains",
    "design_wheel_gains",
    "default_gains",
    "WheelPI",
    "RobotSpeedController",
    "GlobalSpeedController",
    "CascadedPI",
    "TuneResult",
    "tune_pi",
]

logger = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi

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



# -- the wheel modes ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class WheelModes:
    """The decoupled modes of the wheel-speed dynamics ``omega' = -A_f omega + A_w T``.

    ``A_w = J diag(1/M, 1/M, 1/I) B`` (J the inverse kinematics, B the torque mapping) and the friction
    matrix ``A_f = J diag(b/M, b/M, beta/I) J^+`` share the eigenvectors ``q_i = J[:, i] / |J[:, i]|``
    (i = vx, vy, yaw): in mode coordinates ``eta_i = q_i^T omega``, ``eta_i' = -decay_i eta_i + gain_i tau_i``
    with the modal torque ``tau_i = q_i^T T``.

    Attributes
    ----------
    gains : ndarray, shape (3,)
        Eigenvalues of ``A_w`` for the modes vx, vy, yaw, rad/s^2 per N m.
    decays : ndarray, shape (3,)
        Friction decay rates ``b/M, b/M, beta/I``, 1/s.
    vectors : ndarray, shape (4, 3)
        Unit mode vectors (columns).
    zero_mode : ndarray, shape (4,)
        The unit vector that spans the null space of ``A_w`` (for the X configuration ``[1, 1, -1, -1] / 2``).
    wheel_matrix : ndarray, shape (4, 4)
        ``A_w`` itself.
    """

    gains: np.ndarray
    decays: np.ndarray
    vectors: np.ndarray
    zero_mode: np.ndarray
    wheel_matrix: np.ndarray


def wheel_modes(model: "MecanumModel") -> WheelModes:
    """The modes of the model's wheel-speed dynamics (see :class:`WheelModes`).

    Raises ValueError if the columns of J are not eigenvectors of ``J diag(1/M, 1/M, 1/I) B`` (true for both
    torque mappings of the X configuration), since the modal design relies on it.
    """
    p = model.params
    J = np.asarray(kinematics.inverse_kinematics_matrix(p), dtype=float)
    B = np.asarray(kinematics.torque_to_wrench_matrix(p), dtype=float)
    inertia = np.array([p.mass, p.mass, p.inertia])
    friction = np.array([p.viscous_friction, p.viscous_friction, p.rotational_friction])
    A_w = J @ np.diag(1.0 / inertia) @ B
    Q = J / np.linalg.norm(J, axis=0)
    gains = np.einsum("ij,ik,kj->j", Q, A_w, Q)
    if not np.allclose(A_w @ Q, Q * gains, rtol=1e-9, atol=1e-9 * np.max(np.abs(A_w))):
        raise ValueError("the columns of J are not eigenvectors of J diag(1/M, 1/M, 1/I) B: no modal design")
    _, _, vt = np.linalg.svd(J.T)
    zero = vt[-1]
    zero = zero * np.sign(zero[np.argmax(np.abs(zero))])
    return WheelModes(
        gains=gains, decays=friction / inertia, vectors=Q, zero_mode=zero, wheel_matrix=A_w
    )


# -- gains --------------------------------------------------------------------------------------------------------
def _positive_triple(name: str, value: Any, allow_zero: bool) -> tuple[float, float, float]:
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (3,))
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be 3 numbers (modes vx, vy, yaw) or one") from None
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}={value!r} must be finite and {bound}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _scalar(name: str, value: Any, allow_zero: bool = True, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}={value!r} must be a real number")
    v = float(value)
    ok = (v >= 0 if allow_zero else v > 0) and (math.isfinite(v) or (allow_inf and v == math.inf))
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}={value!r} must be {bound}" + (" (inf allowed)" if allow_inf else " and finite"))
    return v


@dataclasses.dataclass(frozen=True)
class PIGains:
    """The gains of the cascade, validated (finite and non-negative; ``accel_limit`` may be inf).

    Parameters
    ----------
    wheel_kp : 3 floats (or one)
        Modal proportional gains of the wheel PIs for the modes vx, vy, yaw, N m per rad/s (> 0).
    wheel_ki : 3 floats (or one)
        Modal integral gains, N m per rad (>= 0).
    tracking_gain : float
        Back-calculation gain, 1/s: the integrator moves by ``tracking_gain * dt`` of the torque the
        saturation removed (at most 1 / dt).
    position_kp : float
        Pose loop: global velocity command per m of position error, 1/s (> 0).
    heading_kp : float
        Pose loop: yaw-rate command per rad of wrapped heading error, 1/s (> 0).
    position_ki, heading_ki : float
        Integral gains of the pose loop, 1/s^2 (used with ``CascadedPI(pose_integral=True)``).
    accel_limit : float
        The position loop's braking acceleration, m/s^2 (``inf``: a purely linear loop). Beyond the distance
        ``accel_limit / position_kp^2`` the velocity correction grows like ``sqrt(2 a |e|)`` instead of
        ``position_kp |e|``, the speed from which the robot can still stop at the reference (the "square-root
        controller" of drives and multicopter position loops): a large initial error is closed at the highest
        speed that does not overshoot, and small errors see the linear gain.
    """

    wheel_kp: tuple[float, float, float]
    wheel_ki: tuple[float, float, float]
    tracking_gain: float
    position_kp: float
    heading_kp: float
    position_ki: float = 0.0
    heading_ki: float = 0.0
    accel_limit: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "wheel_kp", _positive_triple("wheel_kp", self.wheel_kp, allow_zero=False))
        object.__setattr__(self, "wheel_ki", _positive_triple("wheel_ki", self.wheel_ki, allow_zero=True))
        object.__setattr__(self, "tracking_gain", _scalar("tracking_gain", self.tracking_gain))
        object.__setattr__(self, "position_kp", _scalar("position_kp", self.position_kp, allow_zero=False))
        object.__setattr__(self, "heading_kp", _scalar("heading_kp", self.heading_kp, allow_zero=False))
        object.__setattr__(self, "position_ki", _scalar("position_ki", self.position_ki))
        object.__setattr__(self, "heading_ki", _scalar("heading_ki", self.heading_ki))
        object.__setattr__(
            self, "accel_limit", _scalar("accel_limit", self.accel_limit, allow_zero=False, allow_inf=True)
        )

    def replace(self, **changes: Any) -> "PIGains":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The gains as plain Python values."""
        return dataclasses.asdict(self)


def design_wheel_gains(
    model: "MecanumModel", dt: float, bandwidth: float, damping: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Modal wheel PI gains by discrete-time pole placement.

    Each mode (see :class:`WheelModes`) is, over one control period with the torque held,
    ``eta[k+1] = phi eta[k] + gamma tau[k]`` with ``phi = exp(-decay dt)`` and
    ``gamma = gain (1 - phi) / decay`` (exact zero-order-hold discretization). The PI
    ``tau[k] = kp e[k] + z[k]``, ``z[k+1] = z[k] + ki dt e[k]`` gives the closed-loop polynomial
    ``lambda^2 - (1 + phi - gamma kp) lambda + phi - gamma kp + gamma ki dt``; its roots are placed at
    ``exp(s dt)``, s the roots of ``s^2 + 2 damping bandwidth s + bandwidth^2``.

    Parameters
    ----------
    model : MecanumModel
    dt : float
        Control period, s.
    bandwidth : float
        Natural frequency of every mode's closed loop, rad/s.
    damping : float
        Damping ratio (1: critically damped, no overshoot to a small step).

    Returns
    -------
    kp : ndarray, shape (3,)
        N m per rad/s, modes vx, vy, yaw.
    ki : ndarray, shape (3,)
        N m per rad.
    """
    dt = _scalar("dt", dt, allow_zero=False)
    bandwidth = _scalar("bandwidth", bandwidth, allow_zero=False)
    damping = _scalar("damping", damping, allow_zero=False)
    modes = wheel_modes(model)
    phi = np.exp(-modes.decays * dt)
    gamma = modes.gains * (1.0 - phi) / modes.decays
    s = np.roots([1.0, 2.0 * damping * bandwidth, bandwidth**2]).astype(complex)
    z = np.exp(s * dt)
    c1 = float(np.real(-(z[0] + z[1])))
    c0 = float(np.real(z[0] * z[1]))
    kp = (1.0 + phi + c1) / gamma
    ki = (c0 - phi + gamma * kp) / (gamma * dt)
    return kp, ki


#: Wheel-loop bandwidth as a fraction of the control rate's angular frequency 2 pi / dt.
WHEEL_BANDWIDTH_FRACTION = 1.0 / 20.0
#: Ratio of the wheel-loop bandwidth to the pose loop's gain (cascade separation).
CASCADE_SEPARATION = 5.0
#: Fraction of the torque-limited acceleration in the worst direction used by the pose loop to brake.
ACCEL_FRACTION = 1.0


def default_gains(model: "MecanumModel", dt: float = 0.005) -> PIGains:
    """The default gains of the cascade, derived from the model and the control period.

    Method:

    - Wheel loops: per-mode discrete pole placement (:func:`design_wheel_gains`), critically damped
      (damping 1), at the bandwidth ``WHEEL_BANDWIDTH_FRACTION * 2 pi / dt`` (a twentieth of the sampling
      frequency: 63 rad/s at 200 Hz), the same for all three modes, so that a body-velocity error in any
      direction decays alike; the zero mode gets no gain at all.
    - Back-calculation: ``tracking_gain = bandwidth``, a tracking time constant of 1 / bandwidth, about half
      the integral time ``kp / ki`` (the same for the three modes by construction of the pole placement).
      Astrom and Hagglund's ``Tt ~ Ti`` resets a little too slowly here: after a long acceleration at the
      torque limit the wheel speeds overshoot their (limited) command by about 0.7 rad/s.
    - Pose loop: ``position_kp = heading_kp = bandwidth / CASCADE_SEPARATION`` (the outer loop five times
      slower than the inner one, which then looks like a unit gain to it): 12.6 1/s at 200 Hz.
    - ``accel_limit``: ``ACCEL_FRACTION`` (1) times the acceleration the torque limit allows in the worst
      direction of translation, ``Tmax / max_phi max_i |B^+ [cos phi, sin phi, 0]|_i / M`` (the diagonal,
      where two wheels push: 2.83 m/s^2 for the reference robot), so that the square-root law brakes with
      an acceleration the wheels can give in any direction; the torque left over serves the heading loop and
      the wheel PIs.
    - Pose integral gains: ``(position_kp / 4)^2``, which puts the error poles of an ideal inner loop at
      about -0.07 and -0.93 times ``position_kp`` (a slow integral mode that leaves the proportional response
      almost as it was); used only with ``pose_integral=True``.

    Parameters
    ----------
    model : MecanumModel
    dt : float
        Control period, s.
    """
    dt = _scalar("dt", dt, allow_zero=False)
    bandwidth = WHEEL_BANDWIDTH_FRACTION * _TWO_PI / dt
    kp, ki = design_wheel_gains(model, dt, bandwidth, damping=1.0)
    tracking = min(bandwidth, 1.0 / dt)
    k_pose = bandwidth / CASCADE_SEPARATION
    return PIGains(
        wheel_kp=tuple(kp),
        wheel_ki=tuple(ki),
        tracking_gain=tracking,
        position_kp=k_pose,
        heading_kp=k_pose,
        position_ki=(k_pose / 4.0) ** 2,
        heading_ki=(k_pose / 4.0) ** 2,
        accel_limit=ACCEL_FRACTION * _diagonal_acceleration(model),
    )


def _diagonal_acceleration(model: "MecanumModel") -> float:
    """The translational acceleration the torque limit allows in every direction, m/s^2.

    A force f needs the (least-norm) torques ``B^+ [f, 0]``; the worst direction (the diagonal, for the X
    configuration) sets ``Tmax / max_phi max_i |B^+ [cos phi, sin phi, 0]|_i / M``.
    """
    p = model.params
    B_pinv = np.linalg.pinv(np.asarray(kinematics.torque_to_wrench_matrix(p), dtype=float))
    phis = np.linspace(0.0, _TWO_PI, 361)
    forces = np.stack([np.cos(phis), np.sin(phis), np.zeros_like(phis)])
    worst = float(np.max(np.abs(B_pinv @ forces)))
    return p.torque_max / worst / p.mass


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
        self.dt = _scalar("dt", dt, allow_zero=False)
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
        if u.max() <= tmax and u.min() >= -tmax:
            return u, False
        if not self._n_is_sign:
            return np.clip(u, -tmax, tmax), True
        n = self._n
        y = u * n  # a shift c n moves each u_i n_i to y_i + c
        y_max, y_min = float(y.max()), float(y.min())
        lo, hi = -tmax - y_min, tmax - y_max
        if lo <= hi:
            c = min(max(0.0, lo), hi)
            return np.clip(u + c * n, -tmax, tmax), False
        c = -0.5 * (y_max + y_min)
        return np.clip(u + c * n, -tmax, tmax), True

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
            peak = max(float(omega_ref.max()), -float(omega_ref.min()))
            if peak > self.wheel_speed_max:
                self.scale = self.wheel_speed_max / peak
                omega_ref *= self.scale
        return omega_ref

    def update(self, v_body: np.ndarray, x: np.ndarray, u_ff: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) N m for the robot-frame velocity command v_body (3,) at the measured state x (6,)."""
        return self.wheel.update(self.wheel_references(v_body), self.J @ x[3:6], u_ff)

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

    def update(self, v_global: np.ndarray, x: np.ndarray, u_ff: np.ndarray | None = None) -> np.ndarray:
        """Torques (4,) N m for the global-frame command v_global (3,) at the measured state x (6,)."""
        return self.robot.update(self.to_body(float(x[2]), v_global), x, u_ff)

    def step(self, t: float, x: np.ndarray, reference: Any) -> ControlOutput:
        """Controller protocol for a global-frame velocity command (see the class)."""
        return _guarded(self, t, x, lambda xx: self.update(_velocity(reference, t, "velocity_global"), xx))


def _velocity(reference: Any, t: float, attribute: str) -> np.ndarray:
    if hasattr(reference, "sample"):
        return np.asarray(getattr(reference.sample(float(t)), attribute), dtype=float)
    if callable(reference):
        return np.asarray(reference(t), dtype=float).reshape(3)
    return np.asarray(reference, dtype=float).reshape(3)


def _guarded(controller: Any, t: float, x: Any, law: Callable[[np.ndarray], np.ndarray]) -> ControlOutput:
    """Run ``law(x)`` with the Controller protocol's guarantees: a non-finite x or any error gives zero torque."""
    start = time.perf_counter()
    try:
        xx = np.asarray(x, dtype=float).reshape(6)
        if not np.isfinite(xx).all():
            return _fallback(start, "invalid measurement")
        u = law(xx)
    except Exception as exc:  # never raise in a control step
        logger.warning("%s step at t=%r failed: %s", type(controller).__name__, t, exc)
        return _fallback(start, f"error: {exc}")
    return _output(start, u, controller.model.params.torque_max)


def _output(start: float, u: np.ndarray, torque_max: float) -> ControlOutput:
    """The step's ControlOutput; the final clamp only acts on torques the saturation did not bound (NaN)."""
    clamped = False
    if not (u.max() <= torque_max and u.min() >= -torque_max):
        u, clamped = clamp_torques(u, torque_max)
    return ControlOutput(u, StepInfo(True, "ok", 0, time.perf_counter() - start, clamped=clamped))


def _fallback(start: float, status: str) -> ControlOutput:
    return ControlOutput(
        np.zeros(4), StepInfo(False, status, 0, time.perf_counter() - start, fallback=True)
    )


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
        self.dt = _scalar("dt", dt, allow_zero=False)
        self.gains = default_gains(model, self.dt) if gains is None else gains
        if not isinstance(self.gains, PIGains):
            raise ValueError(f"gains={gains!r} must be a PIGains")
        self.speed = GlobalSpeedController(model, self.dt, self.gains, anti_windup, limit_wheel_speed)
        self.anti_windup = self.speed.robot.wheel.anti_windup
        self.pose_integral = bool(pose_integral)
        self.feedforward = bool(feedforward)
        self.limit_wheel_speed = bool(limit_wheel_speed)
        # cast: mypy holds that an int is never a numbers.Integral, and would skip the rest of the function
        if isinstance(lookahead, bool) or not isinstance(cast(object, lookahead), numbers.Integral) or lookahead < 1:
            raise ValueError(f"lookahead={lookahead!r} must be an integer >= 1")
        self.lookahead = int(lookahead)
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
        ex = float(pose_ref[0] - x[0])
        ey = float(pose_ref[1] - x[1])
        eth = _wrap(float(pose_ref[2] - x[2]))
        e = math.hypot(ex, ey)
        k = self._kp
        if e > self._d_lin:
            k = math.sqrt(2.0 * self._a * (e - 0.5 * self._d_lin)) / e
        vgx = float(vel_ref[0]) + k * ex
        vgy = float(vel_ref[1]) + k * ey
        w = float(vel_ref[2]) + self._kth * eth
        if self.pose_integral:
            vgx += self._kip * self._int_pos[0]
            vgy += self._kip * self._int_pos[1]
            w += self._kith * self._int_heading
            self._pending = (ex, ey, eth)
        return np.array([vgx, vgy, w])

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        """Controller protocol: the wheel torques (4,) N m to hold over [t, t + dt].

        A non-finite measured state (or any internal error) gives zero torque with ``success=False``,
        ``fallback=True``; the integrators are left untouched.
        """
        start = time.perf_counter()
        try:
            xx = np.asarray(x, dtype=float).reshape(6)
            if not np.isfinite(xx).all():
                return _fallback(start, "invalid measurement")
            pose_ref, vel_ref, u_ff = self.reference_at(float(t), reference)
            v_g = self.command(xx, pose_ref, vel_ref)
            u = self.speed.update(v_g, xx, u_ff)
            if self.pose_integral:
                robot = self.speed.robot
                if robot.scale == 1.0 and not robot.wheel.saturated:
                    ex, ey, eth = self._pending
                    self._int_pos[0] += ex * self.dt
                    self._int_pos[1] += ey * self.dt
                    self._int_heading += eth * self.dt
        except Exception as exc:  # never raise in a control step
            logger.warning("CascadedPI step at t=%r failed: %s", t, exc)
            return _fallback(start, f"error: {exc}")
        return _output(start, u, self._torque_max)


# -- tuning -------------------------------------------------------------------------------------------------------
#: The gains :func:`tune_pi` adjusts by default (the vx and vy modes share one factor, by symmetry).
TUNABLE: tuple[str, ...] = ("wheel_kp", "wheel_ki", "position_kp", "heading_kp")

_TUNABLE_FIELDS: tuple[str, ...] = (
    "wheel_kp",
    "wheel_ki",
    "position_kp",
    "heading_kp",
    "position_ki",
    "heading_ki",
    "accel_limit",
)


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What :func:`tune_pi` found.

    Attributes
    ----------
    gains : PIGains
        The best gains found (the start if nothing better was).
    cost, initial_cost : float
        Training cost of ``gains`` and of the start (see :func:`tune_pi`), m.
    evaluations : int
        Closed-loop runs made.
    success : bool
        The optimizer converged within its budget (the gains are never worse than the start either way).
    message : str
        The optimizer's message.
    training : str
        Name of the training trajectory.
    factors : dict
        The multiplier found for each tuned gain (``wheel_kp`` / ``wheel_ki``: the translation modes,
        ``wheel_kp_yaw`` / ``wheel_ki_yaw``: the yaw mode).
    """

    gains: PIGains
    cost: float
    initial_cost: float
    evaluations: int
    success: bool
    message: str
    training: str
    factors: dict[str, float]


def _same_trajectory(a: "Trajectory", b: "Trajectory", duration: float) -> bool:
    """True if a and b are the same object or give the same poses and velocities over [0, duration]."""
    if a is b:
        return True
    times = np.linspace(0.0, duration, 41)
    sa, sb = a.sample(times), b.sample(times)
    return bool(
        np.allclose(sa.pose, sb.pose, atol=1e-9, rtol=0)
        and np.allclose(sa.velocity_global, sb.velocity_global, atol=1e-9, rtol=0)
    )


def _apply_factors(start: PIGains, names: Sequence[str], log_factors: np.ndarray, dt: float) -> PIGains:
    """start with the named gains multiplied by exp(log_factors) (two factors for each wheel gain)."""
    changes: dict[str, Any] = {}
    i = 0
    for name in names:
        if name in ("wheel_kp", "wheel_ki"):
            f_trans, f_yaw = math.exp(log_factors[i]), math.exp(log_factors[i + 1])
            v = getattr(start, name)
            changes[name] = (v[0] * f_trans, v[1] * f_trans, v[2] * f_yaw)
            i += 2
        else:
            changes[name] = getattr(start, name) * math.exp(log_factors[i])
            i += 1
    return start.replace(**changes)


def tune_pi(
    model: "MecanumModel",
    training: "Trajectory",
    *,
    start: PIGains | None = None,
    dt: float = 0.005,
    duration: float = 6.0,
    x0_offset: Sequence[float] = (0.3, -0.3, 0.2),
    tune: Sequence[str] = TUNABLE,
    evaluation: "Trajectory | Sequence[Trajectory] | None" = None,
    heading_weight: float = 0.2,
    plant: "MecanumModel | None" = None,
    max_evaluations: int = 80,
    max_factor: float = 20.0,
    controller_options: dict[str, Any] | None = None,
) -> TuneResult:
    """Improve the cascade's gains in closed loop on a training trajectory (Nelder-Mead on log-gains).

    The cost of a set of gains is ``rmse_position + heading_weight * rmse_heading`` (m; heading_weight in
    m/rad) of a ``duration``-second :func:`~mecanum_mpc.sim.simulate` run of :class:`CascadedPI` on
    ``training`` from its first pose offset by ``x0_offset`` (at rest), recorded every 0.05 s. scipy's
    Nelder-Mead searches the logarithms of multipliers on the gains named in ``tune`` (each wheel gain has one
    factor for the two translation modes, which the symmetry of the robot makes equal, and one for yaw),
    starting from ``start`` with an initial simplex of factors e^0.5. A run that fails or whose gains are
    invalid costs 1000. The best gains seen are returned, so the result is never worse than the start on
    the training run.

    Never tune on the trajectory you report on: gains tuned on the evaluation trajectory measure the tuner,
    not the controller. ``training`` must differ from every trajectory in ``evaluation`` (default: the
    reference problem's ``trajectory.lemniscate()``); the same object or the same poses and velocities over
    ``[0, duration]`` is a ValueError.

    Parameters
    ----------
    model : MecanumModel
        The controller's model (and the plant unless ``plant`` is given).
    training : Trajectory
        The training trajectory.
    start : PIGains, optional
        Starting gains (default :func:`default_gains` ``(model, dt)``); the tuned ones must be positive.
    dt : float
        Control period, s.
    duration : float
        Length of each training run, s.
    x0_offset : 3 floats
        Initial pose offset from the training trajectory's first pose, [m, m, rad].
    tune : sequence of str
        Gains to adjust: any of ``wheel_kp``, ``wheel_ki``, ``position_kp``, ``heading_kp``,
        ``position_ki``, ``heading_ki``, ``accel_limit`` (the pose integral gains only act with
        ``controller_options={"pose_integral": True}``).
    evaluation : Trajectory or sequence of Trajectory, optional
        The trajectories the tuned gains will be evaluated on.
    heading_weight : float
        m/rad.
    plant : MecanumModel, optional
        The simulated robot (default: ``model``).
    max_evaluations : int
        Budget of closed-loop runs of the optimizer.
    max_factor : float
        No gain moves further than this factor from its start (the search stays where the cascade's
        separation of loop speeds, which the training cost does not see, still holds).
    controller_options : dict, optional
        Further keyword arguments of :class:`CascadedPI` (``anti_windup``, ``feedforward``, ...).

    Returns
    -------
    TuneResult
    """
    from scipy.optimize import minimize

    from .. import trajectory as trajectory_module
    from ..metrics import heading_rmse, position_rmse
    from ..sim import simulate

    if not hasattr(training, "sample") or not hasattr(training, "name"):
        raise ValueError(f"training={training!r} must be a Trajectory")
    duration = _scalar("duration", duration, allow_zero=False)
    dt = _scalar("dt", dt, allow_zero=False)
    heading_weight = _scalar("heading_weight", heading_weight)
    # cast: mypy holds that an int is never a numbers.Integral, and would skip the rest of the function
    if (
        isinstance(max_evaluations, bool)
        or not isinstance(cast(object, max_evaluations), numbers.Integral)
        or max_evaluations < 1
    ):
        raise ValueError(f"max_evaluations={max_evaluations!r} must be an integer >= 1")
    if evaluation is None:
        others: Sequence[Trajectory] = (trajectory_module.lemniscate(),)
    elif hasattr(evaluation, "sample"):
        others = (evaluation,)  # type: ignore[assignment]
    else:
        others = tuple(evaluation)
    for other in others:
        if _same_trajectory(training, other, duration):
            raise ValueError(
                f"training trajectory {training.name!r} is the evaluation trajectory {other.name!r}: tune on "
                "another trajectory (gains tuned on the evaluation trajectory flatter the baseline)"
            )
    names = list(dict.fromkeys(tune))
    if not names:
        raise ValueError("tune names no gains")
    for name in names:
        if name not in _TUNABLE_FIELDS:
            raise ValueError(f"tune entry {name!r} is not one of: {', '.join(_TUNABLE_FIELDS)}")
    start = default_gains(model, dt) if start is None else start
    if not isinstance(start, PIGains):
        raise ValueError(f"start={start!r} must be a PIGains")
    for name in names:
        value = np.asarray(getattr(start, name), dtype=float)
        if np.any(value <= 0) or not np.all(np.isfinite(value)):
            raise ValueError(f"start.{name}={getattr(start, name)!r} must be positive and finite to be tuned")
    options = dict(controller_options or {})
    offset = np.asarray(x0_offset, dtype=float).reshape(3)
    x0 = np.concatenate([np.asarray(training.sample(0.0).pose, dtype=float) + offset, np.zeros(3)])
    record = dt * max(1, round(0.05 / dt))
    n_dims = sum(2 if name in ("wheel_kp", "wheel_ki") else 1 for name in names)
    max_factor = _scalar("max_factor", max_factor, allow_zero=False)
    if max_factor <= 1.0:
        raise ValueError(f"max_factor={max_factor!r} must be > 1")
    log_bound = math.log(max_factor)
    penalty = 1e3
    evaluations = 0
    best: list[Any] = [math.inf, start]

    def cost(log_factors: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        if not np.all(np.abs(log_factors) <= log_bound):
            return penalty
        try:
            gains = _apply_factors(start, names, log_factors, dt)
            ctrl = CascadedPI(model, dt=dt, gains=gains, **options)
            res = simulate(ctrl, training, x0, duration=duration, dt=record, plant=plant, keep_predictions=False)
        except (ValueError, RuntimeError):
            return penalty
        value = float(position_rmse(res) or 0.0) + heading_weight * float(heading_rmse(res) or 0.0)
        if res.failures or not math.isfinite(value):
            return penalty
        if value < best[0]:
            best[0], best[1] = value, gains
        return value

    x_start = np.zeros(n_dims)
    initial_cost = cost(x_start)
    simplex = np.vstack([x_start, x_start + 0.5 * np.eye(n_dims)])
    opt = minimize(
        cost,
        x_start,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "maxfev": int(max_evaluations), "xatol": 1e-2, "fatol": 1e-6},
    )
    gains = best[1]
    factors: dict[str, float] = {}
    for name in names:
        if name in ("wheel_kp", "wheel_ki"):
            factors[name] = getattr(gains, name)[0] / getattr(start, name)[0]
            factors[name + "_yaw"] = getattr(gains, name)[2] / getattr(start, name)[2]
        else:
            factors[name] = getattr(gains, name) / getattr(start, name)
    logger.info("tune_pi on %r: cost %.6g -> %.6g m in %d runs", training.name, initial_cost, best[0], evaluations)
    return TuneResult(
        gains=gains,
        cost=float(best[0]),
        initial_cost=float(initial_cost),
        evaluations=evaluations,
        success=bool(opt.success),
        message=str(opt.message),
        training=training.name,
        factors=factors,
    )
