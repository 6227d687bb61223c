"""A robot's ROS 2 bag as a run log: odometry, wheel joint states and (optionally) an IMU, each at its own rate,
put on the odometry's stamps; the topics, message types, stamps and wheels checked, each failure one clear
error (docs/logs.md)."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..kinematics import inverse_kinematics_matrix
from ..params import RobotParams
from . import _ros
from .align import check_stamps, check_twist, check_wheels, hold_means, interpolate
from .topics import BAG_SUFFIXES, BagTopics
from .write import META_TOPIC, SENSOR_TOPICS, encoder_quantum, wheel_geometry

__all__ = ["BagRun", "read_bag", "read_sensor_streams"]

logger = logging.getLogger(__name__)

ODOMETRY = "nav_msgs/msg/Odometry"
JOINT_STATE = "sensor_msgs/msg/JointState"
IMU = "sensor_msgs/msg/Imu"


@dataclasses.dataclass(frozen=True, eq=False)
class BagRun:
    """A bag's run on the odometry's stamps.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Seconds from the first stamp kept (``start_ns``).
    x : ndarray, shape (n, 6)
        Pose (heading unwrapped) and body twist; the yaw rate from the IMU when one is read.
    u : ndarray, shape (n, 4)
        The wheels' effort (N m) averaged over each interval to the next stamp, in the order of wheels 1-4.
    meta : dict
        The run's recorded description (a bag written by this package) and where the data came from.
    start_ns : int
        The first kept stamp, ns.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    meta: dict[str, Any]
    start_ns: int


def read_bag(path: str | Path, topics: BagTopics | None = None, params: RobotParams | None = None) -> BagRun:
    """Read a bag (a ``.mcap`` or ``.db3`` file, or a bag folder) into a run on the odometry's stamps.

    Parameters
    ----------
    path : path
    topics : BagTopics, optional
        Topic and joint names (default ``BagTopics()``: ``/odom``, ``/joint_states``, the
        ``mecanum_drive_controller`` wheel names).
    params : RobotParams, optional
        The wheels' geometry for the wheel check (default: the robot the bag's metadata records, else the
        reference robot).

    Raises
    ------
    ValueError
        No such bag; a file that is not a readable bag (truncated, say); a missing topic (naming those
        present); a topic of another message type; stamps that do not strictly increase; wheel joints not in
        the joint states, without effort, or turning unlike the wheels they are named for; a twist that is not
        the body twist (a yaw rate of the other sign, a velocity in ``odom``); streams that do not overlap.
    ImportError
        Without the optional ``rosbags`` package.
    """
    path = Path(path)
    topics = topics or BagTopics()
    source = f"bag {str(path)!r}"
    if not path.exists():
        raise ValueError(f"{source}: no such file or folder")
    if path.is_file() and path.suffix.lower() not in BAG_SUFFIXES:
        raise ValueError(f"{source} must end in {' or '.join(BAG_SUFFIXES)}, or be a bag folder")
    _ros.typestore()  # the missing package is its own clear error, not a "bad bag"
    try:
        streams = _read_streams(path, topics, source)
    except ValueError:
        raise
    except Exception as exc:  # rosbags' own errors (a truncated or damaged file) have no common base
        raise ValueError(f"{source} cannot be read as a ROS 2 bag ({type(exc).__name__}: {exc}); "
                         "is it truncated or damaged?") from None
    return _assemble(streams, topics, params, source)


