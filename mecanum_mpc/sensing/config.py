"""What sensors a robot has, as data: wheel encoders, a gyro, a delayed pose; and the ``[sensors]`` TOML table."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from .._util import integer, nonnegative, positive, real, read_toml

__all__ = ["Encoders", "Gyro", "PoseSensor", "Sensors", "realistic"]


def _probability(value: Any, name: str) -> float:
    return real(value, name, low=0.0, high=1.0, high_open=True)


@dataclasses.dataclass(frozen=True)
class Encoders:
    """Incremental wheel encoders on the four wheels.

    Parameters
    ----------
    counts_per_rev : int
        Counts per wheel revolution (after quadrature and gearing): the quantum is ``2 pi / counts_per_rev`` rad.
    rate : float
        Read-out rate, Hz.
    missed_reads : float
        Probability in [0, 1) that a read-out is lost (the counter keeps counting; the next read sees it all).
    """

    counts_per_rev: int = 2048
    rate: float = 500.0
    missed_reads: float = 0.0

    def __post_init__(self) -> None:
        integer(self.counts_per_rev, "encoders.counts_per_rev", 1)
        positive(self.rate, "encoders.rate", "Hz")
        _probability(self.missed_reads, "encoders.missed_reads")

    @property
    def quantum(self) -> float:
        """One count, rad."""
        return 2.0 * math.pi / self.counts_per_rev


@dataclasses.dataclass(frozen=True)
class Gyro:
    """A yaw-rate gyro: ``rate_measured = omega + bias + white noise``, the bias a random walk.

    Parameters
    ----------
    rate : float
        Sample rate, Hz.
    noise_density : float
        White-noise density, rad/s/sqrt(Hz): a sample's standard deviation is ``noise_density * sqrt(rate)``.
    bias_walk : float
        Bias random walk, rad/s^2/sqrt(Hz): over dt the bias moves by ``bias_walk * sqrt(dt)`` (one sigma).
    bias : float
        Bias at the start, rad/s.
    """

    rate: float = 200.0
    noise_density: float = 2.4e-4
    bias_walk: float = 3e-5
    bias: float = 5e-3

    def __post_init__(self) -> None:
        positive(self.rate, "gyro.rate", "Hz")
        nonnegative(self.noise_density, "gyro.noise_density", "rad/s/sqrt(Hz)")
        nonnegative(self.bias_walk, "gyro.bias_walk", "rad/s^2/sqrt(Hz)")
        real(self.bias, "gyro.bias", unit="rad/s")

    @property
    def sample_std(self) -> float:
        """Standard deviation of one sample's white noise, rad/s."""
        return self.noise_density * math.sqrt(self.rate)


@dataclasses.dataclass(frozen=True)
class PoseSensor:
    """A global pose [X, Y, theta] at a low rate that arrives late and is sometimes wrong (lidar scan matching,
    visual odometry, motion capture).

    Parameters
    ----------
    rate : float
        Measurements per second, Hz.
    latency : float
        Time from the measurement to its arrival, s (the reading carries the time it was taken).
    noise : (float, float, float)
        Standard deviations of the white noise on X, Y (m) and theta (rad).
    outlier_rate : float
        Probability in [0, 1) that a reading is an outlier: its position moved by ``outlier_size`` in a random
        direction.
    outlier_size : float
        m.
    dropout_rate : float
        Probability in [0, 1) that a reading never arrives.
    """

    rate: float = 20.0
    latency: float = 0.06
    noise: tuple[float, float, float] = (0.003, 0.003, 0.005)
    outlier_rate: float = 0.0
    outlier_size: float = 0.3
    dropout_rate: float = 0.0

    def __post_init__(self) -> None:
        positive(self.rate, "pose.rate", "Hz")
        nonnegative(self.latency, "pose.latency", "s")
        noise = self.noise
        if not (isinstance(noise, (list, tuple)) and len(noise) == 3):
            raise ValueError(f"pose.noise={self.noise!r} must be three standard deviations (sx m, sy m, stheta rad)")
        sx, sy, sth = (nonnegative(v, f"pose.noise[{i}]") for i, v in enumerate(noise))
        object.__setattr__(self, "noise", (sx, sy, sth))
        _probability(self.outlier_rate, "pose.outlier_rate")
        nonnegative(self.outlier_size, "pose.outlier_size", "m")
        _probability(self.dropout_rate, "pose.dropout_rate")


