"""Every bad input of the command line, each one line of CATALOG: exit status 2, one line on stderr naming the
problem, nothing on stdout (no solver's message either), no traceback, nothing written. The cases run through the
entry point in-process (``cli.main.main``, every file descriptor captured) to spare an interpreter start each;
the memory-limit case runs as a subprocess.

A case is ``(args, fragment)``: the fragment must appear in the one stderr line. In ``args``, a bare name of
FILES is a file written into the case's empty working folder first, and ``{solver}`` / ``{unbuilt}`` are a
generated folder (N = 10, dt = 0.05 s) with and without its library (an empty file: nothing loads it)."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, TrackingOCP, codegen
from mecanum_mpc.cli.main import main

LINE = "x,y\n0,0\n1,0\n"
FILES = {
    "badcol.csv": "t,x,y\n0,0,0\n1,1,1\n2,2,2\n3,3,3\n",
    "fast.csv": "t,x,y,theta\n0,0,0,0\n1,1000,0,0\n2,2000,0,0\n3,3000,0,0\n",  # 1000 m/s: 500 times the top speed
    "unknown_key.toml": "weight = 3.0\n",
    "negative_mass.toml": "mass = -1.0\n",
    "power_consistent.toml": 'torque_mapping = "power_consistent"\n',
    "q_shape.toml": "[ocp]\nQ = [1.0, 2.0, 3.0]\n",
    "horizon_0.toml": "[ocp]\nhorizon = 0\n",
    "t_column.csv": "t,x,y\n0,0,0\n1,1,0\n",
    "nan_path.csv": "x,y\n0,0\n1,nan\n",
    "one_point.csv": "x,y\n0,0\n",
    "repeated.csv": "x,y\n1,1\n1,1\n",
    "inf_theta.csv": "x,y,theta\n0,0,0\n1,0,inf\n",
    "line.csv": LINE,
    "line_theta.csv": "x,y,theta\n0,0,0\n1,0,0\n",
    "existing/": None,  # an empty folder
    "fast10.csv": "t,x,y,theta,vx,vy,omega\n0,0,0,0,10,0,0\n1,10,0,0,10,0,0\n2,20,0,0,10,0,0\n3,30,0,0,10,0,0\n",
    "moving.csv": "t,x,y,theta\n0,0,0,0\n1,0.2,0,0\n2,0.4,0,0\n3,0.6,0,0\n",  # 0.2 m/s to its end
    "one_iteration.toml": "[solver.osqp_settings]\nmax_iter = 1\n",  # OSQP stops before any step is solved
    # logs: 30 rows that read, a robot's own (no record of the robot), one in milliseconds, a bad meta comment
    "norobot.csv": "t,x,y,theta,vx,vy,omega,T1,T2,T3,T4\n" + "".join(f"{k * 0.02:g},0,0,0,0,0,0,0,0,0,0\n"
                                                                      for k in range(30)),
    "ms.csv": "t,x,y,theta,vx,vy,omega,T1,T2,T3,T4\n" + "".join(f"{k * 20},0,0,0,0,0,0,0,0,0,0\n" for k in range(30)),
    "badmeta.csv": "# meta: [1, 2]\nt,x,y,theta,vx,vy,omega,T1,T2,T3,T4\n0,0,0,0,0,0,0,0,0,0,0\n",
    "waypoints.csv": "x,y\n0,0\n1.5,0\n1.5,1.0\n0.5,1.0\n0.5,2.0\n2.5,2.0\n",  # examples/path.csv
    "back.csv": "x,y\n0,0\n1,0\n0,0\n",
    "back_theta.csv": "x,y,theta\n0,0,0\n1,0,0\n1,0,3.14159\n0,0,3.14159\n",
}

CATALOG: list[tuple[list[str], str]] = [
    # -- track / compare: options
    (["track", "--solver", "ipop"], "solver 'ipop' is not one of"),
    (["track", "--controller", "lqr"], "invalid choice: 'lqr'"),
    (["track", "--horizon", "0"], "horizon '0' must be an integer >= 1"),
    (["track", "--dt", "0"], "dt '0' must be a positive"),
    (["track", "--dt", "-0.1"], "dt '-0.1' must be a positive"),
    (["track", "--duration", "nan"], "duration 'nan'"),
    (["track", "--trajectory", "spiral"], "trajectory 'spiral' is not one of"),
    (["track", "--trajectory", "missing.csv"], "trajectory file 'missing.csv' does not exist"),
    (["track", "--trajectory", "badcol.csv"], "theta"),
    (["track", "--x0", "1,nan,0"], "x0 '1,nan,0'"),
    (["track", "--plant", "rigid"], "invalid choice: 'rigid'"),
    (["track", "--params", "nope.toml"], "does not exist"),
    (["track", "--params", "unknown_key.toml"], "unknown key 'weight'"),
    (["track", "--params", "negative_mass.toml"], "mass=-1.0 must be positive"),
    (["compare", "--pi-dt", "0.03"], "no common recording period"),
    (["track", "--controller", "pi", "--solver", "ipopt", "--horizon", "50"],
     "--solver ipopt, --horizon 50 apply to the mpc, not to --controller pi: drop them or use --controller mpc"),
    (["track", "--pi-dt", "0.01"], "--pi-dt 0.01 applies to the pi, not to --controller mpc"),
    (["track", "--trajectory", "existing/"], "trajectory 'existing/' is a directory, expected a trajectory file"),
    (["track", "--trajectory", "existing"], "trajectory 'existing' is a directory"),
    # -- the conditions of the scenario matrix
    (["track", "--noise", "-0.1"], "noise '-0.1' must be one standard deviation or six"),
    (["track", "--noise", "1,2"], "noise '1,2' must be one standard deviation or six"),
    (["track", "--delay", "-1"], "delay '-1' must be a number of seconds >= 0"),
    (["compare", "--delay", "0.01"], "--delay 0.01 s is not a multiple of the mpc's control period 0.05 s"),
    (["track", "--disturbance", "6,0.5,8"], "disturbance '6,0.5,8' must be START,LENGTH,FX,FY,T"),
    (["track", "--disturbance", "6,0,8,0,0"], "--disturbance: the pulse's length 0 s must be positive"),
    (["track", "--plant-params", "nope.toml"], "does not exist"),
    (["track", "--plant-params", "negative_mass.toml"], "mass=-1.0 must be positive"),
    (["track", "--plant-params", "power_consistent.toml"], "has torque_mapping 'power_consistent', the model 'seed'"),
    # -- outputs and configurations
    (["track", "--json", "no/such/dir/out.json"], "does not exist"),
    (["track", "--log", "run.txt"], "--log 'run.txt' must end in .csv or .npz"),
    (["track", "--log", "existing"], "--log 'existing' already exists (a bag folder is written new)"),
    (["compare", "--log", "no/dir/run.csv"], "does not exist"),
    (["track", "--animate", "run.avi"], "must end in .gif or .mp4"),
    (["track", "--config", "missing.toml"], "config file 'missing.toml' does not exist"),
    (["track", "--config", "q_shape.toml"], "q_shape.toml: [ocp]: Q has shape (3,)"),
    (["config"], "config: nothing to do"),
    # -- two outputs on one path, an output over an input, an output nothing can be written in: before the run
    (["track", "--json", "same.csv", "--log", "same.csv"],
     "--log 'same.csv' and --json 'same.csv' are the same file: give each its own path"),
    (["track", "--json", "x.png", "--plot", "x.png"], "--plot 'x.png' and --json 'x.png' are the same file"),
    (["compare", "--log", "c.csv", "--json", "c-mpc.csv"],
     "--log 'c.csv' (the mpc's log 'c-mpc.csv') and --json 'c-mpc.csv' are the same file"),
    (["track", "--trajectory", "fast.csv", "--log", "fast.csv"],
     "--log 'fast.csv' and --trajectory 'fast.csv' are the same file"),
    (["track", "--json", "/proc/x"], "--json '/proc/x': cannot write in directory '/proc'"),
    (["bench", "--json", "/proc/x"], "--json '/proc/x': cannot write in directory '/proc'"),
    # -- runs that cannot be done: too many steps or too much memory, periods the robot cannot be controlled at
    (["track", "--duration", "1e9"], "a run of 1e+09 s at a control period of 0.05 s has 2e+10 control steps, more "
                                     "than the cap of 1e+07"),
    (["track", "--dt", "1e-7"], "has 2e+08 control steps, more than the cap of 1e+07"),
    (["track", "--duration", "1e6"], "has 2e+07 control steps, more than the cap"),
    (["compare", "--duration", "1e5"], "a run of 100000 s at a control period of 0.005 s has 2e+07 control steps"),
    (["track", "--dt", "10"], "mpc control period (--dt) 10 s is longer than the robot's fastest mechanical time "
                              "constant min(M/b, I/beta) = 2 s"),
    (["compare", "--pi-dt", "2.5"], "pi control period (--pi-dt) 2.5 s is longer than the robot's fastest"),
    (["track", "--duration", "0.01"], "a run of 0.01 s has no control step of the mpc's 0.05 s"),
    (["track", "--horizon", "100000"], "--horizon 100000: the MPC "),
    (["compare", "--horizon", "100000"], "--horizon 100000: the MPC "),
    (["bench", "--horizon", "100000"], "--horizon 100000: the MPC "),
    (["codegen", "--out", "solver", "--horizon", "5000"], "--horizon 5000: the generated solver needs about"),
    # -- states and references far outside anything physical: refused before any solver sees them
    (["track", "--x0", "1e308,0,0"], "--x0: X=1e+308 m is far outside anything physical (|X| <= 1e+06 m)"),
    (["track", "--x0", "0,-2e6,0"], "--x0: Y=-2e+06 m is far outside"),
    (["compare", "--x0", "0,0,1e7"], "--x0: theta=1e+07 rad is far outside"),
    (["track", "--trajectory", "fast.csv"], "the reference at t=0 s: vx=1000 m/s is far outside"),
    # -- generated solvers
    (["track", "--solver", "codegen:nowhere"], "--solver codegen:nowhere: 'nowhere' is not a directory "
                                               "(mecanum-mpc codegen --out nowhere --build makes one)"),
    (["track", "--solver", "codegen:existing"], "'existing' holds no generated solver"),
    (["track", "--solver", "codegen:{unbuilt}"], "is not built (mecanum-mpc codegen --out"),
    (["track", "--solver", "codegen:{solver}", "--horizon", "20"], "--horizon 20: --solver codegen:"),
    (["track", "--solver", "codegen:{solver}", "--dt", "0.1"], "was generated with dt 0.05 and runs only that"),
    (["track", "--solver", "codegen:{solver}", "--params", "power_consistent.toml"],
     "has torque_mapping 'power_consistent'; the solver codegen:"),
    (["codegen", "--out", "existing"], "--out 'existing' already exists: add --overwrite to replace"),
    (["codegen", "--out", "x/y/solver", "--config", "horizon_0.toml"], "[ocp]: horizon=0"),
    (["codegen", "--out", "solver", "--dt", "10"], "control period (--dt) 10 s is longer than the robot's fastest"),
    (["codegen", "--out", "solver", "--target", "armv7"], "target='armv7' is not one of"),
    (["codegen", "--out", "solver", "--prefix", "1bad"], "prefix='1bad' must be a C identifier"),
    # -- bench
    (["bench", "--steps", "0"], "steps '0' must be an integer >= 1"),
    (["bench", "--solvers", ","], "--solvers ',' names no solver"),
    (["bench", "--solvers", "ipop"], "solver 'ipop' is not one of"),
    (["bench", "--solvers", "codegen:{solver}"], "--horizon 20: --solvers codegen:"),
    # -- plan
    (["plan", "missing.csv", "--out", "timed.csv"], "no such file"),
    (["plan", "t_column.csv", "--out", "timed.csv"], "has a 't' column"),
    (["plan", "nan_path.csv", "--out", "timed.csv"], "not finite"),
    (["plan", "one_point.csv", "--out", "timed.csv"], "at least 2"),
    (["plan", "repeated.csv", "--out", "timed.csv"], "fewer than two distinct points"),
    (["plan", "inf_theta.csv", "--out", "timed.csv"], "not finite"),
    (["plan", "line.csv", "--out", "timed.csv", "--margin", "1.5"], "margin=1.5 must be in [0, 1)"),
    (["plan", "line.csv", "--out", "timed.csv", "--margin", "nan"], "margin=nan must be in [0, 1)"),
    (["plan", "line.csv", "--out", "timed.csv", "--margin", "abc"], "invalid float value: 'abc'"),
    (["plan", "line.csv", "--out", "timed.csv", "--grid", "2"], "grid=2 must be an integer >= 3"),
    (["plan", "line.csv", "--out", "timed.csv", "--grid", "2.5"], "invalid int value: '2.5'"),
    (["plan", "line.csv", "--out", "timed.csv", "--grid", "100000"], "--grid 100000 is more than the cap of 10000"),
    (["plan", "line.csv", "--out", "timed.csv", "--variant", "rigid"], "invalid choice: 'rigid'"),
    (["plan", "line.csv", "--out", "timed.csv", "--heading", "path"], "has no theta column"),
    (["plan", "line_theta.csv", "--out", "timed.csv", "--heading", "tangent"], "has a theta column"),
    (["plan", "line.csv", "--out", "timed.csv", "--heading", "north"], "heading 'north'"),
    (["plan", "line.csv", "--out", "timed.csv", "--params", "nope.toml"], "does not exist"),
    (["plan", "line.csv", "--out", "no/such/dir/out.csv"], "does not exist"),
    (["plan", "line.csv", "--out", "line.csv"], "is the input path"),
    (["plan", "back.csv", "--out", "timed.csv"], "the path back.csv reverses at point 1 (1, 0): it turns back by "
                                                 "180.0 degrees"),
    (["plan", "back_theta.csv", "--out", "timed.csv"], "the path back_theta.csv reverses at point 1"),
    (["plan", "waypoints.csv", "--out", "timed.csv", "--grid", "12"], "at --grid 12 the planned path leaves the "
                                                                      "polyline"),
    (["plan", "line.csv", "--out", "timed.csv", "--tolerance", "0"], "tolerance '0' must be a positive length in m"),
    (["plan", "line.csv", "--out", "timed.csv", "--corner-radius", "-1"], "corner-radius '-1' must be a positive"),
    # -- identify: the robot the parameters not fitted come from, and logs that cannot be fitted
    (["identify", "norobot.csv", "--out", "robot.toml"], "norobot.csv records no robot (no 'params' in its meta) and "
                                                         "--known is not given"),
    (["identify", "ms.csv", "--assume-reference", "--out", "robot.toml"],
     "the median interval between rows is 20 s, longer than the robot's fastest mechanical time constant"),
    (["identify", "badmeta.csv", "--out", "robot.toml"], "line 1: a '# meta:' comment must hold a JSON object"),
    (["identify", "norobot.csv", "--known", "nope.toml", "--out", "robot.toml"], "does not exist"),
    (["identify", "norobot.csv", "--out", "robot.txt"], "must end in .toml"),
    # mujoco-model: checked before MuJoCo is imported (these need no MuJoCo)
    (["mujoco-model"], "the following arguments are required: --out"),
    (["mujoco-model", "--out", "no/such/dir/robot.xml"], "does not exist"),
    (["mujoco-model", "--params", "negative_mass.toml", "--out", "robot.xml"], "mass"),
    (["mujoco-model", "--rollers", "0", "--out", "robot.xml"], "rollers '0' must be an integer >= 1"),
    (["track", "--plant", "bullet"], "invalid choice: 'bullet'"),
]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A generated folder with a stand-in library, and one without a library."""
    root = tmp_path_factory.mktemp("generated")
    solver = codegen.generate(TrackingOCP(MecanumModel(RobotParams()), horizon=10, dt=0.05), root / "solver")
    (solver / codegen.LIBRARY_NAME).write_bytes(b"")  # never loaded: every case stops before
    unbuilt = codegen.generate(TrackingOCP(MecanumModel(RobotParams()), horizon=10, dt=0.05), root / "unbuilt")
    return {"solver": str(solver), "unbuilt": str(unbuilt)}


