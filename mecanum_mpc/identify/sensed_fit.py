"""Robot parameters from a sensor log (encoder counts, gyro, pose; no velocities): output-error multiple shooting
on the model with the sensors' measurement models, slip cut out, the gyro bias a nuisance parameter, with the
same uncertainty as the fit on states (docs/identification.md, "From sensor logs")."""

from __future__ import annotations

import dataclasses
import logging
import math
import numpy as np
from scipy.optimize import least_squares

from ..logs import SensorLog
from ..model import MecanumModel, ModelVariant
from ..params import RobotParams
from .checks import check_motion, noise_std, weak_directions
from .misfit import NEGLIGIBLE, log_scale_errors, segment_robust_covariance, widen
from .problem import reduced_sensitivity
from .result import IdentificationResult
from .sensed import SLIP_MARGIN, CHANNELS, SensedData, counts_per_rev, dilate, prepare_sensed, sensed_states
from .sensed_problem import SensedProblem

__all__ = ["identify_sensed"]

logger = logging.getLogger(__name__)

#: Fits with re-estimated noise weights (the first from the streams' own noise estimates).
PASSES = 2
#: Residual evaluations a pass may take.
MAX_EVALUATIONS = 200
#: After the first pass, a pose whose position residual exceeds this many robust standard deviations (the median
#: absolute residual's) is an outlier and is left out.
POSE_OUTLIER_SIGMAS = 5.0
#: After the first pass, an interval with an encoder residual beyond this many quantization standard deviations
#: is slip the slip residual did not show (slip along a body motion: all four wheels at once) and is cut too.
RESIDUAL_SIGMAS = 6.0


class _Cache:
    """Residuals and Jacobian blocks at the last point asked for."""

    def __init__(self, problem: SensedProblem) -> None:
        self.problem = problem
        self._key: tuple[bytes, bytes] | None = None
        self._value: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        key = (np.asarray(z, dtype=float).tobytes(), np.asarray(w, dtype=float).tobytes())
        if key != self._key or self._value is None:
            self._key, self._value = key, self.problem.evaluate(z, w)
        return self._value

    def jacobian(self, z: np.ndarray, w: np.ndarray) -> object:
        _, Js, Jg, _ = self(z, w)
        return self.problem.jacobian(Js, Jg)


def _encoder_outliers(problem: SensedProblem, r: np.ndarray, w: np.ndarray, limit: float) -> np.ndarray:
    """The control intervals (n - 1,) bool whose encoder residuals (unweighted, rad) exceed ``limit``."""
    data = problem.data
    ri = problem.rows // data.length
    raw = np.abs(r.reshape(data.segments, data.length, ri) / w[problem.channel[:ri]])
    bad = np.any((raw > limit) & (problem.channel[:ri] == 0), axis=2)
    out = np.zeros(data.t.shape[0] - 1, dtype=bool)
    for j, (a, n) in enumerate(zip(data.starts, data.lengths)):
        out[a:a + n] |= bad[j, :n]
    return out


def _pose_outliers(log: SensorLog, data: SensedData, X: np.ndarray) -> np.ndarray | None:
    """The pose readings (k,) bool that are outliers against the first pass's predictions (the position residual
    beyond :data:`POSE_OUTLIER_SIGMAS` robust standard deviations); None without a pose stream."""
    if "pose" not in data.sensors:
        return None
    tp, pose = np.asarray(log.streams["pose_t"], float), np.asarray(log.streams["pose"], float)
    residual = np.full(tp.shape[0], np.nan)
    for j, (a, n) in enumerate(zip(data.starts, data.lengths)):
        times = data.t[a:a + n + 1]
        inside = (tp >= times[0]) & (tp <= times[-1])
        for c in (0, 1):
            d = np.interp(tp[inside], times, X[j, : n + 1, c]) - pose[inside, c]
            residual[inside] = np.hypot(np.nan_to_num(residual[inside]), d) if c else np.abs(d)
    seen = np.isfinite(residual)
    if np.count_nonzero(seen) < 10:
        return None
    sigma = float(np.median(residual[seen])) / 1.1774  # the median of a 2-D Gaussian error's norm is 1.1774 sigma
    return seen & (residual > POSE_OUTLIER_SIGMAS * max(sigma, 1e-9))


