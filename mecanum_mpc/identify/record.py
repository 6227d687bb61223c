"""The robot a log records: the values of the parameters a fit does not fit (the wheel radius and half length
scale the torques' effect, so a fit on the wrong ones is wrong however well it fits)."""

from __future__ import annotations

from typing import Any

from ..logs import RunLog, SensorLog
from ..params import RobotParams

__all__ = ["recorded_robot", "GEOMETRY"]

#: The fields a fit does not see separately from the mass and inertia: a wrong value biases them.
GEOMETRY: tuple[str, ...] = ("wheel_radius", "half_length", "torque_mapping")


def recorded_robot(log: RunLog | SensorLog) -> RobotParams | None:
    """The robot of the log's ``meta``, or None when it records none.

    ``meta["params"]["values"]`` (what ``mecanum-mpc track --log`` writes), or ``meta["params"]`` /
    ``meta["robot"]`` as a mapping of ``RobotParams`` fields.

    Raises
    ------
    ValueError
        A record that is not a valid robot (unknown field, bad value), naming the log.
    """
    meta: dict[str, Any] = log.meta or {}
    for key in ("params", "robot"):
        entry = meta.get(key)
        if isinstance(entry, dict) and isinstance(entry.get("values"), dict):
            entry = entry["values"]
        if isinstance(entry, dict) and entry and "file" not in entry:
            return RobotParams.from_dict(dict(entry), source=f"{log.source or 'the log'}: the robot it records")
    return None


def differences(a: RobotParams, b: RobotParams, names: tuple[str, ...] = GEOMETRY) -> list[str]:
    """``name a vs b`` for every field of ``names`` on which two robots differ."""
    out = []
    for name in names:
        va, vb = getattr(a, name), getattr(b, name)
        va, vb = getattr(va, "value", va), getattr(vb, "value", vb)
        if va != vb:
            out.append(f"{name} {va!r} vs {vb!r}")
    return out
