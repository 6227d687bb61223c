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
    # -- outputs and configurations
    (["track", "--json", "no/such/dir/out.json"], "does not exist"),
    (["track", "--log", "run.txt"], "--log 'run.txt' must end in .csv or .npz"),
    (["compare", "--log", "no/dir/run.csv"], "does not exist"),
    (["track", "--animate", "run.avi"], "must end in .gif or .mp4"),
    (["track", "--config", "missing.toml"], "config file 'missing.toml' does not exist"),
    (["track", "--config", "q_shape.toml"], "q_shape.toml: [ocp]: Q has shape (3,)"),
    (["config"], "config: nothing to do"),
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
    (["plan", "line.csv", "--out", "timed.csv", "--variant", "rigid"], "invalid choice: 'rigid'"),
    (["plan", "line.csv", "--out", "timed.csv", "--heading", "path"], "has no theta column"),
    (["plan", "line_theta.csv", "--out", "timed.csv", "--heading", "tangent"], "has a theta column"),
    (["plan", "line.csv", "--out", "timed.csv", "--heading", "north"], "heading 'north'"),
    (["plan", "line.csv", "--out", "timed.csv", "--params", "nope.toml"], "does not exist"),
    (["plan", "line.csv", "--out", "no/such/dir/out.csv"], "does not exist"),
    (["plan", "line.csv", "--out", "line.csv"], "is the input path"),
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


@pytest.mark.parametrize("args, fragment", CATALOG, ids=[" ".join(a) for a, _ in CATALOG])
def test_bad_input(tmp_path, monkeypatch, capfd, generated, args, fragment):
    for name, text in FILES.items():
        if name.endswith("/"):
            (tmp_path / name).mkdir()
        elif name in args:
            (tmp_path / name).write_text(text)
    argv = [a.format(**generated) for a in args]
    outputs = {"track": ("--json", "--log", "--plot"), "compare": ("--json", "--log", "--plot"), "plan": ("--plot",)}
    for option in outputs.get(argv[0], ()):  # outputs, none of which may appear
        if option not in argv:
            argv += [option, {"--json": "out.json", "--log": "out.csv", "--plot": "out.png"}[option]]
    monkeypatch.chdir(tmp_path)
    before = _tree(tmp_path), _tree(Path(generated["solver"]).parent)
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
    assert (_tree(tmp_path), _tree(Path(generated["solver"]).parent)) == before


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
