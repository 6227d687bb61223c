"""The symbolic CasADi model of a mecanum-drive robot: dynamics, wheel speeds and discretization.

This is the single source of truth for the controllers, the simulator and the generated C code.
"""

from __future__ import annotations

import hashlib
import json
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from . import kinematics
from ._util import Choice, integer, positive
from .params import NUMERIC_FIELDS, RobotParams

__all__ = ["MecanumModel", "ModelVariant", "STATE_NAMES", "STATE_UNITS", "INPUT_NAMES", "INPUT_UNITS"]

STATE_NAMES: tuple[str, ...] = ("X", "Y", "theta", "vx", "vy", "omega")
STATE_UNITS: tuple[str, ...] = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES: tuple[str, ...] = ("T1", "T2", "T3", "T4")
INPUT_UNITS: tuple[str, ...] = ("N m",) * 4


class ModelVariant(Choice, option="variant"):
    """``SEED``: the document's equations. ``RIGID_BODY``: plus the rotating-frame terms
    ``+omega vy`` (to vx') and ``-omega vx`` (to vy') of a rigid body whose velocity is written in
    its own frame."""

    SEED = "seed"
    RIGID_BODY = "rigid_body"



class _Method(Choice, option="method"):
    RK4 = "rk4"
    EULER = "euler"


