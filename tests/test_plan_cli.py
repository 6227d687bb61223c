"""`mecanum-mpc plan`: a path CSV in, a trajectory CSV out that `track` reads and that is still feasible when read
back; bad input is one line on stderr, exit status 2 and nothing written (its cases are in tests/test_cli_catalog.py).
Runs as a subprocess."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import RobotParams
from mecanum_mpc import trajectory as tr

from test_timing import ZIGZAG, limits_used


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def write_path(path: Path, points: np.ndarray, header: str = "x,y") -> Path:
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in points) + "\n",
                    encoding="utf-8")
    return path


def test_plan_writes_a_feasible_trajectory_that_track_follows(tmp_path: Path) -> None:
    src = write_path(tmp_path / "zigzag.csv", ZIGZAG)
    out, png = tmp_path / "timed.csv", tmp_path / "profile.png"
    r = cli("plan", str(src), "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    duration = float(re.search(r"planned in ([0-9.]+) s", r.stdout).group(1))
    shares = [float(x) for x in re.findall(r"([0-9.]+)%", r.stdout)]
    assert len(shares) == 3 and sum(shares) == pytest.approx(100.0, abs=0.2)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = tr.from_csv(out)
    planned = tr.time_optimal(ZIGZAG)
    assert back.t_end == pytest.approx(planned.duration, rel=1e-12)
    assert duration == pytest.approx(planned.duration, rel=1e-3)
    ends = back.sample(np.array([0.0, back.t_end]))
    np.testing.assert_allclose(ends.velocity_global, 0.0, rtol=0, atol=1e-12)  # at rest at both ends
    # read back through the CSV's Hermite splines: within 0.5 % of the 0.9 torque limit and 1e-4 of the wheel-speed
    # one, on a grid twenty times finer than its rows
    p = RobotParams()
    torque, wheel = limits_used(back, np.linspace(0.0, back.t_end, 20 * 3185 + 1))
    assert torque <= 0.9 * p.torque_max * 1.005
    assert wheel <= 0.9 * p.wheel_speed_max * (1 + 1e-4)
    run = tmp_path / "run.json"
    r = cli("track", "--trajectory", str(out), "--x0", "0,0,0", "--json", str(run))
    assert r.returncode == 0, r.stderr
    summary = json.loads(run.read_text())
    assert summary["wheel_speed_violation"] == 0 and summary["failures"] == 0


def test_plan_follows_a_theta_column_and_takes_the_options(tmp_path: Path) -> None:
    theta = np.linspace(0.0, 1.0, ZIGZAG.shape[0])
    src = write_path(tmp_path / "turning.csv", np.column_stack([ZIGZAG, theta]), header="x,y,theta")
    robot = tmp_path / "robot.toml"
    robot.write_text("mass = 12.0\ntorque_max = 0.6\n", encoding="utf-8")
    out = tmp_path / "timed.csv"
    r = cli("plan", str(src), "--out", str(out), "--margin", "0.2", "--params", str(robot),
            "--variant", "rigid_body", "--grid", "120")
    assert r.returncode == 0, r.stderr
    back = tr.from_csv(out)
    planned = tr.time_optimal(src, RobotParams(mass=12.0, torque_max=0.6), variant="rigid_body", margin=0.2,
                              heading=None, grid=120)
    assert back.t_end == pytest.approx(planned.duration, rel=1e-12)
    assert back.sample(back.t_end).pose[2] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("args", [["--margin", "-1"], ["--heading", "path"]])
def test_bad_input_exits_2_from_the_command(tmp_path: Path, args: list) -> None:
    write_path(tmp_path / "path.csv", ZIGZAG[:20])
    r = cli("plan", "path.csv", *args, "--out", "timed.csv", cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "timed.csv").exists()
