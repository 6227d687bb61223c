"""The package type-checks: mypy with the [tool.mypy] settings of pyproject.toml (style guide, item 7)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_mypy_passes(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mypy")
    from mypy import api

    monkeypatch.chdir(ROOT)  # so that mypy reads the repository's pyproject.toml
    stdout, stderr, status = api.run(["mecanum_mpc"])
    assert status == 0, f"mypy found problems:\n{stdout}{stderr}"
