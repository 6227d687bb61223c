"""How the suite is spread over pytest-xdist's workers (``pytest -n 2``), and the closed loops several modules share.

Two rules, so that a new test needs nothing of its own:

- A test that uses a module-, class-, package- or session-scoped fixture of its own module joins that module's
  ``xdist_group``: with ``--dist loadgroup`` (pyproject's addopts) the module's tests run on one worker, one after
  the other, and the fixture is built once, not once a worker (and not again each time another module's test
  comes between two of them). A test that uses a session fixture of this file (:func:`reference_loop`) joins the
  group of that fixture, and so does every test its module's group holds: the modules that share it run on one
  worker, which computes it once.
- The work units (a group, or a test of its own) are ordered longest first, from ``tests/durations.json`` (the
  seconds each test took in a run of the whole suite; a test not in it counts as ``DEFAULT_S``, or ``SLOW_S``
  when marked ``slow``): xdist hands them out in that order (``--no-loadscope-reorder``), so that no long test
  starts when the rest is done and ends the run alone.

``pytest -n 2 --update-durations`` writes the file again from the run's own times.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

DURATIONS = Path(__file__).resolve().parent / "durations.json"
#: estimates, in s, for a test ``durations.json`` does not know yet
DEFAULT_S = 1.0
SLOW_S = 30.0
_SHARED_SCOPES = ("class", "module", "package", "session")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--update-durations", action="store_true",
                     help=f"write each test's time in this run into {DURATIONS.name} (the workers' work order)")


def _group_keys(item: pytest.Item) -> list[str]:
    """What the item shares with other tests: its module's nodeid if it uses a shared-scope fixture defined in that
    module, and ``fixture NAME`` for each session or package fixture of a conftest of this suite it uses."""
    module = item.nodeid.split("::", 1)[0]
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return []
    keys = []
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name, ())
        if not defs:  # "request" and the like
            continue
        fixturedef = defs[-1]  # the definition the item gets
        if fixturedef.scope not in _SHARED_SCOPES:
            continue
        node = getattr(fixturedef, "node", None)
        where = (node.nodeid if node is not None else getattr(fixturedef, "baseid", "")).split("::", 1)[0]
        if where == module:
            keys.append(module)
        elif where and fixturedef.scope in ("package", "session"):  # a conftest's (pytest's own have no baseid)
            keys.append(f"fixture {name}")
    return keys


def _groups(items: list[pytest.Item]) -> dict[str, str]:
    """Each key of :func:`_group_keys` to its group's name: keys that one test holds together are one group."""
    parent: dict[str, str] = {}

    def root(key: str) -> str:
        while parent.setdefault(key, key) != key:
            key = parent[key]
        return key

    for item in items:
        keys = _group_keys(item)
        for other in keys[1:]:
            a, b = sorted((root(keys[0]), root(other)))
            parent[b] = a
        if keys:
            root(keys[0])
    return {key: root(key) for key in parent}


def _estimate(item: pytest.Item, durations: dict[str, float]) -> float:
    if item.nodeid in durations:
        return durations[item.nodeid]
    return SLOW_S if item.get_closest_marker("slow") else DEFAULT_S


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not hasattr(config, "workerinput"):  # not an xdist worker: run as collected
        return
    durations = json.loads(DURATIONS.read_text(encoding="utf-8")) if DURATIONS.is_file() else {}
    groups = _groups(items)
    units: dict[str, list[pytest.Item]] = {}
    for item in items:
        explicit = item.get_closest_marker("xdist_group")
        keys = _group_keys(item)
        group = None if explicit is not None or not keys else groups[keys[0]]
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        key = f"group {group}" if group is not None else f"test {item.nodeid}"
        units.setdefault(key, []).append(item)
    # the same order on every worker (xdist checks): a stable sort of the collection order
    ordered = sorted(units.values(), key=lambda unit: -sum(_estimate(i, durations) for i in unit))
    items[:] = [item for unit in ordered for item in unit]


