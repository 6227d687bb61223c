"""The mecanum-mpc command line, run as a subprocess, and the fairness facts of the comparison."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mecanum_mpc import metrics
from mecanum_mpc.sweep import Case, simulate_case

CONTRACT_FIELDS = {
    "controller", "trajectory", "rmse_position", "rmse_heading", "max_position_error", "max_abs_torque",
    "max_abs_wheel_speed", "solve_time_ms", "failures", "rmse_position_settled", "wheel_speed_violation",
    "saturation_fraction", "effort", "energy",
}


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def _is_png(path):
    import matplotlib.image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert np.std(img[..., :3]) > 0.01  # not a blank canvas


def test_track_writes_json_with_every_contract_field_and_a_png(tmp_path):
    out, png = tmp_path / "run.json", tmp_path / "run.png"
    r = cli("track", "--duration", "6", "--json", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert CONTRACT_FIELDS <= set(data)
    assert set(data["solve_time_ms"]) >= {"median", "p95", "max"}
    assert data["controller"] == "mpc" and data["trajectory"] == "lemniscate"
    assert data["failures"] == 0 and data["max_abs_torque"] <= 0.5 + 1e-9
    assert data["rmse_position_settled"] is not None
    _is_png(png)
    assert "position RMSE" in r.stdout


def test_compare_writes_both_controllers(tmp_path):
    out, png = tmp_path / "cmp.json", tmp_path / "cmp.png"
    r = cli("compare", "--duration", "3", "--json", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert set(data) == {"mpc", "pi"}
    for name in ("mpc", "pi"):
        assert CONTRACT_FIELDS <= set(data[name])
    assert data["mpc"]["steps"] == 60 and data["pi"]["steps"] == 600  # each at its own rate
    assert data["mpc"]["rmse_position_settled"] is None  # 3 s < 5 s: no settled samples, reported as null
    _is_png(png)


def test_help_and_version():
    r = cli("--version")
    assert r.returncode == 0 and "mecanum-mpc" in r.stdout
    r = cli("track", "--help")
    assert r.returncode == 0 and "--trajectory" in r.stdout


@pytest.fixture(scope="module")
def runs():
    cases = {
        ("lemniscate", "mpc"): Case(controller="mpc"),
        ("lemniscate", "pi"): Case(controller="pi"),
        ("square", "mpc"): Case(controller="mpc", trajectory="square"),
        ("square", "pi"): Case(controller="pi", trajectory="square"),
        ("fast_lemniscate", "mpc"): Case(controller="mpc", trajectory="fast_lemniscate"),
        ("fast_lemniscate", "pi"): Case(controller="pi", trajectory="fast_lemniscate"),
    }
    return {k: simulate_case(c) for k, c in cases.items()}


def test_nominal_lemniscate_both_track_and_the_mpc_respects_the_wheel_limit(runs):
    # Measured, not wished for: on the nominal plant the 200 Hz PI with the model's exact feed-forward settles
    # below the 20 Hz MPC (3e-8 m against 8e-6 m; the MPC's R u'u cost and its zero-order hold leave ~1e-5 m).
    # What holds, and is asserted: both settle to micrometres, the MPC's whole run (the transient) is better,
    # and it keeps the wheels within the limit.
    m, p = (metrics.summarize(runs[("lemniscate", c)]) for c in ("mpc", "pi"))
    assert m["rmse_position_settled"] < 1e-4 and p["rmse_position_settled"] < 1e-4
    assert m["rmse_position"] < p["rmse_position"]
    assert m["wheel_speed_violation"] <= 1e-3
    assert m["failures"] == 0 and p["failures"] == 0
    assert m["max_abs_torque"] <= 0.5 + 1e-12 and p["max_abs_torque"] <= 0.5 + 1e-12


def test_preview_wins_at_sharp_corners(runs):
    # the square's corners are known in advance: the MPC turns early, the PI reacts
    m, p = (metrics.summarize(runs[("square", c)]) for c in ("mpc", "pi"))
    assert m["rmse_position_settled"] < 0.5 * p["rmse_position_settled"]
    assert m["max_abs_wheel_speed"] <= 40.0 + 1e-3


def test_fast_lemniscate_reports_the_pi_violation(runs):
    res_pi = runs[("fast_lemniscate", "pi")]
    m, p = metrics.summarize(runs[("fast_lemniscate", "mpc")]), metrics.summarize(res_pi)
    # oracle: the largest excess over the limit, from the recorded and control-step wheel speeds
    w = max(np.abs(res_pi.wheel_speeds).max(), np.abs(res_pi.wheel_speeds_u).max())
    assert p["wheel_speed_violation"] == pytest.approx(max(0.0, w - 40.0))
    assert p["wheel_speed_violation"] > 0.01
    assert m["wheel_speed_violation"] <= 1e-3
    # asking for more than the wheels can give, the planner tracks closer than the cascade
    assert m["rmse_position"] < p["rmse_position"]
    assert m["rmse_position_settled"] < p["rmse_position_settled"]


def test_no_command_prints_the_usage_on_stderr_and_exits_2():
    r = cli()
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("usage: mecanum-mpc") and "a command is required" in r.stderr


def test_stdout_of_a_run_holds_only_its_header_and_table(tmp_path):
    from mecanum_mpc.cli._report import format_table

    # 9e5 m from the origin: plausible, and far enough for OSQP to fail steps; it must not print (it prints from C
    # on data beyond the state limits, which never reach it)
    out = tmp_path / "cmp.json"
    r = cli("compare", "--x0", "9e5,0,0", "--duration", "1", "--json", str(out))
    data = json.loads(out.read_text())
    assert data["mpc"]["failures"] > 0  # the solver did fail; only the command says so, once, on stderr
    warning = r.stderr.strip().splitlines()
    assert r.returncode == 0 and len(warning) == 1, r.stderr
    assert warning[0].startswith(f"mecanum-mpc: warning: the mpc failed {data['mpc']['failures']} of its 20 control "
                                 "steps")
    assert data["mpc"]["warnings"] == [warning[0].removeprefix("mecanum-mpc: warning: ")]
    table = format_table(data).splitlines()
    lines = r.stdout.splitlines()
    assert lines[-1].startswith("verdict: ")
    assert lines[-len(table) - 1:-1] == table
    header = lines[:-len(table) - 1]
    prefixes = ("lemniscate, 1 s, plant seed", "robot: ", "mpc: solver rti", "mpc problem: ", "pi: ", "pi gains: ",
                "mecanum_mpc ")
    assert len(header) == len(prefixes) and all(h.startswith(p) for h, p in zip(header, prefixes)), header


def test_a_controller_that_fails_every_step_ends_the_run_with_status_3(tmp_path):
    config = tmp_path / "one_iteration.toml"
    config.write_text("[solver.osqp_settings]\nmax_iter = 1\n")  # OSQP stops before any step is solved
    out = tmp_path / "run.json"
    r = cli("track", "--config", str(config), "--duration", "1", "--json", str(out))
    assert r.returncode == 3 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        "mecanum-mpc: error: the mpc failed every one of its 20 control steps (maximum iterations reached: 20); "
        "nothing written (--keep-going writes the results anyway)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one_iteration.toml"]
    r = cli("track", "--config", str(config), "--duration", "1", "--json", str(out), "--keep-going")
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["failures"] == data["steps"] == 20


def test_a_run_whose_budget_runs_out_every_step_is_written_not_ended_with_status_3(tmp_path):
    # a step whose budget ran out applied its best input (budget_exhausted): degraded, not failed
    config = tmp_path / "budget.toml"
    config.write_text("[solver.budget]\niterations = 1\n")  # one OSQP iteration a step: every step is cut
    out = tmp_path / "run.json"
    r = cli("track", "--config", str(config), "--duration", "1", "--json", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["steps_over_budget"] == data["failures"] == data["steps"] == 20
    assert "budget_exhausted 20" in r.stderr


def test_ctrl_c_ends_a_run_with_status_130_and_writes_nothing(tmp_path):
    import signal

    # the child gets the default SIGINT disposition (a shell may start it with SIGINT ignored)
    p = subprocess.Popen(
        [sys.executable, "-m", "mecanum_mpc.cli", "-v", "track", "--controller", "pi", "--duration", "2000",
         "--json", "run.json", "--log", "run.csv", "--plot", "run.png"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        first = p.stderr.readline()  # logged as the run starts
        assert first.startswith("mecanum_mpc.cli: pi run: 400000 control steps"), first
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "mecanum-mpc: interrupted" and "Traceback" not in err
    assert out == "" and list(tmp_path.iterdir()) == []


def test_a_reader_that_closes_stdout_early_costs_no_file(tmp_path):
    # `mecanum-mpc track ... | true`: the files are written before the table is printed, and the closed pipe ends
    # the command quietly with status 1 instead of an error and a lost JSON
    out = tmp_path / "run.json"
    proc = subprocess.Popen([sys.executable, "-m", "mecanum_mpc.cli", "track", "--controller", "pi", "--duration", "1",
                             "--json", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    proc.stdout.close()  # the reader is gone before anything is printed
    stderr = proc.stderr.read()
    assert proc.wait(timeout=300) == 1, stderr
    assert stderr == ""
    assert json.loads(out.read_text())["controller"] == "pi"
