"""The options that name what a ROS 2 bag holds (topics, wheel joints, a ``[bag]`` TOML table) and reading a run
from a bag with them."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import UsageError

__all__ = ["add_bag_options", "bag_topics", "read_run"]

#: The options, their ``BagTopics`` field and what they name.
OPTIONS = {
    "--odom-topic": ("odom_topic", "nav_msgs/Odometry topic: pose in odom, body twist (default /odom)"),
    "--joints-topic": ("joints_topic", "sensor_msgs/JointState topic: the wheels' velocity and effort "
                                       "(default /joint_states)"),
    "--imu-topic": ("imu_topic", "sensor_msgs/Imu topic whose angular_velocity.z is the yaw rate (default: none, "
                                 "the odometry's)"),
    "--wheel-joints": ("wheel_joints", "the bag's joint names of wheels 1-4 (front-left, front-right, rear-left, "
                                       "rear-right), N1,N2,N3,N4 (default: front_left_wheel_joint,"
                                       "front_right_wheel_joint,rear_left_wheel_joint,rear_right_wheel_joint)"),
}


def add_bag_options(p: argparse.ArgumentParser) -> None:
    """The bag-reading options (they override a ``--bag-config`` file's ``[bag]`` table)."""
    group = p.add_argument_group("ROS 2 bags (.mcap, .db3 or a bag folder; docs/logs.md)")
    for flag, (_, text) in OPTIONS.items():
        group.add_argument(flag, default=None, metavar="NAME" if flag != "--wheel-joints" else "N1,N2,N3,N4",
                           help=text)
    group.add_argument("--bag-config", type=Path, default=None, metavar="BAG.toml",
                       help="a TOML file whose [bag] table names the topics and joints (odom_topic, joints_topic, "
                            "imu_topic, wheel_joints)")


def _given(args: argparse.Namespace) -> list[str]:
    given = [flag for flag, (field, _) in OPTIONS.items() if getattr(args, field) is not None]
    return given + (["--bag-config"] if args.bag_config is not None else [])


def bag_topics(args: argparse.Namespace) -> Any:
    """The names a bag is read with: the defaults, then ``--bag-config``'s ``[bag]`` table, then the flags."""
    from ..bags import BagTopics, parse_wheel_joints

    topics = BagTopics() if args.bag_config is None else BagTopics.from_toml(args.bag_config)
    wheels = None if args.wheel_joints is None else parse_wheel_joints(args.wheel_joints)
    return topics.replace(odom_topic=args.odom_topic, joints_topic=args.joints_topic, imu_topic=args.imu_topic,
                          wheel_joints=wheels)


def read_run(args: argparse.Namespace, path: Path, params: Any) -> Any:
    """``path`` itself for a CSV or NPZ log; for a bag, the run read from it with the options' names and the
    wheels' geometry of ``params`` (a RobotParams, or None)."""
    from ..bags import is_bag_path
    from ..logs import load_log

    if not is_bag_path(path):
        given = _given(args)
        if given and path.suffix.lower() in (".csv", ".npz"):
            raise UsageError(f"{given[0]} applies to a ROS 2 bag, not to {str(path)!r}")
        return path
    return load_log(path, topics=bag_topics(args), params=params)
