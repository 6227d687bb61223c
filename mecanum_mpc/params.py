"""Physical constants and actuator limits of a mecanum-drive robot, validated, in SI units."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, cast

import numpy as np

from ._util import Choice, positive, read_toml

__all__ = ["RobotParams", "TorqueMapping", "NUMERIC_FIELDS"]


class TorqueMapping(Choice, option="torque_mapping"):
    """How wheel torques map to the body wrench [Fx, Fy, T].

    ``SEED`` is the document's "direct dynamics" matrix, whose yaw row uses the lever arm
    sqrt(2) L. ``POWER_CONSISTENT`` uses the transpose of the inverse kinematics (yaw row 2L),
    the only mapping for which sum(T_i omega_i) = Fx vx + Fy vy + T theta_dot holds.
    """

    SEED = "seed"
    POWER_CONSISTENT = "power_consistent"



#: The numeric fields, in the order of the parameter vector ``RobotParams.to_vector()``.
NUMERIC_FIELDS: tuple[str, ...] = (
    "mass",
    "inertia",
    "wheel_radius",
    "half_length",
    "viscous_friction",
    "rotational_friction",
    "torque_max",
    "wheel_speed_max",
)

_UNITS = {
    "mass": "kg",
    "inertia": "kg m^2",
    "wheel_radius": "m",
    "half_length": "m",
    "viscous_friction": "N s/m",
    "rotational_friction": "N m s",
    "torque_max": "N m",
    "wheel_speed_max": "rad/s",
}


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """A mecanum-drive robot: rigid body, four wheels in the X configuration, and its limits.

    Parameters
    ----------
    mass : float
        M, kg.
    inertia : float
        I, moment of inertia about the vertical axis, kg m^2.
    wheel_radius : float
        R, m.
    half_length : float
        L, m: half the wheelbase and half the track (wheels at (+-L, +-L)).
    viscous_friction : float
        b, N s/m: linear friction in ``F - b v = M a``.
    rotational_friction : float
        beta, N m s: rotational friction in ``T - beta theta_dot = I theta_ddot``.
    torque_max : float
        Largest torque magnitude per wheel, N m.
    wheel_speed_max : float
        Largest wheel speed magnitude, rad/s.
    torque_mapping : TorqueMapping or str
        ``"seed"`` (the document's matrix, default) or ``"power_consistent"``.

    The defaults are the reference robot (``docs/reference_problem.md``).
    """

    mass: float = 10.0
    inertia: float = 0.4
    wheel_radius: float = 0.05
    half_length: float = 0.2
    viscous_friction: float = 1.0
    rotational_friction: float = 0.2
    torque_max: float = 0.5
    wheel_speed_max: float = 40.0
    torque_mapping: TorqueMapping = TorqueMapping.SEED

    def __post_init__(self) -> None:
        for name in NUMERIC_FIELDS:
            object.__setattr__(self, name, positive(getattr(self, name), name, _UNITS[name]))
        object.__setattr__(self, "torque_mapping", TorqueMapping.parse(self.torque_mapping))

    # -- parameter vector -------------------------------------------------------------------
    def to_vector(self) -> np.ndarray:
        """The numeric fields as a vector, shape (8,), in the order of ``NUMERIC_FIELDS``."""
        return np.array([getattr(self, name) for name in NUMERIC_FIELDS], dtype=float)

    @classmethod
    def from_vector(cls, p: Any, torque_mapping: TorqueMapping | str = TorqueMapping.SEED) -> "RobotParams":
        """Inverse of :meth:`to_vector`."""
        p = np.asarray(p, dtype=float).ravel()
        if p.shape != (len(NUMERIC_FIELDS),):
            raise ValueError(f"parameter vector has shape {p.shape}, expected ({len(NUMERIC_FIELDS)},)")
        # the field is a TorqueMapping once __post_init__ has parsed it; the constructor also takes its string
        return cls(**dict(zip(NUMERIC_FIELDS, p.tolist())), torque_mapping=cast(TorqueMapping, torque_mapping))

    def replace(self, **changes: Any) -> "RobotParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- TOML ---------------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path) -> "RobotParams":
        """Read parameters from a TOML file: keys are field names, all optional.

        The keys may stand at the top level or in a ``[robot]`` table. Unknown keys and wrong
        types are errors (``ValueError`` naming the key).
        """
        data = read_toml(path, "parameter file")
        if set(data) == {"robot"} and isinstance(data["robot"], dict):
            data = data["robot"]
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "parameters") -> "RobotParams":
        """Build from a mapping of field names; unknown keys and wrong types are errors."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"{source}: unknown key {unknown[0]!r}; known keys are: {', '.join(sorted(known))}"
            )
        if "torque_mapping" in data and not isinstance(data["torque_mapping"], str):
            raise ValueError(f"{source}: torque_mapping={data['torque_mapping']!r} must be a string")
        try:
            return cls(**data)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    def to_toml(self, path: str | Path | None = None) -> str:
        """The parameters as TOML text; written to ``path`` when one is given."""
        lines = ["# mecanum_mpc robot parameters (SI units)"]
        for name in NUMERIC_FIELDS:
            lines.append(f"{name} = {getattr(self, name)!r}  # {_UNITS[name]}")
        lines.append(f'torque_mapping = "{self.torque_mapping.value}"')
        text = "\n".join(lines) + "\n"
        if path is not None:
            Path(path).write_text(text, encoding="utf-8")
        return text
