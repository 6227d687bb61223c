"""What a run of `track` / `compare` faces and what it says about it: the matrix's conditions as options, a
reference that ends in motion, the verdict line, the header's solver options, the default configuration's
comments. (The warned runs, as a user types them, are in test_cli_catalog.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mecanum_mpc import metrics, trajectory
from mecanum_mpc.cli import _scenario
from mecanum_mpc.cli._report import _settings_lines, format_verdict
from mecanum_mpc.cli.main import main
from mecanum_mpc.params import RobotParams
from mecanum_mpc.sweep import Case, simulate_case


def test_a_reference_that_ends_in_motion_runs_past_its_end(tmp_path):
    square = trajectory.get("square")  # 0.4 m/s at its end, t = 20 s
    duration, note = _scenario.reference_end(square, None, 1.0)
    assert duration == 20.0 + _scenario.PAST_END
    assert note.startswith("note: the reference ends in motion at t=20 s (0.4 m/s, 0 rad/s) and then stops")
    duration, warning = _scenario.reference_end(square, 20.0, 1.0)  # ends as the reference stops: warned
    assert duration == 20.0 and warning.startswith("warning: the reference ends in motion")
    assert "--duration 23 runs 3 s past it" in warning
    assert _scenario.reference_end(square, 10.0, 1.0) == (10.0, None)  # the stop is beyond the preview
    assert _scenario.reference_end(square, 30.0, 1.0) == (30.0, None)
    assert _scenario.reference_end(trajectory.get("lemniscate"), None, 1.0) == (None, None)  # no end
    (tmp_path / "rest.csv").write_text("t,x,y,theta,vx,vy,omega\n0,0,0,0,0,0,0\n1,0.5,0,0,1,0,0\n2,1,0,0,1,0,0\n"
                                      "3,1.5,0,0,0,0,0\n")
    at_rest = trajectory.from_csv(tmp_path / "rest.csv")
    assert _scenario.reference_end(at_rest, None, 1.0) == (None, None)


def _summary(settled, whole):
    return {"rmse_position_settled": settled, "rmse_position": whole}


def test_the_verdict_names_the_better_controller_by_how_much_and_calls_ties():
    line = format_verdict({"mpc": _summary(1e-3, 0.02), "pi": _summary(2.5e-3, 0.021)})
    assert line == ("verdict: settled position RMSE, t >= 5 s: the mpc settles lower by 2.5x (mpc 0.001 m vs pi "
                    "0.0025 m); position RMSE over the whole run: a tie (mpc 0.02 m vs pi 0.021 m, within 10%)")
    line = format_verdict({"mpc": _summary(6.55e-4, 0.03), "pi": _summary(7.65e-9, 0.06)})
    assert "the pi settles lower by 8.56e+04x" in line and "the mpc tracks better by 2x" in line
    line = format_verdict({"mpc": _summary(4e-7, None), "pi": _summary(9e-7, None)})
    assert "a tie (mpc 4e-07 m vs pi 9e-07 m, both below 1 um)" in line
    assert "position RMSE over the whole run: n/a (no samples)" in line


def test_the_header_shows_only_the_options_of_the_backend_that_ran():
    solver = {"name": "ipopt", "qp_solver": "osqp", "ipopt_options": {"tol": 1e-8}, "sqp_options": {"x": 1},
              "osqp_settings": {"eps_abs": 1e-5}, "rti_iterations": 1, "jit": False}
    line = _settings_lines({"controller": "mpc", "solver": solver, "observer": {"gain": None}})[0]
    assert line == "mpc: solver ipopt (ipopt_options {tol: 1e-08}, jit false), observer gain none"
    rti = {"name": "rti", "qp_solver": "daqp", "osqp_settings": {"eps_abs": 1e-5}, "qp_options": {"a": 1},
           "rti_iterations": 1, "jit": False, "ipopt_options": {"tol": 1e-8}}
    line = _settings_lines({"controller": "mpc", "solver": rti, "observer": {"gain": None}})[0]
    assert line == "mpc: solver rti (qp_solver daqp, qp_options {a: 1}, rti_iterations 1, jit false), observer gain none"


def test_the_default_configuration_describes_each_option_once(capsys):
    assert main(["config", "--default"]) == 0
    comments = [line for line in capsys.readouterr().out.splitlines() if line.startswith("# ") and len(line) > 60]
    assert len(comments) == len(set(comments))
    assert "# ipopt_options, sqp_options, fatrop_options (mapping, optional)" in "\n".join(comments)


def test_the_conditions_reach_the_plant_as_the_matrix_gives_them(tmp_path, monkeypatch, capfd):
    # the options against the same Case built by hand (the matrix's fields): the same run to the last digit
    monkeypatch.chdir(tmp_path)
    heavy = RobotParams().replace(mass=RobotParams().mass * 1.3, inertia=RobotParams().inertia * 0.8)
    Path("heavy.toml").write_text(heavy.to_toml())
    argv = ["track", "--controller", "pi", "--duration", "1.5", "--noise", "0.005,0.005,0.005,0.02,0.02,0.05",
            "--delay", "0.01", "--disturbance", "0.5,0.5,8,-8,0.5", "--plant-params", "heavy.toml",
            "--json", "run.json"]
    assert main(argv) == 0
    capfd.readouterr()
    data = json.loads(Path("run.json").read_text())
    case = Case(controller="pi", duration=1.5, noise_std=(0.005, 0.005, 0.005, 0.02, 0.02, 0.05), delay=0.01,
                pulse=(0.5, 0.5, 8.0, -8.0, 0.5), plant_scale=(("mass", 1.3), ("inertia", 0.8)))
    expected = metrics.summarize(simulate_case(case))
    assert data["rmse_position"] == pytest.approx(expected["rmse_position"], rel=1e-12)
    nominal = metrics.summarize(simulate_case(Case(controller="pi", duration=1.5)))
    assert abs(data["rmse_position"] - nominal["rmse_position"]) > 1e-4  # the conditions changed the run
    conditions = data["meta"]["conditions"]
    assert conditions["delay"] == 0.01 and conditions["disturbance"] == [0.5, 0.5, 8.0, -8.0, 0.5]
    assert conditions["plant_params"] == "heavy.toml"
    assert conditions["plant_scale"] == pytest.approx({"mass": 1.3, "inertia": 0.8}, rel=1e-12)
