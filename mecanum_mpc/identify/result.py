"""The result of an identification: the fitted parameters with their uncertainty, the residuals, and a figure of
the measured against the predicted velocities."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..model import STATE_NAMES, STATE_UNITS
from ..params import NUMERIC_FIELDS, RobotParams

_UNITS = {"mass": "kg", "inertia": "kg m^2", "viscous_friction": "N s/m", "rotational_friction": "N m s"}


@dataclasses.dataclass(frozen=True, eq=False)
class IdentificationResult:
    """Robot parameters fitted to a log (see :func:`~mecanum_mpc.identify.identify`).

    Attributes
    ----------
    params : RobotParams
        The fitted parameters; the fields not fitted are those of ``known``.
    fitted : tuple of str
        The fitted fields.
    variant : str
        The model variant fitted ("seed" or "rigid_body").
    standard_error : dict of str to float
        Per fitted field, in its unit: ``value * se(log value)`` (the Gauss-Newton covariance of the
        log-parameters with the segment states eliminated, scaled by the residual variance; raised to the
        segment-robust one where the segments disagree more than that explains, see ``widened``).
    interval : dict of str to (float, float)
        Per fitted field, the ``level`` confidence interval ``value * exp(+-z se(log value))`` (positive, and
        asymmetric like the uncertainty of a positive quantity); z is the normal quantile, or Student's t with
        segments - 1 degrees of freedom for a widened error.
    level : float
        The intervals' confidence level.
    covariance : ndarray, shape (n_fit, n_fit)
        Covariance of the log-parameters (relative errors), in the order of ``fitted`` (widened as the errors are).
    rms_one_step, rms_fit : ndarray, shape (6,)
        RMS per state of the one-step prediction error (each measured state to the next) and of the
        multiple-shooting fit (the measured states against the segments' predictions).
    singular_values : ndarray, shape (n_fit,)
        Of the scaled sensitivity matrix at the solution (the rank check).
    t, measured, predicted : ndarray, shapes (n,), (n, 6), (n, 6)
        The log's times and states (heading unwrapped) and the fit's predictions.
    segment_starts : ndarray of int
        Index of each segment's first sample.
    source : str
        Where the log came from.
    iterations : int
        Evaluations of the residuals by the least-squares solver (all passes).
    known_from : {"known", "log", "reference"}
        Where the fields not fitted came from: ``known=``, the log's record of its robot, or the reference robot
        (assumed).
    widened : dict of str to float
        Per fitted field, the factor its standard error was widened by (1: the Gauss-Newton one stands) because
        the segments disagree more than white noise of a right model explains.
    residual_correlation : ndarray, shape (6,)
        Lag-1 autocorrelation of the fit's residuals per state (0 for white noise).
    poses_only : bool
        The log held poses only: its velocities were differentiated from them and the fit weighed the poses
        alone (``rms_fit`` of the velocities is then against the differentiated ones).
    warnings : tuple of str
        What a reader of the numbers should know (widened intervals, the reason).
    sensed : dict
        Empty for a fit on states. For a fit on a sensor log: ``sensors`` (those it held), ``slip_fraction`` (of the
        intervals, left out as slip), ``samples`` per sensor, ``pose_outliers`` (poses left out), ``rms`` per
        residual channel (encoders rad, gyro rad/s, pose_x, pose_y m, pose_theta rad: the noise the second pass
        weighed), ``gyro_bias`` (rad/s) and its standard error. ``measured`` then holds the states as the sensors
        show them (the pose interpolated, the velocities of encoder odometry) and ``rms_one_step`` is NaN (there is
        no measured state to step from).
    """

    params: RobotParams
    fitted: tuple[str, ...]
    variant: str
    standard_error: dict[str, float]
    interval: dict[str, tuple[float, float]]
    level: float
    covariance: np.ndarray
    rms_one_step: np.ndarray
    rms_fit: np.ndarray
    singular_values: np.ndarray
    t: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    segment_starts: np.ndarray
    source: str = ""
    iterations: int = 0
    known_from: str = "known"
    widened: dict[str, float] = dataclasses.field(default_factory=dict)
    residual_correlation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(6))
    poses_only: bool = False
    warnings: tuple[str, ...] = ()
    sensed: dict[str, Any] = dataclasses.field(default_factory=dict)

    def relative_error(self, truth: RobotParams) -> dict[str, float]:
        """``(fitted - true) / true`` per fitted field."""
        return {n: getattr(self.params, n) / getattr(truth, n) - 1.0 for n in self.fitted}

    def summary(self) -> str:
        """A plain-text table: every dynamic parameter with its value, standard error and interval; the ones not
        fitted marked as known."""
        rows = [("parameter", "value", "std. error", f"{self.level:.0%} interval", "")]
        for name in ("mass", "inertia", "viscous_friction", "rotational_friction"):
            value = getattr(self.params, name)
            unit = _UNITS[name]
            if name in self.fitted:
                lo, hi = self.interval[name]
                rows.append((name, f"{value:.6g}", f"{self.standard_error[name]:.3g}", f"[{lo:.6g}, {hi:.6g}]", unit))
            else:
                rows.append((name, f"{value:.6g}", "-", "-", f"{unit} (known)"))
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        lines = ["  ".join(c.ljust(widths[i]) if i in (0, 4) else c.rjust(widths[i]) for i, c in enumerate(r)).rstrip()
                 for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths[:4]))
        fit = ", ".join(f"{n} {v:.3g}" for n, v in zip(STATE_NAMES, self.rms_fit))
        step = ", ".join(f"{n} {v:.3g}" for n, v in zip(STATE_NAMES, self.rms_one_step))
        lines += ["", f"RMS of the fit ({self.variant} model):  {fit}", f"RMS of one-step predictions: {step}"]
        if self.poses_only:
            lines.append("the log holds poses only: its velocities were differentiated, and the fit weighs the poses")
        if self.sensed:
            lines = lines[:-1] + [self._sensed_line()]
        return "\n".join(lines)

    def _sensed_line(self) -> str:
        s = self.sensed
        rms = ", ".join(f"{k} {v:.3g}" for k, v in s.get("rms", {}).items())
        text = (f"from the sensor streams ({', '.join(s.get('sensors', []))}), slip left out in "
                f"{s.get('slip_fraction', 0.0):.0%} of the log; RMS of the residuals: {rms}")
        if "gyro_bias" in s:
            text += f"; gyro bias {s['gyro_bias']:.3g} +- {s['gyro_bias_standard_error']:.2g} rad/s"
        return text

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON: the parameters, the uncertainty, the residuals."""
        return {
            "source": self.source,
            "variant": self.variant,
            "params": {n: getattr(self.params, n) for n in NUMERIC_FIELDS}
            | {"torque_mapping": self.params.torque_mapping.value},
            "fitted": list(self.fitted),
            "standard_error": dict(self.standard_error),
            "interval": {n: list(v) for n, v in self.interval.items()},
            "level": self.level,
            "covariance_log": self.covariance.tolist(),
            "rms_fit": dict(zip(STATE_NAMES, self.rms_fit.tolist())),
            "rms_one_step": dict(zip(STATE_NAMES, [v if np.isfinite(v) else None for v in self.rms_one_step.tolist()])),
            "singular_values": self.singular_values.tolist(),
            "known_from": self.known_from,
            "widened": dict(self.widened),
            "residual_correlation": dict(zip(STATE_NAMES, self.residual_correlation.tolist())),
            "poses_only": self.poses_only,
            "warnings": list(self.warnings),
            "samples": int(self.t.shape[0]),
            "segments": int(self.segment_starts.shape[0]),
            "sensed": dict(self.sensed),
        }

    def figure(self, states: tuple[int, ...] = (3, 4, 5)) -> Figure:
        """Measured (dots) against predicted (lines, one per segment) states, by default the velocities."""
        fig = Figure(figsize=(9.0, 2.2 * len(states) + 0.6), layout="constrained")
        axes = fig.subplots(len(states), 1, sharex=True, squeeze=False)[:, 0]
        edges = list(self.segment_starts) + [self.t.shape[0]]
        for ax, i in zip(axes, states):
            ax.plot(self.t, self.measured[:, i], ".", ms=2, color="0.55", label="measured")
            for j, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
                ax.plot(self.t[a:b], self.predicted[a:b, i], "-", lw=1.2, color="C0",
                        label="predicted" if j == 0 else None)
            ax.set_ylabel(f"{STATE_NAMES[i]} [{STATE_UNITS[i]}]")
            ax.grid(True, alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("t [s]")
        fitted = ", ".join(f"{n} {getattr(self.params, n):.4g}" for n in self.fitted)
        fig.suptitle(f"{self.source or 'log'}: {self.variant} model, {fitted}", fontsize=10)
        return fig