def _tree(root: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(root)), p.stat().st_size if p.is_file() else -1) for p in root.rglob("*"))



def assert_one_line_error(capfd, argv, fragment):
    """The command ``argv`` exits with status 2, printing nothing on stdout and one line naming ``fragment`` on
    stderr, without a traceback."""
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's errors
        status = exc.code
    out, err = capfd.readouterr()
    assert status == 2, err
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("mecanum-mpc") and fragment in lines[0], lines[0]

@pytest.mark.parametrize("args, fragment", CATALOG, ids=[" ".join(a) for a, _ in CATALOG])
def test_bad_input(tmp_path, monkeypatch, capfd, generated, args, fragment):
    for name, text in FILES.items():
        if name.endswith("/"):
            (tmp_path / name).mkdir()
        elif name in args:
            (tmp_path / name).write_text(text)
    argv = [a.format(**generated) for a in args]
    outputs = {"track": ("--json", "--log", "--plot"), "compare": ("--json", "--log", "--plot"), "plan": ("--plot",),
               "identify": ("--json", "--plot")}
    for option in outputs.get(argv[0], ()):  # outputs, none of which may appear
        if option not in argv:
            argv += [option, {"--json": "out.json", "--log": "out.csv", "--plot": "out.png"}[option]]
    monkeypatch.chdir(tmp_path)
    before = _tree(tmp_path), _tree(Path(generated["solver"]).parent)
    assert_one_line_error(capfd, argv, fragment)
    assert (_tree(tmp_path), _tree(Path(generated["solver"]).parent)) == before


