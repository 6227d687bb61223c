"""Whether the residuals are what the Gauss-Newton covariance assumes (white noise, a model that is right): their
lag-1 autocorrelation, and a covariance robust to both (segments as independent clusters) that widens the
intervals when the log shows the assumption fails (docs/identification.md, "The uncertainty")."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2, norm
from scipy.stats import t as student_t

__all__ = ["lag1_correlation", "segment_robust_covariance", "widen", "log_scale_errors", "WIDEN_LEVEL", "NEGLIGIBLE"]

#: The robust variance is taken when it exceeds the model-based one beyond this quantile of its spread under a
#: right model with white noise (the ratio is then about chi-square with segments - 1 degrees of freedom).
WIDEN_LEVEL = 0.99
#: A relative standard error below this is precise whatever the residuals are: no warning for it.
NEGLIGIBLE = 1e-4


def lag1_correlation(residuals: np.ndarray, length: int) -> np.ndarray:
    """Lag-1 autocorrelation of each column of the residuals (n, k) within segments of ``length`` rows (pairs
    across a segment boundary left out), shape (k,); 0 for white noise, near 1 for a slow misfit."""
    n = residuals.shape[0]
    same = (np.arange(n - 1) + 1) % length != 0
    a, b = residuals[:-1][same], residuals[1:][same]
    num = np.sum(a * b, axis=0)
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def segment_robust_covariance(sensitivity: np.ndarray, r: np.ndarray, segments: int) -> np.ndarray:
    """The sandwich covariance of the log-parameters with each segment a cluster,
    ``G/(G-1) (S'S)^-1 (sum_j S_j' r_j r_j' S_j) (S'S)^-1``, shape (nq, nq).

    Segments are fitted from free starts, so their errors are close to independent even when the residuals within
    one are correlated (filtered noise, a misfit the model cannot follow): this covariance stays honest where the
    Gauss-Newton one, which takes every residual as independent, is too narrow.
    """
    rows = sensitivity.shape[0] // segments
    scores = np.stack([sensitivity[j * rows : (j + 1) * rows].T @ r[j * rows : (j + 1) * rows] for j in range(segments)])
    inv = np.linalg.inv(sensitivity.T @ sensitivity)
    return segments / max(segments - 1, 1) * inv @ (scores.T @ scores) @ inv


def widen(model: np.ndarray, robust: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """(covariance, factor per parameter): the model-based covariance with each standard error raised to the
    robust one where that exceeds it significantly (beyond :data:`WIDEN_LEVEL` of the ratio's spread under a right
    model), else unchanged (factor 1)."""
    ratio = np.diag(robust) / np.diag(model)
    limit = float(chi2.ppf(WIDEN_LEVEL, max(segments - 1, 1)) / max(segments - 1, 1))
    factor = np.where(ratio > limit, np.sqrt(ratio), 1.0)
    return model * np.outer(factor, factor), factor


def log_scale_errors(values: dict[str, float], se_log: np.ndarray, factor: np.ndarray, level: float,
                     segments: int) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """Standard errors and ``level`` intervals of parameters fitted in log scale: ``values`` (name -> value),
    ``se_log`` their log-scale standard errors in the same order, ``factor`` how much each was widened by the
    segments' spread (:func:`widen`). A widened error rests on that spread: its quantile is Student's t with
    segments - 1 degrees of freedom, the others the normal's. The intervals are ``value exp(+-q se)``."""
    zq = np.where(np.asarray(factor) > 1.0, student_t.ppf(0.5 + level / 2.0, max(segments - 1, 1)),
                  norm.ppf(0.5 + level / 2.0))
    standard_error = {n: values[n] * float(e) for n, e in zip(values, se_log)}
    interval = {n: (values[n] * float(np.exp(-q * e)), values[n] * float(np.exp(q * e)))
                for n, e, q in zip(values, se_log, zq)}
    return standard_error, interval
