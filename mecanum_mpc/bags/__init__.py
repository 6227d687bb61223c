"""Runs as ROS 2 bags (MCAP or SQLite) on standard topics and types, in and out (docs/logs.md). The optional
``rosbags`` package (``mecanum_mpc[ros]``) is imported here only, and only when a bag is read or written."""

from ._ros import require
from .read import BagRun, read_bag, read_sensor_streams
from .topics import BAG_SUFFIXES, WHEEL_JOINTS, BagTopics, is_bag_path, parse_wheel_joints
from .write import META_TOPIC, PATH_TOPIC, REFERENCE_TOPIC, TF_TOPIC, write_bag

__all__ = [
    "BagRun", "BagTopics", "BAG_SUFFIXES", "WHEEL_JOINTS", "META_TOPIC", "PATH_TOPIC", "REFERENCE_TOPIC", "TF_TOPIC",
    "is_bag_path", "parse_wheel_joints", "read_bag", "read_sensor_streams", "require", "write_bag",
]
