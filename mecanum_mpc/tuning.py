"""Closed-loop tuning of the PI+Sat baseline's gains on a training trajectory (above the simulator: it runs it)."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import minimize

from . import trajectory as trajectory_module
from ._util import integer, nonnegative, positive
from .control.pi import CascadedPI, PIGains, default_gains
from .metrics import heading_rmse, position_rmse
from .sim import simulate

if TYPE_CHECKING:
    from .model import MecanumModel
    from .trajectory import Trajectory

__all__ = ["TUNABLE", "TuneResult", "tune_pi"]

logger = logging.getLogger(__name__)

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
    if not hasattr(training, "sample") or not hasattr(training, "name"):
        raise ValueError(f"training={training!r} must be a Trajectory")
    duration = positive(duration, "duration", "s")
    dt = positive(dt, "dt", "s")
    heading_weight = nonnegative(heading_weight, "heading_weight", "m/rad")
    max_evaluations = integer(max_evaluations, "max_evaluations", 1)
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
    max_factor = positive(max_factor, "max_factor")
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
