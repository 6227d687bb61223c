"""What the run commands write: logs that are the run's (read back against the same case run here), the run's
settings in the JSON and the NPZ log, a configuration file under the flags, animations, and codegen's output."""

import hashlib
import json
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest

from mecanum_mpc import config, logs
from mecanum_mpc.control.pi import default_gains
from mecanum_mpc.model import MecanumModel
from mecanum_mpc.params import RobotParams
from mecanum_mpc.sweep import Case, simulate_case


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    path = tmp_path_factory.mktemp("robot") / "robot.toml"
    RobotParams(mass=11.0).to_toml(path)
    return path


def test_track_logs_the_run_and_its_settings(tmp_path, robot):
    r = cli("track", "--controller", "pi", "--duration", "1", "--params", str(robot), "--log", str(tmp_path / "run.csv"),
            "--json", str(tmp_path / "run.json"))
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # stderr is not a terminal: no progress bar
    log = logs.read_log(tmp_path / "run.csv")
    # oracle: the same case run here (the simulator is deterministic)
    res = simulate_case(Case(controller="pi", duration=1.0, params=RobotParams(mass=11.0)))
    expected = logs.from_result(res)
    for name in ("t", "x", "u", "reference"):
        assert np.array_equal(getattr(log, name), getattr(expected, name)), name
    meta = json.loads((tmp_path / "run.json").read_text())["meta"]
    assert meta["params"]["file"] == str(robot)
    assert meta["params"]["sha256"] == hashlib.sha256(robot.read_bytes()).hexdigest()
    assert meta["params"]["values"]["mass"] == 11.0
    gains = default_gains(MecanumModel(RobotParams(mass=11.0)), 0.005)  # derived from the robot in the file
    assert meta["pi"]["dt"] == 0.005 and meta["pi"]["gains"]["position_kp"] == gains.position_kp
    assert meta["versions"] == {name: metadata.version(name) for name in ("mecanum_mpc", "casadi", "numpy", "osqp")}
    assert meta["cpu"] and meta["config"] == {"file": None, "sha256": None}
    assert f"robot: {robot}" in r.stdout and "pi gains:" in r.stdout and "CPU:" in r.stdout


def test_compare_writes_a_log_per_controller_with_its_meta(tmp_path):
    r = cli("compare", "--duration", "1", "--log", str(tmp_path / "cmp.npz"), "--json", str(tmp_path / "cmp.json"))
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp-mpc.npz", "cmp-pi.npz", "cmp.json"]
    data = json.loads((tmp_path / "cmp.json").read_text())
    for name, steps in (("mpc", 20), ("pi", 200)):
        log = logs.read_log(tmp_path / f"cmp-{name}.npz")
        assert len(log) == steps == data[name]["steps"]
        assert log.meta["controller"] == name
        assert log.meta["versions"] == data[name]["meta"]["versions"]
        assert np.max(log.record["solve_time_s"]) * 1e3 == pytest.approx(data[name]["solve_time_ms"]["max"], rel=1e-12)
    mpc = logs.read_log(tmp_path / "cmp-mpc.npz").meta
    assert mpc["solver"]["name"] == "rti" and mpc["solver"]["qp_solver"] == "osqp"
    assert mpc["ocp"]["horizon"] == 20 and mpc["ocp"]["dt"] == 0.05
    assert np.array_equal(mpc["ocp"]["Q"], np.diag([100.0, 100.0, 50.0, 1.0, 1.0, 1.0]))
    assert "x_pred" not in logs.read_log(tmp_path / "cmp-mpc.npz").record  # predictions only for --animate


