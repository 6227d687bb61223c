"""Gains of the cascaded PI+Sat baseline, derived from the model.

The wheel loops are coupled through the body: ``omega' = J diag(1/M, 1/M, 1/I) B T + ...`` has three modes,
the wheel-speed patterns of pure ``vx``, ``vy`` and yaw motion (the columns of J), and a zero mode
``[1, 1, -1, -1]`` that moves nothing (:func:`wheel_modes`). The wheel PIs therefore use *modal* gain matrices
``K = Q diag(k_vx, k_vy, k_yaw) Q^T`` (Q the normalized mode vectors, 4 x 3): each mode gets its own poles, and
neither the proportional nor the integral action ever acts on the zero mode. :func:`default_gains` places
every mode's poles by exact discrete pole placement.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ... import kinematics
from ..._util import nonnegative, positive, real

if TYPE_CHECKING:
    from ...model import MecanumModel

__all__ = [
    "WheelModes",
    "wheel_modes",
    "PIGains",
    "design_wheel_gains",
    "default_gains",
    "WHEEL_BANDWIDTH_FRACTION",
    "CASCADE_SEPARATION",
    "ACCEL_FRACTION",
]

_TWO_PI = 2.0 * math.pi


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
def _mode_triple(name: str, value: Any, allow_zero: bool) -> tuple[float, float, float]:
    """Three modal gains (vx, vy, yaw) from three numbers or one."""
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (3,))
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be 3 numbers (modes vx, vy, yaw) or one") from None
    check = nonnegative if allow_zero else positive
    return (check(float(arr[0]), name), check(float(arr[1]), name), check(float(arr[2]), name))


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
        object.__setattr__(self, "wheel_kp", _mode_triple("wheel_kp", self.wheel_kp, allow_zero=False))
        object.__setattr__(self, "wheel_ki", _mode_triple("wheel_ki", self.wheel_ki, allow_zero=True))
        object.__setattr__(self, "tracking_gain", nonnegative(self.tracking_gain, "tracking_gain"))
        object.__setattr__(self, "position_kp", positive(self.position_kp, "position_kp"))
        object.__setattr__(self, "heading_kp", positive(self.heading_kp, "heading_kp"))
        object.__setattr__(self, "position_ki", nonnegative(self.position_ki, "position_ki"))
        object.__setattr__(self, "heading_ki", nonnegative(self.heading_ki, "heading_ki"))
        object.__setattr__(
            self, "accel_limit", real(self.accel_limit, "accel_limit", low=0.0, low_open=True, allow_inf=True)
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
    dt = positive(dt, "dt", "s")
    bandwidth = positive(bandwidth, "bandwidth", "rad/s")
    damping = positive(damping, "damping")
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
    dt = positive(dt, "dt", "s")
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
