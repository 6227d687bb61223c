"""ROS 2 bags: a run written by the toolkit read back by rosbags' own reader and standard typestore (no toolkit
code reading), in both storage formats; a robot's bag written here with rosbags directly (mecanum_drive_controller's
names, three streams at three rates, the wheels in another order) identified within 2 %; the alignment and the
wheel check against hand-made oracles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags", reason="the bag tests need the [ros] extra (rosbags)")

from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import Reader, StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from mecanum_mpc import MecanumModel, RobotParams, logs  # noqa: E402
from mecanum_mpc.bags import BagTopics, align  # noqa: E402
from mecanum_mpc.cli.main import main  # noqa: E402

STORE = get_typestore(Stores.ROS2_HUMBLE)
R, L = 0.05, 0.2  # the reference robot's wheel radius and half length
# the document's inverse kinematics, typed from the text: omega = (1/R) [[1,-1,-2L],[1,1,2L],[1,1,-2L],[1,-1,2L]] v
IK = np.array([[1, -1, -2 * L], [1, 1, 2 * L], [1, 1, -2 * L], [1, -1, 2 * L]]) / R


def _run(n: int = 41, dt: float = 0.05) -> logs.RunLog:
    """A made-up run whose pose follows its body twist: a heading that winds past pi, velocities and torques
    that vary, a reference."""
    t = np.arange(n) * dt
    v = np.column_stack([0.3 + 0.1 * t, 0.2 * np.sin(3 * t), 2.0 + np.cos(t)])
    theta = 2.0 * t + np.sin(t)
    moving = np.column_stack([np.cos(theta) * v[:, 0] - np.sin(theta) * v[:, 1],
                              np.sin(theta) * v[:, 0] + np.cos(theta) * v[:, 1]])
    position = np.vstack([np.zeros(2), np.cumsum(0.5 * (moving[1:] + moving[:-1]) * dt, axis=0)])
    x = np.column_stack([position, theta, v])
    u = np.random.default_rng(3).uniform(-0.5, 0.5, (n, 4))
    ref = x + np.array([0.01, -0.02, 0.03, 0.0, 0.0, 0.0])
    return logs.RunLog(t, x, u, ref, {}, {"controller": "pi", "trajectory": "test"}, "made up")


def _yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))


def _stamp(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


@pytest.mark.parametrize("suffix, storage", [(".mcap", "mcap"), (".db3", "sqlite3")])
def test_a_written_bag_is_read_back_by_rosbags_alone(tmp_path, suffix, storage):
    run = _run()
    path = logs.write_log(run, tmp_path / f"run{suffix}")
    assert [p.name for p in tmp_path.iterdir()] == [f"run{suffix}"]  # no scratch left behind
    with Reader(path) as reader:  # rosbags' reader, its own storage plugin by the suffix
        assert type(reader.storage).__name__.lower().startswith(storage[:4])
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/odom": "nav_msgs/msg/Odometry", "/joint_states": "sensor_msgs/msg/JointState",
                         "/tf": "tf2_msgs/msg/TFMessage", "/mecanum_mpc/reference": "geometry_msgs/msg/PoseStamped",
                         "/mecanum_mpc/reference_path": "nav_msgs/msg/Path", "/mecanum_mpc/meta": "std_msgs/msg/String"}
        got: dict[str, list] = {topic: [] for topic in types}
        for conn, timestamp, raw in reader.messages():
            got[conn.topic].append((timestamp, STORE.deserialize_cdr(raw, conn.msgtype)))
    n = len(run)
    stamps = np.round(run.t * 1e9).astype(np.int64)
    assert [len(got[k]) for k in ("/odom", "/joint_states", "/tf", "/mecanum_mpc/reference")] == [n] * 4
    assert len(got["/mecanum_mpc/reference_path"]) == 1 and len(got["/mecanum_mpc/meta"]) == 1
    assert json.loads(got["/mecanum_mpc/meta"][0][1].data) == run.meta
    odom = [m for _, m in got["/odom"]]
    assert [_stamp(m.header) for m in odom] == [ts for ts, _ in got["/odom"]] == list(stamps)
    assert {(m.header.frame_id, m.child_frame_id) for m in odom} == {("odom", "base_link")}
    pose = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, _yaw(m.pose.pose.orientation)] for m in odom])
    twist = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z] for m in odom])
    np.testing.assert_allclose(pose[:, :2], run.x[:, :2], atol=1e-12)
    wrapped = np.angle(np.exp(1j * (pose[:, 2] - run.x[:, 2])))
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-12)
    np.testing.assert_allclose(twist, run.x[:, 3:], atol=1e-12)
    joints = [m for _, m in got["/joint_states"]]
    assert {tuple(m.name) for m in joints} == {("front_left_wheel_joint", "front_right_wheel_joint",
                                                "rear_left_wheel_joint", "rear_right_wheel_joint")}
    effort = np.array([m.effort for m in joints])
    velocity = np.array([m.velocity for m in joints])
    position = np.array([m.position for m in joints])
    np.testing.assert_allclose(effort, run.u, atol=1e-15)
    np.testing.assert_allclose(velocity, run.x[:, 3:] @ IK.T, rtol=1e-12)
    # the wheel angle is the trapezoidal integral of the wheel speed from 0
    trapezoid = np.vstack([np.zeros(4), np.cumsum(0.5 * (velocity[1:] + velocity[:-1]) * 0.05, axis=0)])
    np.testing.assert_allclose(position, trapezoid, atol=1e-12)
    tf = [m.transforms[0] for _, m in got["/tf"]]
    assert {(f.header.frame_id, f.child_frame_id) for f in tf} == {("odom", "base_link")}
    np.testing.assert_allclose([[f.transform.translation.x, f.transform.translation.y] for f in tf], run.x[:, :2])
    refs = [m for _, m in got["/mecanum_mpc/reference"]]
    np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y] for p in refs], run.reference[:, :2])
    path_msg = got["/mecanum_mpc/reference_path"][0][1]
    assert path_msg.header.frame_id == "odom" and len(path_msg.poses) == n
    assert [_stamp(p.header) for p in path_msg.poses] == list(stamps)


def test_a_bag_round_trips_through_read_log(tmp_path):
    run = _run()
    for suffix in (".mcap", ".db3", ""):  # no suffix: a bag folder, which rosbags' reader opens too
        back = logs.read_log(logs.write_log(run, tmp_path / f"run{suffix}"))
        np.testing.assert_allclose(back.t, run.t, atol=1e-9)
        np.testing.assert_allclose(back.x, run.x, atol=1e-12)  # the heading comes back unwound past pi
        np.testing.assert_allclose(back.u, run.u, atol=1e-12)
        assert back.reference is None and back.meta["controller"] == "pi"
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["metadata.yaml", "run.mcap"]
    with Reader(tmp_path / "run") as reader:
        assert sum(c.msgcount for c in reader.connections if c.topic == "/odom") == len(run)
    with pytest.raises(ValueError, match="already exists"):
        logs.write_log(run, tmp_path / "run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.db3", "run.mcap"]


def test_an_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    from mecanum_mpc.bags import write

    original = write._write_messages

    def interrupted(writer, t, *rest):
        original(writer, t[:5], *(r[:5] if isinstance(r, np.ndarray) else r for r in rest))
        raise KeyboardInterrupt

    monkeypatch.setattr(write, "_write_messages", interrupted)
    with pytest.raises(KeyboardInterrupt):
        logs.write_log(_run(), tmp_path / "run.mcap")
    assert list(tmp_path.iterdir()) == []


def test_track_writes_a_bag(tmp_path, monkeypatch, capsys):
    # (compare names its two logs as for CSV, tests/test_cli.py; the SQLite form: the tests above)
    monkeypatch.chdir(tmp_path)
    assert main(["track", "--controller", "pi", "--duration", "1", "--log", "run.mcap", "--quiet"]) == 0
    capsys.readouterr()
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]
    with AnyReader([tmp_path / "run.mcap"], default_typestore=STORE) as reader:
        (conn,) = [c for c in reader.connections if c.topic == "/mecanum_mpc/meta"]
        meta = json.loads(reader.deserialize(next(reader.messages([conn]))[2], conn.msgtype).data)
        odom = sum(c.msgcount for c in reader.connections if c.topic == "/odom")
    assert meta["controller"] == "pi" and meta["trajectory"] == "lemniscate"
    assert odom == 200  # the PI's 200 Hz for 1 s


# -- alignment and the wheel check, against hand-made oracles -------------------------------------------------------
def test_hold_means_average_a_held_signal_over_each_interval():
    ts = np.array([0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.030])
    values = np.array([[1.0], [2.0], [3.0], [4.0], [5.0], [6.0], [7.0]])
    grid = np.array([0.0, 0.02, 0.03])
    # [0, 0.02): 1, 2, 3, 4 for 5 ms each; [0.02, 0.03): 5, 6; the last point: the value in force there
    np.testing.assert_allclose(align.hold_means(ts, values, grid)[:, 0], [2.5, 5.5, 7.0])
    # a grid point between samples: [0.0075, 0.0175) holds 2 for 2.5 ms, 3 for 5, 4 for 2.5
    np.testing.assert_allclose(align.hold_means(ts, values, np.array([0.0075, 0.0175]))[0, 0], 3.0)


def test_the_wheel_check_names_a_swapped_or_reversed_joint():
    rng = np.random.default_rng(0)
    twist = np.column_stack([np.sin(np.linspace(0, 9, 300)), rng.normal(0, 0.3, 300), np.cos(np.linspace(0, 5, 300))])
    implied = twist @ IK.T
    names = ("fl", "fr", "rl", "rr")
    align.check_wheels(implied + rng.normal(0, 0.1, implied.shape), implied, names, "bag")
    with pytest.raises(ValueError, match=r"joint 'fl' named for wheel 1 \(front-left\) turns like wheel 2"):
        align.check_wheels(implied[:, [1, 0, 2, 3]], implied, names, "bag")
    with pytest.raises(ValueError, match="joint 'rr' named for wheel 4 .* turns backward"):
        align.check_wheels(implied * np.array([1, 1, 1, -1]), implied, names, "bag")


def test_bag_names_from_a_toml_table(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text('[bag]\nodom_topic = "/base/odom"\nwheel_joints = ["a", "b", "c", "d"]\n')
    topics = BagTopics.from_toml(path)
    assert (topics.odom_topic, topics.joints_topic, topics.wheel_joints) == ("/base/odom", "/joint_states",
                                                                             ("a", "b", "c", "d"))
    path.write_text('[bag]\nodom = "/odom"\n')
    with pytest.raises(ValueError, match="unknown key 'odom'"):
        BagTopics.from_toml(path)
    with pytest.raises(ValueError, match="names a joint twice"):
        BagTopics(wheel_joints=("a", "a", "b", "c"))


# -- a robot's bag, written here with rosbags directly -------------------------------------------------------------
ODOM_TOPIC, IMU_TOPIC = "/mecanum_drive_controller/odometry", "/imu/data"
# the bag lists the wheels in another order than ours (wheels 1-4: FL, FR, RL, RR), with one joint that is no wheel
BAG_JOINTS = ["rear_right_wheel_joint", "front_left_wheel_joint", "lidar_mount_joint", "rear_left_wheel_joint",
              "front_right_wheel_joint"]
WHEEL_COLUMN = [1, 4, 3, 0]  # BAG_JOINTS' index of wheel 1, 2, 3, 4
EPOCH = 1_750_000_000 * 1_000_000_000  # stamps of a real clock, ns
STEP = 0.005  # the simulation's and the joint states' period: 200 Hz; odometry every 4th (50 Hz), IMU every 2nd


def simulate_robot(truth: RobotParams, duration: float, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (n,), x (n, 6), u (n, 4)) of a robot driven by random held torques plus a ripple that changes every
    5 ms, u[k] applied from t[k] to t[k + 1]."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / STEP)) + 1
    t = np.arange(n) * STEP
    u = np.zeros((n, 4))
    k = 0
    while k < n:
        hold = int(rng.uniform(0.1, 0.5) / STEP)
        u[k : k + hold] = rng.uniform(-0.4, 0.4, 4)
        k += hold
    u += 0.08 * np.sin(2 * np.pi * 7.0 * t[:, None] + np.arange(4))
    F = MecanumModel(truth, "seed").discretize(STEP, steps=2).mapaccum(n - 1)
    x = np.vstack([np.zeros((1, 6)), np.asarray(F(np.zeros(6), u[:-1].T)).T])
    return t, x, u


def _header(ns: int, frame: str):
    T = STORE.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame)


def write_robot_bag(folder: Path, t: np.ndarray, x: np.ndarray, u: np.ndarray, *, seed: int = 8,
                    storage=StoragePlugin.MCAP, joints=BAG_JOINTS, odom_type="nav_msgs/msg/Odometry",
                    twist_in_odom: bool = False, gyro_sign: float = 1.0) -> Path:
    """The bag ``ros2 bag record`` would make of the robot: odometry at 50 Hz, joint states at 200 Hz, an IMU
    at 100 Hz on its own stamps (between the odometry's), each with noise, received 1 ms after its stamp."""
    T = STORE.types
    rng = np.random.default_rng(seed)
    zeros9, zeros36 = np.zeros(9), np.zeros(36)
    wheel_speed = x[:, 3:6] @ IK.T
    angle = np.cumsum(wheel_speed * STEP, axis=0)
    with Writer(folder, version=9, storage_plugin=storage) as writer:
        odom = writer.add_connection(ODOM_TOPIC, odom_type, typestore=STORE)
        joint = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
        imu = writer.add_connection(IMU_TOPIC, "sensor_msgs/msg/Imu", typestore=STORE)
        for k in range(t.shape[0]):
            ns = EPOCH + int(round(t[k] * 1e9))
            position, velocity, effort = (np.zeros(len(joints)) for _ in range(3))
            columns = [joints.index(BAG_JOINTS[c]) for c in WHEEL_COLUMN] if joints is BAG_JOINTS else WHEEL_COLUMN
            position[columns], effort[columns] = angle[k], u[k]
            velocity[columns] = wheel_speed[k] + rng.normal(0, 0.05, 4)
            msg = T["sensor_msgs/msg/JointState"](header=_header(ns, ""), name=list(joints), position=position,
                                                  velocity=velocity, effort=effort)
            writer.write(joint, ns + 1_000_000, STORE.serialize_cdr(msg, msg.__msgtype__))
            if k % 2 == 1:
                gyro = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0,
                                                      z=gyro_sign * float(x[k, 5] + rng.normal(0, 0.005)))
                msg = T["sensor_msgs/msg/Imu"](
                    header=_header(ns, "imu_link"), orientation=T["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(x[k, 2] / 2), w=math.cos(x[k, 2] / 2)),
                    orientation_covariance=zeros9, angular_velocity=gyro, angular_velocity_covariance=zeros9,
                    linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81),
                    linear_acceleration_covariance=zeros9)
                writer.write(imu, ns + 1_000_000, STORE.serialize_cdr(msg, msg.__msgtype__))
            if k % 4 == 0:
                px, py, yaw = x[k, :3] + rng.normal(0, 0.001, 3)
                vx, vy, w = x[k, 3:] + rng.normal(0, [0.005, 0.005, 0.02])
                if twist_in_odom:  # a driver's mistake: the velocity rotated into the fixed frame
                    c, s = math.cos(x[k, 2]), math.sin(x[k, 2])
                    vx, vy = c * vx - s * vy, s * vx + c * vy
                V3 = T["geometry_msgs/msg/Vector3"]
                msg = T["nav_msgs/msg/Odometry"](
                    header=_header(ns, "odom"), child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=px, y=py, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                                      w=math.cos(yaw / 2))), covariance=zeros36),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                        linear=V3(x=vx, y=vy, z=0.0), angular=V3(x=0.0, y=0.0, z=w)), covariance=zeros36))
                if odom_type == "nav_msgs/msg/Odometry":
                    writer.write(odom, ns + 1_000_000, STORE.serialize_cdr(msg, msg.__msgtype__))
    return folder


