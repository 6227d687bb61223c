"""The simulated robots as their wheels see them: the model with its wheel angles, and a plant whose rollers slip.

The simulator integrates an *augmented* plant state ``xa = [x (6), extra (k), wheel angles (4)]``: the robot's
state, what the plant carries besides it (the slip plant: each wheel's slip speed) and the angle each wheel has
turned, which encoders count. :func:`augmented_step` builds that integrator once, from the plant's symbolic model.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from . import kinematics
from ._util import integer, positive
from .model import MecanumModel
from .params import RobotParams

__all__ = ["SlipPlant", "GRAVITY", "augmented_size", "augmented_step", "initial_augmented", "plant_name",
           "wheel_speeds"]

GRAVITY = 9.81


class SlipPlant:
    """A mecanum robot whose rollers slip when a wheel's torque asks more of the contact than friction holds.

    Each wheel transmits at most the grip torque ``T_grip = mu (M g / 4) R`` (the friction force the normal
    load M g / 4 allows, times the wheel radius); the body moves under the transmitted torques
    ``tau_i = clip(T_i, -T_grip, T_grip)`` (the body model's equations otherwise). The excess torque spins the
    wheel up relative to its contact point: its slip speed ``s_i`` (rad/s) obeys
    ``s_i' = (T_i - tau_i) / I_w - s_i / t_regrip``: it grows while the torque exceeds the grip and decays as the
    rollers regain it. The wheel turns at ``J v + s``, so encoder odometry drifts while a wheel slips. This is a
    phenomenological model (a hard friction limit and a first-order regrip), enough to make slip visible to an
    estimator; it is not a tyre model.

    Parameters
    ----------
    params : RobotParams, optional
    friction_coefficient : float
        mu, the roller-floor friction coefficient (default 0.3: the grip torque 0.37 N m of the reference robot,
        below its torque limit 0.5 N m).
    wheel_inertia : float
        I_w, kg m^2: the wheel's inertia with its gear train's (what the excess torque spins up).
    regrip_time : float
        t_regrip, s.
    body_variant : {"seed", "rigid_body"}
        The body's equations.
    """

    name = "slip"
    n_extra = 4

    def __init__(self, params: RobotParams | None = None, friction_coefficient: float = 0.3,
                 wheel_inertia: float = 2e-3, regrip_time: float = 0.1, body_variant: str = "seed") -> None:
        self.body = MecanumModel(params, body_variant)
        self.params = self.body.params
        self.variant = self.body.variant
        self.friction_coefficient = positive(friction_coefficient, "friction_coefficient")
        self.wheel_inertia = positive(wheel_inertia, "wheel_inertia", "kg m^2")
        self.regrip_time = positive(regrip_time, "regrip_time", "s")

    @property
    def grip_torque(self) -> float:
        """T_grip, N m."""
        p = self.params
        return self.friction_coefficient * p.mass * GRAVITY / 4.0 * p.wheel_radius

    def symbolic(self, xa: Any, u: Any, d: Any) -> Any:
        """xa' for xa = [x, s, wheel angles] (14) under torques u (4) and the global-frame wrench d (3)."""
        x, s = xa[0:6], xa[6:10]
        tg = self.grip_torque
        tau = ca.fmin(ca.fmax(u, -tg), tg)
        xdot = self.body.symbolic_dynamics(x, tau, self.params.to_vector(), d)
        sdot = (u - tau) / self.wheel_inertia - s / self.regrip_time
        J = kinematics.inverse_kinematics_matrix(self.params)
        return ca.vertcat(xdot, sdot, ca.DM(J) @ x[3:6] + s)

    def __repr__(self) -> str:
        return (f"SlipPlant({self.params!r}, friction_coefficient={self.friction_coefficient!r}, "
                f"wheel_inertia={self.wheel_inertia!r}, regrip_time={self.regrip_time!r})")


Plant = MecanumModel | SlipPlant


def plant_name(plant: Plant) -> str:
    """"seed", "rigid_body" or "slip"."""
    return SlipPlant.name if isinstance(plant, SlipPlant) else plant.variant.value


def augmented_size(plant: Plant) -> int:
    """The length of the plant's augmented state: 6 + extra + 4."""
    return 6 + (plant.n_extra if isinstance(plant, SlipPlant) else 0) + 4


def _augmented_dynamics(plant: Plant, xa: Any, u: Any, d: Any) -> Any:
    if isinstance(plant, SlipPlant):
        return plant.symbolic(xa, u, d)
    xdot = plant.symbolic_dynamics(xa[0:6], u, plant.params.to_vector(), d)
    J = kinematics.inverse_kinematics_matrix(plant.params)
    return ca.vertcat(xdot, ca.DM(J) @ xa[3:6])


def augmented_step(plant: Plant, steps: int = 1) -> ca.Function:
    """The plant's augmented state over an interval h with u and d held: ``(xa, u, d, h) -> xa_next``, ``steps``
    RK4 steps (the model's integrator, here on the augmented state)."""
    steps = integer(steps, "steps", 1)
    n = augmented_size(plant)
    xa, u, d, h = ca.SX.sym("xa", n), ca.SX.sym("u", 4), ca.SX.sym("d", 3), ca.SX.sym("h")

    def f(z: Any) -> Any:
        return _augmented_dynamics(plant, z, u, d)

    dt = h / steps
    z = xa
    for _ in range(steps):
        k1 = f(z)
        k2 = f(z + dt / 2 * k1)
        k3 = f(z + dt / 2 * k2)
        k4 = f(z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_step", [xa, u, d, h], [z], ["xa", "u", "d", "h"], ["xa_next"])


def initial_augmented(plant: Plant, x0: np.ndarray) -> np.ndarray:
    """The augmented state of a robot at x0 (6,): no slip, wheel angles 0."""
    out = np.zeros(augmented_size(plant))
    out[:6] = x0
    return out


def wheel_speeds(plant: Plant, xa: np.ndarray) -> np.ndarray:
    """The wheels' speeds (4,) rad/s in the augmented state xa: ``J v`` plus the slip."""
    w = kinematics.inverse_kinematics_matrix(plant.params) @ xa[3:6]
    if isinstance(plant, SlipPlant):
        w = w + xa[6:10]
    return np.asarray(w)