def _first_noise(data: SensedData) -> np.ndarray:
    """The channels' noise to start with: the encoders' quantization ``q / sqrt(12)``, the gyro's and the pose's
    from their second differences (robust: medians)."""
    sigma = np.full(len(CHANNELS), 1.0)
    sigma[0] = data.quantum / math.sqrt(12.0)
    for name, cols in (("gyro", [1]), ("pose", [2, 3, 4])):
        if name in data.sensors:
            M, Y = data.arrays[f"M_{name}"], data.arrays[f"Y_{name}"]
            width = len(cols)
            values = np.array([Y[e * width:(e + 1) * width, c] for c in range(M.shape[1]) for e in range(M.shape[0])
                               if M[e, c] > 0])
            values[:, -1] = np.unwrap(values[:, -1]) if name == "pose" else values[:, -1]
            est = noise_std(values) if values.shape[0] > 3 else np.ones(width)
            sigma[cols] = np.maximum(est, 1e-6)
    return sigma


def identify_sensed(
    log: SensorLog,
    *,
    variant: ModelVariant,
    fit: tuple[str, ...],
    known: RobotParams,
    known_from: str,
    segment: float,
    level: float,
    counts: int | None = None,
) -> IdentificationResult:
    """Fit ``fit`` to a sensor log (see :func:`~mecanum_mpc.identify.identify`, which checks the options).

    The wheels' slip is found from the encoders alone (:func:`~.sensed.slip_intervals`) and those intervals are
    cut out: while a wheel slips the body gets less than the logged torque, so no sensor's record of them fits
    the model. Each remaining stretch is cut into segments from free states; the residuals are every encoder
    angle, gyro rate and pose (at the time it was taken) against the model's prediction, each channel weighted
    by its noise (re-estimated from the first pass's residuals). After the first pass, intervals with encoder
    residuals beyond the quantization's (slip the slip residual cannot see) and outlying poses are left out too.
    """
    source = log.source or "the sensor log"
    quantum = 2.0 * math.pi / counts_per_rev(log, counts)
    model = MecanumModel(known, variant)
    data = prepare_sensed(log, model, segment, quantum)
    used = data.used
    y = sensed_states(log, data.t[used], quantum, known)[:, :6]
    check_motion(y, noise_std(y), fit, source)
    problem = SensedProblem(model, data, fit, known.to_vector())
    z = problem.initial()
    sigma = _first_noise(data)
    if not problem.has_pose:
        sigma[2:] = 1.0
    nq = len(fit)
    evaluations, stopped, pose_outliers = 0, False, 0
    for rescreen in range(PASSES):
        cache = _Cache(problem)
        valid = problem.valid
        channel = np.tile(problem.channel, data.segments)
        w = 1.0 / sigma
        sol = least_squares(lambda zz, w=w: cache(zz, w)[0], z, jac=lambda zz, w=w: cache.jacobian(zz, w),
                            method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=MAX_EVALUATIONS)
        z, evaluations, stopped = sol.x, evaluations + int(sol.nfev), sol.status == 0
        r = cache(z, w)[0]
        raw = r / w[channel]
        for c in range(len(CHANNELS)):
            rows = valid & (channel == c)
            if np.any(rows):
                sigma[c] = max(float(np.sqrt(np.mean(raw[rows] ** 2))), 1e-9)
        logger.info("sensor identification pass: %d evaluations, %s", sol.nfev, sol.message)
        if rescreen == 0:
            flagged = _encoder_outliers(problem, r, w, RESIDUAL_SIGMAS * data.quantum / math.sqrt(12.0))
            outliers = _pose_outliers(log, data, cache(z, w)[3])
            pose_outliers = 0 if outliers is None else int(np.count_nonzero(outliers))
            if np.any(flagged) or pose_outliers:
                _, g = problem.split(z)
                data = prepare_sensed(log, model, segment, quantum, also=dilate(flagged, data.t, SLIP_MARGIN),
                                      pose_keep=None if outliers is None else ~outliers)
                problem = SensedProblem(model, data, fit, known.to_vector())
                z = np.concatenate([problem.initial()[:-problem.ng], g])
                sigma[0] = data.quantum / math.sqrt(12.0)
    used = data.used
    y = sensed_states(log, data.t[used], quantum, known)[:, :6]
    valid = problem.valid
    channel = np.tile(problem.channel, data.segments)
    w = 1.0 / sigma
    r, Js, Jg, X = _Cache(problem)(z, w)
    sensitivity = reduced_sensitivity(Js, Jg)
    names = list(fit) + (["gyro_bias"] if problem.has_gyro else [])
    weak = weak_directions(sensitivity)
    if weak:
        involved = sorted({names[int(i)] for _, d in weak for i in np.flatnonzero(np.abs(d) > 0.3)},
                          key=names.index)
        raise ValueError(f"{', '.join(involved)} cannot be identified from {source}: the sensor log does not separate "
                         f"their effects (the scaled sensitivity's smallest singular value is "
                         f"{min(v for v, _ in weak):.2g}); excite the robot more, or fit fewer parameters")
    dof = max(int(np.count_nonzero(valid)) - problem.n_variables, 1)
    s2 = float(r @ r) / dof
    gauss_newton = s2 * np.linalg.inv(sensitivity.T @ sensitivity)
    robust = segment_robust_covariance(sensitivity, r, data.segments)
    covariance, factor = widen(gauss_newton, robust, data.segments)
    _, g = problem.split(z)
    p = problem.params(g)
    values = {name: float(p[j]) for name, j in zip(fit, problem.index)}
    se_all = np.sqrt(np.diag(covariance))
    se_log = se_all[:nq]
    standard_error, interval = log_scale_errors(values, se_log, factor[:nq], level, data.segments)
    warnings = []
    slip = float(np.mean(data.slipping))
    if slip > 0:
        warnings.append(f"the wheels slip in {slip:.0%} of the log (the encoders' slip residual): those intervals "
                        "are left out of the fit")
    if pose_outliers:
        warnings.append(f"{pose_outliers} pose reading(s) left out as outliers (position residual beyond "
                        f"{POSE_OUTLIER_SIGMAS:g} robust standard deviations of the first pass)")
    if np.any(factor[:nq] > 1.0) and float(np.max(se_log)) > NEGLIGIBLE:
        worst = int(np.argmax(factor[:nq]))
        warnings.append(f"the segments disagree more than the sensors' noise explains, so the intervals are widened "
                        f"(up to {factor[worst]:.3g} times, {fit[worst]}): the model lacks something (missed slip?)")
    if stopped:
        warnings.append(f"the least-squares solver stopped at its limit of {MAX_EVALUATIONS} evaluations before "
                        "converging: the values may not be the best fit")
    predicted = np.concatenate([X[j, : n + 1, :6] for j, n in enumerate(data.lengths)])
    residual_rms = {CHANNELS[c]: float(sigma[c]) for c in range(len(CHANNELS))
                    if np.any(valid & (channel == c))}
    sensed = {
        "sensors": list(data.sensors),
        "slip_fraction": slip,
        "samples": {name: int(np.count_nonzero(data.arrays[f"M_{name}"])) for name in data.sensors},
        "rms": residual_rms,
        "counts_per_rev": int(round(2.0 * math.pi / quantum)),
        "pose_outliers": pose_outliers,
    }
    if problem.has_gyro:
        sensed["gyro_bias"] = float(g[nq])
        sensed["gyro_bias_standard_error"] = float(se_all[nq])
    params = known.replace(**values)
    result = IdentificationResult(
        params=params,
        fitted=fit,
        variant=variant.value,
        standard_error=standard_error,
        interval=interval,
        level=level,
        covariance=covariance[:nq, :nq],
        rms_one_step=np.full(6, np.nan),
        rms_fit=np.sqrt(np.mean((predicted - y) ** 2, axis=0)),
        singular_values=np.linalg.svd(sensitivity, compute_uv=False),
        t=data.t[used],
        measured=y,
        predicted=predicted,
        segment_starts=np.concatenate([[0], np.cumsum(data.lengths + 1)[:-1]]).astype(int),
        source=source,
        iterations=evaluations,
        known_from=known_from,
        widened={n: float(f) for n, f in zip(fit, factor[:nq])},
        residual_correlation=np.zeros(6),
        warnings=tuple(warnings),
        sensed=sensed,
    )
    for text in result.warnings:
        logger.info("%s: %s", source, text)
    return result

