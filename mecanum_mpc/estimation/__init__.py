"""State estimation on the model: the Estimator protocol, an EKF and an MHE for encoders, a gyro and a late pose."""

from .base import REJECTION_REASONS, Estimate, Estimator, nees
from .ekf import EKF

__all__ = ["Estimator", "Estimate", "EKF", "nees", "REJECTION_REASONS"]