def _read_streams(path: Path, topics: BagTopics, source: str) -> dict[str, Any]:
    """The raw arrays of each stream read, in bag order."""
    wanted = {topics.odom_topic: ODOMETRY, topics.joints_topic: JOINT_STATE}
    if topics.imu_topic is not None:
        wanted[topics.imu_topic] = IMU
    options = {topics.odom_topic: "--odom-topic", topics.joints_topic: "--joints-topic",
               topics.imu_topic: "--imu-topic"}
    out: dict[str, Any] = {"odom": [], "joints": [], "imu": [], "meta": None, "joint_names": set()}
    with _ros.any_reader(path) as reader:
        present = {c.topic: c.msgtype for c in reader.connections}
        for topic, msgtype in wanted.items():
            if topic not in present:
                listing = ", ".join(f"{k} ({v})" for k, v in sorted(present.items())) or "none"
                raise ValueError(f"{source} has no topic {topic!r} (set {options[topic]}); its topics: {listing}")
            if present[topic] != msgtype:
                raise ValueError(f"{source}: topic {topic!r} is {present[topic]}, expected {msgtype}")
        keep = [c for c in reader.connections if c.topic in wanted or (c.topic == META_TOPIC
                                                                       and c.msgtype == "std_msgs/msg/String")]
        wheels = topics.wheel_joints
        for conn, _, raw in reader.messages(connections=keep):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == META_TOPIC:
                out["meta"] = msg.data
                continue
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if conn.topic == topics.odom_topic:
                p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
                yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                out["odom"].append((stamp, p.x, p.y, yaw, v.linear.x, v.linear.y, v.angular.z))
            elif conn.topic == topics.joints_topic:
                names = list(msg.name)
                out["joint_names"].update(names)
                found = [n for n in wheels if n in names]
                if not found:
                    continue  # another group of joints on the same topic
                if len(found) < 4:
                    missing = ", ".join(repr(n) for n in wheels if n not in names)
                    raise ValueError(f"{source}: a {topics.joints_topic!r} message has {', '.join(map(repr, found))} "
                                     f"but not {missing}; its joints: {', '.join(map(repr, names))}")
                index = [names.index(n) for n in wheels]
                if len(msg.effort) != len(names):
                    raise ValueError(f"{source}: {topics.joints_topic!r} carries no effort for its joints "
                                     f"({len(msg.effort)} values for {len(names)} names); the wheel torques "
                                     "are its effort, N m")
                velocity = ([float(msg.velocity[i]) for i in index] if len(msg.velocity) == len(names)
                            else [math.nan] * 4)
                out["joints"].append((stamp, *[float(msg.effort[i]) for i in index], *velocity))
            else:
                out["imu"].append((stamp, msg.angular_velocity.z))
    return out


