"""Robot parameters from a run log: multiple shooting on the CasADi model, solved by scipy's trust-region least
squares with CasADi's (sparse) Jacobians, with Gauss-Newton standard errors (docs/identification.md)."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .._util import positive, real
from ..logs import DIFFERENTIATED, VELOCITIES_KEY, RunLog, SensorLog, load_log
from ..model import STATE_NAMES, MecanumModel, ModelVariant
from ..params import RobotParams
from .checks import (FITTABLE, check_fit, check_intervals, check_motion, check_rank, check_rows, check_sampling,
                     dropped_rows, noise_std)
from .problem import Data, Problem, prepare, reduced_sensitivity
from .misfit import NEGLIGIBLE, lag1_correlation, log_scale_errors, segment_robust_covariance, widen
from .record import recorded_robot
from .result import IdentificationResult
from .sensed_fit import identify_sensed
from .start import starting_point

__all__ = ["identify"]

logger = logging.getLogger(__name__)

#: Fits with re-estimated noise weights: the first with the weights of the robust noise estimate, the second
#: with those of the first fit's residuals.
PASSES = 2
#: Residual evaluations a pass may take: a bound known before the fit runs (a pass that reaches it says so).
MAX_EVALUATIONS = 200


def identify(
    log: RunLog | SensorLog | str | Path,
    *,
    variant: ModelVariant | str = "seed",
    fit: Sequence[str] = FITTABLE,
    known: RobotParams | None = None,
    segment: float = 2.0,
    level: float = 0.95,
    counts_per_rev: int | None = None,
) -> IdentificationResult:
    """Fit mass, inertia and frictions (or some of them) to a run log.

    Multiple shooting: the log is cut into segments of about ``segment`` seconds; each segment starts from a
    free state and the model predicts the rest from the logged torques; the fitted parameters (as logarithms,
    so they stay positive) and the segments' initial states minimize the squared prediction errors against
    every measured state, each state weighted by its estimated noise. The measured states are treated as
    noisy outputs, not as exact inputs, so noise on them does not bias the estimate.

    Parameters
    ----------
    log : RunLog, SensorLog, or the path of a CSV or NPZ log (:func:`mecanum_mpc.logs.load_log`)
        A :class:`~mecanum_mpc.logs.SensorLog` (or a file holding sensor streams) is fitted from its streams:
        encoder counts, gyro rates and poses against the sensors' measurement models, the slip cut out, the gyro
        bias a nuisance parameter (docs/identification.md, "From sensor logs"); a run log from its states.
    variant : {"seed", "rigid_body"}
        The model to fit.
    fit : sequence of str, default all of ``FITTABLE``
        The fields to fit (of mass, inertia, viscous_friction, rotational_friction).
    known : RobotParams, optional
        The robot's known values: every field not fitted, and the starting point's scale. By default the robot
        the log records (its ``meta``, see :func:`~mecanum_mpc.identify.record.recorded_robot`), else the
        reference robot ``RobotParams()``, with a logged warning (a wrong wheel radius or half length biases the
        mass and inertia however well the fit looks); ``result.known_from`` says which.
    segment : float, default 2.0
        Segment length, s. Longer segments carry more information per free state; shorter ones tolerate
        disturbances the model lacks.
    level : float in (0, 1), default 0.95
        Confidence level of the intervals.
    counts_per_rev : int, optional
        A sensor log's encoder counts per revolution (default: the one its ``meta["sensors"]`` records).

    Returns
    -------
    IdentificationResult

    Raises
    ------
    ValueError
        A bad log (see :func:`~mecanum_mpc.logs.read_log`), too few rows, a bad option, or a log that cannot
        identify a fitted parameter (no rotation, no translation, a constant speed or yaw rate, effects the
        log does not separate), naming the parameters and why.
    """
    if isinstance(log, (str, Path)):
        log = load_log(log)
    if not isinstance(log, (RunLog, SensorLog)):
        raise ValueError(f"log={log!r} must be a RunLog, a SensorLog or the path of a .csv or .npz log")
    source = log.source or "the log"
    model_variant = ModelVariant.parse(variant)
    names = check_fit(fit)
    known_from = "known"
    if known is None:
        known, known_from = recorded_robot(log), "log"
        if known is None:
            known, known_from = RobotParams(), "reference"
            logger.warning("%s records no robot and known= is not given: the parameters not fitted are the "
                           "reference robot's", source)
    if not isinstance(known, RobotParams):
        raise ValueError(f"known={known!r} must be a RobotParams")
    segment = positive(segment, "segment", "s")
    level = real(level, "level", low=0.0, high=1.0, low_open=True, high_open=True)
    if isinstance(log, SensorLog):
        check_rows(len(log), source)
        check_intervals(log.t, source)
        check_sampling(log.t, known, source)
        return identify_sensed(log, variant=model_variant, fit=names, known=known, known_from=known_from,
                               segment=segment, level=level, counts=counts_per_rev)
    check_rows(len(log), source)
    check_intervals(log.t, source)
    check_sampling(log.t, known, source)
    gaps = dropped_rows(log.t, source)

    data = prepare(log, segment)
    sigma = noise_std(data.y)
    check_motion(data.y, sigma, names, source)
    start = starting_point(data.y, data.u, data.h, known, model_variant, names, sigma)
    problem = Problem(MecanumModel(start, model_variant), data, names, start.to_vector())
    cache = _Cache(problem)
    z = problem.initial()
    # a log of poses: its velocities were differentiated from them, so the fit weighs the poses alone (the model
    # integrates its velocities to poses; the differentiated ones only start the segments)
    observed = np.ones(6, dtype=bool)
    if log.meta.get(VELOCITIES_KEY) == DIFFERENTIATED:
        observed[3:6] = False
    weights = np.where(observed, 1.0 / _floor(sigma, data.y), 0.0)
    _, Js, Jq, _ = cache(z, weights)
    check_rank(reduced_sensitivity(Js, Jq), data.y, sigma, names, source)

    evaluations = 0
    w = weights
    for _ in range(PASSES):
        w = weights
        sol = least_squares(lambda zz, w=w: cache(zz, w)[0], z, jac=lambda zz, w=w: cache.jacobian(zz, w),
                            method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=MAX_EVALUATIONS)
        z, evaluations = sol.x, evaluations + int(sol.nfev)
        stopped = sol.status == 0
        residuals = cache(z, w)[3][: data.n] - data.y
        dof = max(data.n - problem.n_variables / float(np.count_nonzero(observed)), 1.0)
        weights = np.where(observed, 1.0 / _floor(np.sqrt(np.sum(residuals**2, axis=0) / dof), data.y), 0.0)
        logger.info("identification pass: %d evaluations, %s", sol.nfev, sol.message)

    r, Js, Jq, X = cache(z, w)
    sensitivity = reduced_sensitivity(Js, Jq)
    check_rank(sensitivity, data.y, sigma, names, source)
    result = _result(problem, data, z, r, sensitivity, X, known, names, model_variant, level, source, evaluations,
                     known_from, observed)
    if gaps is not None:
        result = dataclasses.replace(result, warnings=(gaps,) + result.warnings)
    if stopped:
        note = (f"the least-squares solver stopped at its limit of {MAX_EVALUATIONS} evaluations before "
                "converging: the values may not be the best fit")
        result = dataclasses.replace(result, warnings=result.warnings + (note,))
    for text in result.warnings:  # the result carries them: the caller says them
        logger.info("%s: %s", source, text)
    return result


class _Cache:
    """The problem's residuals and Jacobian blocks at the last point asked for (the solver asks for the
    residuals and then the Jacobian at the same point)."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self._key: tuple[bytes, bytes] | None = None
        self._value: Any = None

    def __call__(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        key = (np.asarray(z, dtype=float).tobytes(), np.asarray(w, dtype=float).tobytes())
        if key != self._key:
            self._key, self._value = key, self.problem.evaluate(z, w)
        return self._value

    def jacobian(self, z: np.ndarray, w: np.ndarray) -> Any:
        _, Js, Jq, _ = self(z, w)
        return self.problem.jacobian(Js, Jq)


def _floor(sigma: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Noise levels kept away from zero (a noise-free log still has a finite weight per state)."""
    scale = np.maximum(np.max(np.abs(y), axis=0), 1.0)
    return np.maximum(sigma, 1e-9 * scale)


def _result(
    problem: Problem,
    data: Data,
    z: np.ndarray,
    r: np.ndarray,
    sensitivity: np.ndarray,
    X: np.ndarray,
    known: RobotParams,
    fit: tuple[str, ...],
    variant: ModelVariant,
    level: float,
    source: str,
    evaluations: int,
    known_from: str,
    observed: np.ndarray,
) -> IdentificationResult:
    _, q = problem.split(z)
    p = problem.params(q)
    dof = max(int(np.count_nonzero(observed)) * data.n - problem.n_variables, 1)
    s2 = float(r @ r) / dof
    gauss_newton = s2 * np.linalg.inv(sensitivity.T @ sensitivity)
    robust = segment_robust_covariance(sensitivity, r, data.segments)
    covariance, factor = widen(gauss_newton, robust, data.segments)
    se_log = np.sqrt(np.diag(covariance))
    predicted = X[: data.n]
    residuals = predicted - data.y
    correlation = np.where(observed, lag1_correlation(residuals, data.length), 0.0)
    warnings = []
    if np.any(factor > 1.0) and float(np.max(se_log)) > NEGLIGIBLE:
        worst = int(np.argmax(factor))
        states = ", ".join(f"{STATE_NAMES[i]} {correlation[i]:.2f}" for i in np.argsort(-np.abs(correlation))[:2])
        warnings.append(
            f"the residuals are not white noise of a right model (lag-1 autocorrelation {states}): the segments "
            f"disagree more than their noise explains, so the intervals are widened (up to {factor[worst]:.3g} "
            f"times, {fit[worst]}); look for what the model lacks (see the figure)")
    values = {name: float(p[j]) for name, j in zip(fit, problem.index)}
    standard_error, interval = log_scale_errors(values, se_log, factor, level, data.segments)
    params = known.replace(**values)
    one_step = problem.one_step(q) - data.y[1:]
    return IdentificationResult(
        params=params,
        fitted=fit,
        variant=variant.value,
        standard_error=standard_error,
        interval=interval,
        level=level,
        covariance=covariance,
        rms_one_step=np.sqrt(np.mean(one_step**2, axis=0)),
        rms_fit=np.sqrt(np.mean(residuals**2, axis=0)),
        singular_values=np.linalg.svd(sensitivity, compute_uv=False),
        t=data.t,
        measured=data.y,
        predicted=predicted,
        segment_starts=data.starts,
        source=source,
        iterations=evaluations,
        known_from=known_from,
        widened={n: float(f) for n, f in zip(fit, factor)},
        residual_correlation=correlation,
        poses_only=not bool(np.all(observed)),
        warnings=tuple(warnings),
    )
