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


def _root_names() -> dict[str, str]:
    """Name the root ``mecanum_mpc/__init__.py`` offers -> the module that defines it (relative to the package):
    its imports and its lazily loaded names (``_LAZY``), read from its syntax tree."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text(encoding="utf-8"))
    names: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            for alias in node.names:
                names[alias.asname or alias.name] = node.module or alias.name
        elif isinstance(node, ast.AnnAssign | ast.Assign):
            target = node.target if isinstance(node, ast.AnnAssign) else node.targets[0]
            if isinstance(target, ast.Name) and target.id == "_LAZY" and node.value is not None:
                for name, (module, _) in ast.literal_eval(node.value).items():
                    names[name] = module.removeprefix("mecanum_mpc").lstrip(".")
    return names


def _from_root(name: str) -> str:
    """What ``mecanum_mpc.<name>`` (a dotted attribute chain) imports, relative to the package."""
    first, _, rest = name.partition(".")
    module = _root_names().get(first)
    if module is None:
        return name
    return module if module.split(".")[-1] != first or not rest else f"{module}.{rest}"


def _dynamic(node: ast.Call) -> str | None:
    """``importlib.import_module(NAME[, package])`` or ``__import__(NAME)``: NAME as written ("" when it is not a
    literal), or None for any other call."""
    func = node.func
    called = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if called not in ("import_module", "__import__") or not node.args:
        return None
    arg = node.args[0]
    return arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else ""


def _relative(module: str, is_package: bool, level: int, name: str | None) -> str:
    base = module.split(".") if module else []
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, name]) if name else ".".join(base)


def _imports(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported module relative to the package) for every import of the package in ``source``: import
    statements, ``import mecanum_mpc`` (or an alias of it) followed by attribute access, and
    ``importlib.import_module`` / ``__import__`` (a name that is not a literal is reported as ``<dynamic>``)."""
    found = []
    tree = ast.parse(source)
    roots: set[str] = set()  # local names bound to the package itself
    inner_attributes: set[int] = set()  # a.b of a.b.c: only the whole chain counts
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute):
            inner_attributes.add(id(node.value))
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "mecanum_mpc" or (a.asname is None and a.name.startswith("mecanum_mpc.")):
                    roots.add(a.asname or "mecanum_mpc")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                if node.module:
                    names = [_relative(module, is_package, node.level, node.module)]
                else:  # from . import a, b: each name may be a module of its own
                    names = [_relative(module, is_package, node.level, alias.name) for alias in node.names]
                    names = [_from_root(n) if "." not in n else n for n in names]
            elif node.module == "mecanum_mpc" or (node.module or "").startswith("mecanum_mpc."):
                target = (node.module or "").removeprefix("mecanum_mpc").lstrip(".")
                names = [target] if target else [_from_root(alias.name) for alias in node.names]
            else:
                continue
            found += [(node.lineno, name) for name in names]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name.removeprefix("mecanum_mpc.")) for a in node.names
                      if a.name.startswith("mecanum_mpc.")]
        elif isinstance(node, ast.Attribute) and id(node) not in inner_attributes:
            chain = []
            inner: ast.expr = node
            while isinstance(inner, ast.Attribute):
                chain.append(inner.attr)
                inner = inner.value
            if isinstance(inner, ast.Name) and inner.id in roots:
                found.append((node.lineno, _from_root(".".join(reversed(chain)))))
        elif isinstance(node, ast.Call) and (name := _dynamic(node)) is not None:
            if name == "":
                found.append((node.lineno, "<dynamic>"))
            elif name.startswith("."):
                found.append((node.lineno, _relative(module, is_package, len(name) - len(name.lstrip(".")),
                                                     name.lstrip(".") or None)))
            elif name == "mecanum_mpc" or name.startswith("mecanum_mpc."):
                found.append((node.lineno, name.removeprefix("mecanum_mpc").lstrip(".")))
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
        ("import mecanum_mpc\ndef f():\n    return mecanum_mpc.sim.simulate\n", "control.base", "imports sim"),
        ("import mecanum_mpc as m\nm.NMPC\n", "sim", None),  # a lazily loaded name of the root: fine downward
        ("import mecanum_mpc as m\nm.sweep.run\n", "metrics", "imports sweep"),  # and upward, through an alias
        ("import mecanum_mpc\nmecanum_mpc.simulate\n", "model", "imports sim"),  # a name the root re-exports
        ("from mecanum_mpc import simulate\n", "model", "imports sim"),
        ("import importlib\nimportlib.import_module('mecanum_mpc.cli')\n", "sim", "imports cli"),
        ("from importlib import import_module\nimport_module('..codegen', 'x')\n", "control.base", "imports codegen"),
        ("import importlib\nname = 'mecanum_mpc.cli'\nimportlib.import_module(name)\n", "sim", "<dynamic>"),
        ("__import__('mecanum_mpc.cli')\n", "sim", "imports cli"),
    ],
)
def test_the_checker_finds_what_breaks_the_rule(source, module, expected):
    bad = _violations(source, module, False, _layers())
    if expected is None:
        assert not bad
    else:
        assert len(bad) == 1 and expected in bad[0], bad


def test_the_checker_accepts_what_keeps_it():
    layers = _layers()
    assert not _violations("from ..base import Feedforward\nfrom .ocp import TrackingOCP\n",
                           "control.nmpc.controller", False, layers)
    assert not _violations("from .cascade import CascadedPI\n", "control.pi", True, layers)
