"""The figures of the README's MuJoCo section are those of the benchmarks/results files it names (no MuJoCo
needed: the files are read, not recomputed; benchmarks/mujoco_fidelity.py and mujoco_closed_loop.py write them)."""

from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SECTION = (ROOT / "README.md").read_text(encoding="utf-8").split("## On a MuJoCo robot with rollers", 1)[1].split(
    "\n## ", 1)[0]
RESULTS = ROOT / "benchmarks" / "results"
FIDELITY = (RESULTS / "mujoco_fidelity.md").read_text(encoding="utf-8")
CLOSED_LOOP = json.loads((RESULTS / "mujoco_closed_loop.json").read_text(encoding="utf-8"))


def _fidelity_row(model: str, parameters: str) -> list[str]:
    row = re.search(rf"^\| {model} \| {parameters} \|(.*)\|$", FIDELITY, re.M)
    assert row, (model, parameters)
    return [cell.strip() for cell in row.group(1).split("|")]


def _settled(parameters: str, path: str, controller: str) -> float:
    [row] = [r for r in CLOSED_LOOP if (r["parameters"], r["trajectory"], r["controller"]) == (parameters, path, controller)]
    return float(row["rmse_position_settled"])


def test_the_fidelity_figures_are_the_results_file():
    lecture, identified = _fidelity_row("rigid_body", "lecture's"), _fidelity_row("rigid_body", "identified")
    assert "93 mm off with the lecture's parameters and 33 mm" in SECTION
    assert (lecture[6], identified[6]) == ("93", "33")  # the 1 s position error, mm
    ratio = re.search(r"- rigid_body: ([\d.]+) \(heading ([\d.]+)\)", FIDELITY)
    assert ratio and "2.8 times closer" in SECTION and "12 times in heading" in SECTION
    assert round(float(ratio.group(1)), 1) == 2.8 and round(float(ratio.group(2))) == 12
    seed = _fidelity_row("seed", "lecture's")
    assert "a metre off after 1 s" in SECTION and 0.5e3 < float(seed[6]) < 2e3
    assert "lose about\n  a tenth" in SECTION
    for command in ("sideways", "yaw"):
        share = float(re.search(rf"^\| {command} \|.*\| ([\d.]+) \|$", FIDELITY, re.M).group(1))
        assert 0.85 <= share <= 0.95, (command, share)


def test_the_closed_loop_figures_are_the_results_file():
    lecture, rigid = "lecture's, seed model", "identified, rigid-body model"
    # "the PI settles lowest (about 10 µm) ... the 20 Hz MPC keeps an offset of about 1 mm"
    for path in ("lemniscate", "circle"):
        assert 5e-6 < _settled(lecture, path, "pi") < 15e-6
        assert 1.0e-3 < _settled(lecture, path, "mpc") < 1.5e-3
        assert min(_settled(lecture, path, c) for c in ("mpc", "mpc+obs", "mpc-fast", "pi")) == _settled(lecture, path, "pi")
    assert "about 10 µm" in SECTION and "about 1 mm" in SECTION
    # "cut that offset 4-8 times ... to 3 times the PI's"
    cuts = [_settled(lecture, p, "mpc") / _settled(rigid, p, "mpc") for p in ("lemniscate", "circle")]
    assert [round(c) for c in cuts] == [4, 8] and "4–8\n  times" in SECTION
    assert round(_settled(rigid, "lemniscate", "mpc-fast") / _settled(rigid, "lemniscate", "pi")) == 3
    # "On the square the MPCs settle 6 times lower than the PI"
    for parameters in {r["parameters"] for r in CLOSED_LOOP}:
        for mpc in ("mpc", "mpc+obs", "mpc-fast"):
            assert round(_settled(parameters, "square", "pi") / _settled(parameters, "square", mpc)) == 6
    assert "settle 6 times lower" in SECTION
    # "A 20 s closed loop costs 2.7-4.4 s of CPU time"
    cpu = [r["cpu_s"] for r in CLOSED_LOOP]
    assert f"{min(cpu):.1f}–{max(cpu):.1f} s of CPU time" in SECTION
    assert all(r["failures"] == 0 for r in CLOSED_LOOP)
