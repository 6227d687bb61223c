"""Online parameter estimation: recursive least squares on the parameters the velocity dynamics are linear in,
and a wrapper that adapts any controller with ``set_params`` (docs/identification.md explains both)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol

import casadi as ca
import numpy as np

from ..._util import integer, positive, real
from ...model import MecanumModel
from ...params import NUMERIC_FIELDS, RobotParams
from ..base import ControlOutput
from ._casadi import bind

if TYPE_CHECKING:
    from ...trajectory import Trajectory

__all__ = ["ParameterEstimator", "Adaptive", "ESTIMATED", "resolve_estimator"]

#: The physical parameters the estimator adapts, in the order of its linear parameters
#: ``theta = [1/M, b/M, 1/I, beta/I]``.
ESTIMATED: tuple[str, ...] = ("mass", "viscous_friction", "inertia", "rotational_friction")
_GROUPS = ((0, 1), (2, 3))  # (1/M, b/M) and (1/I, beta/I): a mass-like and a friction-like entry each
_NAMES = (("mass", "viscous_friction"), ("inertia", "rotational_friction"))


def _theta(values: Mapping[str, float]) -> np.ndarray:
    """The linear parameters [1/M, b/M, 1/I, beta/I] of physical ones."""
    m, b, i, beta = (float(values[name]) for name in ESTIMATED)
    return np.array([1.0 / m, b / m, 1.0 / i, beta / i])


def _regression(model: MecanumModel) -> ca.Function:
    """(x_a (6), x_b (6), u (4), h) -> (y (3), Phi (3, 4)): the trapezoidal regression rows ``y = Phi theta`` of
    one period h from state x_a to state x_b under the torques u.

    Built from the model's own dynamics with the parameter vector written in terms of theta: the velocity rows
    are affine in theta, ``v' = f0 + Phi theta``, so the Jacobian at any theta is Phi, and f0 (the rotating-frame
    terms, zero for "seed") is the rest.
    """
    x, u, th = ca.SX.sym("x", 6), ca.SX.sym("u", 4), ca.SX.sym("theta", 4)
    fields = dict(zip(NUMERIC_FIELDS, [ca.SX(v) for v in model.params.to_vector()]))
    fields.update(mass=1 / th[0], viscous_friction=th[1] / th[0], inertia=1 / th[2], rotational_friction=th[3] / th[2])
    p = ca.vertcat(*[fields[name] for name in NUMERIC_FIELDS])
    vdot = model.symbolic_dynamics(x, u, p)[3:6]
    nominal = ca.DM(_theta(dataclasses.asdict(model.params)))
    phi = ca.substitute(ca.jacobian(vdot, th), th, nominal)
    f0 = ca.substitute(vdot, th, nominal) - ca.mtimes(phi, nominal)
    affine = ca.Function("rls_affine", [x, u], [f0, phi])
    xa, xb, h = ca.SX.sym("x_a", 6), ca.SX.sym("x_b", 6), ca.SX.sym("h")
    f0a, phia = affine(xa, u)
    f0b, phib = affine(xb, u)
    y = xb[3:6] - xa[3:6] - h / 2 * (f0a + f0b)
    return ca.Function("rls_regression", [xa, xb, u, h], [y, ca.densify(h / 2 * (phia + phib))],
                       ["x_a", "x_b", "u", "h"], ["y", "Phi"])


class ParameterEstimator:
    """Recursive least squares with forgetting on ``theta = [1/M, b/M, 1/I, beta/I]``.

    The velocity dynamics are affine in theta, ``v' = f0(x, u) + Phi(x, u) theta`` (f0: the rotating-frame terms
    of ``variant="rigid_body"``, which are known). Over one period h with the torques held, the trapezoidal rule
    gives one regression row per velocity, ``v_{k+1} - v_k - h (f0_k + f0_{k+1})/2 = h (Phi_k + Phi_{k+1})/2
    theta``, from two consecutive measured states and the torques applied between them, its regressor times
    Tustin's factor ``tanh(a h / 2) / (a h / 2)`` (a = b/M or beta/I at the estimate), which makes the seed model's
    rows exact; ``window`` consecutive periods are summed into one row. Each row is scaled by its assumed noise; a
    row whose innovation exceeds ``gate`` predicted standard deviations counts with its Huber weight (a spike
    moves the estimate a bounded amount); a row whose regressor carries less than ``min_excitation`` is skipped,
    without forgetting (no covariance wind-up at rest); the covariance never exceeds its prior; and after every
    update the physical parameters are projected into their box, so a bad sample never yields a non-physical
    model. docs/identification.md gives the equations.

    Parameters
    ----------
    model : MecanumModel
        The model assumed (variant, wheel radius, half length, torque mapping); its parameters are the
        starting estimate (and the scale of the box).
    forgetting : float in (0, 1], default 0.995
        lambda per period: an update discounts the past by ``lambda ** periods`` (a memory of about
        1 / (1 - lambda) periods).
    bounds : (low, high) or mapping, default (0.5, 2.0)
        The box on each estimated parameter: factors of the model's values, or a mapping from some of
        ``ESTIMATED`` to absolute (low, high) pairs (the others keep the factors (0.5, 2.0)).
    prior : float, default 1.0
        Relative standard deviation of the starting estimate (the initial covariance, and its cap).
    noise_std : (3,) floats, default (0.01, 0.01, 0.01)
        Assumed standard deviation of each row's equation error (m/s, m/s, rad/s): about sqrt(2) times the
        velocity measurement noise.
    gate : float, default 3.0
        Innovations beyond this many predicted standard deviations are down-weighted (Huber).
    min_excitation : float, default 1e-4
        Least squared norm of a row's scaled regressor (relative parameter effect over noise) for an update.
    window : int, default 10
        Periods summed into one row. The rows of consecutive periods add up, and the measurement noise of the
        sum telescopes to that of the window's two ends, so a longer window raises the signal over the noise
        and dilutes the correlation between the noise and the torques that a feedback loop creates (which
        biases a one-period regression); the estimate then changes once a window.

    Attributes
    ----------
    model : MecanumModel
    updates : int
        Rows used since :meth:`reset`. ``skipped``: rows without excitation; ``rejected``: samples with a
        non-finite entry or a non-positive interval; ``clipped``: rows down-weighted by the gate.
    """

    def __init__(
        self,
        model: MecanumModel,
        *,
        forgetting: float = 0.995,
        bounds: tuple[float, float] | Mapping[str, tuple[float, float]] = (0.5, 2.0),
        prior: float = 1.0,
        noise_std: tuple[float, float, float] = (0.01, 0.01, 0.01),
        gate: float = 3.0,
        min_excitation: float = 1e-4,
        window: int = 10,
    ) -> None:
        if not isinstance(model, MecanumModel):
            raise ValueError(f"model={model!r} must be a MecanumModel")
        self.model = model
        self.forgetting = real(forgetting, "forgetting", low=0.0, high=1.0, low_open=True)
        self.prior = positive(prior, "prior")
        noise = np.asarray(noise_std, dtype=float)
        if noise.shape != (3,) or not np.all(np.isfinite(noise)) or np.any(noise <= 0):
            raise ValueError(f"noise_std={noise_std!r} must be 3 positive numbers (m/s, m/s, rad/s)")
        self.noise_std = noise
        self.gate = positive(gate, "gate")
        self.min_excitation = real(min_excitation, "min_excitation", low=0.0)
        self.window = integer(window, "window", 1)
        nominal = {name: getattr(model.params, name) for name in ESTIMATED}
        self.low, self.high = self._box(bounds, nominal)
        self._theta_nominal = _theta(nominal)
        # the regression of one period, evaluated in place (build once, call many)
        self._xa, self._xb, self._u, self._h = np.zeros(6), np.zeros(6), np.zeros(4), np.zeros(1)
        self._y, self._phi = np.zeros(3), np.zeros(12)
        self._regress = bind(_regression(model), [self._xa, self._xb, self._u, self._h], [self._y, self._phi])
        self._p0 = np.full(4, self.prior**2)
        self.reset()

    @staticmethod
    def _box(
        bounds: tuple[float, float] | Mapping[str, tuple[float, float]], nominal: dict[str, float]
    ) -> tuple[dict[str, float], dict[str, float]]:
        factors: dict[str, tuple[float, float]] = {name: (0.5, 2.0) for name in ESTIMATED}
        absolute: Mapping[str, tuple[float, float]] = {}
        if isinstance(bounds, Mapping):
            unknown = sorted(set(bounds) - set(ESTIMATED))
            if unknown:
                raise ValueError(f"bounds key {unknown[0]!r} is not one of: {', '.join(ESTIMATED)}")
            absolute = bounds
        else:
            try:
                lo, hi = (float(v) for v in bounds)
            except (TypeError, ValueError):
                raise ValueError(f"bounds={bounds!r} must be (low, high) factors or a mapping of (low, high)") from None
            factors = {name: (lo, hi) for name in ESTIMATED}
        low, high = {}, {}
        for name in ESTIMATED:
            if name in absolute:
                lo, hi = absolute[name]
            else:
                lo, hi = factors[name][0] * nominal[name], factors[name][1] * nominal[name]
            lo, hi = float(lo), float(hi)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= nominal[name] <= hi):
                raise ValueError(
                    f"bounds of {name}: ({lo!r}, {hi!r}) must be finite, positive and contain the model's "
                    f"{nominal[name]!r}"
                )
            low[name], high[name] = lo, hi
        return low, high

    # -- state ------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the model's parameters with the prior covariance; no previous sample."""
        self.rho = np.ones(4)  # theta / theta_nominal
        self.P = np.diag(self._p0)
        self._x_prev: np.ndarray | None = None
        self._sum_y, self._sum_phi, self._periods = np.zeros(3), np.zeros((3, 4)), 0
        self.updates = self.skipped = self.rejected = self.clipped = 0

    @property
    def theta(self) -> np.ndarray:
        """The linear parameters [1/M, b/M, 1/I, beta/I], shape (4,)."""
        return self.rho * self._theta_nominal

    @property
    def estimate(self) -> dict[str, float]:
        """The estimated physical parameters (mass kg, viscous_friction N s/m, inertia kg m^2,
        rotational_friction N m s), always within their box."""
        th = self.theta
        values = {"mass": 1 / th[0], "viscous_friction": th[1] / th[0], "inertia": 1 / th[2],
                  "rotational_friction": th[3] / th[2]}
        # the projection keeps theta in the box; this clip only removes the rounding of the divisions
        return {n: min(max(float(v), self.low[n]), self.high[n]) for n, v in values.items()}

    @property
    def params(self) -> RobotParams:
        """The model's parameters with the estimated ones in place."""
        return self.model.params.replace(**self.estimate)

    # -- the update ---------------------------------------------------------------------------------------------
    def update(self, x: Any, u: Any, dt: float) -> bool:
        """Take the measured state x (6,) and the torques u (4,) held since the previous measurement, dt s ago.

        Returns True when the estimate changed. A sample with a non-finite entry (or dt <= 0) changes nothing
        and is not used as the start of the next one.
        """
        x = np.asarray(x, dtype=float).ravel()
        u = np.asarray(u, dtype=float).ravel()
        prev, self._x_prev = self._x_prev, None
        if prev is None or not (np.all(np.isfinite(x)) and x.shape == (6,)):
            self._sum_y[:], self._sum_phi[:], self._periods = 0.0, 0.0, 0  # a window spans consecutive samples
        try:
            h = float(dt)
        except (TypeError, ValueError):
            h = float("nan")
        if x.shape != (6,) or u.shape != (4,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            self.rejected += 1
            return False
        self._x_prev = x.copy()
        if prev is None:
            return False
        if not (np.isfinite(h) and h > 0):
            self.rejected += 1
            self._sum_y[:], self._sum_phi[:], self._periods = 0.0, 0.0, 0
            return False
        self._xa[:], self._xb[:], self._u[:], self._h[0] = prev, x, u, h
        self._regress[1]()
        # the rows of consecutive periods add up: their measurement noise telescopes to that of the window's ends
        self._sum_y += self._y
        self._sum_phi += self._phi.reshape(3, 4, order="F") * self._tustin(h)[:, None]
        self._periods += 1
        if self._periods < self.window:
            return False
        y = self._sum_y / self.noise_std
        phi = self._sum_phi * self._theta_nominal / self.noise_std[:, None]  # effects of relative changes
        lam = self.forgetting**self._periods
        self._sum_y[:], self._sum_phi[:], self._periods = 0.0, 0.0, 0
        changed = False
        for r in range(3):
            changed |= self._update_row(float(y[r]), phi[r], lam)
        if changed:
            self._project()
        return changed

    def _tustin(self, h: float) -> np.ndarray:
        """The exact factor of each row's regressor, shape (3,): for ``v' = -a v + c`` with c held over h,
        ``v_{k+1} - v_k = h g(a h) (c - a (v_k + v_{k+1}) / 2)`` with ``g(s) = tanh(s/2) / (s/2)``, so the trapezoidal
        rows times g (at the current estimate of a = b/M or beta/I) have no discretization error."""
        th = self.theta
        out = np.empty(3)
        for rows, a in ((slice(0, 2), th[1]), (slice(2, 3), th[3])):
            s = max(float(a) * h, 0.0) / 2.0
            out[rows] = math.tanh(s) / s if s > 1e-8 else 1.0
        return out

    def _update_row(self, y: float, phi: np.ndarray, lam: float) -> bool:
        if float(phi @ phi) < self.min_excitation:
            self.skipped += 1
            return False
        Pphi = self.P @ phi
        spread = float(phi @ Pphi)
        e = y - float(phi @ self.rho)
        limit = self.gate * math.sqrt(1.0 + max(spread, 0.0))  # a covariance that lost positivity by rounding
        weight = 1.0
        if abs(e) > limit:
            # Huber: the row counts with weight limit / |e|, in the estimate and in its covariance alike (a
            # clipped row that shrank the covariance in full would stall the estimate where it stands)
            weight = limit / abs(e)
            self.clipped += 1
        gain = weight * Pphi / (lam + weight * spread)
        self.rho = self.rho + gain * e
        P = (self.P - gain[:, None] * Pphi[None, :]) / lam
        P = 0.5 * (P + P.T)
        # the prior caps the covariance (no wind-up in directions without excitation), by a congruence
        d = np.sqrt(np.minimum(1.0, self._p0 / np.maximum(P.diagonal(), 1e-300)))
        self.P = P * d[:, None] * d[None, :]
        self.updates += 1
        return True

    def _project(self) -> None:
        """Into the box: the mass-like entry first, then the friction-like one at that mass (or inertia)."""
        th = self.theta
        for (i, j), (mass, friction) in zip(_GROUPS, _NAMES):
            lo, hi = 1.0 / self.high[mass], 1.0 / self.low[mass]
            inv = float(th[i]) if math.isfinite(th[i]) else lo
            inv = min(max(inv, lo), hi)
            ratio = float(th[j]) / inv if math.isfinite(th[j]) else self.low[friction]
            th[i], th[j] = inv, min(max(ratio, self.low[friction]), self.high[friction]) * inv
        self.rho = th / self._theta_nominal

    def __repr__(self) -> str:
        return f"ParameterEstimator({self.model!r}, forgetting={self.forgetting!r}, prior={self.prior!r})"


class _SetsParams(Protocol):
    dt: float
    model: MecanumModel

    def reset(self, x0: np.ndarray) -> None: ...

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput: ...

    def set_params(self, params: RobotParams) -> None: ...


def resolve_estimator(estimator: "ParameterEstimator | str | None", model: MecanumModel) -> ParameterEstimator | None:
    """None, ``"rls"`` (a :class:`ParameterEstimator` of ``model`` with its defaults) or an estimator whose
    model has the same variant and fixed parameters as ``model``; ValueError otherwise."""
    if estimator is None:
        return None
    if isinstance(estimator, str):
        if estimator != "rls":
            raise ValueError(f"estimator={estimator!r} is not one of: None, 'rls', a ParameterEstimator")
        return ParameterEstimator(model)
    if not isinstance(estimator, ParameterEstimator):
        raise ValueError(f"estimator={estimator!r} is not one of: None, 'rls', a ParameterEstimator")
    theirs, ours = estimator.model, model
    fixed = [n for n in NUMERIC_FIELDS if n not in ESTIMATED]
    if theirs.variant is not ours.variant or theirs.params.torque_mapping is not ours.params.torque_mapping or any(
        getattr(theirs.params, n) != getattr(ours.params, n) for n in fixed
    ):
        raise ValueError(
            f"the estimator's model {theirs!r} differs from the controller's {ours!r} in more than the estimated "
            f"parameters ({', '.join(ESTIMATED)})"
        )
    return estimator


class Adaptive:
    """Any controller with ``set_params`` (the NMPC, the generated solver), adapted by a parameter estimator.

    Each step first feeds the measurement and the previously applied torques to the estimator, then, when the
    estimate changed, hands the controller the new parameters, then steps it. ``reset`` resets both (the
    controller back to the estimator's starting parameters).

    Parameters
    ----------
    controller : Controller with set_params(RobotParams)
    estimator : "rls" or ParameterEstimator, default "rls"
    """

    def __init__(self, controller: _SetsParams, estimator: ParameterEstimator | str = "rls") -> None:
        if not callable(getattr(controller, "set_params", None)):
            raise ValueError(f"controller={controller!r} has no set_params(params): it cannot be adapted")
        resolved = resolve_estimator(estimator, controller.model)
        assert resolved is not None
        self.inner = controller
        self.estimator = resolved
        self.dt = float(controller.dt)
        self.model = controller.model
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+rls"
        self._u_prev = np.zeros(4)

    def reset(self, x0: np.ndarray) -> None:
        self.estimator.reset()
        self.inner.set_params(self.estimator.params)
        self.inner.reset(x0)
        self._u_prev = np.zeros(4)

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        start = time.perf_counter()
        if self.estimator.update(x, self._u_prev, self.dt):
            self.inner.set_params(self.estimator.params)
        out = self.inner.step(t, x, reference)
        self._u_prev = np.asarray(out.u, dtype=float).copy()
        info = dataclasses.replace(out.info, solve_time_s=time.perf_counter() - start)
        return ControlOutput(out.u, info)
