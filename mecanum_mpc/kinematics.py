"""The document's kinematic matrices and frame rotations, for numpy values and CasADi symbols alike.

Robot frame: x forward, y left. Wheels 1..4 sit at (+L, +L), (+L, -L), (-L, +L), (-L, -L)
(front-left, front-right, rear-left, rear-right) with roller angles
gamma = (-pi/4, +pi/4, +pi/4, -pi/4) (the X configuration). Each wheel obeys the document's
single-wheel relation ``omega_i R = v_ix + v_iy tan(gamma_i)``, where (v_ix, v_iy) is the velocity
of its contact point, ``(vx - theta_dot y_i, vy + theta_dot x_i)``. Stacking the four rows gives
the document's inverse kinematics; its least-squares inverse gives the direct kinematics.

Every function takes a :class:`~mecanum_mpc.params.RobotParams` or any object with the same
attribute names (``wheel_radius``, ``half_length``, ``torque_mapping``), whose values may be
CasADi symbols: the result is then a CasADi matrix of the same type.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import casadi as ca
import numpy as np

from .params import TorqueMapping

__all__ = [
    "X_CONFIGURATION_GAMMAS",
    "wheel_positions",
    "wheel_row",
    "inverse_kinematics_from_wheels",
    "inverse_kinematics_matrix",
    "direct_kinematics_matrix",
    "torque_to_wrench_matrix",
    "rotation",
    "local_to_global",
    "global_to_local",
]

#: Roller angles of wheels 1..4 in the document's X configuration, rad.
X_CONFIGURATION_GAMMAS: tuple[float, float, float, float] = (
    -math.pi / 4,
    math.pi / 4,
    math.pi / 4,
    -math.pi / 4,
)

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def _is_symbolic(*values: Any) -> bool:
    return any(isinstance(v, (ca.SX, ca.MX)) for v in values)


def _matrix(rows: Sequence[Sequence[Any]], symbolic: bool) -> Any:
    if symbolic:
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])
    return np.array([[float(e) for e in row] for row in rows], dtype=float)


def _tan(gamma: Any) -> Any:
    """tan(gamma), exact (+-1) at +-pi/4 so that the X configuration gives the document's integers."""
    if _is_symbolic(gamma):
        return ca.tan(gamma)
    g = float(gamma)
    for quarter, value in ((math.pi / 4, 1.0), (-math.pi / 4, -1.0)):
        if abs(g - quarter) < 1e-15:
            return value
    return math.tan(g)


def wheel_positions(half_length: Any) -> tuple[tuple[Any, Any], ...]:
    """Contact points (x_i, y_i) of wheels 1..4 in the robot frame, m: (+L,+L), (+L,-L), (-L,+L), (-L,-L)."""
    L = half_length
    return ((L, L), (L, -L), (-L, L), (-L, -L))


def wheel_row(gamma: Any, position: tuple[Any, Any], wheel_radius: Any) -> list[Any]:
    """One row of the inverse kinematics, from the single-wheel relation.

    ``omega R = v_x + v_y tan(gamma)`` with the contact-point velocity
    ``(v_x, v_y) = (vx - theta_dot y, vy + theta_dot x)`` gives
    ``omega = [1, tan(gamma), x tan(gamma) - y] / R  @  [vx, vy, theta_dot]``.
    """
    x, y = position
    t = _tan(gamma)
    return [1 / wheel_radius, t / wheel_radius, (x * t - y) / wheel_radius]


def inverse_kinematics_from_wheels(
    wheel_radius: Any,
    gammas: Sequence[Any] = X_CONFIGURATION_GAMMAS,
    positions: Sequence[tuple[Any, Any]] | None = None,
    half_length: Any = None,
) -> Any:
    """The (n_wheels, 3) inverse kinematics assembled from each wheel's relation.

    Give either the wheel ``positions`` or ``half_length`` (then the X-configuration layout).
    """
    if positions is None:
        if half_length is None:
            raise ValueError("give the wheel positions or half_length")
        positions = wheel_positions(half_length)
    if len(gammas) != len(positions):
        raise ValueError(f"{len(gammas)} roller angles for {len(positions)} wheel positions")
    rows = [wheel_row(g, pos, wheel_radius) for g, pos in zip(gammas, positions)]
    flat = [wheel_radius, *gammas, *(c for pos in positions for c in pos)]
    return _matrix(rows, _is_symbolic(*flat))


def inverse_kinematics_matrix(params: Any) -> Any:
    """J, shape (4, 3): wheel speeds omega (rad/s) = J @ [vx, vy, theta_dot] (robot frame).

    ``J = (1/R) [[1, -1, -2L], [1, 1, 2L], [1, 1, -2L], [1, -1, 2L]]`` (the document's matrix).
    """
    return inverse_kinematics_from_wheels(params.wheel_radius, half_length=params.half_length)


