"""State estimation on the model: the Estimator protocol, an EKF and an MHE for encoders, a gyro and a late pose."""

from .base import REJECTION_REASONS, Estimate, Estimator, nees
from typing import Any

from ..model import MecanumModel
from ..sensing import Sensors
from .ekf import EKF

__all__ = ["Estimator", "Estimate", "EKF", "nees", "REJECTION_REASONS", "make_estimator", "ESTIMATORS"]

#: The estimators by name.
ESTIMATORS: tuple[str, ...] = ("ekf", "mhe")


def make_estimator(name: str, model: MecanumModel, sensors: Sensors, **options: Any) -> Estimator:
    """The estimator ``name`` ("ekf" or "mhe") for ``model`` and ``sensors`` with its default tuning."""
    if name == "ekf":
        return EKF(model, sensors, **options)
    if name == "mhe":
        from .mhe import MHE

        return MHE(model, sensors, **options)
    raise ValueError(f"estimator={name!r} is not one of: {', '.join(ESTIMATORS)}")
