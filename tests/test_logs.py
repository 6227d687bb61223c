"""Run logs: the log's meaning checked against the plant (the torques of a row take the logged state to the next
row's), exact round trips through CSV and NPZ, a robot's own CSV, and bad logs refused with the row and column."""

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, simulate, trajectory
from mecanum_mpc.control.pi import CascadedPI
from mecanum_mpc.logs import LOG_COLUMNS, RunLog, from_result, read_log, write_log

MODEL = MecanumModel()


@pytest.fixture(scope="module")
def run():
    ref = trajectory.circle()
    return simulate(CascadedPI(MODEL, dt=0.01), ref, [0.1, -0.9, 0.3], duration=2.0, keep_predictions=False)


def test_a_rows_torques_take_its_state_to_the_next_row(run):
    """Noise-free: the logged state is the plant's, and F(x_k, u_k) over the row's interval is x_{k+1}."""
    log = from_result(run)
    step = MODEL.discretize(0.01, steps=10)  # the simulator's plant integration
    predicted = np.array([np.asarray(step(log.x[k], log.u[k])).ravel() for k in range(len(log) - 1)])
    assert np.max(np.abs(predicted - log.x[1:])) < 1e-12
    assert np.allclose(log.reference, trajectory.circle().sample(log.t).state, atol=0, rtol=0)


def test_with_a_delay_the_log_holds_the_applied_torques():
    ref = trajectory.circle()
    res = simulate(CascadedPI(MODEL, dt=0.01), ref, [0.1, -0.9, 0.3], duration=1.0, delay=0.03)
    log = from_result(res)
    assert np.array_equal(log.u[3:], res.u[:-3]) and not np.any(log.u[:3])
    step = MODEL.discretize(0.01, steps=10)
    assert np.allclose(np.asarray(step(log.x[10], log.u[10])).ravel(), log.x[11], atol=1e-12, rtol=0)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_is_exact(run, tmp_path, suffix):
    path = write_log(run, tmp_path / f"run{suffix}")
    back = read_log(path)
    log = from_result(run)
    for name in ("t", "x", "u", "reference"):
        assert np.array_equal(getattr(back, name), getattr(log, name)), name
    if suffix == ".npz":
        assert back.meta["controller"] == "pi" and back.meta["control_dt"] == 0.01
        assert list(back.record["status"][:2]) == ["ok", "ok"]
        assert np.array_equal(back.record["u_commanded"], run.u)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"run{suffix}"]  # no temporary file left


def test_a_robots_csv_in_another_column_order_with_extra_columns(tmp_path):
    path = tmp_path / "robot.csv"
    rows = ["T4,T3,T2,T1,Omega,VY,VX,Theta,Y,X,T,battery"]
    for k in range(3):
        rows.append(f"0.4,0.3,0.2,0.1,{k},0,0.5,0,0,{k * 0.1},{k * 0.02},12.1")
    path.write_text("\n".join(rows) + "\n")
    log = read_log(path)
    assert np.allclose(log.t, [0, 0.02, 0.04]) and np.allclose(log.u[0], [0.1, 0.2, 0.3, 0.4])
    assert np.allclose(log.x[2], [0.2, 0, 0, 0.5, 0, 2]) and log.reference is None


def _csv(tmp_path, text, name="bad.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


HEADER = ",".join(LOG_COLUMNS)
ROW = "{t},0,0,0,0,0,0,0,0,0,0"


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "is empty"),
        (HEADER.replace("T1", "T_1") + "\n" + ROW.format(t=0) + "\n", r"missing column\(s\) 'T1'.*unknown column\(s\) 'T_1'"),
        (HEADER + "\n" + ROW.format(t=0) + "\n" + "0.1,nan,0,0,0,0,0,0,0,0,0\n", r"row 3, column 'x': 'nan' is not finite"),
        (HEADER + "\n" + ROW.format(t=0) + "\n" + "0.1,a,0,0,0,0,0,0,0,0,0\n", r"row 3, column 'x': 'a' is not a number"),
        (HEADER + "\n" + ROW.format(t=0) + "\n" + ROW.format(t=0.2) + "\n" + ROW.format(t=0.1) + "\n",
         r"row 4: t = 0.1 does not increase"),
        (HEADER + "\n" + ROW.format(t=0) + "\n", r"1 row\(s\), at least 2"),
        (HEADER + "\n" + ROW.format(t=0) + ",9\n", r"row 2 has 12 cells, the header has 11"),
    ],
)
def test_bad_csv_logs(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        read_log(_csv(tmp_path, text))


def test_bad_paths(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_log(tmp_path / "none.csv")
    with pytest.raises(ValueError, match=r"must end in \.csv or \.npz"):
        read_log(_csv(tmp_path, HEADER, "run.txt"))
    with pytest.raises(ValueError, match="not a readable NPZ"):
        read_log(_csv(tmp_path, "not a zip", "run.npz"))
    log = RunLog(np.arange(2.0), np.zeros((2, 6)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"must end in \.csv or \.npz"):
        write_log(log, tmp_path / "run.json")
    assert RobotParams()  # the log module needs nothing else


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_a_log_of_poses_gets_its_velocities_differentiated(tmp_path, suffix):
    # a circle of radius 2 m at 0.5 rad/s, heading along it: vx = r w, vy = 0, omega = w in the robot frame; the
    # second-order differences are exact to (w h)^2 / 6 inside (1e-5 here) and to w h / 2 at the ends
    r, w, h = 2.0, 0.5, 0.02
    t = np.arange(200) * h
    pose = np.column_stack([r * np.cos(w * t), r * np.sin(w * t), w * t + np.pi / 2])
    pose[:, 2] = np.angle(np.exp(1j * pose[:, 2]))  # wrapped, as a robot logs it
    u = np.zeros((200, 4))
    if suffix == ".csv":
        path = tmp_path / "poses.csv"
        rows = np.column_stack([t, pose, u])
        path.write_text("t,x,y,theta,T1,T2,T3,T4\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in rows))
    else:
        path = tmp_path / "poses.npz"
        np.savez(path, t=t, x=pose[:, 0], y=pose[:, 1], theta=pose[:, 2], **{f"T{i + 1}": u[:, i] for i in range(4)})
    log = read_log(path)
    assert log.meta["velocities"] == "differentiated from the poses"
    exact = np.array([r * w, 0.0, w])
    assert np.max(np.abs(log.x[1:-1, 3:] - exact)) <= 2e-5 * r * w
    assert np.max(np.abs(log.x[[0, -1], 3:] - exact)) <= w * h / 2 * r * w
    with pytest.raises(ValueError, match=r"missing column\(s\) 'vx'"):  # one velocity missing is a missing column
        read_log(_csv(tmp_path, HEADER.replace(",vx", "") + "\n" + "0,0,0,0,0,0,0,0,0,0\n" * 3))
