"""How the suite is spread over pytest-xdist's workers (``pytest -n 2``); a run in one process is left as collected.

Two rules, so that a new test needs nothing of its own:

- A test that uses a module-, class-, package- or session-scoped fixture of its own module joins that module's
  ``xdist_group``: with ``--dist loadgroup`` (pyproject's addopts) the module's tests run on one worker, one after
  the other, and the fixture is built once, not once a worker (and not again each time another module's test
  comes between two of them).
- The work units (a group, or a test of its own) are ordered longest first, from ``tests/durations.json`` (the
  seconds each test took in a run of the whole suite; a test not in it counts as ``DEFAULT_S``, or ``SLOW_S``
  when marked ``slow``): xdist hands them out in that order (``--no-loadscope-reorder``), so that no long test
  starts when the rest is done and ends the run alone.

``pytest -n 2 --update-durations`` writes the file again from the run's own times.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

DURATIONS = Path(__file__).resolve().parent / "durations.json"
#: estimates, in s, for a test ``durations.json`` does not know yet
DEFAULT_S = 1.0
SLOW_S = 30.0
_SHARED_SCOPES = ("class", "module", "package", "session")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--update-durations", action="store_true",
                     help=f"write each test's time in this run into {DURATIONS.name} (the workers' work order)")


def _module_group(item: pytest.Item) -> str | None:
    """The item's module nodeid if it uses a shared-scope fixture defined in that module, else None."""
    module = item.nodeid.split("::", 1)[0]
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name, ())
        if not defs:  # "request" and the like
            continue
        fixturedef = defs[-1]  # the definition the item gets
        node = getattr(fixturedef, "node", None)
        where = node.nodeid if node is not None else getattr(fixturedef, "baseid", "")
        if fixturedef.scope in _SHARED_SCOPES and where.split("::", 1)[0] == module:
            return module
    return None


def _estimate(item: pytest.Item, durations: dict[str, float]) -> float:
    if item.nodeid in durations:
        return durations[item.nodeid]
    return SLOW_S if item.get_closest_marker("slow") else DEFAULT_S


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not hasattr(config, "workerinput"):  # not an xdist worker: run as collected
        return
    durations = json.loads(DURATIONS.read_text(encoding="utf-8")) if DURATIONS.is_file() else {}
    units: dict[str, list[pytest.Item]] = {}
    for item in items:
        explicit = item.get_closest_marker("xdist_group")
        group = None if explicit is not None else _module_group(item)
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