def test_a_generated_solver_that_cannot_be_created_is_one_line(tmp_path, monkeypatch, capfd, generated):
    # mmpc_create returning NULL (too little memory for its workspace) is a MemoryError of the loader
    from mecanum_mpc import codegen as codegen_package

    def fail(out_dir):
        raise MemoryError("mmpc_create failed: out of memory")

    monkeypatch.setattr(codegen_package, "load", fail)
    monkeypatch.chdir(tmp_path)
    status = main(["track", "--solver", f"codegen:{generated['solver']}", "--json", "out.json"])
    out, err = capfd.readouterr()
    assert status == 2 and out == "" and list(tmp_path.iterdir()) == []
    assert err.splitlines() == [f"mecanum-mpc: error: --solver codegen:{generated['solver']}: the solver cannot be "
                                "created here (mmpc_create failed: out of memory): generate it with a shorter --horizon"]


#: Runs that go on but say why, on stderr and in their JSON (``"warnings"``): ``(args, the stderr lines' starts)``.
WARNED: list[tuple[list[str], list[str]]] = [
    # 10 m/s in a straight line against the robot's 2 m/s
    (["track", "--controller", "pi", "--trajectory", "fast10.csv", "--duration", "1"],
     ["warning: the reference needs wheel speeds up to 200 rad/s (10 m/s, 0 rad/s at t=0 s), above the robot's "
      "40 rad/s (2 m/s in a straight line): no controller can follow it there"]),
    # every step failed, and the results are wanted anyway
    (["track", "--config", "one_iteration.toml", "--duration", "1", "--keep-going"],
     ["warning: the mpc failed 20 of its 20 control steps (100%, more than 5%; maximum iterations reached 20)"]),
    # a reference that ends in motion runs 3 s past its end (6 s), as the scenario matrix's runs do
    (["track", "--controller", "pi", "--trajectory", "moving.csv"],
     ["note: the reference ends in motion at t=3 s (0.2 m/s, 0 rad/s) and then stops: the run goes on 3 s past "
      "its end"]),
]


