"""A run as a ROS 2 bag on standard topics and types (MCAP or SQLite), written whole or not at all."""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .._util import current_umask
from ..kinematics import inverse_kinematics_matrix
from ..params import RobotParams
from . import _ros
from .topics import BAG_SUFFIXES, BagTopics

__all__ = ["write_bag", "REFERENCE_TOPIC", "PATH_TOPIC", "META_TOPIC", "TF_TOPIC", "SENSOR_TOPICS"]

#: The reference pose at every row (geometry_msgs/PoseStamped), the whole reference once (nav_msgs/Path), the
#: run's description (std_msgs/String, JSON) and the transforms (tf2_msgs/TFMessage).
REFERENCE_TOPIC = "/mecanum_mpc/reference"
PATH_TOPIC = "/mecanum_mpc/reference_path"
META_TOPIC = "/mecanum_mpc/meta"
TF_TOPIC = "/tf"
#: A sensed run's raw streams: the encoders as joint states (position: the counts times one count, rad, at the
#: read-out time), the gyro as an IMU (angular velocity z; no orientation), the pose as a pose with covariance
#: stamped with the time it was taken and logged when it arrived.
SENSOR_TOPICS = {"encoders": "/mecanum_mpc/encoders", "gyro": "/mecanum_mpc/gyro", "pose": "/mecanum_mpc/pose"}


