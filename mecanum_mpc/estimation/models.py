"""The estimators' models, derived from the symbolic robot model: the augmented process (the controllers' RK4
step plus a gyro bias and, optionally, a disturbance wrench) and each sensor's measurement function.

Augmented state ``z = [X, Y, theta, vx, vy, omega, b, phi1..phi4, (dFx, dFy, dT), (s1..s4)]``: the robot's
state, the gyro bias (rad/s, a random walk), the four wheel angles (rad, turning at the model's wheel speeds: what
the encoders count), the optional global-frame wrench (N, N, N m, a random walk) that the model's disturbed
dynamics take, and the optional wheel slip speeds (rad/s: each wheel turns at its rolling speed plus its slip, which
decays as the rollers regrip).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from ..model import MecanumModel

__all__ = ["StateLayout", "process_step", "encoder_model", "gyro_model", "pose_model", "slip_direction"]


class StateLayout:
    """Where each quantity sits in the augmented state."""

    bias = 6
    angles = slice(7, 11)

    def __init__(self, disturbance: bool, slip: bool = False) -> None:
        self.disturbance = bool(disturbance)
        self.slip = bool(slip)
        base = 14 if disturbance else 11
        #: The slip speeds' place (None without them).
        self.slips: slice | None = slice(base, base + 4) if self.slip else None
        self.nz = base + (4 if self.slip else 0)
        self.names: tuple[str, ...] = ("X", "Y", "theta", "vx", "vy", "omega", "gyro_bias", "phi1", "phi2", "phi3",
                                       "phi4") + (("dFx", "dFy", "dT") if disturbance else ())
        self.names += ("s1", "s2", "s3", "s4") if self.slip else ()

    def wrench(self, z: Any) -> Any:
        return z[11:14] if self.disturbance else ca.DM.zeros(3)


def process_step(model: MecanumModel, layout: StateLayout, regrip_time: float = math.inf
                 ) -> tuple[Any, Any, Any, Any]:
    """The symbols (z, u, h) and the discrete process ``z_next`` over h s with u (4,) held: one RK4 step of the
    model's dynamics (the controllers' discretization: its robot-state part is ``model.discretize``'s) with the
    wheel angles integrating the wheel speeds (plus the slip speeds, which decay with ``regrip_time`` s; inf:
    they are constant), the bias and wrench constant."""
    z, u, h = ca.SX.sym("z", layout.nz), ca.SX.sym("u", 4), ca.SX.sym("h")
    p = model.p_nominal

    def f(zz: Any) -> Any:
        x = zz[0:6]
        xdot = model.dynamics_disturbed(x, u, p, layout.wrench(zz))
        wheels = model.wheel_speeds(x)
        parts: list[Any] = [xdot, 0, wheels]
        if layout.disturbance:
            parts.append(ca.DM.zeros(3))
        if layout.slips is not None:
            slip = zz[layout.slips]
            parts[2] = wheels + slip
            parts.append(-slip / regrip_time if math.isfinite(regrip_time) else ca.DM.zeros(4))
        return ca.vertcat(*parts)

    k1 = f(z)
    k2 = f(z + h / 2 * k1)
    k3 = f(z + h / 2 * k2)
    k4 = f(z + h * k3)
    return z, u, h, z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def encoder_model(z: Any) -> Any:
    """The wheel angles (4,) rad the encoders count (states integrating the model's wheel speeds)."""
    return z[7:11]


def gyro_model(z: Any) -> Any:
    """The gyro's reading: the yaw rate plus the bias, rad/s."""
    return z[5] + z[6]


def pose_model(z: Any) -> Any:
    """The pose sensor's reading [X, Y, theta]."""
    return z[0:3]


def slip_direction(model: MecanumModel) -> np.ndarray:
    """The unit vector n (4,) with n' J = 0: wheel speeds along it are no body motion, so rolling wheels never
    show them and ``n' omega_measured`` is a slip residual (four wheels for three degrees of freedom)."""
    xs = ca.SX.sym("x", 6)
    J = np.asarray(ca.Function("J", [xs], [ca.jacobian(model.wheel_speeds(xs), xs)])(np.zeros(6)))
    u, _, _ = np.linalg.svd(J[:, 3:6])
    n = u[:, 3]
    return n / np.linalg.norm(n) * (1.0 if n[0] >= 0 else -1.0)