def test_a_robots_bag_is_identified_within_2_percent(tmp_path, capsys):
    truth = RobotParams(mass=13.0, inertia=0.55, viscous_friction=1.6, rotational_friction=0.3)
    t, x, u = simulate_robot(truth, 10.0)
    bag = write_robot_bag(tmp_path / "robot_run", t, x, u)
    known = tmp_path / "known.toml"
    RobotParams(wheel_radius=R, half_length=L).to_toml(known)  # the geometry; the four fitted start elsewhere
    status = main(["identify", str(bag), "--odom-topic", ODOM_TOPIC, "--imu-topic", IMU_TOPIC, "--known", str(known),
                   "--out", str(tmp_path / "fitted.toml")])
    out = capsys.readouterr().out
    assert status == 0, out
    fitted = RobotParams.from_toml(tmp_path / "fitted.toml")
    assert abs(fitted.mass / truth.mass - 1) < 0.02, (fitted, out)
    assert abs(fitted.inertia / truth.inertia - 1) < 0.02, (fitted, out)
    # the log it fitted is on the odometry's 50 Hz stamps, from the first one the other streams cover
    log = logs.read_log(bag, topics=BagTopics(odom_topic=ODOM_TOPIC, imu_topic=IMU_TOPIC))
    # the IMU spans 5 ms to 9.995 s: the odometry from 0.02 s to 9.98 s
    assert len(log) == 499 and np.allclose(np.diff(log.t), 0.02, atol=1e-9)
    assert log.meta["bag"]["start_stamp_ns"] == EPOCH + 20_000_000
    # each interval's torque is the mean of the four 200 Hz efforts held in it, in our wheel order
    held = u[4 : 4 + 4 * 498].reshape(498, 4, 4).mean(axis=1)
    np.testing.assert_allclose(log.u[:-1], held, atol=1e-12)
    # the yaw rate is the IMU's (noise 0.005 rad/s, two samples interpolated), not the odometry's (0.02 rad/s)
    assert np.sqrt(np.mean((log.x[:, 5] - x[4::4, 5][: len(log)]) ** 2)) < 0.008


@pytest.mark.parametrize("mistake, message", [
    ({"twist_in_odom": True}, "moves the pose as a velocity in the odom frame would"),
    ({"gyro_sign": -1.0}, "turns the heading the other way"),
])
def test_a_twist_in_the_wrong_frame_or_sign_is_refused(tmp_path, mistake, message):
    # (the same bag without the mistake passes: the identification test above)
    t, x, u = simulate_robot(RobotParams(), 2.5)
    assert np.ptp(x[:, 2]) > 1.0  # the robot turns: the frames differ
    topics = BagTopics(odom_topic=ODOM_TOPIC, imu_topic=IMU_TOPIC)
    with pytest.raises(ValueError, match=message):
        logs.read_log(write_robot_bag(tmp_path / "wrong", t, x, u, **mistake), topics=topics)