_TABLES: dict[str, type] = {"encoders": Encoders, "gyro": Gyro, "pose": PoseSensor}


@dataclasses.dataclass(frozen=True)
class Sensors:
    """The sensors of a robot; a sensor that is None is absent. ``seed`` seeds every random draw of their streams.

    ``Sensors.from_toml(path)`` reads a file's ``[sensors]`` table: ``seed``; ``[sensors.encoders]``
    ``counts_per_rev``, ``rate``, ``missed_reads``; ``[sensors.gyro]`` ``rate``, ``noise_density``, ``bias_walk``,
    ``bias``; ``[sensors.pose]`` ``rate``, ``latency``, ``noise`` = [sx, sy, stheta], ``outlier_rate``,
    ``outlier_size``, ``dropout_rate``. A missing sub-table means that sensor is absent; a missing key takes the
    default of :func:`realistic`'s sensor.
    """

    encoders: Encoders | None = None
    gyro: Gyro | None = None
    pose: PoseSensor | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        integer(self.seed, "sensors.seed", 0)
        for name, kind in _TABLES.items():
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"sensors.{name}={value!r} must be a {kind.__name__} or None")
        if self.encoders is None and self.gyro is None and self.pose is None:
            raise ValueError("sensors: no sensor given (need at least one of encoders, gyro, pose)")

    def replace(self, **changes: Any) -> "Sensors":
        """A copy with some fields changed (e.g. ``pose=dataclasses.replace(s.pose, outlier_rate=0.02)``)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Any, source: str = "sensors") -> "Sensors":
        """From the ``[sensors]`` table as a mapping; unknown keys and wrong types are errors naming them."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: [sensors] must be a table")
        unknown = sorted(set(data) - {"seed", *_TABLES})
        if unknown:
            raise ValueError(f"{source}: unknown key sensors.{unknown[0]!r}; known keys are: seed, "
                             + ", ".join(_TABLES))
        fields: dict[str, Any] = {"seed": data.get("seed", 0)}
        for name, kind in _TABLES.items():
            if name not in data:
                continue
            table = data[name]
            if not isinstance(table, dict):
                raise ValueError(f"{source}: sensors.{name} must be a table")
            known = [f.name for f in dataclasses.fields(kind)]
            bad = sorted(set(table) - set(known))
            if bad:
                raise ValueError(f"{source}: unknown key sensors.{name}.{bad[0]!r}; known keys are: {', '.join(known)}")
            values = dict(table)
            if "noise" in values and isinstance(values["noise"], list):
                values["noise"] = tuple(values["noise"])
            try:
                fields[name] = kind(**values)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{source}: {exc}") from None
        try:
            return cls(**fields)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "Sensors":
        """The ``[sensors]`` table of a TOML file (ValueError naming the file when it has none)."""
        data = read_toml(path, "sensor file")
        if "sensors" not in data:
            raise ValueError(f"sensor file {str(path)!r} has no [sensors] table")
        return cls.from_dict(data["sensors"], source=f"sensor file {str(path)!r}")

    def to_toml(self) -> str:
        """The ``[sensors]`` table as TOML text (reads back equal with :meth:`from_toml`)."""
        lines = ["[sensors]", f"seed = {self.seed}"]
        for name in _TABLES:
            sensor = getattr(self, name)
            if sensor is None:
                continue
            lines.append(f"\n[sensors.{name}]")
            for f in dataclasses.fields(sensor):
                value = getattr(sensor, f.name)
                text = "[" + ", ".join(repr(float(v)) for v in value) + "]" if isinstance(value, tuple) else repr(value)
                lines.append(f"{f.name} = {text}")
        return "\n".join(lines) + "\n"


def realistic(seed: int = 0, **changes: Any) -> Sensors:
    """The realistic suite: 2048-count encoders read at 500 Hz, a consumer-grade MEMS gyro at 200 Hz
    (0.014 deg/s/sqrt(Hz), a bias of 0.3 deg/s that wanders), a pose at 20 Hz arriving 60 ms late with 3 mm and
    5 mrad of noise. ``changes`` replace whole sensors (``pose=PoseSensor(...)``, ``gyro=None``)."""
    return Sensors(encoders=Encoders(), gyro=Gyro(), pose=PoseSensor(), seed=seed).replace(**changes)