def _table(rows: list[tuple[Any, ...]], what: str, source: str, checked: int | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, values) of a stream, its stamps and its first ``checked`` values (default all) checked."""
    if len(rows) < 2:
        raise ValueError(f"{source}: {what} has {len(rows)} message(s), at least 2 are needed")
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    check_stamps(stamps, f"{source}: {what}")
    values = np.array([r[1:] for r in rows], dtype=float)
    finite = np.isfinite(values[:, :checked]).all(axis=1)
    if not finite.all():
        k = int(np.argmin(finite))
        raise ValueError(f"{source}: {what}: message {k + 1} has a value that is not finite")
    return stamps, values


def _assemble(streams: dict[str, Any], topics: BagTopics, params: RobotParams | None, source: str) -> BagRun:
    if not streams["joints"] and streams["joint_names"]:
        raise ValueError(f"{source}: no {topics.joints_topic!r} message names the wheel joints "
                         f"{', '.join(map(repr, topics.wheel_joints))} (set --wheel-joints, wheels 1-4: front-left, "
                         f"front-right, rear-left, rear-right); its joints: "
                         f"{', '.join(map(repr, sorted(streams['joint_names'])))}")
    odom_ns, odom = _table(streams["odom"], f"odometry {topics.odom_topic!r}", source)
    joint_ns, joints = _table(streams["joints"], f"joint states {topics.joints_topic!r}", source, 4)
    spans = [(int(joint_ns[0]), int(joint_ns[-1]))]
    imu_ns = imu = None
    if topics.imu_topic is not None:
        imu_ns, imu = _table(streams["imu"], f"IMU {topics.imu_topic!r}", source)
        spans.append((int(imu_ns[0]), int(imu_ns[-1])))
    first, last = max(s[0] for s in spans), min(s[1] for s in spans)
    keep = (odom_ns >= first) & (odom_ns <= last)
    if keep.sum() < 2:
        raise ValueError(f"{source}: the odometry's stamps ({odom_ns[0] * 1e-9:.3f} to {odom_ns[-1] * 1e-9:.3f} s) "
                         f"overlap the other streams' ({first * 1e-9:.3f} to {last * 1e-9:.3f} s) in "
                         f"{int(keep.sum())} message(s); at least 2 are needed")
    start = int(odom_ns[keep][0])

    def seconds(ns: np.ndarray) -> np.ndarray:
        return (ns - start).astype(float) * 1e-9

    t, x = seconds(odom_ns[keep]), odom[keep].copy()
    tj = seconds(joint_ns)
    u = hold_means(tj, joints[:, :4], t)
    if imu is not None and imu_ns is not None:
        x[:, 5] = interpolate(seconds(imu_ns), imu, t)[:, 0]
    x[:, 2] = np.unwrap(x[:, 2])
    check_twist(t, x, source)
    meta: dict[str, Any] = {}
    if streams["meta"] is not None:
        try:
            loaded = json.loads(streams["meta"])
            meta = loaded if isinstance(loaded, dict) else {}
        except json.JSONDecodeError:
            logger.warning("%s: %s is not JSON; ignored", source, META_TOPIC)
    if np.isfinite(joints[:, 4:]).all():
        geometry = wheel_geometry(meta, params)
        implied = x[:, 3:6] @ np.asarray(inverse_kinematics_matrix(geometry), dtype=float).T
        check_wheels(interpolate(tj, joints[:, 4:], t), implied, topics.wheel_joints, source)
    else:
        logger.warning("%s: the joint states carry no velocities: the wheels' order and signs are not checked",
                       source)
    meta["bag"] = {"start_stamp_ns": start, "odom_topic": topics.odom_topic, "joints_topic": topics.joints_topic,
                   "imu_topic": topics.imu_topic, "wheel_joints": list(topics.wheel_joints)}
    return BagRun(t, x, u, meta, start)


_SENSOR_TYPES = {"encoders": JOINT_STATE, "gyro": IMU, "pose": "geometry_msgs/msg/PoseWithCovarianceStamped"}


def read_sensor_streams(path: str | Path, start_ns: int, meta: dict[str, Any],
                        topics: BagTopics | None = None) -> dict[str, np.ndarray]:
    """A sensed run's raw streams from the bag's :data:`~mecanum_mpc.bags.write.SENSOR_TOPICS` as the arrays of a
    sensor log (times in s from ``start_ns``, the encoders' counts from their positions over one count of
    ``meta``'s sensors, each pose's arrival its log time); empty when the bag has none."""
    topics = topics or BagTopics()
    wanted = {topic: kind for kind, topic in SENSOR_TOPICS.items()}
    rows: dict[str, list[Any]] = {kind: [] for kind in SENSOR_TOPICS}
    with _ros.any_reader(Path(path)) as reader:
        keep = [c for c in reader.connections if c.topic in wanted and c.msgtype == _SENSOR_TYPES[wanted[c.topic]]]
        if not keep:  # (no connections would read every message)
            return {}
        for conn, logged, raw in reader.messages(connections=keep):
            kind = wanted[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = (int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec) - start_ns) * 1e-9
            if kind == "encoders":
                order = [list(msg.name).index(n) for n in topics.wheel_joints]
                rows[kind].append((stamp, np.asarray(msg.position, dtype=float)[order]))
            elif kind == "gyro":
                rows[kind].append((stamp, float(msg.angular_velocity.z)))
            else:
                o = msg.pose.pose.orientation
                yaw = math.atan2(2.0 * (o.w * o.z + o.x * o.y), 1.0 - 2.0 * (o.y * o.y + o.z * o.z))
                p = msg.pose.pose.position
                rows[kind].append((stamp, np.array([p.x, p.y, yaw]), (int(logged) - start_ns) * 1e-9))
    out: dict[str, np.ndarray] = {}
    if rows["encoders"]:
        q = encoder_quantum(meta)
        out["encoders_t"] = np.array([r[0] for r in rows["encoders"]])
        out["encoders_counts"] = np.round(np.array([r[1] for r in rows["encoders"]]) / q).astype(np.int64)
    if rows["gyro"]:
        out["gyro_t"] = np.array([r[0] for r in rows["gyro"]])
        out["gyro_rate"] = np.array([r[1] for r in rows["gyro"]])
    if rows["pose"]:
        ordered = sorted(rows["pose"], key=lambda r: r[0])  # logged on arrival: put back in the order taken
        out["pose_t"] = np.array([r[0] for r in ordered])
        out["pose"] = np.array([r[1] for r in ordered])
        out["pose_arrival"] = np.array([r[2] for r in ordered])
    return out