@pytest.mark.parametrize("args, starts", WARNED, ids=[" ".join(a) for a, _ in WARNED])
def test_a_run_that_goes_on_says_why(tmp_path, monkeypatch, capfd, args, starts):
    for name in args:
        if name in FILES:
            (tmp_path / name).write_text(FILES[name])
    monkeypatch.chdir(tmp_path)
    assert main([*args, "--json", "out.json"]) == 0
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == len(starts) and all(line.startswith("mecanum-mpc: " + start)
                                             for line, start in zip(lines, starts)), lines
    data = json.loads((tmp_path / "out.json").read_text())
    assert data["warnings"] == [line.removeprefix("mecanum-mpc: warning: ") for line in lines
                                if line.startswith("mecanum-mpc: warning: ")]
    if "moving.csv" in args:
        assert data["meta"]["duration"] == pytest.approx(6.0)


def test_warnings_do_not_stop_a_run(tmp_path, monkeypatch, capfd):
    # a coarse period and a short run are allowed, with a word on stderr each
    monkeypatch.chdir(tmp_path)
    status = main(["track", "--controller", "pi", "--pi-dt", "0.5", "--duration", "2", "--json", "out.json"])
    out, err = capfd.readouterr()
    assert status == 0 and json.loads((tmp_path / "out.json").read_text())["steps"] == 4
    assert err.splitlines() == [
        "mecanum-mpc: warning: the pi control period (--pi-dt) 0.5 s is longer than 1/10 of the robot's fastest "
        "mechanical time constant (2 s): fewer than 10 control steps per time constant, expect coarse tracking",
        "mecanum-mpc: warning: the pi run has 4 control steps: its metrics rest on few samples",
    ]


