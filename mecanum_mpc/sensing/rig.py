"""The plant as the sensors see it: integrated to every sample time of every sensor, its readings made on the way."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._util import bind

from ..model import MecanumModel
from ..plants import SlipPlant, augmented_step, initial_augmented, wheel_speeds
from .config import Sensors
from .readings import AppliedTorques, EncoderReading, Reading
from .streams import SensorStreams

__all__ = ["SensedPlant", "sensed_bytes"]


#: Bytes a kept sensor reading takes (a small Python object and its array).
_READING_BYTES = 250


def sensed_bytes(sensors: Sensors, duration: float, steps: int, estimated: bool) -> int:
    """What a run's sensor log (and, ``estimated``, its record of the true state, the estimate and its covariance
    a control step) adds to its record, bytes."""
    rates = sum(getattr(sensors, n).rate for n in ("encoders", "gyro", "pose") if getattr(sensors, n) is not None)
    return int(rates * duration * _READING_BYTES) + (steps * 8 * (6 + 6 + 36) if estimated else 0)


class SensedPlant:
    """The plant integrated to every sensor sample time (in steps of at most a ``substeps``-th of the control period),
    with its wheel angles and (the slip plant) its slip speeds, making the sensors' readings on the way."""

    def __init__(self, plant: MecanumModel | SlipPlant, sensors: Sensors | None, control_dt: float,
                 substeps: int) -> None:
        self.plant = plant
        self.streams = SensorStreams(sensors) if sensors is not None else None
        self.max_h = control_dt / substeps
        rates = [getattr(sensors, n).rate for n in ("encoders", "gyro", "pose") if getattr(sensors, n, None) is not None]
        # one call a control period: every step of it (to each sample time, at most max_h long), padded with h = 0
        self.k = substeps + sum(math.ceil(control_dt * r) + 1 for r in rates)
        steps = augmented_step(plant, 1).mapaccum("plant_steps", self.k)
        n = steps.size1_in(0)
        # evaluated in place: a casadi call through Python would convert every argument
        self._in = [np.zeros(n), np.zeros((self.k, 4)), np.zeros((self.k, 3)), np.zeros(self.k)]  # u, d: a column each step
        self._out = np.zeros((self.k, n))  # column-major (n, k): row j is the state after step j
        self._steps = bind(steps, self._in, [self._out])
        self.xa = np.zeros(0)
        self._encoders: tuple[tuple[float, Any], tuple[float, Any]] = ((0.0, None), (0.0, None))

    def start(self, x0: np.ndarray) -> None:
        self.xa = initial_augmented(self.plant, x0)
        self._encoders = ((0.0, None), (0.0, None))
        if self.streams is not None:
            self.streams.reset()
            self.streams.sample(0.0, self.xa[:6], self.xa[-4:])

    def wheel_speeds(self) -> np.ndarray:
        return wheel_speeds(self.plant, self.xa)

    def advance(self, t: float, dt: float, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Integrate over [t, t + dt] with u and d held, sampling the sensors on the way; the state (6,) at t + dt."""
        end = t + dt
        targets = [s for s in (self.streams.times(end) if self.streams is not None else []) if s > t + 1e-12]
        if not targets or targets[-1] < end - 1e-9:
            targets.append(end)
        hs: list[float] = []
        ends = []
        now = t
        for target in targets:
            k = max(1, math.ceil((target - now) / self.max_h - 1e-9))
            hs += [(target - now) / k] * k
            ends.append(len(hs) - 1)
            now = target
        states = []
        xa = self.xa
        for first in range(0, len(hs), self.k):
            chunk = hs[first:first + self.k]
            x_in, u_in, d_in, h_in = self._in
            x_in[:], u_in[:], d_in[:] = xa, u, d
            h_in[:] = 0.0
            h_in[:len(chunk)] = chunk
            self._steps[1]()
            out = self._out.T.copy()
            states.append(out[:, :len(chunk)])
            xa = out[:, len(chunk) - 1]
        path = np.hstack(states)
        if self.streams is not None:
            for target, i in zip(targets, ends):
                self.streams.sample(target, path[:6, i], path[-4:, i])
        self.xa = path[:, -1].copy()
        return self.xa[:6].copy()

    def delivered(self, t: float, t_prev: float | None, u_prev: np.ndarray | None) -> list[Reading]:
        """The readings that arrived by t, after the torques applied at the previous control step."""
        assert self.streams is not None
        batch: list[Reading] = [] if u_prev is None or t_prev is None else [AppliedTorques(float(t_prev), u_prev.copy())]
        readings = self.streams.deliver(t)
        latest = self._encoders[1]
        for r in readings:
            if isinstance(r, EncoderReading):
                latest = (r.t, r.counts)
        self._encoders = (self._encoders[1], latest)
        return batch + readings

    def encoder_speeds(self, fallback: np.ndarray) -> np.ndarray:
        """The wheel speeds (4,) rad/s over the last control period: the counts of the latest encoder reading
        delivered now against those of the latest at the previous step (``fallback`` without two)."""
        (t0, c0), (t1, c1) = self._encoders
        if c0 is None or c1 is None or t1 <= t0 or self.streams is None or self.streams.sensors.encoders is None:
            return fallback
        return (c1 - c0) * self.streams.sensors.encoders.quantum / (t1 - t0)
