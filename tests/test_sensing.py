"""The sensors' streams against their specifications, the [sensors] TOML table, and the slip plant against the
model it extends."""

import dataclasses
import math

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, kinematics
from mecanum_mpc.plants import SlipPlant, augmented_step, initial_augmented, wheel_speeds
from mecanum_mpc.sensing import (Encoders, EncoderReading, Gyro, GyroReading, PoseReading, PoseSensor, Sensors,
                                 SensorStreams, realistic)


def _run_streams(sensors, duration, x_of_t, angles_of_t):
    """The streams of a robot whose state and wheel angles are given functions of time."""
    streams = SensorStreams(sensors)
    streams.sample(0.0, x_of_t(0.0), angles_of_t(0.0))
    for t in streams.times(duration):
        if t > 0:
            streams.sample(t, x_of_t(t), angles_of_t(t))
    return streams


def test_each_sensor_samples_at_its_own_rate_and_times():
    s = realistic()
    streams = _run_streams(s, 1.0, lambda t: np.zeros(6), lambda t: np.zeros(4))
    by_kind = {k: [r.t for r in streams.log if r.kind == k] for k in ("encoders", "gyro", "pose")}
    assert len(by_kind["encoders"]) == 501 and len(by_kind["gyro"]) == 201 and len(by_kind["pose"]) == 21
    np.testing.assert_allclose(np.diff(by_kind["encoders"]), 1 / 500, atol=1e-12)
    np.testing.assert_allclose(np.diff(by_kind["gyro"]), 1 / 200, atol=1e-12)


def test_encoders_count_the_floor_of_the_wheel_angle_in_quanta():
    enc = Encoders(counts_per_rev=2048, rate=100.0)
    rates = np.array([3.0, -7.5, 11.0, 0.25])
    streams = _run_streams(Sensors(encoders=enc), 2.0, lambda t: np.zeros(6), lambda t: rates * t)
    q = 2 * math.pi / 2048
    for r in streams.log:
        assert isinstance(r, EncoderReading)
        angle = rates * r.t
        assert np.all(r.counts * q <= angle + 1e-12) and np.all(angle < (r.counts + 1) * q + 1e-12)


def test_gyro_noise_and_bias_walk_match_their_densities():
    g = Gyro(rate=400.0, noise_density=1e-3, bias_walk=0.0, bias=0.01)
    streams = _run_streams(Sensors(gyro=g), 20.0, lambda t: np.array([0, 0, 0, 0, 0, 0.3]), lambda t: np.zeros(4))
    rates = np.array([r.rate for r in streams.log if isinstance(r, GyroReading)])
    n = rates.size
    sigma = 1e-3 * math.sqrt(400.0)
    assert abs(np.mean(rates) - 0.31) < 4 * sigma / math.sqrt(n)
    assert abs(np.std(rates) / sigma - 1) < 0.05
    # the bias alone: a random walk whose increments over dt have variance bias_walk^2 dt
    walk = Gyro(rate=100.0, noise_density=0.0, bias_walk=2e-3, bias=0.0)
    streams = _run_streams(Sensors(gyro=walk, seed=3), 40.0, lambda t: np.zeros(6), lambda t: np.zeros(4))
    b = np.array([v for _, v in streams.bias])
    assert abs(np.var(np.diff(b)) / (2e-3**2 * 0.01) - 1) < 0.1


def test_pose_arrives_late_noisy_sometimes_wrong_or_lost():
    p = PoseSensor(rate=50.0, latency=0.08, noise=(0.01, 0.02, 0.005), outlier_rate=0.1, outlier_size=0.5,
                   dropout_rate=0.2)
    truth = np.array([1.0, -2.0, 0.5, 0, 0, 0])
    streams = _run_streams(Sensors(pose=p, seed=1), 80.0, lambda t: truth, lambda t: np.zeros(4))
    poses = [r for r in streams.log if isinstance(r, PoseReading)]
    made = 80 * 50 + 1
    assert abs(len(poses) / made - 0.8) < 0.02  # 20 % dropped
    assert all(abs(r.arrival - r.t - 0.08) < 1e-12 for r in poses)
    outlier_times = set(streams.outliers)
    assert abs(len(outlier_times) / len(poses) - 0.1) < 0.015
    err = np.array([r.pose - truth[:3] for r in poses if r.t not in outlier_times])
    np.testing.assert_allclose(np.std(err, axis=0), [0.01, 0.02, 0.005], rtol=0.05)
    jumps = np.array([np.hypot(*(r.pose[:2] - truth[:2])) for r in poses if r.t in outlier_times])
    assert np.all(np.abs(jumps - 0.5) < 0.1)
    # delivered only once arrived
    streams2 = SensorStreams(Sensors(pose=PoseSensor(latency=0.06)))
    streams2.sample(0.0, truth, np.zeros(4))
    assert streams2.deliver(0.05) == [] and len(streams2.deliver(0.06)) == 1


