"""The one-way rule of docs/architecture.md: every import of the package (lazy and type-checking ones included)
goes to a lower layer, or stays within its own entry; every module is placed by the layer table."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mecanum_mpc"


def _layers() -> dict[str, int]:
    """Entry (dotted, relative to the package) -> layer, read from the table in docs/architecture.md."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    layers: dict[str, int] = {}
    for match in re.finditer(r"^layer (\d+)\s+(.+)$", text, flags=re.M):
        for entry in match.group(2).split():
            layers[entry] = int(match.group(1))
    return layers


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _entry(module: str, layers: dict[str, int]) -> str | None:
    """The most specific entry of the table that contains ``module``."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in layers:
            return candidate
    return None


def _imports(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported module relative to the package) for every import of the package in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if module else []
                if not is_package:
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                if node.module:
                    names = [".".join([*base, node.module])]
                else:  # from . import a, b: each name may be a module of its own
                    names = [".".join([*base, alias.name]) for alias in node.names]
            elif node.module == "mecanum_mpc" or (node.module or "").startswith("mecanum_mpc."):
                target = (node.module or "").removeprefix("mecanum_mpc").lstrip(".")
                names = [target] if target else [alias.name for alias in node.names]
            else:
                continue
            found += [(node.lineno, name) for name in names]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name.removeprefix("mecanum_mpc.")) for a in node.names
                      if a.name.startswith("mecanum_mpc.")]
    return found


def _violations(source: str, module: str, is_package: bool, layers: dict[str, int]) -> list[str]:
    own = _entry(module, layers)
    assert own is not None, f"{module} is not placed by the layer table"
    bad = []
    for line, target in _imports(source, module, is_package):
        other = _entry(target, layers)
        if other is None:
            bad.append(f"line {line}: {target!r} is not placed by the table")
        elif other == own or (is_package and target.startswith(module + ".")):
            continue
        elif layers[other] >= layers[own]:
            bad.append(f"line {line}: {module} (layer {layers[own]}) imports {target} (layer {layers[other]})")
    return bad


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "__init__.py")


def test_the_table_places_every_module():
    layers = _layers()
    assert len(layers) > 10, "docs/architecture.md has no layer table"
    unplaced = [_module_name(p) for p in MODULES if _entry(_module_name(p), layers) is None]
    assert not unplaced, f"modules not placed by docs/architecture.md's layer table: {unplaced}"


@pytest.mark.parametrize("path", MODULES, ids=_module_name)
def test_imports_run_one_way(path):
    module = _module_name(path)
    bad = _violations(path.read_text(encoding="utf-8"), module, path.name == "__init__.py", _layers())
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "source, module, expected",
    [
        ("def f():\n    from ...sim import simulate\n", "control.pi.cascade", "imports sim"),  # lazy, upward
        ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..codegen import load\n", "control.base",
         "imports codegen"),
        ("from mecanum_mpc import cli\n", "sim", "imports cli"),  # absolute
        ("from ..pi import CascadedPI\n", "control.nmpc.controller", "imports control.pi"),  # same layer
    ],
)
def test_the_checker_finds_what_breaks_the_rule(source, module, expected):
    bad = _violations(source, module, False, _layers())
    assert len(bad) == 1 and expected in bad[0]


def test_the_checker_accepts_what_keeps_it():
    layers = _layers()
    assert not _violations("from ..base import Feedforward\nfrom .ocp import TrackingOCP\n",
                           "control.nmpc.controller", False, layers)
    assert not _violations("from .cascade import CascadedPI\n", "control.pi", True, layers)
