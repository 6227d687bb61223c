"""The sensors' streams: readings made from the plant's state at each sensor's own times, seeded."""

from __future__ import annotations

import math

import numpy as np

from .config import Sensors
from .readings import EncoderReading, GyroReading, PoseReading, Reading

__all__ = ["SensorStreams"]

#: Sample times within this of an interval's end (s) belong to it.
_TIME_TOLERANCE = 1e-9


class SensorStreams:
    """Makes the readings of ``sensors`` as a simulation runs.

    The simulator asks :meth:`times` which sample times fall in an interval, integrates its plant to each and
    calls :meth:`sample` there; :meth:`deliver` hands out every reading that has *arrived* by a time (a pose
    arrives ``latency`` after it was taken). Each sensor draws from a random generator of its own, spawned from
    ``sensors.seed``: adding a sensor does not change another's stream.

    Attributes
    ----------
    log : list of Reading
        Every reading made, in the order made (the raw streams; dropped poses are not in it).
    outliers : list of float
        The times of the pose readings made outliers.
    bias : list of (t, bias)
        The gyro's true bias at each of its samples.
    """

    def __init__(self, sensors: Sensors) -> None:
        if not isinstance(sensors, Sensors):
            raise ValueError(f"sensors={sensors!r} must be a Sensors")
        self.sensors = sensors
        self.reset()

    def reset(self) -> None:
        """Start the streams again from t = 0, with the same seed."""
        enc_seq, gyro_seq, pose_seq = np.random.SeedSequence(self.sensors.seed).spawn(3)
        self._rng_enc = np.random.default_rng(enc_seq)
        self._rng_gyro = np.random.default_rng(gyro_seq)
        self._rng_pose = np.random.default_rng(pose_seq)
        self._next = {name: 0 for name in ("encoders", "gyro", "pose")}
        g = self.sensors.gyro
        self._bias = 0.0 if g is None else float(g.bias)
        self._bias_t = 0.0
        self._pending: list[PoseReading] = []
        self._outbox: list[Reading] = []
        self.log: list[Reading] = []
        self.outliers: list[float] = []
        self.bias: list[tuple[float, float]] = []

    def _rates(self) -> dict[str, float]:
        s = self.sensors
        return {name: getattr(s, name).rate for name in ("encoders", "gyro", "pose") if getattr(s, name) is not None}

    def times(self, t_end: float) -> list[float]:
        """The sample times not yet made up to ``t_end`` (s) inclusive, sorted, each once."""
        out: set[float] = set()
        for name, rate in self._rates().items():
            k = self._next[name]
            while k / rate <= t_end + _TIME_TOLERANCE:
                out.add(round(k / rate, 12))
                k += 1
        return sorted(out)

    def sample(self, t: float, x: np.ndarray, wheel_angles: np.ndarray) -> None:
        """Make the readings due at ``t`` (s) from the plant's state x (6,) and its wheel angles (4,) rad."""
        s = self.sensors
        for name, rate in self._rates().items():
            k = self._next[name]
            if abs(k / rate - t) > _TIME_TOLERANCE:
                continue
            self._next[name] = k + 1
            if name == "encoders":
                assert s.encoders is not None
                if s.encoders.missed_reads and self._rng_enc.random() < s.encoders.missed_reads:
                    continue
                counts = np.floor(np.asarray(wheel_angles, dtype=float) / s.encoders.quantum).astype(np.int64)
                self._emit(EncoderReading(t, counts))
            elif name == "gyro":
                assert s.gyro is not None
                self._walk_bias(t)
                rate_measured = float(x[5]) + self._bias + s.gyro.sample_std * float(self._rng_gyro.standard_normal())
                self.bias.append((t, self._bias))
                self._emit(GyroReading(t, rate_measured))
            else:
                assert s.pose is not None
                self._sample_pose(t, x)

    def _emit(self, reading: Reading) -> None:
        self.log.append(reading)
        self._outbox.append(reading)

    def _walk_bias(self, t: float) -> None:
        g = self.sensors.gyro
        assert g is not None
        dt = t - self._bias_t
        if dt > 0 and g.bias_walk:
            self._bias += g.bias_walk * math.sqrt(dt) * float(self._rng_gyro.standard_normal())
        self._bias_t = t

    def _sample_pose(self, t: float, x: np.ndarray) -> None:
        p = self.sensors.pose
        assert p is not None
        rng = self._rng_pose
        draws = rng.standard_normal(3)
        dropped = rng.random() < p.dropout_rate
        outlier = rng.random() < p.outlier_rate
        direction = rng.uniform(-math.pi, math.pi)
        if dropped:
            return
        pose = np.asarray(x[:3], dtype=float) + np.asarray(p.noise) * draws
        if outlier:
            pose[:2] += p.outlier_size * np.array([math.cos(direction), math.sin(direction)])
            self.outliers.append(t)
        pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
        reading = PoseReading(t, pose, t + p.latency)
        self.log.append(reading)
        self._pending.append(reading)

    def deliver(self, t: float) -> list[Reading]:
        """The readings that arrived up to ``t`` (s) and were not delivered yet, in the order taken: the encoder and
        gyro readings as they are made, each pose ``latency`` after it was taken."""
        due = [r for r in self._pending if r.arrival <= t + _TIME_TOLERANCE]
        self._pending = [r for r in self._pending if r.arrival > t + _TIME_TOLERANCE]
        out = self._outbox + due
        self._outbox = []
        out.sort(key=lambda r: r.t)
        return out


def stream_arrays(readings: list[Reading]) -> dict[str, np.ndarray]:
    """The raw streams as arrays (for a log): ``encoders_t`` (k,), ``encoders_counts`` (k, 4); ``gyro_t``,
    ``gyro_rate``; ``pose_t``, ``pose_arrival``, ``pose`` (k, 3). A sensor without readings has none."""
    out: dict[str, np.ndarray] = {}
    enc = [r for r in readings if isinstance(r, EncoderReading)]
    gyro = [r for r in readings if isinstance(r, GyroReading)]
    pose = [r for r in readings if isinstance(r, PoseReading)]
    if enc:
        out["encoders_t"] = np.array([r.t for r in enc])
        out["encoders_counts"] = np.array([r.counts for r in enc], dtype=np.int64)
    if gyro:
        out["gyro_t"] = np.array([r.t for r in gyro])
        out["gyro_rate"] = np.array([r.rate for r in gyro])
    if pose:
        out["pose_t"] = np.array([r.t for r in pose])
        out["pose_arrival"] = np.array([r.arrival for r in pose])
        out["pose"] = np.array([r.pose for r in pose])
    return out
