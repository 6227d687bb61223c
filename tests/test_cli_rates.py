"""The command line at high rates: codegen at another period and horizon (and with an observer from the
configuration), track running the compiled solver at its own period, and flags that contradict it refused."""

import json
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="needs a C compiler")


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fast")
    config = folder / "observer.toml"
    config.write_text("[observer]\ngain = 0.5\n")
    out = folder / "solver"
    r = cli("codegen", "--out", str(out), "--horizon", "50", "--dt", "0.01", "--config", str(config), "--build")
    assert r.returncode == 0, r.stderr
    return out


def test_codegen_writes_the_period_horizon_and_observer_asked_for(fast):
    manifest = json.loads((fast / "manifest.json").read_text())
    assert (manifest["horizon"], manifest["dt"], manifest["disturbance_observer"]) == (50, 0.01, 0.5)
    assert manifest["input_reference"] == "feedforward"


def test_track_runs_the_generated_solver_at_its_own_period(fast, tmp_path):
    out = tmp_path / "run.json"
    r = cli("track", "--solver", f"codegen:{fast}", "--duration", "1", "--json", str(out))
    assert r.returncode == 0, r.stderr
    run = json.loads(out.read_text())
    assert run["steps"] == 100  # 1 s at 100 Hz
    assert run["failures"] == 0
    assert run["meta"]["ocp"]["dt"] == 0.01 and run["meta"]["ocp"]["horizon"] == 50
    assert run["meta"]["observer"] == {"gain": 0.5}


@pytest.mark.parametrize("flag, value, compiled", [("--dt", "0.05", "0.01"), ("--horizon", "20", "50")])
def test_a_flag_that_contradicts_the_generated_solver_is_refused(fast, tmp_path, flag, value, compiled):
    out = tmp_path / "run.json"
    r = cli("track", "--solver", f"codegen:{fast}", flag, value, "--duration", "1", "--json", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert f"{flag} {value}" in lines[0] and f"generated with {flag[2:]} {compiled}" in lines[0]
    assert not out.exists()


def test_a_configured_estimator_adapts_the_generated_solver(fast, tmp_path):
    # the configuration's [solver] estimator wraps the generated solver (parameters at run time); oracle: the
    # library's own run of the same case
    from mecanum_mpc import metrics, sweep

    config = tmp_path / "adaptive.toml"
    config.write_text('[ocp]\nhorizon = 50\ndt = 0.01\n[solver]\nestimator = "rls"\n[observer]\ngain = 0.5\n')
    out = tmp_path / "run.json"
    r = cli("track", "--solver", f"codegen:{fast}", "--config", str(config), "--duration", "3", "--json", str(out))
    assert r.returncode == 0, r.stderr
    run = json.loads(out.read_text())
    assert run["meta"]["estimator"] == "rls"
    case = sweep.Case(solver=f"codegen:{fast}", horizon=50, mpc_dt=0.01, disturbance_observer=0.5, estimator="rls",
                      duration=3.0)
    expected = metrics.summarize(sweep.simulate_case(case))
    assert run["rmse_position"] == pytest.approx(expected["rmse_position"], rel=1e-9)