def test_flags_override_the_config_file_which_overrides_the_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[ocp]\nhorizon = 10\ndt = 0.1\nR = [0.2, 0.2, 0.2, 0.2]\n[pi]\ndt = 0.01\n")
    both = tmp_path / "both.json"
    r = cli("compare", "--config", str(path), "--horizon", "15", "--duration", "1", "--json", str(both))
    assert r.returncode == 0, r.stderr
    data = json.loads(both.read_text())
    ocp = data["mpc"]["meta"]["ocp"]
    assert ocp["horizon"] == 15  # the flag
    assert ocp["dt"] == 0.1 and data["mpc"]["steps"] == 10  # the file
    assert np.array_equal(ocp["R"], 0.2 * np.eye(4))
    assert data["pi"]["meta"]["pi"]["dt"] == 0.01 and data["pi"]["steps"] == 100
    assert ocp["slack_l1"] == 1000.0  # the default
    assert data["mpc"]["meta"]["config"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    r = cli("track", "--config", str(path), "--dt", "0.05", "--duration", "1", "--json", str(tmp_path / "one.json"))
    assert r.returncode == 0, r.stderr
    ocp = json.loads((tmp_path / "one.json").read_text())["meta"]["ocp"]
    assert ocp["horizon"] == 10 and ocp["dt"] == 0.05


def test_the_printed_default_config_reproduces_the_default_run(tmp_path):
    r = cli("config", "--default")
    assert r.returncode == 0 and r.stdout == config.default_toml()
    path = tmp_path / "controller.toml"
    path.write_text(r.stdout)
    runs = {}
    for name, extra in (("plain", []), ("config", ["--config", str(path)])):
        out = tmp_path / f"{name}.json"
        r = cli("compare", "--duration", "2", "--json", str(out), *extra)
        assert r.returncode == 0, r.stderr
        runs[name] = json.loads(out.read_text())
    for controller in ("mpc", "pi"):
        a, b = runs["plain"][controller], runs["config"][controller]
        for key in ("rmse_position", "rmse_heading", "max_abs_torque", "effort", "energy", "steps"):
            assert a[key] == b[key], (controller, key)  # the same closed loop, bit for bit
        for section in ("solver", "ocp", "observer", "pi"):
            assert a["meta"].get(section) == b["meta"].get(section), (controller, section)


def test_mp4_without_ffmpeg_is_a_clear_error(tmp_path):
    import os

    env = {**os.environ, "PATH": str(tmp_path)}  # no ffmpeg on it
    r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", "track", "--duration", "1", "--animate", "run.mp4"],
                       capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert r.returncode == 2 and "needs ffmpeg on the PATH" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_animate_writes_a_gif_of_the_run(tmp_path):
    from PIL import Image

    r = cli("compare", "--duration", "1", "--animate", str(tmp_path / "run.gif"), "--quiet")
    assert r.returncode == 0, r.stderr
    with Image.open(tmp_path / "run.gif") as img:
        assert img.n_frames == 11


def test_codegen_creates_parents_follows_the_config_and_guards_the_generated_problem(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[ocp]\nhorizon = 10\nQ = [200.0, 200.0, 50.0, 1.0, 1.0, 1.0]\n")
    out = tmp_path / "a" / "b" / "solver"
    r = cli("codegen", "--out", str(out), "--config", str(path), "--build")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["horizon"] == 10
    assert np.array_equal(manifest["weights"]["Q"], np.diag([200.0, 200.0, 50.0, 1.0, 1.0, 1.0]))
    ok = cli("track", "--solver", f"codegen:{out}", "--config", str(path), "--duration", "1", "--json",
             str(tmp_path / "cg.json"))
    assert ok.returncode == 0, ok.stderr
    meta = json.loads((tmp_path / "cg.json").read_text())["meta"]
    assert meta["ocp"]["horizon"] == 10 and meta["solver"]["generated"] is True
    other = tmp_path / "other.toml"
    other.write_text("[ocp]\nhorizon = 10\n")  # the default Q: not the generated problem
    bad = cli("track", "--solver", f"codegen:{out}", "--config", str(other), "--duration", "1")
    assert bad.returncode == 2 and "[ocp] Q = " in bad.stderr and "the generated solver has" in bad.stderr



def test_a_generated_solver_runs_the_robot_of_params_in_the_solver_and_the_plant_alike(tmp_path):
    from mecanum_mpc import codegen, metrics, simulate, trajectory

    heavy, light = tmp_path / "heavy.toml", tmp_path / "light.toml"
    RobotParams(mass=12.0).to_toml(heavy)
    RobotParams(mass=8.0, inertia=0.3).to_toml(light)
    out = tmp_path / "solver"
    r = cli("codegen", "--out", str(out), "--params", str(heavy), "--horizon", "10", "--build")
    assert r.returncode == 0, r.stderr
    runs = {}
    for name, extra in (("default", []), ("light", ["--params", str(light)])):
        path = tmp_path / f"{name}.json"
        r = cli("track", "--solver", f"codegen:{out}", "--duration", "2", "--json", str(path), *extra)
        assert r.returncode == 0, r.stderr
        runs[name] = json.loads(path.read_text())
    assert runs["default"]["meta"]["params"]["values"]["mass"] == 12.0  # without --params: the generated robot
    assert runs["light"]["meta"]["params"]["values"]["mass"] == 8.0

    # oracle: the same closed loops run here, the solver's run-time parameters set by hand
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])

    def run(solver_params, plant_params):
        solver = codegen.load(out)
        solver.set_params(solver_params)
        return metrics.summarize(simulate(solver, ref, x0, duration=2.0, plant=MecanumModel(plant_params)))

    lighter = RobotParams(mass=8.0, inertia=0.3)
    both = run(lighter, lighter)
    plant_only = run(RobotParams(mass=12.0), lighter)  # what --params did before: a silent model mismatch
    assert runs["light"]["rmse_position"] == pytest.approx(both["rmse_position"], rel=1e-12)
    assert abs(both["rmse_position"] - plant_only["rmse_position"]) > 1e-4
    generated = run(RobotParams(mass=12.0), RobotParams(mass=12.0))
    assert runs["default"]["rmse_position"] == pytest.approx(generated["rmse_position"], rel=1e-12)