def _stamp_ns(t: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def wheel_geometry(meta: dict[str, Any], params: RobotParams | None) -> RobotParams:
    """The robot whose wheels a bag's joint states describe: ``params``, else the one the run's metadata records,
    else the reference robot."""
    if params is not None:
        return params
    values = (meta.get("params") or {}).get("values") if isinstance(meta.get("params"), dict) else None
    if isinstance(values, dict):
        try:
            return RobotParams.from_dict(values, "the run's recorded robot")
        except ValueError:
            pass
    return RobotParams()


def write_bag(
    path: str | Path,
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    reference: np.ndarray | None = None,
    meta: dict[str, Any] | None = None,
    *,
    params: RobotParams | None = None,
    topics: BagTopics | None = None,
    streams: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write a run log as a ROS 2 bag: one file, MCAP (``.mcap``) or SQLite (``.db3``), or, for a path without a
    suffix, a new bag folder (``metadata.yaml`` and its MCAP file, what ``ros2 bag record -o`` makes); whole or
    not at all. See docs/logs.md.

    Parameters
    ----------
    path : path ending in .mcap or .db3, or a new folder's path without a suffix
    t : ndarray, shape (n,)
        Times, s: the header stamps (simulated time from the run's start).
    x : ndarray, shape (n, 6)
        The measured state: ``odom`` -> ``base_link`` pose and body twist on the odometry topic and ``/tf``.
    u : ndarray, shape (n, 4)
        The torques applied from each time on, N m: the wheels' effort on the joint-state topic, whose velocity
        is the wheel speed the body twist implies and whose position its integral.
    reference : ndarray, shape (n, 6), optional
        The reference state: its pose on ``/mecanum_mpc/reference`` and, once, the whole as a ``nav_msgs/Path``.
    meta : dict, optional
        The run's description, JSON on ``/mecanum_mpc/meta``.
    params : RobotParams, optional
        The wheels' geometry (default: the robot ``meta`` records, else the reference robot).
    topics : BagTopics, optional
        The topic, frame and joint names (default: ``BagTopics()``).
    streams : dict of ndarray, optional
        A sensed run's raw streams (the arrays of :data:`mecanum_mpc.logs.STREAM_KEYS`), written on
        :data:`SENSOR_TOPICS`; the encoders' need ``meta["sensors"]["encoders"]["counts_per_rev"]``.
    """
    path = Path(path)
    folder_form = path.suffix == ""
    storage = "mcap" if folder_form else BAG_SUFFIXES.get(path.suffix.lower())
    if storage is None:
        raise ValueError(f"bag {str(path)!r} must end in {' or '.join(BAG_SUFFIXES)}, or have no suffix (a folder)")
    if folder_form and path.exists():
        raise ValueError(f"bag folder {str(path)!r} already exists (a bag folder is written new)")
    meta = dict(meta or {})
    topics = topics or BagTopics()
    wheel_speeds = np.asarray(x, dtype=float)[:, 3:6] @ np.asarray(inverse_kinematics_matrix(
        wheel_geometry(meta, params)), dtype=float).T
    parent = path.parent if str(path.parent) else Path(".")
    scratch = tempfile.mkdtemp(prefix=".tmp-bag-", dir=parent)
    try:
        folder = Path(scratch) / (path.name if folder_form else "bag")
        with _ros.writer(folder, storage) as writer:
            _write_messages(writer, np.asarray(t, float), np.asarray(x, float), np.asarray(u, float),
                            None if reference is None else np.asarray(reference, float), meta, wheel_speeds, topics)
            if streams:
                _write_streams(writer, streams, meta, topics)
        mask = current_umask()
        if folder_form:
            for item in folder.iterdir():
                os.chmod(item, 0o666 & ~mask)
            os.chmod(folder, 0o777 & ~mask)
            os.rename(folder, path)
        else:
            (stored,) = [p for p in folder.iterdir() if p.suffix == path.suffix.lower()]
            os.chmod(stored, 0o666 & ~mask)
            os.replace(stored, path)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return path


def _write_messages(writer: Any, t: np.ndarray, x: np.ndarray, u: np.ndarray, reference: np.ndarray | None,
                    meta: dict[str, Any], wheel_speeds: np.ndarray, topics: BagTopics) -> None:
    store = _ros.typestore()
    T = store.types
    names = {
        "odom": "nav_msgs/msg/Odometry", "joints": "sensor_msgs/msg/JointState", "tf": "tf2_msgs/msg/TFMessage",
        "pose": "geometry_msgs/msg/PoseStamped", "path": "nav_msgs/msg/Path", "meta": "std_msgs/msg/String",
    }
    channels = {"odom": topics.odom_topic, "joints": topics.joints_topic, "tf": TF_TOPIC, "meta": META_TOPIC}
    if reference is not None:
        channels.update(path=PATH_TOPIC, pose=REFERENCE_TOPIC)
    conn = {k: writer.add_connection(topic, names[k], typestore=store) for k, topic in channels.items()}
    stamps = _stamp_ns(t)
    # wheel angles: the trapezoidal integral of the wheel speeds from zero
    angles = np.vstack([np.zeros((1, 4)), np.cumsum(0.5 * (wheel_speeds[1:] + wheel_speeds[:-1])
                                                    * np.diff(t)[:, None], axis=0)])
    zeros36 = np.zeros(36)

    def header(k: int, frame: str) -> Any:
        ns = int(stamps[k])
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                                             nanosec=ns % 1_000_000_000),
                                        frame_id=frame)

    def pose(px: float, py: float, yaw: float) -> Any:
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(px), y=float(py), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def vector(vx: float, vy: float, vz: float) -> Any:
        return T["geometry_msgs/msg/Vector3"](x=float(vx), y=float(vy), z=float(vz))

    def put(kind: str, k: int, msg: Any) -> None:
        writer.write(conn[kind], int(stamps[k]), store.serialize_cdr(msg, names[kind]))

    put("meta", 0, T["std_msgs/msg/String"](data=json.dumps(meta, default=str, sort_keys=True)))
    if reference is not None:
        frames = [T["geometry_msgs/msg/PoseStamped"](header=header(k, topics.odom_frame),
                                                     pose=pose(*reference[k, :3])) for k in range(t.shape[0])]
        put("path", 0, T["nav_msgs/msg/Path"](header=header(0, topics.odom_frame), poses=frames))
    for k in range(t.shape[0]):
        px, py, yaw, vx, vy, w = (float(v) for v in x[k])
        put("odom", k, T["nav_msgs/msg/Odometry"](
            header=header(k, topics.odom_frame), child_frame_id=topics.base_frame,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(px, py, yaw), covariance=zeros36),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=vector(vx, vy, 0.0), angular=vector(0.0, 0.0, w)),
                covariance=zeros36)))
        put("joints", k, T["sensor_msgs/msg/JointState"](
            header=header(k, ""), name=list(topics.wheel_joints), position=angles[k].copy(),
            velocity=wheel_speeds[k].copy(), effort=u[k].copy()))
        transform = T["geometry_msgs/msg/Transform"](
            translation=vector(px, py, 0.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        put("tf", k, T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(k, topics.odom_frame), child_frame_id=topics.base_frame, transform=transform)]))
        if reference is not None:
            put("pose", k, frames[k])


def encoder_quantum(meta: dict[str, Any]) -> float:
    """One encoder count, rad, from the run's recorded sensors."""
    entry = ((meta.get("sensors") or {}).get("encoders") or {}) if isinstance(meta.get("sensors"), dict) else {}
    cpr = entry.get("counts_per_rev") if isinstance(entry, dict) else None
    if not isinstance(cpr, (int, float)) or isinstance(cpr, bool) or cpr < 1:
        raise ValueError("the run's encoder counts need meta['sensors']['encoders']['counts_per_rev'] for a bag")
    return 2.0 * math.pi / float(cpr)


def _write_streams(writer: Any, streams: dict[str, np.ndarray], meta: dict[str, Any], topics: BagTopics) -> None:
    """The raw sensor streams on :data:`SENSOR_TOPICS`."""
    store = _ros.typestore()
    T = store.types
    names = {"encoders": "sensor_msgs/msg/JointState", "gyro": "sensor_msgs/msg/Imu",
             "pose": "geometry_msgs/msg/PoseWithCovarianceStamped"}
    present = [k for k, times in (("encoders", "encoders_t"), ("gyro", "gyro_t"), ("pose", "pose_t"))
               if times in streams]
    conn = {k: writer.add_connection(SENSOR_TOPICS[k], names[k], typestore=store) for k in present}

    def header(ns: int, frame: str) -> Any:
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                                             nanosec=ns % 1_000_000_000),
                                        frame_id=frame)

    def put(kind: str, ns: int, msg: Any) -> None:
        writer.write(conn[kind], int(ns), store.serialize_cdr(msg, names[kind]))

    zeros3 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    if "encoders" in conn:
        q = encoder_quantum(meta)
        counts = np.asarray(streams["encoders_counts"], dtype=float)
        for ns, c in zip(_stamp_ns(streams["encoders_t"]), counts):
            put("encoders", ns, T["sensor_msgs/msg/JointState"](
                header=header(int(ns), ""), name=list(topics.wheel_joints), position=c * q, velocity=np.zeros(0),
                effort=np.zeros(0)))
    if "gyro" in conn:
        unknown = np.zeros(9)
        unknown[0] = -1.0  # no orientation (REP 145)
        for ns, rate in zip(_stamp_ns(streams["gyro_t"]), np.asarray(streams["gyro_rate"], dtype=float)):
            put("gyro", ns, T["sensor_msgs/msg/Imu"](
                header=header(int(ns), topics.base_frame),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=unknown, angular_velocity=T["geometry_msgs/msg/Vector3"](
                    x=0.0, y=0.0, z=float(rate)), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=zeros3, linear_acceleration_covariance=np.zeros(9)))
    if "pose" in conn:
        arrival = streams.get("pose_arrival", streams["pose_t"])
        for ns, logged, (px, py, yaw) in zip(_stamp_ns(streams["pose_t"]), _stamp_ns(arrival),
                                             np.asarray(streams["pose"], dtype=float)):
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(px), y=float(py), z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                              w=math.cos(yaw / 2)))
            put("pose", logged, T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=header(int(ns), topics.odom_frame),
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))))
