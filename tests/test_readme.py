"""The README's Python example runs as written and gives the reference problem's figure."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_example(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert blocks, "README.md has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    from mecanum_mpc import metrics

    # the reference problem's closed loop (docs/reference_problem.md: 0.05785 m for a converged solver)
    assert metrics.summarize(namespace["res"])["rmse_position"] == pytest.approx(0.0578, abs=0.002)
    assert namespace["late"].failures == 0
    assert "0.05" in capsys.readouterr().out


def test_readme_quick_start_has_exactly_two_commands():
    text = README.read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("##", 1)[0]
    commands = re.findall(r"```bash\n(.*?)```", section, re.S)[0].strip().splitlines()
    assert len(commands) == 2
    assert "mecanum-mpc compare" in commands[0] and "pip install" in commands[0]
    assert "pytest" in commands[1]
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8")
    assert commands[0].strip() in ci and commands[1].strip() in ci
