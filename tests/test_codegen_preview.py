"""The preview set-up the command line and the scenario matrix share: ``codegen --dt DT --preview S`` generates the
solver of ``codegen.preview_problem`` and ``codegen.preview_budget``, file for file."""

from __future__ import annotations

import pytest

from mecanum_mpc import MecanumModel, TrackingOCP, codegen
from mecanum_mpc.cli.main import main
from mecanum_mpc.control.base import StepBudget
from mecanum_mpc.control.nmpc import preview_grid


def test_the_budget_defaults_to_a_fraction_of_the_period_and_takes_what_is_given():
    assert codegen.preview_budget(0.01) == StepBudget(iterations=1, deadline=0.4 * 0.01)
    assert codegen.preview_budget(0.005, iterations=300) == StepBudget(iterations=300, deadline=0.002)
    assert codegen.preview_budget(0.01, iterations=None, deadline=None) == StepBudget()  # given: none
    with pytest.raises(ValueError, match=r"\['deadlin'\] are not among: iterations, deadline"):
        codegen.preview_budget(0.01, deadlin=0.003)


def test_the_problem_is_the_default_grid():
    problem = codegen.preview_problem(0.01, 1.0)
    assert problem == {"horizon": 27, "dt": 0.01, "intervals": preview_grid(0.01, 1.0)}
    assert abs(sum(problem["intervals"]) - 1.0) < 1e-12


def test_the_command_line_generates_the_shared_solver(tmp_path, capsys):
    # a short preview (15 intervals) keeps the generation quick; the code path is the 1 s preview's
    assert main(["codegen", "--out", str(tmp_path / "cli"), "--dt", "0.01", "--preview", "0.2"]) == 0
    capsys.readouterr()
    ocp = TrackingOCP(MecanumModel(), **codegen.preview_problem(0.01, 0.2))
    assert ocp.horizon == 15
    codegen.generate(ocp, tmp_path / "lib", budget=codegen.preview_budget(0.01))
    for name in ("mmpc_config.h", "mmpc_model.c"):
        assert (tmp_path / "cli" / name).read_text() == (tmp_path / "lib" / name).read_text(), name
