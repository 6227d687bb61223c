"""The names a ROS 2 bag uses for a run: topics, frames and the wheels' joints, with the defaults of
``ros2_controllers``' ``mecanum_drive_controller`` and the ``[bag]`` TOML table that changes them (docs/logs.md)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .._util import read_toml

__all__ = ["BagTopics", "WHEEL_JOINTS", "BAG_SUFFIXES", "is_bag_path"]

#: The joint names of wheels 1-4 (front-left, front-right, rear-left, rear-right), as the
#: ``mecanum_drive_controller`` examples name them.
WHEEL_JOINTS: tuple[str, str, str, str] = (
    "front_left_wheel_joint", "front_right_wheel_joint", "rear_left_wheel_joint", "rear_right_wheel_joint",
)
#: The single-file storage formats, by suffix: MCAP (the default of ``ros2 bag record`` since Iron) and SQLite.
BAG_SUFFIXES: dict[str, str] = {".mcap": "mcap", ".db3": "sqlite3"}


def is_bag_path(path: str | Path) -> bool:
    """Whether ``path`` names a bag: a ``.mcap`` or ``.db3`` file, or a folder holding a bag's ``metadata.yaml``."""
    path = Path(path)
    return path.suffix.lower() in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def _topic(value: Any, name: str, source: str) -> str:
    if not isinstance(value, str) or not value.strip() or any(c.isspace() for c in value.strip()):
        raise ValueError(f"{source}: {name}={value!r} must be a topic name such as '/odom'")
    value = value.strip()
    return value if value.startswith("/") else "/" + value


@dataclasses.dataclass(frozen=True)
class BagTopics:
    """Where a run lives in a bag.

    Attributes
    ----------
    odom_topic : str
        ``nav_msgs/msg/Odometry``: the pose in ``odom`` and the body twist in ``base_link``.
    joints_topic : str
        ``sensor_msgs/msg/JointState``: the wheels' position (rad), velocity (rad/s) and effort (torque, N m).
    imu_topic : str or None
        ``sensor_msgs/msg/Imu``: when given, its ``angular_velocity.z`` is the yaw rate (rad/s) instead of the
        odometry's.
    wheel_joints : tuple of 4 str
        The bag's joint names of wheels 1-4 (front-left, front-right, rear-left, rear-right). A joint's
        positive velocity and effort roll its wheel forward.
    odom_frame, base_frame : str
        The frames the writer uses (REP-105).
    """

    odom_topic: str = "/odom"
    joints_topic: str = "/joint_states"
    imu_topic: str | None = None
    wheel_joints: tuple[str, str, str, str] = WHEEL_JOINTS
    odom_frame: str = "odom"
    base_frame: str = "base_link"

    def __post_init__(self) -> None:
        source = "bag names"
        object.__setattr__(self, "odom_topic", _topic(self.odom_topic, "odom_topic", source))
        object.__setattr__(self, "joints_topic", _topic(self.joints_topic, "joints_topic", source))
        if self.imu_topic is not None:
            object.__setattr__(self, "imu_topic", _topic(self.imu_topic, "imu_topic", source))
        object.__setattr__(self, "wheel_joints", parse_wheel_joints(self.wheel_joints, "wheel_joints"))
        for name in ("odom_frame", "base_frame"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"{source}: {name}={value!r} must be a frame name such as 'odom'")

    def replace(self, **changes: Any) -> "BagTopics":
        """A copy with the given names changed (``None`` values are left as they are)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "[bag]") -> "BagTopics":
        """From a mapping of field names (a ``[bag]`` table); unknown keys are errors."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key {unknown[0]!r}; known keys are: {', '.join(sorted(known))}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "BagTopics":
        """The ``[bag]`` table of a TOML file (other tables are left to their readers)."""
        data = read_toml(path, "bag names file")
        table = data.get("bag")
        if not isinstance(table, dict):
            raise ValueError(f"bag names file {str(path)!r} has no [bag] table")
        return cls.from_dict(table, f"{path} [bag]")


def parse_wheel_joints(value: str | Sequence[str], name: str = "--wheel-joints") -> tuple[str, str, str, str]:
    """Four distinct joint names, from a sequence or a comma-separated text ``N1,N2,N3,N4``."""
    names = [n.strip() for n in value.split(",")] if isinstance(value, str) else list(value)
    if len(names) != 4 or not all(isinstance(n, str) and n.strip() for n in names):
        raise ValueError(f"{name}={value!r} must be 4 joint names (wheels 1-4: front-left, front-right, "
                         "rear-left, rear-right)")
    names = [n.strip() for n in names]
    if len(set(names)) != 4:
        raise ValueError(f"{name}={value!r} names a joint twice")
    return (names[0], names[1], names[2], names[3])