def test_a_refused_run_stays_within_a_memory_limit(tmp_path):
    # 8e6 control steps of the PI need about 3 GiB of record; under a 1.5 GiB address-space limit the run is
    # refused before it allocates (else numpy's MemoryError, a traceback), naming the size and the limit
    limit = int(1.5 * 2**30)

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", "track", "--controller", "pi", "--duration",
                        "40000", "--json", "out.json"], capture_output=True, text=True, cwd=tmp_path,
                       preexec_fn=cap, timeout=300, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    needs = float(lines[0].split("the run's record needs ")[1].split(" GiB")[0])
    assert 8e6 * 231 / 2**30 <= needs <= 3 * 8e6 * 231 / 2**30  # 231 B a step at least (the record's columns)
    assert "GiB (8e+06 control steps), more than" in lines[0]
    assert "(50% of the memory available to this process)" in lines[0]
    shown = float(lines[0].split("more than ")[1].split(" GiB")[0])
    assert 0 < shown * 2**30 <= 0.5 * limit  # half of what the limit leaves
    assert list(tmp_path.iterdir()) == []


# -- ROS 2 bags: each bad bag one line, exit 2 (with the optional rosbags; the bags are written here directly) ------
WHEELS = ["front_left_wheel_joint", "front_right_wheel_joint", "rear_left_wheel_joint", "rear_right_wheel_joint"]
BAG_CATALOG: list[tuple[list[str], str]] = [
    (["identify", "missing.mcap"], "bag 'missing.mcap': no such file or folder"),
    (["identify", "no_odom.mcap"], "bag 'no_odom.mcap' has no topic '/odom' (set --odom-topic); its topics: "
                                   "/imu (sensor_msgs/msg/Imu), /joint_states (sensor_msgs/msg/JointState)"),
    (["identify", "good.mcap", "--odom-topic", "/imu"], "topic '/imu' is sensor_msgs/msg/Imu, expected "
                                                        "nav_msgs/msg/Odometry"),
    (["identify", "good.mcap", "--imu-topic", "/odom"], "topic '/odom' is nav_msgs/msg/Odometry, expected "
                                                        "sensor_msgs/msg/Imu"),
    (["identify", "truncated.mcap"], "cannot be read as a ROS 2 bag"),
    (["identify", "truncated.db3"], "cannot be read as a ROS 2 bag"),
    (["identify", "unsorted.mcap"], "odometry '/odom': message 6's stamp 100.080000000 s goes back from the "
                                    "previous one (100.100000000 s)"),
    (["identify", "duplicate.db3"], "joint states '/joint_states': message 4's stamp 100.040000000 s repeats"),
    (["identify", "good.mcap", "--wheel-joints", "fl,fr,rl,rr"], "no '/joint_states' message names the wheel joints "
                                                                 "'fl', 'fr', 'rl', 'rr'"),
    (["identify", "good.mcap", "--wheel-joints", ",".join([WHEELS[1], WHEELS[0], WHEELS[2], WHEELS[3]])],
     "joint 'front_right_wheel_joint' named for wheel 1 (front-left) turns like wheel 2 (front-right)"),
    (["identify", "good.mcap", "--wheel-joints", "a,b,c"], "--wheel-joints='a,b,c' must be 4 joint names"),
    (["identify", "no_effort.mcap"], "'/joint_states' carries no effort for its joints"),
    (["identify", "good.mcap", "--bag-config", "unknown_key.toml"], "has no [bag] table"),
    (["identify", "good.mcap", "--joints-topic", "/joint states"], "joints_topic='/joint states' must be a topic"),
    (["identify", "badcol.csv", "--odom-topic", "/odom"], "--odom-topic applies to a ROS 2 bag, not to 'badcol.csv'"),
]