class MecanumModel:
    """Continuous-time model of a mecanum-drive robot.

    State ``x = [X, Y, theta, vx, vy, omega]``: the pose in the global frame (m, m, rad) and the
    velocity in the robot frame (m/s, m/s, rad/s). Input ``u = [T1, T2, T3, T4]``: wheel torques, N m.

    ``X' = Rot(theta) [vx, vy]``, ``theta' = omega``, ``vx' = (-b vx + Fx)/M``,
    ``vy' = (-b vy + Fy)/M``, ``omega' = (-beta omega + T)/I`` with ``[Fx, Fy, T] = B u``
    (:func:`~mecanum_mpc.kinematics.torque_to_wrench_matrix`); variant ``"rigid_body"`` adds
    ``+omega vy`` to vx' and ``-omega vx`` to vy'.

    Parameters
    ----------
    params : RobotParams, optional
        The robot (default: the reference robot).
    variant : {"seed", "rigid_body"}

    Attributes
    ----------
    dynamics : casadi.Function
        (x (6), u (4)) -> x' (6), parameters baked in.
    dynamics_parametric : casadi.Function
        (x, u, p (8)) -> x', p in the order of ``RobotParams.to_vector()``.
    dynamics_disturbed : casadi.Function
        (x, u, p, d (3)) -> x' with an external wrench d = [Fx, Fy, T] in the *global* frame (N, N, N m).
    wheel_speeds : casadi.Function
        x -> omega (4), rad/s (the inverse kinematics applied to the body velocity).
    wheel_speeds_parametric : casadi.Function
        (x, p) -> omega (4).
    """

    nx = 6
    nu = 4
    n_params = len(NUMERIC_FIELDS)
    state_names = STATE_NAMES
    state_units = STATE_UNITS
    input_names = INPUT_NAMES
    input_units = INPUT_UNITS

    def __init__(self, params: RobotParams | None = None, variant: ModelVariant | str = "seed") -> None:
        if params is None:
            params = RobotParams()
        if not isinstance(params, RobotParams):
            raise ValueError(f"params={params!r} must be a RobotParams")
        self.params = params
        self.variant = ModelVariant.parse(variant)

        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        p = ca.SX.sym("p", self.n_params)
        d = ca.SX.sym("d", 3)
        self._x, self._u, self._p, self._d = x, u, p, d
        xdot = self.symbolic_dynamics(x, u, p, d)
        p0 = ca.DM(params.to_vector())

        self.dynamics_disturbed = ca.Function(
            "dynamics_disturbed", [x, u, p, d], [xdot], ["x", "u", "p", "d"], ["xdot"]
        )
        xdot_p = ca.substitute(xdot, d, ca.DM.zeros(3))
        self.dynamics_parametric = ca.Function("dynamics_parametric", [x, u, p], [xdot_p], ["x", "u", "p"], ["xdot"])
        self.dynamics = ca.Function("dynamics", [x, u], [ca.substitute(xdot_p, p, p0)], ["x", "u"], ["xdot"])
        w = self.symbolic_wheel_speeds(x, p)
        self.wheel_speeds_parametric = ca.Function("wheel_speeds_parametric", [x, p], [w], ["x", "p"], ["omega"])
        self.wheel_speeds = ca.Function("wheel_speeds", [x], [ca.substitute(w, p, p0)], ["x"], ["omega"])

    # -- symbolic building blocks --------------------------------------------------------------
    def symbolic_params(self, p: Any) -> SimpleNamespace:
        """The parameter vector as named entries (for kinematics functions on symbols)."""
        ns = SimpleNamespace(**{name: p[i] for i, name in enumerate(NUMERIC_FIELDS)})
        ns.torque_mapping = self.params.torque_mapping
        return ns

    def symbolic_dynamics(self, x: Any, u: Any, p: Any, d: Any = None) -> Any:
        """x' as a CasADi expression of x, u, the parameter vector p and an optional global-frame wrench d."""
        sp = self.symbolic_params(p)
        theta, vx, vy, omega = x[2], x[3], x[4], x[5]
        wrench = kinematics.torque_to_wrench_matrix(sp) @ u
        fx, fy, tz = wrench[0], wrench[1], wrench[2]
        if d is not None:
            d_body = kinematics.global_to_local(theta, d)
            fx, fy, tz = fx + d_body[0], fy + d_body[1], tz + d_body[2]
        pose_dot = kinematics.local_to_global(theta, ca.vertcat(vx, vy, omega))
        vx_dot = (-sp.viscous_friction * vx + fx) / sp.mass
        vy_dot = (-sp.viscous_friction * vy + fy) / sp.mass
        omega_dot = (-sp.rotational_friction * omega + tz) / sp.inertia
        if self.variant is ModelVariant.RIGID_BODY:
            vx_dot = vx_dot + omega * vy
            vy_dot = vy_dot - omega * vx
        return ca.vertcat(pose_dot, vx_dot, vy_dot, omega_dot)

    def symbolic_wheel_speeds(self, x: Any, p: Any) -> Any:
        """Wheel speeds (rad/s) as a CasADi expression of x and p."""
        return kinematics.inverse_kinematics_matrix(self.symbolic_params(p)) @ x[3:6]

    # -- discretization ---------------------------------------------------------------------------
    def discretize(
        self,
        dt: float | None,
        method: str = "rk4",
        steps: int = 1,
        parametric: bool = False,
        disturbance: bool = False,
    ) -> ca.Function:
        """The discrete-time model over one interval dt with the input (and wrench) held constant.

        Parameters
        ----------
        dt : float or None
            Interval, s (> 0). None: the interval is an input ``h`` (s) after all others, for a grid whose
            intervals differ (a robot's log).
        method : {"rk4", "euler"}
            Explicit integrator.
        steps : int
            Integrator steps per interval (>= 1).
        parametric : bool
            If True the function takes the parameter vector p (8) after u; otherwise the model's
            parameters are baked in.
        disturbance : bool
            If True the function takes a global-frame wrench d (3) after u (and p).

        Returns
        -------
        casadi.Function
            ``(x, u[, p][, d][, h]) -> x_next``.
        """
        h_sym = ca.SX.sym("h") if dt is None else None
        interval = h_sym if h_sym is not None else positive(dt, "dt", "s")
        steps = integer(steps, "steps", 1)
        m = _Method.parse(method)
        key = (None if dt is None else float(dt), m, steps, bool(parametric), bool(disturbance))
        cache = self.__dict__.setdefault("_discretized", {})  # build once, call many: a Function is immutable
        if key not in cache:
            cache[key] = self._discretize(interval, h_sym, m, steps, parametric, disturbance)
        return cache[key]

    def _discretize(self, interval: Any, h_sym: Any, m: "_Method", steps: int, parametric: bool,
                    disturbance: bool) -> ca.Function:
        x, u, p, d = self._x, self._u, self._p, self._d

        def f(xx: Any) -> Any:
            return self.symbolic_dynamics(xx, u, p, d if disturbance else None)

        h = interval / steps
        xk = x
        for _ in range(steps):
            if m is _Method.RK4:
                k1 = f(xk)
                k2 = f(xk + h / 2 * k1)
                k3 = f(xk + h / 2 * k2)
                k4 = f(xk + h * k3)
                xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            else:
                xk = xk + h * f(xk)
        inputs, names = [x, u], ["x", "u"]
        if parametric:
            inputs.append(p)
            names.append("p")
        else:
            xk = ca.substitute(xk, p, ca.DM(self.params.to_vector()))
        if disturbance:
            inputs.append(d)
            names.append("d")
        if h_sym is not None:
            inputs.append(h_sym)
            names.append("h")
        return ca.Function(f"F_{m.value}_{int(steps)}", inputs, [xk], names, ["x_next"])

    # -- conveniences ------------------------------------------------------------------------------
    @property
    def p_nominal(self) -> np.ndarray:
        """The model's parameter vector, shape (8,)."""
        return self.params.to_vector()

    def with_params(self, params: RobotParams) -> "MecanumModel":
        """The same variant with other parameters."""
        return MecanumModel(params, self.variant)

    def fingerprint(self) -> str:
        """A short hash of everything that defines the model (parameters, mapping, variant)."""
        data = {name: getattr(self.params, name) for name in NUMERIC_FIELDS}
        data["torque_mapping"] = self.params.torque_mapping.value
        data["variant"] = self.variant.value
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def __repr__(self) -> str:
        return f"MecanumModel({self.params!r}, variant={self.variant.value!r})"
