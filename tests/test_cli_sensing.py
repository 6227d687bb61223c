"""`mecanum-mpc track|compare --sensors FILE.toml --estimator ekf|mhe --plant slip`: the pinned contract, and bad
input as one line with exit status 2 and nothing written."""

import json
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import logs
from mecanum_mpc.cli.main import main

SENSORS = Path(__file__).resolve().parent.parent / "examples" / "sensors.toml"


def test_track_through_the_ekf_on_the_slip_plant_reports_estimation_metrics(tmp_path, capsys):
    out, log = tmp_path / "run.json", tmp_path / "run.npz"
    status = main(["track", "--sensors", str(SENSORS), "--estimator", "ekf", "--plant", "slip",
                   "--duration", "1", "--json", str(out), "--log", str(log)])
    assert status == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["plant"] == "slip" and data["nees_dim"] == 6
    assert data["meta"]["state_estimator"] == "ekf" and data["meta"]["sensors"]["pose"]["latency"] == 0.06
    # t >= 5 s has no sample in a 1 s run: null, as every metric without samples
    assert data["estimation_rmse_position_settled"] is None and data["nees_mean"] is None
    assert "settled estimation RMSE" in capsys.readouterr().out
    with np.load(log) as arrays:  # the raw streams, next to the estimate the controller ran on
        assert arrays["encoders_counts"].shape == (501, 4) and arrays["encoders_counts"].dtype.kind == "i"
        assert arrays["gyro_t"].size == 201 and arrays["pose"].shape == (21, 3)
        np.testing.assert_allclose(arrays["pose_arrival"] - arrays["pose_t"], 0.06, atol=1e-12)
        assert arrays["x_true"].shape == (20, 6)
    run = logs.read_log(log)
    assert len(run) == 20


def test_without_sensors_the_estimation_metrics_are_null(tmp_path):
    out = tmp_path / "run.json"
    assert main(["track", "--controller", "pi", "--duration", "0.5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["estimation_rmse_position_settled"] is None and data["nees_dim"] is None


@pytest.mark.parametrize("args, message", [
    (["--estimator", "ekf"], "--estimator ekf needs --sensors FILE.toml"),
    (["--sensors", "missing.toml"], "sensor file 'missing.toml' does not exist"),
    (["--sensors", "{bad}", "--estimator", "ekf"], "unknown key sensors.gyro.'rat'"),
])
def test_bad_sensing_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("[sensors]\n[sensors.gyro]\nrat = 100.0\n")
    args = [a.replace("{bad}", "bad.toml") for a in args]
    status = main(["track", "--duration", "1", "--json", "out.json", *args])
    err = capsys.readouterr().err
    assert status == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.json").exists()


def test_the_matrix_has_a_sensing_axis():
    from mecanum_mpc import sweep

    cases = sweep.matrix(["lemniscate"], ["full_state", "realistic_sensing", "realistic_sensing_slip"], ["mpc"],
                         duration=0.5)
    assert [c.state_estimator for c in cases] == [None, "ekf", "ekf"]
    assert cases[2].plant_variant == "slip" and cases[1].sensors == cases[2].sensors
    row = sweep.run_case(cases[2])
    assert row["state_estimator"] == "ekf" and row["sensors"] and row["nees_dim"] == 6 and row["plant"] == "slip"
    with pytest.raises(ValueError, match="state_estimator='ekf' needs sensors"):
        sweep.Case(state_estimator="ekf")


def test_the_readme_sensing_words_are_the_results_file():
    """README's "The robot as it is sensed" states benchmarks/results/estimation.md (its MPC-vs-PI bullet states
    the matrix's sensing axis: tests/test_matrix_sensing.py)."""
    import re

    root = Path(__file__).resolve().parent.parent
    text = (root / "benchmarks" / "results" / "estimation.md").read_text(encoding="utf-8")

    def ratio(label: str) -> list[float]:
        line = next(line for line in text.splitlines() if line.startswith(f"- {label}"))
        return [float(v) for v in re.findall(r"(?<![\w.])\d+\.\d+", line.split(":", 1)[1])]

    assert 0.07 <= ratio("EKF estimation error over the pose sensor's noise")[0] <= 0.15   # "about a tenth"
    assert ratio("fusing the 60 ms late pose on arrival")[0] >= 100                          # "two orders"
    assert all(0.8 <= r <= 1.25 for r in ratio("MHE / EKF"))                                 # "matches"
    assert 1.3 <= ratio("slip plant / nominal")[0] <= 1.7                                    # "grows by half"
    mpc, pi = ratio("tracking over the EKF's own error")
    assert mpc <= 1.2 and pi <= 1.2                                                          # "within about it"
    _, pi_slip, mpc_nominal = ratio("EKF error with / without slip states")
    assert pi_slip <= 0.45 and mpc_nominal > 1.2              # "falls to 0.37 of it", "costs accuracy where nothing slips"
    nees = {row.split("|")[1].strip(): float(row.split("|")[4]) for row in text.splitlines()
            if row.startswith("| pi, EKF") and "slip plant" in row}
    assert nees["pi, EKF, slip plant"] > 50 and nees["pi, EKF with slip states, slip plant"] < 6   # "118", "then not"
    readme = (root / "README.md").read_text(encoding="utf-8")
    for words in ("about a tenth of the pose sensor's", "two orders of magnitude worse", "the MHE\nmatches the EKF",
                  "its error grows by half", "the MPC and the PI both settle within about it",
                  "its error falls to 0.37 of it"):
        assert words in readme, words