def direct_kinematics_matrix(params: Any) -> Any:
    """The least-squares inverse of J, shape (3, 4): [vx, vy, theta_dot] = D @ omega.

    For the X configuration this is the document's
    ``(R/4) [[1, 1, 1, 1], [-1, 1, 1, -1], [-1/(2L), 1/(2L), -1/(2L), 1/(2L)]]``.
    """
    J = inverse_kinematics_matrix(params)
    if _is_symbolic(J):
        return ca.solve(J.T @ J, J.T)
    return np.linalg.solve(J.T @ J, J.T)


def torque_to_wrench_matrix(params: Any) -> Any:
    """B, shape (3, 4): body wrench [Fx (N), Fy (N), T (N m)] = B @ [T1..T4] (N m).

    ``"seed"``: the document's "direct dynamics",
    ``(1/R) [[1, 1, 1, 1], [-1, 1, 1, -1], [-sqrt2 L, sqrt2 L, -sqrt2 L, sqrt2 L]]``: the force rows
    are those of J^T and each wheel's yaw lever arm is its distance from the centre, sqrt(2) L.
    ``"power_consistent"``: ``J^T`` (yaw lever arm 2L), for which the wheels' power
    ``sum(T_i omega_i)`` equals the body's ``Fx vx + Fy vy + T theta_dot``.
    """
    J = inverse_kinematics_matrix(params)
    mapping = TorqueMapping.parse(params.torque_mapping)
    if mapping is TorqueMapping.POWER_CONSISTENT:
        return J.T
    R = params.wheel_radius
    L = params.half_length
    symbolic = _is_symbolic(J, R, L)
    arm = ca.sqrt(2) * L if symbolic else math.sqrt(2.0) * float(L)  # distance of each wheel from the centre
    # each wheel's yaw effect has the sign of its J^T entry x tan(gamma) - y
    signs = [np.sign(x * _tan(g) - y) for g, (x, y) in zip(X_CONFIGURATION_GAMMAS, wheel_positions(1.0))]
    rows = [[J[i, 0] for i in range(4)], [J[i, 1] for i in range(4)], [sg * arm / R for sg in signs]]
    if symbolic:
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])
    return np.array(rows, dtype=float)


# -- frame rotations -------------------------------------------------------------------------
def rotation(theta: Any) -> Any:
    """Rot(theta) = [[cos, -sin], [sin, cos]], shape (2, 2): robot-frame vector -> global frame.

    For an array of n angles, numpy gives shape (n, 2, 2).
    """
    if _is_symbolic(theta):
        c, s = ca.cos(theta), ca.sin(theta)
        return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def _rotate(theta: Any, v: Any, sign: float) -> Any:
    if isinstance(theta, (float, int, np.floating)) and isinstance(v, np.ndarray) and v.shape in ((2,), (3,)):
        # one vector (a control step's case, tested first): plain floats, several times faster than the array path
        c1, s1 = math.cos(theta), math.sin(sign * theta)
        x, y = float(v[0]), float(v[1])
        if v.shape[0] == 2:
            return np.array([c1 * x - s1 * y, s1 * x + c1 * y])
        return np.array([c1 * x - s1 * y, s1 * x + c1 * y, float(v[2])])
    if _is_symbolic(theta, v) or isinstance(v, ca.DM):
        v = ca.vertcat(v) if not isinstance(v, _CASADI_TYPES) else v
        n = v.shape[0]
        if n not in (2, 3) or v.shape[1] != 1:
            raise ValueError(f"vector has shape {v.shape}, expected (2, 1) or (3, 1)")
        c, s = ca.cos(theta), ca.sin(sign * theta)
        out: Any = [c * v[0] - s * v[1], s * v[0] + c * v[1]]  # a list here, an ndarray in the numpy branch
        if n == 3:
            out.append(v[2])
        return ca.vertcat(*out)
    vv = np.asarray(v, dtype=float)
    if vv.shape[-1] not in (2, 3):
        raise ValueError(f"vector has shape {vv.shape}, expected (..., 2) or (..., 3)")
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(sign * th)
    out = vv.copy()
    out[..., 0] = c * vv[..., 0] - s * vv[..., 1]
    out[..., 1] = s * vv[..., 0] + c * vv[..., 1]
    return out


def local_to_global(theta: Any, v: Any) -> Any:
    """Rot(theta) @ v: robot-frame velocity -> global frame. v has shape (2,) or (3,) (theta_dot
    passes through), or (n, 2|3) with theta of shape (n,)."""
    return _rotate(theta, v, 1.0)


def global_to_local(theta: Any, v: Any) -> Any:
    """Rot(theta)^T @ v: global-frame velocity -> robot frame (shapes as :func:`local_to_global`)."""
    return _rotate(theta, v, -1.0)
