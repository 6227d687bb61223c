"""The scenario matrix's sensing axis: the controllers through the EKF settle within twice the EKF's own error, and
the README's MPC-vs-PI sensing words are benchmarks/results/mpc_vs_pi_sensing.md's (written by
benchmarks/mpc_vs_pi_sensing.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mecanum_mpc import sweep

ROOT = Path(__file__).resolve().parent.parent
RESULTS = (ROOT / "benchmarks" / "results" / "mpc_vs_pi_sensing.md").read_text(encoding="utf-8")
README = (ROOT / "README.md").read_text(encoding="utf-8")
BULLET = re.sub(r"\s+", " ", README.split("- **Realistic sensing**", 1)[1].split("\n- **", 1)[0])
DURATION = 7.0  # the settled window is t >= 5 s


def _ratios(label: str) -> dict[str, float]:
    """A "Ratios" line of the results file as {trajectory: ratio}."""
    line = next((line for line in RESULTS.splitlines() if line.startswith(f"- {label}")), None)
    assert line is not None, f"the results file has no line {label!r}"
    return {t: float(v) for t, v in re.findall(r"(\w+) (\d+(?:\.\d+)?(?:e[-+]?\d+)?)", line.split(":", 1)[1])}


def _table() -> dict[tuple[str, str, str], dict[str, str]]:
    """The results table as {(trajectory, condition, ctrl): {column: cell}}."""
    lines = [line for line in RESULTS.splitlines() if line.startswith("| ")]
    header = [c.strip() for c in lines[0].strip().strip("|").split(" | ")]
    rows = {}
    for line in lines[1:]:
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        rows[cells[0], cells[1], cells[2]] = dict(zip(header, cells))
    return rows


@pytest.mark.parametrize("controller", ["mpc", pytest.param("pi", marks=pytest.mark.slow)])  # the 200 Hz PI: slower
def test_both_controllers_through_the_ekf_settle_within_twice_its_error(controller):
    # the matrix's own sensing cases, short: the true tracking error against the estimate's error measured in the
    # same run (the oracle), for the MPC and the PI
    for case in sweep.matrix(["lemniscate"], ["realistic_sensing"], [controller], duration=DURATION):
        row = sweep.run_case(case)
        est = row["estimation_rmse_position_settled"]
        assert est is not None and 0 < est < case.sensors.pose.noise[0], (case.controller, est)
        assert row["rmse_position_settled"] <= 2 * est, (case.controller, row["rmse_position_settled"], est)
        assert row["failures"] == 0, case.controller


@pytest.mark.slow
def test_on_the_square_the_controller_decides_and_the_sensing_changes_little():
    # where the controller's own error (the corners) dwarfs the estimate's, the tracking through the EKF is the
    # full-state tracking (the oracle: the same case without sensors), and the MPC beats the PI under both
    cases = sweep.matrix(["square"], ["full_state", "realistic_sensing"], ["mpc", "pi"], duration=DURATION)
    got = {(c.label, c.controller): sweep.run_case(c)["rmse_position_settled"] for c in cases}
    for ctrl in ("mpc", "pi"):
        assert 0.9 <= got["realistic_sensing", ctrl] / got["full_state", ctrl] <= 1.1, (ctrl, got)
    for label in ("full_state", "realistic_sensing"):
        assert got[label, "pi"] >= 3 * got[label, "mpc"], (label, got)


def test_the_matrix_states_both_controllers_within_twice_the_ekf_error():
    # "The MPC through the EKF settles (true position, t >= 5 s) within 2x of the EKF's own position error; the
    # same for the PI; the matrix states both": on the nominal lemniscate, as the README states them
    got = {k: _ratios(f"realistic_sensing, {k}, tracking over the EKF's own error")["lemniscate"]
           for k in ("mpc", "mpc-fast", "pi")}
    assert all(q <= 2 for q in got.values()), got
    assert "1.10 for `mpc`, 1.00 for `mpc-fast`, 0.99 for the PI, all within twice it" in BULLET
    assert (f"{got['mpc']:.2f}", f"{got['mpc-fast']:.2f}", f"{got['pi']:.2f}") == ("1.10", "1.00", "0.99")
    # the ratio column is the quotient of the two error columns (an independent recount)
    for (t, c, k), r in _table().items():
        if r["EKF [mm]"] != "n/a":
            q = float(r["tracking [mm]"]) / float(r["EKF [mm]"])
            assert abs(q - float(r["tracking / EKF"])) <= 0.01 * q + 0.006, (t, c, k, r)


def test_the_readme_sensing_bullet_is_the_results_file():
    table = _table()
    mm = {key: float(r["EKF [mm]"]) for key, r in table.items() if r["EKF [mm]"] != "n/a"}
    # "On the lemniscate neither ... a third of a millimetre ... thousands to tens of thousands of times its full-state
    # error"
    assert "On the lemniscate neither" in BULLET and "a third of a millimetre" in BULLET
    assert all(0.25 <= mm["lemniscate", "realistic_sensing", k] <= 0.42 for k in ("mpc", "mpc-fast", "pi"))
    through = _ratios("mpc, through the EKF"), _ratios("mpc-fast, through the EKF"), _ratios("pi, through the EKF")
    assert "thousands to tens of thousands of times its full-state error" in BULLET
    assert min(r["lemniscate"] for r in through) >= 1000 and 10000 <= max(r["lemniscate"] for r in through) < 1e5
    # "On the square the MPCs (the 20 Hz and the 100 Hz tied), about sixfold, as with the full state ... about five
    # times the estimate's (the PI's thirty times), and the sensing changes it by a few per cent at most"
    assert "On the square the MPCs (the 20 Hz and the 100 Hz tied), about sixfold, as with the full state" in BULLET
    assert 5 <= 1 / _ratios("realistic_sensing, mpc / pi")["square"] <= 7
    assert 5 <= 1 / _ratios("realistic_sensing, mpc-fast / pi")["square"] <= 7
    slow, quick = (float(table["square", "realistic_sensing", k]["tracking [mm]"]) for k in ("mpc", "mpc-fast"))
    assert max(slow, quick) <= 1.1 * min(slow, quick)  # tied
    assert 4 <= _ratios("realistic_sensing, mpc, tracking over")["square"] <= 6
    assert "about five times the estimate's (the PI's thirty times)" in BULLET
    assert 25 <= _ratios("realistic_sensing, pi, tracking over")["square"] <= 35
    assert "the sensing changes it by a few per cent at most" in BULLET
    assert all(0.95 <= r["square"] <= 1.05 for r in through)
    # "On the slip plant the MPCs: the PI's error is about six times the 20 Hz MPC's on the lemniscate and five
    # times on the square ...; the 100 Hz MPC settles lowest on the slipping lemniscate, at the estimate's own
    # error, and between the two on the slipping square. There the EKF also underrates its own error (mean NEES in
    # the hundreds to thousands)"
    assert "the PI's error is about six times the 20 Hz MPC's on the lemniscate and five times on the square" in BULLET
    slip = _ratios("realistic_sensing_slip, mpc / pi")
    assert 5.5 <= 1 / slip["lemniscate"] <= 6.5 and 4.5 <= 1 / slip["square"] <= 5.5, slip
    fast = _ratios("realistic_sensing_slip, mpc-fast / pi")
    assert "the 100 Hz MPC settles lowest on the slipping lemniscate, at the estimate's own error, and between the two" in BULLET
    assert fast["lemniscate"] < slip["lemniscate"], (fast, slip)  # lowest
    assert float(table["lemniscate", "realistic_sensing_slip", "mpc-fast"]["tracking / EKF"]) <= 1.1
    assert slip["square"] < fast["square"] < 1, (fast, slip)  # between the two
    assert "mean NEES in the hundreds to thousands" in BULLET
    assert all(100 <= float(table["square", "realistic_sensing_slip", k]["mean NEES"]) <= 9999
               for k in ("mpc", "mpc-fast", "pi"))
    assert max(float(table["square", "realistic_sensing_slip", k]["mean NEES"]) for k in ("mpc", "pi")) >= 1000