def test_streams_are_seeded_and_independent_of_the_other_sensors():
    def gyro_rates(sensors):
        st = _run_streams(sensors, 1.0, lambda t: np.zeros(6), lambda t: np.zeros(4))
        return [r.rate for r in st.log if isinstance(r, GyroReading)]

    full = realistic(seed=7)
    assert gyro_rates(full) == gyro_rates(full)
    assert gyro_rates(full) == gyro_rates(Sensors(gyro=full.gyro, seed=7))
    assert gyro_rates(full) != gyro_rates(realistic(seed=8))


def test_sensors_toml_round_trip_and_pinned_keys(tmp_path):
    path = tmp_path / "sensors.toml"
    path.write_text(
        "[sensors]\nseed = 4\n"
        "[sensors.encoders]\ncounts_per_rev = 1024\nrate = 250.0\n"
        "[sensors.gyro]\nrate = 100.0\nnoise_density = 1e-4\nbias_walk = 1e-5\nbias = 0.002\n"
        "[sensors.pose]\nrate = 10.0\nlatency = 0.1\nnoise = [0.004, 0.005, 0.01]\noutlier_rate = 0.02\n"
        "outlier_size = 0.3\n"
    )
    s = Sensors.from_toml(path)
    assert s.seed == 4 and s.encoders == Encoders(1024, 250.0)
    assert s.gyro == Gyro(100.0, 1e-4, 1e-5, 0.002)
    assert s.pose == PoseSensor(10.0, 0.1, (0.004, 0.005, 0.01), 0.02, 0.3)
    again = tmp_path / "again.toml"
    again.write_text(s.to_toml())
    assert Sensors.from_toml(again) == s
    only_pose = tmp_path / "pose.toml"
    only_pose.write_text("[sensors]\n[sensors.pose]\nrate = 30.0\n")
    s2 = Sensors.from_toml(only_pose)
    assert s2.encoders is None and s2.gyro is None and s2.pose.rate == 30.0


@pytest.mark.parametrize("text, match", [
    ("[sensors]\n[sensors.encoders]\ncounts = 5\n", "unknown key sensors.encoders.'counts'"),
    ("[sensors]\n[sensors.pose]\nnoise = [0.1, 0.1]\n", "pose.noise"),
    ("[sensors]\n[sensors.gyro]\nrate = -1.0\n", "gyro.rate=-1.0 must be positive"),
    ("[sensors]\nseed = 0\n", "no sensor given"),
    ("[robot]\nmass = 3.0\n", "has no \\[sensors\\] table"),
    ("[sensors]\n[sensors.pose]\noutlier_rate = 1.5\n", "pose.outlier_rate=1.5"),
])
def test_bad_sensor_files_name_the_key(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        Sensors.from_toml(path)


def test_slip_plant_below_the_grip_is_the_model_and_its_wheels_roll():
    model = MecanumModel()
    plant = SlipPlant(model.params, friction_coefficient=0.3)
    step = augmented_step(plant, 4)
    x = np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.4])
    u = np.array([0.2, -0.1, 0.3, -0.25])  # every |T| below the grip torque 0.368 N m
    assert np.max(np.abs(u)) < plant.grip_torque
    xa = np.asarray(step(initial_augmented(plant, x), u, np.zeros(3), 0.05)).ravel()
    ref = np.asarray(model.discretize(0.05, steps=4)(x, u)).ravel()
    np.testing.assert_allclose(xa[:6], ref, atol=1e-12)
    np.testing.assert_allclose(xa[6:10], 0.0, atol=1e-15)
    np.testing.assert_allclose(wheel_speeds(plant, xa), kinematics.inverse_kinematics_matrix(model.params) @ xa[3:6])


def test_slip_plant_beyond_the_grip_moves_less_and_its_wheels_spin():
    model = MecanumModel()
    plant = SlipPlant(model.params, friction_coefficient=0.2, wheel_inertia=2e-3, regrip_time=0.1)
    tg = plant.grip_torque
    u = np.full(4, 0.5)  # all forward, above the grip
    xa = initial_augmented(plant, np.zeros(6))
    step = augmented_step(plant, 4)
    xa = np.asarray(step(xa, u, np.zeros(3), 0.1)).ravel()
    # the body moves as under the grip torque, the wheels spin: s' = (T - T_grip)/I_w - s/t_regrip
    body = np.asarray(model.discretize(0.1, steps=4)(np.zeros(6), np.full(4, tg))).ravel()
    np.testing.assert_allclose(xa[:6], body, atol=1e-12)
    excess = (0.5 - tg) / 2e-3
    expected_slip = excess * 0.1 * (1 - math.exp(-0.1 / 0.1))
    np.testing.assert_allclose(xa[6:10], expected_slip, rtol=1e-4)  # RK4, h / t_regrip = 0.25
    assert np.all(wheel_speeds(plant, xa) > kinematics.inverse_kinematics_matrix(model.params) @ xa[3:6] + 5)


def test_sensor_values_are_checked():
    with pytest.raises(ValueError, match="encoders.counts_per_rev"):
        Encoders(counts_per_rev=0)
    with pytest.raises(ValueError, match="pose.latency"):
        PoseSensor(latency=-0.1)
    with pytest.raises(ValueError, match="friction_coefficient"):
        SlipPlant(friction_coefficient=0.0)
    s = realistic()
    assert dataclasses.replace(s.pose, outlier_rate=0.02).outlier_rate == 0.02
