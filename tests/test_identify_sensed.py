"""`identify` from sensor logs (encoder counts, gyro, pose; no velocities): the log written and read back, refused
when it holds nothing to fit, the slip found from the encoders against the plant's own grip, and the parameters
of the slip plant recovered through the command line. The oracle is the simulated plant's parameters."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, logs, simulate, trajectory
from mecanum_mpc.cli.main import main
from mecanum_mpc.identify import OpenLoop, excitation, identify
from mecanum_mpc.identify.sensed import SLIP_MARGIN, slip_intervals
from mecanum_mpc.plants import SlipPlant
from mecanum_mpc.sensing import Sensors

SENSORS = Sensors.from_toml(Path(__file__).resolve().parent.parent / "examples" / "sensors.toml")
TRUTH = RobotParams()
#: The fit starts from these (the geometry right, the dynamics off by 30-50 %): it must move to the truth.
START = TRUTH.replace(mass=14.0, inertia=0.3, viscous_friction=1.5, rotational_friction=0.1)


def sensor_run(plant, duration, seed, level=0.8, **pose):
    """An excitation run (random torques up to ``level`` times the limit) with the realistic suite (its pose
    sensor changed by ``pose``), as a sensor log that records its sensors and its robot."""
    model = MecanumModel(TRUTH)
    t, u = excitation(duration, 0.01, TRUTH.torque_max, level=level, seed=seed)
    sensors = SENSORS.replace(seed=seed, pose=dataclasses.replace(SENSORS.pose, **pose))
    res = simulate(OpenLoop(model, t, u), trajectory.line(), np.zeros(6), duration=duration, dt=0.01, plant=plant,
                   sensors=sensors)
    meta = {"sensors": dataclasses.asdict(sensors), "params": {"values": dataclasses.asdict(TRUTH)}}
    meta["params"]["values"]["torque_mapping"] = TRUTH.torque_mapping.value
    return res, logs.sensor_log(res, meta=meta)


@pytest.fixture(scope="module")
def slip_log(tmp_path_factory):
    """8 s of excitation of the slip plant (torques up to 0.4 N m against a grip of 0.37 N m: the wheels slip
    in about a quarter of it), written as a sensor log."""
    root = tmp_path_factory.mktemp("sensed")
    plant = SlipPlant(TRUTH)
    res, log = sensor_run(plant, 8.0, seed=1)
    path = logs.write_log(log, root / "slip.npz")
    # the same run's states as a CSV that says they are an estimator's (what track --sensors --estimator writes)
    logs.write_log(logs.from_result(res, meta={**log.meta, "state_estimator": "ekf"}), root / "estimated.csv")
    return root, path, log, plant


def test_a_sensor_log_reads_back_as_written(slip_log):
    _, path, log, _ = slip_log
    back = logs.load_log(path)
    assert isinstance(back, logs.SensorLog)
    np.testing.assert_array_equal(back.t, log.t)
    np.testing.assert_array_equal(back.u, log.u)
    assert set(back.streams) == set(logs.STREAM_KEYS)
    for key in logs.STREAM_KEYS:
        np.testing.assert_array_equal(back.streams[key], log.streams[key])
    assert back.meta["sensors"]["encoders"]["counts_per_rev"] == 2048
    assert "vx" not in np.load(path).files  # no state, no velocities


def test_a_run_log_with_sensors_is_read_as_a_sensor_log(tmp_path):
    """What ``track --sensors --log run.npz`` writes holds the states and the raw streams: the streams win."""
    res, _ = sensor_run(MecanumModel(TRUTH), 0.5, seed=0)
    path = logs.write_log(logs.from_result(res), tmp_path / "run.npz")
    assert {"x", "vx", "encoders_counts", "gyro_rate", "pose"} <= set(np.load(path).files)
    back = logs.load_log(path)
    assert isinstance(back, logs.SensorLog) and back.has("encoders") and back.has("gyro") and back.has("pose")
    assert isinstance(logs.read_log(path), logs.RunLog)  # the states are still there for whoever wants them


def test_a_log_with_neither_streams_nor_states_gets_one_line(tmp_path, capsys):
    path = tmp_path / "torques.npz"
    np.savez(path, t=np.arange(50) * 0.01, **{f"T{i}": np.zeros(50) for i in range(1, 5)})
    status = main(["identify", str(path), "--assume-reference", "--out", str(tmp_path / "fit.toml")])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and "neither the state columns" in err and "sensor streams" in err
    assert not (tmp_path / "fit.toml").exists()


def test_bad_sensor_logs_are_refused_naming_the_problem(slip_log):
    _, _, log, _ = slip_log
    with pytest.raises(ValueError, match="counts_per_rev"):
        identify(dataclasses.replace(log, meta={}), known=START)
    streams = dict(log.streams)
    del streams["gyro_rate"]
    with pytest.raises(ValueError, match="gyro stream lacks its 'gyro_rate'"):
        logs.SensorLog(log.t, log.u, streams)
    streams = dict(log.streams, encoders_t=log.streams["encoders_t"][::-1].copy())
    with pytest.raises(ValueError, match="does not increase"):
        logs.SensorLog(log.t, log.u, streams)
    only_gyro = {k: v for k, v in log.streams.items() if k.startswith("gyro")}
    with pytest.raises(ValueError, match="needs the encoder counts"):
        identify(dataclasses.replace(log, streams=only_gyro), known=START)


def test_a_log_of_estimated_states_says_the_fit_leans_toward_the_model(slip_log, capsys):
    root, _, _, _ = slip_log
    status = main(["identify", str(root / "estimated.csv"), "--fit", "mass,viscous_friction", "--out",
                   str(root / "states.toml")])
    err = capsys.readouterr().err
    assert status == 0
    assert "are the ekf estimate, made with the model's parameters" in err and ".npz" in err


def test_the_slip_residual_flags_the_plants_slip(slip_log):
    """Against the plant's own grip torque: every interval in which a wheel's torque exceeds the grip by 0.02 N m
    (a slip that grows 10 rad/s^2) is flagged; on the plant that does not slip, nothing is."""
    _, _, log, plant = slip_log
    model = MecanumModel(TRUTH)
    quantum = 2 * np.pi / 2048
    slipping, _ = slip_intervals(log, model, quantum)
    excess = np.max(np.abs(log.u[:-1]), axis=1) - plant.grip_torque
    assert np.mean(excess > 0) > 0.2  # the log does slip
    assert np.all(slipping[excess > 0.02])
    # what is flagged is slip: a torque over the grip within the margin before, or within the margin and three
    # regrip times (the slip decaying, 0.3 s) after
    over = np.flatnonzero(excess > 0)
    after, before = int(round((SLIP_MARGIN + 3 * plant.regrip_time) / 0.01)), int(round(SLIP_MARGIN / 0.01))
    near = np.array([np.any((over >= k - after) & (over <= k + before)) for k in range(excess.shape[0])])
    assert np.all(near[slipping])
    _, rolling = sensor_run(MecanumModel(TRUTH), 2.0, seed=3)
    assert not np.any(slip_intervals(rolling, model, quantum)[0])


@pytest.mark.slow
def test_identify_recovers_the_slip_plants_mass_and_inertia_from_its_sensor_log(slip_log, capsys):
    """``mecanum-mpc identify slip.npz --known START.toml``: mass and inertia within 5 %, the frictions within
    10 %, from a start 30-50 % off; the slip is reported, the TOML and JSON written."""
    root, path, _, _ = slip_log
    START.to_toml(root / "start.toml")
    out, js = root / "fit.toml", root / "fit.json"
    status = main(["identify", str(path), "--known", str(root / "start.toml"), "--segment", "1", "--out", str(out),
                   "--json", str(js)])
    text = capsys.readouterr().out
    assert status == 0, text
    assert "sensor streams (encoders, gyro, pose)" in text and "slip left out" in text
    fitted = RobotParams.from_toml(out)
    for name, tol in (("mass", 0.05), ("inertia", 0.05), ("viscous_friction", 0.10), ("rotational_friction", 0.10)):
        assert abs(getattr(fitted, name) / getattr(TRUTH, name) - 1) < tol, (name, getattr(fitted, name))
    record = json.loads(js.read_text())
    assert record["sensed"]["slip_fraction"] > 0.1
    bias, se = record["sensed"]["gyro_bias"], record["sensed"]["gyro_bias_standard_error"]
    assert abs(bias - SENSORS.gyro.bias) < 5 * se + 1e-3
    for name in ("mass", "inertia"):
        lo, hi = record["interval"][name]
        assert lo < record["params"][name] < hi


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 4])
def test_the_intervals_cover_the_slip_plants_mass_and_inertia(seed):
    """On other excitations and sensor draws (6 s each): mass and inertia within 5 % and inside their 95 %
    intervals (over seeds 1-4 of 10 s logs the intervals of mass and inertia held the truth 8 times in 8, those of
    the frictions 6 in 8: the slip not seen widens what is left, docs/identification.md)."""
    _, log = sensor_run(SlipPlant(TRUTH), 6.0, seed=seed)
    result = identify(log, known=START, segment=1.0)
    assert result.sensed["slip_fraction"] > 0.1
    for name in ("mass", "inertia"):
        value = getattr(result.params, name)
        assert abs(value / getattr(TRUTH, name) - 1) < 0.05
        lo, hi = result.interval[name]
        assert lo <= getattr(TRUTH, name) <= hi, (name, lo, hi)


@pytest.mark.slow
def test_pose_outliers_are_left_out():
    """3 % of the poses 0.3 m off: at least as many poses are left out after the first pass, and mass and inertia
    stay within 0.1 %."""
    res, log = sensor_run(SlipPlant(TRUTH), 6.0, seed=5, outlier_rate=0.03, outlier_size=0.3)
    poses = [r for r in res.sensor_log if r.kind == "pose"]
    tp, pose = np.array([r.t for r in poses]), np.array([r.pose for r in poses])
    off = np.hypot(pose[:, 0] - np.interp(tp, res.t, res.x[:, 0]), pose[:, 1] - np.interp(tp, res.t, res.x[:, 1]))
    assert np.count_nonzero(off > 0.1) >= 2
    result = identify(log, known=START, segment=1.0)
    assert result.sensed["pose_outliers"] >= np.count_nonzero(off > 0.1)
    assert any("outliers" in w for w in result.warnings)
    for name in ("mass", "inertia"):
        assert abs(getattr(result.params, name) / getattr(TRUTH, name) - 1) < 1e-3


def test_a_sensed_run_written_as_a_bag_reads_back_as_the_same_sensor_log(tmp_path):
    """The streams on their topics (encoders as joint states, the gyro as an IMU, the pose with covariance logged
    on arrival): the counts and rates exactly, the times to the nanosecond, the poses to rounding."""
    pytest.importorskip("rosbags", reason="bag logs need the [ros] extra (rosbags)")
    res, sensed = sensor_run(MecanumModel(TRUTH), 0.5, seed=0)
    path = logs.write_log(logs.from_result(res, meta=sensed.meta), tmp_path / "run.mcap")
    back = logs.load_log(path)
    assert isinstance(back, logs.SensorLog)
    np.testing.assert_array_equal(back.streams["encoders_counts"], sensed.streams["encoders_counts"])
    np.testing.assert_array_equal(back.streams["gyro_rate"], sensed.streams["gyro_rate"])
    np.testing.assert_allclose(back.streams["pose"], sensed.streams["pose"], atol=1e-12)
    for key in ("encoders_t", "gyro_t", "pose_t", "pose_arrival"):
        np.testing.assert_allclose(back.streams[key], sensed.streams[key], atol=1e-9)
    np.testing.assert_allclose(back.t, sensed.t, atol=1e-9)
    np.testing.assert_allclose(back.u, sensed.u, atol=1e-12)
