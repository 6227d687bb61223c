"""Where `identify` takes the parameters it does not fit (``--known``, the log's own record, or the reference robot
only when asked), on a robot whose geometry is not the reference's; the toolkit's own PI log; intervals that
widen when the residuals are not white noise. Logs are made by the command line itself (``track --log``)."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import RobotParams, identify, logs
from mecanum_mpc.cli.identify import known_robot
from mecanum_mpc.cli.main import main
from mecanum_mpc.identify import checks, problem, record, start
from mecanum_mpc.model import ModelVariant

from test_identify import NOISE, drawn_plant, synthetic_log

EXAMPLE_ROBOT = Path(__file__).resolve().parent.parent / "examples" / "robot.toml"
#: A robot whose geometry differs from the reference robot's (half length 0.2, inertia 0.48, beta 0.2).
GEOMETRY = RobotParams(half_length=0.22, inertia=0.4, rotational_friction=0.25)


def _run(capsys, *args):
    status = main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def geometry_logs(tmp_path_factory):
    """A PI run on the square by ``track --log``, as NPZ and CSV (both record the robot), and the CSV without its
    comment lines (a robot's own logger, which records nothing)."""
    root = tmp_path_factory.mktemp("geometry")
    robot = root / "robot.toml"
    GEOMETRY.to_toml(robot)
    for suffix in (".npz", ".csv"):
        status = main(["track", "--controller", "pi", "--trajectory", "square", "--duration", "4", "--params",
                       str(robot), "--log", str(root / f"run{suffix}"), "--quiet"])
        assert status == 0
    lines = (root / "run.csv").read_text().splitlines()
    assert lines[0].startswith("# meta: {")
    (root / "bare.csv").write_text("\n".join(ln for ln in lines if not ln.startswith("#")) + "\n")
    return root


def test_csv_and_npz_logs_record_the_same_robot(geometry_logs):
    npz, csv = (logs.read_log(geometry_logs / f"run{s}") for s in (".npz", ".csv"))
    assert csv.meta["params"]["values"] == npz.meta["params"]["values"]
    assert record.recorded_robot(csv) == GEOMETRY
    assert logs.read_log(geometry_logs / "bare.csv").meta == {}
    np.testing.assert_array_equal(csv.x, npz.x)


@pytest.mark.parametrize("case", ["record", "known"])
def test_a_robot_of_another_geometry_is_identified_from_its_record_or_known(geometry_logs, tmp_path, capsys, case):
    args = [str(geometry_logs / "run.npz")] if case == "record" else [
        str(geometry_logs / "bare.csv"), "--known", str(geometry_logs / "robot.toml")]
    status, out, err = _run(capsys, "identify", *args, "--out", str(tmp_path / "fit.toml"),
                            "--json", str(tmp_path / "fit.json"))
    assert status == 0, err
    fitted = RobotParams.from_toml(tmp_path / "fit.toml")
    assert abs(fitted.mass / GEOMETRY.mass - 1) < 0.02 and abs(fitted.inertia / GEOMETRY.inertia - 1) < 0.02
    assert fitted.half_length == 0.22  # written from where the unfitted values came, not the reference
    said = "the robot run.npz records" if case == "record" else "--known"
    assert f"parameters not fitted from {said}" in out.replace(str(geometry_logs) + "/", "")
    assert json.loads((tmp_path / "fit.json").read_text())["known_from"] == "known"


def test_without_a_record_or_known_the_command_refuses(geometry_logs, tmp_path, capsys):
    status, out, err = _run(capsys, "identify", str(geometry_logs / "bare.csv"), "--out", str(tmp_path / "f.toml"))
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert "records no robot" in err and "--known ROBOT.toml" in err and "--assume-reference" in err
    assert list(tmp_path.iterdir()) == []


def test_assuming_the_reference_says_what_it_scales(geometry_logs, tmp_path, capsys):
    status, out, err = _run(capsys, "identify", str(geometry_logs / "bare.csv"), "--assume-reference",
                            "--out", str(tmp_path / "f.toml"))
    assert status == 0, err
    assert "inertia and rotational friction with half_length/wheel_radius" in err
    # the oracle of that warning: the yaw torque's lever is proportional to L, so the fit finds I L_ref / L
    fitted = RobotParams.from_toml(tmp_path / "f.toml")
    assert fitted.inertia == pytest.approx(GEOMETRY.inertia * 0.2 / 0.22, rel=1e-6)
    assert fitted.mass == pytest.approx(GEOMETRY.mass, rel=1e-6)


def test_the_toolkits_own_pi_log_is_identified(tmp_path, capsys, monkeypatch):
    # track --controller pi --trajectory square --params examples/robot.toml --log run.csv, then identify run.csv:
    # the batch regression of the starting point on 200 Hz closed-loop rows (once a math domain error)
    monkeypatch.chdir(tmp_path)
    robot = RobotParams.from_toml(EXAMPLE_ROBOT)
    assert main(["track", "--controller", "pi", "--trajectory", "square", "--duration", "4", "--params",
                 str(EXAMPLE_ROBOT), "--log", "run.csv", "--quiet"]) == 0
    capsys.readouterr()
    log = logs.read_log("run.csv")
    data = problem.prepare(log, 2.0)
    first = start.starting_point(data.y, data.u, data.h, RobotParams(), ModelVariant.SEED, identify.FITTABLE,
                                 checks.noise_std(data.y))
    assert abs(first.mass / robot.mass - 1) < 0.05  # from the reference robot's, near the truth before the fit
    status, out, err = _run(capsys, "identify", "run.csv", "--fit", "mass,viscous_friction", "--out", "fit.toml")
    assert status == 0, err
    assert RobotParams.from_toml(tmp_path / "fit.toml").mass == pytest.approx(robot.mass, rel=1e-6)


def test_coloured_noise_widens_the_intervals_and_says_so():
    # velocities and poses with noise averaged over 20 samples (a filtered sensor): the Gauss-Newton intervals
    # take every residual as independent and would be several times too narrow
    truth = drawn_plant(1)
    log = synthetic_log(truth, "seed", 1, duration=14.0, noise=0.0)
    rng = np.random.default_rng(1)
    white = rng.normal(size=(len(log) + 19, 6)) * np.array(NOISE) * 3
    coloured = np.column_stack([np.convolve(white[:, i], np.ones(20) / np.sqrt(20), "valid") for i in range(6)])
    result = identify.identify(logs.RunLog(log.t, log.x + coloured, log.u), known=truth)
    assert min(result.widened.values()) > 1.5, result.widened
    assert np.all(result.residual_correlation > 0.8)
    assert result.warnings and "not white noise" in result.warnings[0]
    for name, (lo, hi) in result.interval.items():
        assert lo <= getattr(truth, name) <= hi, (name, lo, hi)
    # the widened errors are the segments' spread: the one that moved most is more than 2 unwidened errors off
    z = max(abs(np.log(getattr(result.params, n) / getattr(truth, n))) * getattr(result.params, n)
            / result.standard_error[n] * result.widened[n] for n in result.fitted)
    assert z > 2.0


def test_white_noise_keeps_the_gauss_newton_intervals():
    truth = drawn_plant(2)
    result = identify.identify(synthetic_log(truth, "seed", 2, duration=12.0), known=truth)
    assert set(result.widened.values()) == {1.0} and result.warnings == ()
    assert np.all(np.abs(result.residual_correlation) < 0.2)


def _pose_csv(path, log):
    rows = np.column_stack([log.t, log.x[:, :3], log.u])
    path.write_text("t,x,y,theta,T1,T2,T3,T4\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return path


def test_a_log_of_poses_is_differentiated_and_fitted_on_its_poses(tmp_path):
    truth = drawn_plant(0)
    clean = synthetic_log(truth, "seed", 0, duration=12.0, noise=0.0)
    # noise-free poses: second-order differences of the 50 Hz poses against the simulated velocities (within 3 %
    # where the torques switch, the acceleration jumping within a difference's span; 1 % in RMS)
    read = logs.read_log(_pose_csv(tmp_path / "clean.csv", clean))
    assert read.meta["velocities"] == logs.DIFFERENTIATED
    np.testing.assert_allclose(read.x[1:-1, 3:], clean.x[1:-1, 3:], rtol=0.03, atol=0.02)
    error = read.x[1:-1, 3:] - clean.x[1:-1, 3:]
    assert np.all(np.sqrt(np.mean(error**2, axis=0)) < 1e-2 * np.sqrt(np.mean(clean.x[:, 3:] ** 2, axis=0)))
    np.testing.assert_array_equal(read.x[:, :3], clean.x[:, :3])
    noisy = synthetic_log(truth, "seed", 0, duration=12.0, noise=NOISE[:3] + (0.0, 0.0, 0.0))
    result = identify.identify(_pose_csv(tmp_path / "poses.csv", noisy), known=truth)
    assert result.poses_only and "poses only" in result.summary()
    err = result.relative_error(truth)
    assert abs(err["mass"]) < 0.02 and abs(err["inertia"]) < 0.02, err
    for name, (lo, hi) in result.interval.items():
        assert lo <= getattr(truth, name) <= hi, (name, lo, hi)
    # the poses are fitted to their noise; the differentiated velocities (noise sqrt(2)/(2 dt) times the poses')
    # carry no weight
    np.testing.assert_allclose(result.rms_fit[:3], NOISE[:3], rtol=0.15)


def test_a_partial_known_file_takes_the_rest_from_the_record_and_a_disagreement_is_said(geometry_logs, tmp_path,
                                                                                         capsys):
    (tmp_path / "partial.toml").write_text("mass = 10.0\n")
    status, out, err = _run(capsys, "identify", str(geometry_logs / "run.npz"), "--known", str(tmp_path / "partial.toml"),
                            "--fit", "mass,viscous_friction", "--out", str(tmp_path / "f.toml"))
    assert status == 0 and err == "", err
    fitted = RobotParams.from_toml(tmp_path / "f.toml")
    assert fitted.half_length == 0.22 and fitted.inertia == GEOMETRY.inertia  # from the record, not the reference
    # a file that contradicts the record's geometry is used, and said
    (tmp_path / "wrong.toml").write_text("half_length = 0.2\n")
    args = argparse.Namespace(known=tmp_path / "wrong.toml", assume_reference=False)
    known, said, notes = known_robot(args, logs.read_log(geometry_logs / "run.npz"))
    assert known.half_length == 0.2 and known.inertia == GEOMETRY.inertia and said.startswith("--known")
    assert len(notes) == 1 and "differ (half_length 0.2 vs 0.22): --known is used" in notes[0]


def test_a_dropped_row_of_a_uniform_log_is_warned_about():
    t = np.arange(500) * 0.02
    assert checks.dropped_rows(t, "log.csv") is None
    message = checks.dropped_rows(np.delete(t, 200), "log.csv")
    assert message.startswith("log.csv: 1 interval(s) of 1.5 times the median 0.02 s or more (the first from t = 3.98 s "
                              "to 4.02 s)") and "rows dropped?" in message
    jitter = np.cumsum(np.random.default_rng(0).uniform(0.01, 0.03, 500))  # a non-uniform log: its own business
    assert checks.dropped_rows(jitter, "log.csv") is None