def _write_bag(path: Path, *, odom_ns=None, joint_ns=None, joints=WHEELS, effort=True, odom=True) -> None:
    """A small bag of a robot that turns and translates: odometry, joint states (velocities those of the
    lecture's wheels 1-4 for the reference robot, in WHEELS' order) and an IMU, at 50 Hz from 100 s."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store, n = get_typestore(Stores.ROS2_HUMBLE), 30
    T = store.types
    odom_ns = odom_ns or [100_000_000_000 + 20_000_000 * k for k in range(n)]
    joint_ns = joint_ns or odom_ns
    twist = np.random.default_rng(0).normal(0.0, 0.5, (n, 3))
    R, L = 0.05, 0.2
    speeds = twist @ (np.array([[1, -1, -2 * L], [1, 1, 2 * L], [1, 1, -2 * L], [1, -1, 2 * L]]) / R).T

    def header(ns: int, frame: str):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                        frame_id=frame)

    V3 = T["geometry_msgs/msg/Vector3"]
    storage = StoragePlugin.MCAP if path.suffix == ".mcap" else StoragePlugin.SQLITE3
    folder = path.with_suffix("")
    with Writer(folder, version=9, storage_plugin=storage) as w:
        conns = {}
        if odom:
            conns["odom"] = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        conns["joints"] = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        conns["imu"] = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k in range(n):
            received = 100_000_000_000 + 20_000_000 * k + 1_000_000
            if odom:
                msg = T["nav_msgs/msg/Odometry"](
                    header=header(odom_ns[k], "odom"), child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.0, z=0.0),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
                        covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                        linear=V3(x=twist[k, 0], y=twist[k, 1], z=0.0), angular=V3(x=0.0, y=0.0, z=twist[k, 2])),
                        covariance=np.zeros(36)))
                w.write(conns["odom"], received, store.serialize_cdr(msg, msg.__msgtype__))
            msg = T["sensor_msgs/msg/JointState"](header=header(joint_ns[k], ""), name=list(joints),
                                                  position=np.zeros(4), velocity=speeds[k].copy(),
                                                  effort=np.full(4, 0.1) if effort else np.zeros(0))
            w.write(conns["joints"], received, store.serialize_cdr(msg, msg.__msgtype__))
            msg = T["sensor_msgs/msg/Imu"](
                header=header(odom_ns[k], "imu"), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                                                w=1.0),
                orientation_covariance=np.zeros(9), angular_velocity=V3(x=0.0, y=0.0, z=twist[k, 2]),
                angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9))
            w.write(conns["imu"], received, store.serialize_cdr(msg, msg.__msgtype__))
    (folder / path.name).replace(path)
    for leftover in folder.iterdir():
        leftover.unlink()
    folder.rmdir()


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Every bag of BAG_CATALOG, written once."""
    pytest.importorskip("rosbags", reason="bag logs need the [ros] extra (rosbags)")
    root = tmp_path_factory.mktemp("bags")
    base = [100_000_000_000 + 20_000_000 * k for k in range(30)]
    _write_bag(root / "good.mcap")
    _write_bag(root / "no_odom.mcap", odom=False)
    _write_bag(root / "no_effort.mcap", effort=False)
    _write_bag(root / "unsorted.mcap", odom_ns=base[:4] + [base[5], base[4]] + base[6:])
    _write_bag(root / "duplicate.db3", joint_ns=base[:3] + [base[2]] + base[4:])
    for name in ("good.mcap", "good.db3"):
        _write_bag(root / name)
        data = (root / name).read_bytes()
        (root / f"truncated{Path(name).suffix}").write_bytes(data[: len(data) // 2])
    return root


@pytest.mark.parametrize("args, fragment", BAG_CATALOG, ids=[" ".join(a) for a, _ in BAG_CATALOG])
def test_bad_bag(tmp_path, monkeypatch, capfd, bags, args, fragment):
    for bag in bags.iterdir():
        if bag.name in args:
            (tmp_path / bag.name).write_bytes(bag.read_bytes())
    for name, text in FILES.items():
        if name in args:
            (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    before = _tree(tmp_path)
    assert_one_line_error(capfd, [*args, "--out", "fitted.toml"], fragment)
    assert _tree(tmp_path) == before
