"""The model's inverse dynamics along a path, in the path coordinate: torques and wheel speeds as functions of
(sdot, sddot) with coefficients that depend on the point of the path (docs/planning.md).

Along a path ``q(s)`` the global velocity is ``q'(s) sdot`` and the acceleration ``q''(s) sdot^2 + q'(s) sddot``;
the least-norm torques that make the model follow them are, exactly,
``u = alpha(s) sddot + beta(s) sdot^2 + gamma(s) sdot`` (inertia and the rotating-frame terms in ``sdot^2``,
viscous friction in ``sdot``), and the wheel speeds are ``(J c)(s) sdot``. The coefficients are derived here
from :class:`~mecanum_mpc.model.MecanumModel`'s symbolic dynamics; nothing re-types the equations.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..kinematics import global_to_local
from ..model import MecanumModel, ModelVariant
from ..params import RobotParams, TorqueMapping
from .paths import PathGeometry

__all__ = ["path_coefficient_function", "normalised_coefficients", "torque_velocity_limit"]

#: Columns of :func:`normalised_coefficients`: alpha (4), beta (4), gamma (4) over the torque limit, then
#: ``(max_i |J c|_i / wheel-speed limit)^2``.
N_COEFFICIENTS = 13


@functools.lru_cache(maxsize=None)
def path_coefficient_function(variant: str, torque_mapping: str) -> ca.Function:
    """``(q, q1, q2, p) -> [alpha; beta; gamma; J c]`` (16,): the least-norm torques of the model along a path,
    ``u = alpha sddot + beta sdot^2 + gamma sdot`` (N m), and its wheel speeds ``(J c) sdot`` (rad/s).

    ``q, q1, q2`` (3 each): the pose ``[X, Y, theta]`` and its first two derivatives in s; ``p`` (8): the
    parameter vector (``RobotParams.to_vector()``). The body velocity ``Rot(theta)^T q1 sdot`` and its time
    derivative (by differentiating the kinematics' rotation) give the state and the acceleration to follow; the
    model's velocity equations are affine in u, and their least-norm solution gives the torques. Built once per
    (variant, torque mapping); raises NotImplementedError if a model breaks the assumed structure.
    """
    model = MecanumModel(RobotParams(torque_mapping=TorqueMapping.parse(torque_mapping)), ModelVariant.parse(variant))
    q, q1, q2 = (ca.SX.sym(name, 3) for name in ("q", "q1", "q2"))
    p = ca.SX.sym("p", model.n_params)
    sd, sdd = ca.SX.sym("sdot"), ca.SX.sym("sddot")
    theta, v_global = ca.SX.sym("theta"), ca.SX.sym("v_global", 3)
    to_body = global_to_local(theta, v_global)
    rotate = ca.Function(
        "to_body", [theta, v_global], [to_body, ca.jacobian(to_body, theta), ca.jacobian(to_body, v_global)]
    )
    vg, ag = q1 * sd, q2 * sd**2 + q1 * sdd
    body, d_theta, d_v = rotate(q[2], vg)
    body_accel = d_theta * vg[2] + d_v @ ag
    x = ca.vertcat(q, body)
    u = ca.SX.sym("u", model.nu)
    velocity_dot = model.symbolic_dynamics(x, u, p)[3:6]
    jac = ca.jacobian(velocity_dot, u)
    if ca.depends_on(jac, ca.vertcat(q, q1, q2, sd, sdd, u)):
        raise NotImplementedError(f"model variant {variant!r}: the velocity equations are not affine in u")
    free = ca.substitute(velocity_dot, u, ca.DM.zeros(model.nu))
    torques = jac.T @ ca.solve(jac @ jac.T, body_accel - free)
    alpha = ca.jacobian(torques, sdd)
    rest = ca.substitute(torques, sdd, ca.DM(0.0))
    gamma = ca.substitute(ca.jacobian(rest, sd), sd, ca.DM(0.0))
    second = ca.jacobian(ca.jacobian(rest, sd), sd)
    wheel = ca.jacobian(model.symbolic_wheel_speeds(x, p), sd)
    if ca.depends_on(ca.vertcat(alpha, second, wheel), ca.vertcat(sd, sdd)):
        raise NotImplementedError(
            f"model variant {variant!r}: the torques are not alpha sddot + beta sdot^2 + gamma sdot"
        )
    return ca.Function(
        "path_coefficients", [q, q1, q2, p], [ca.vertcat(alpha, 0.5 * second, gamma, wheel)],
        ["q", "q1", "q2", "p"], ["coefficients"],
    )


def normalised_coefficients(
    geometry: PathGeometry, s: np.ndarray, params: RobotParams, variant: str, margin: float
) -> np.ndarray:
    """The coefficients at arc lengths s (n,) over the ``(1 - margin)`` limits, shape (n, 13).

    Columns: alpha, beta, gamma (4 each) divided by ``(1 - margin) torque_max``, so that a timing respects the
    torque limit where ``|alpha sddot + beta sdot^2 + gamma sdot| <= 1``; and ``(max_i |J c|_i / ((1 - margin)
    wheel_speed_max))^2``, so that it respects the wheel-speed limit where that times ``sdot^2`` is <= 1.
    """
    function = path_coefficient_function(ModelVariant.parse(variant).value, params.torque_mapping.value)
    q, q1, q2, _ = geometry.evaluate(s)
    n = s.shape[0]
    p = np.tile(params.to_vector()[:, None], n)
    out = np.asarray(function.map(n)(q.T, q1.T, q2.T, p)).T
    wheel = np.max(np.abs(out[:, 12:16]), axis=1) / ((1.0 - margin) * params.wheel_speed_max)
    return np.column_stack([out[:, :12] / ((1.0 - margin) * params.torque_max), wheel**2])


def torque_velocity_limit(c: np.ndarray, iterations: int = 60) -> np.ndarray:
    """The torque limit's velocity curve: per point (normalised coefficients, shape (n, 13)), the largest sdot
    (m/s) for which some sddot keeps every ``|alpha_i sddot + beta_i sdot^2 + gamma_i sdot| <= 1``; inf where
    even 1e6 m/s is allowed. By bisection (in log scale) on sdot."""
    alpha, beta, gamma = c[:, 0:4], c[:, 4:8], c[:, 8:12]
    free = np.abs(alpha) > 1e-12
    safe = np.where(free, alpha, 1.0)

    def feasible(v: np.ndarray) -> np.ndarray:
        rest = beta * (v**2)[:, None] + gamma * v[:, None]
        one, other = (-1.0 - rest) / safe, (1.0 - rest) / safe
        lo = np.where(free, np.minimum(one, other), -np.inf)
        hi = np.where(free, np.maximum(one, other), np.inf)
        fixed_ok = np.all(free | (np.abs(rest) <= 1.0), axis=1)
        return fixed_ok & (np.max(lo, axis=1) <= np.min(hi, axis=1))

    top = np.full(c.shape[0], 1e6)
    unbounded = feasible(top)
    low, high = np.full(c.shape[0], 1e-9), top.copy()
    for _ in range(iterations):
        mid = np.sqrt(low * high)
        ok = feasible(mid)
        low, high = np.where(ok, mid, low), np.where(ok, high, mid)
    return np.where(unbounded, np.inf, low)
