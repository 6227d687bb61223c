"""What sensors report: time-stamped readings, and the torques the estimator knows were applied."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["EncoderReading", "GyroReading", "PoseReading", "AppliedTorques", "Reading"]


@dataclasses.dataclass(frozen=True)
class EncoderReading:
    """The four wheels' cumulative encoder counts (4,) int at time ``t`` (s)."""

    t: float
    counts: np.ndarray
    kind = "encoders"


@dataclasses.dataclass(frozen=True)
class GyroReading:
    """The gyro's yaw rate (rad/s) at time ``t`` (s)."""

    t: float
    rate: float
    kind = "gyro"


@dataclasses.dataclass(frozen=True)
class PoseReading:
    """A global pose [X m, Y m, theta rad] (3,) taken at ``t`` (s), which arrived at ``arrival`` (s)."""

    t: float
    pose: np.ndarray
    arrival: float
    kind = "pose"


@dataclasses.dataclass(frozen=True)
class AppliedTorques:
    """The wheel torques u (4,) N m held from time ``t`` (s) on: the input an estimator propagates its model with."""

    t: float
    u: np.ndarray
    kind = "torques"


Reading = EncoderReading | GyroReading | PoseReading | AppliedTorques