class _DurationRecorder:
    """On the controlling process: each test's setup + call + teardown time, written at the end."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        nodeid = report.nodeid.removesuffix("@" + report.nodeid.split("::", 1)[0])  # as some xdist versions report it
        self.seconds[nodeid] = self.seconds.get(nodeid, 0.0) + report.duration

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        root = session.config.rootpath
        old = json.loads(DURATIONS.read_text(encoding="utf-8")) if DURATIONS.is_file() else {}
        old.update({k: round(v, 2) for k, v in self.seconds.items()})
        kept = {k: v for k, v in sorted(old.items()) if (root / k.split("::", 1)[0]).is_file()}  # files still there
        DURATIONS.write_text(json.dumps(kept, indent=0) + "\n", encoding="utf-8")


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--update-durations") and not hasattr(config, "workerinput"):
        config.pluginmanager.register(_DurationRecorder(), "mecanum_mpc_durations")


# -- closed loops that several modules check ---------------------------------------------------------------------
#: The reference problem's start (docs/reference_problem.md): 0.3 m, -0.3 m, 0.2 rad off the lemniscate, at rest.
REFERENCE_X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
REFERENCE_LOOPS = ("ipopt", "sqp", "fatrop", "rti", "rti-hpipm", "rti-daqp", "codegen", "pi", "default",
                   "default-daqp")


def _read_only(result: Any) -> Any:
    """The run with its arrays made read-only: a test that changed a shared run would change another's oracle."""
    for value in vars(result).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return result


class ReferenceLoops:
    """``loops(name)``: the reference problem's closed loop with controller ``name``, run on first use;
    ``loops.controller(name)`` the controller that ran it.

    The lemniscate, 400 steps of 0.05 s from :data:`REFERENCE_X0`, on the nominal plant, the predictions kept. The
    NMPC backends solve the reference problem (its torque cost u'Ru: ``input_reference="zero"``): "ipopt", "sqp",
    "fatrop", "rti" (OSQP), "rti-hpipm", "rti-daqp", and "codegen" (its generated C solver, built with the
    warnings as errors, through Python); "pi" is the cascaded PI at 200 Hz; "default" the default problem (with
    the input reference) on ``rti``.
    """

    STRICT = ("-Werror", "-Wextra", "-Wno-unused-parameter")

    def __init__(self, folder: Callable[[], Path]) -> None:
        self._folder = folder
        self._controllers: dict[str, Any] = {}
        self._runs: dict[str, Any] = {}

    def controller(self, name: str) -> Any:
        from mecanum_mpc import NMPC, CascadedPI, MecanumModel, TrackingOCP, codegen

        if name not in REFERENCE_LOOPS:
            raise ValueError(f"reference loop {name!r} is not one of: {', '.join(REFERENCE_LOOPS)}")
        if name in self._controllers:
            return self._controllers[name]
        ocp = TrackingOCP(MecanumModel(), input_reference="zero")
        if name == "codegen":
            out = codegen.generate(ocp, self._folder() / "solver")
            assert codegen.build(out, extra_cflags=self.STRICT).warnings == ""
            ctrl = codegen.load(out)
        elif name == "pi":
            ctrl = CascadedPI(MecanumModel())
        elif name.startswith("default"):
            qp_solver = name.partition("-")[2] or "osqp"
            ctrl = NMPC(TrackingOCP(MecanumModel()), solver="rti", qp_solver=qp_solver)
        else:
            solver, _, qp_solver = name.partition("-")
            ctrl = NMPC(ocp, solver=solver, **({"qp_solver": qp_solver} if qp_solver else {}))
        self._controllers[name] = ctrl
        return ctrl

    def __call__(self, name: str) -> Any:
        from mecanum_mpc import simulate, trajectory

        if name not in self._runs:
            run = simulate(self.controller(name), trajectory.lemniscate(), REFERENCE_X0, duration=20.0)
            self._runs[name] = _read_only(run)
        return self._runs[name]


@pytest.fixture(scope="session")
def reference_loop(tmp_path_factory: pytest.TempPathFactory) -> ReferenceLoops:
    """The reference problem's closed loops (:class:`ReferenceLoops`), each run once a session: tests/test_nmpc.py,
    test_readme_figures.py, test_codegen.py, test_codegen_deploy.py, test_input_reference.py and test_sim.py check
    the same runs."""
    return ReferenceLoops(lambda: tmp_path_factory.mktemp("reference_codegen"))
