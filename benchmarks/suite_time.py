"""The test suite's time: the README's test command (``pytest -q -n 2``) run whole, its wall time and its processor
time (the workers and every process they start), and the slowest tests.

The wall time depends on what else the machine runs; the processor time much less: both are recorded, with the
load average, so that a run on a shared machine can be read. ``--junit`` and ``--time`` tabulate a run made
earlier (a pytest ``--junitxml`` file and the output of GNU ``/usr/bin/time -v`` around it) instead of running.

    python benchmarks/suite_time.py [--workers 2] [--slowest 20] [--junit FILE --time FILE] [--note TEXT]

Writes benchmarks/results/test_suite.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from mecanum_mpc import __version__
from mecanum_mpc._util import cpu_model

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"


def _tests(junit: Path) -> tuple[list[tuple[str, float]], dict[str, int]]:
    """Each test's nodeid and time (setup + call + teardown, s), and the counts of the run's outcomes."""
    suite = ET.parse(junit).getroot()
    suite = suite.find("testsuite") if suite.tag == "testsuites" else suite
    assert suite is not None
    tests = []
    for case in suite.iter("testcase"):
        classname = case.get("classname", "")
        parts = classname.split(".")
        # tests.test_x -> tests/test_x.py; tests.test_x.Class -> tests/test_x.py::Class
        split = next((i for i in range(len(parts), 0, -1) if (ROOT / Path(*parts[:i])).with_suffix(".py").is_file()),
                     len(parts))
        nodeid = "/".join(parts[:split]) + ".py" + "".join(f"::{p}" for p in parts[split:]) + f"::{case.get('name')}"
        tests.append((nodeid, float(case.get("time", 0.0))))
    counts = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    return tests, counts


def _time_v(path: Path) -> tuple[float, float]:
    """Wall and processor time (user + system, s) from GNU time's -v report."""
    text = path.read_text(encoding="utf-8")

    def field(name: str) -> str:
        found = re.search(rf"{re.escape(name)}: (\S+)", text)
        if found is None:
            raise ValueError(f"{path}: no {name!r} line (not the output of /usr/bin/time -v)")
        return found.group(1)

    wall = 0.0
    for part in field("Elapsed (wall clock) time (h:mm:ss or m:ss)").split(":"):
        wall = 60.0 * wall + float(part)
    return wall, float(field("User time (seconds)")) + float(field("System time (seconds)"))


def _cell(text: str) -> str:
    """A test id as one Markdown table cell (parameter ids may hold newlines and bars)."""
    return text.replace("\n", "\\n").replace("|", "\\|")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--slowest", type=int, default=20)
    ap.add_argument("--junit", type=Path, help="tabulate this earlier run's --junitxml file instead of running")
    ap.add_argument("--time", type=Path, help="with --junit: GNU time -v's report of that run")
    ap.add_argument("--load", help="with --junit: the load averages seen during that run, as text")
    ap.add_argument("--note", action="append", default=[],
                    help="a line on what the run's figures include (repeatable), written under the outcome")
    args = ap.parse_args()
    command = [sys.executable, "-m", "pytest", "-q", "-n", str(args.workers)]
    load_before = os.getloadavg()[0]
    if args.junit is None:
        with tempfile.TemporaryDirectory() as tmp:
            junit = Path(tmp) / "junit.xml"
            start = time.perf_counter()
            subprocess.run([*command, f"--junitxml={junit}"], cwd=ROOT, check=False)
            wall = time.perf_counter() - start
            usage = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = usage.ru_utime + usage.ru_stime
            tests, counts = _tests(junit)
        load = f"{load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    else:
        assert args.time is not None, "--junit needs --time"
        wall, cpu = _time_v(args.time)
        tests, counts = _tests(args.junit)
        load = f"{args.load} during the run" if args.load else "not recorded"
    tests.sort(key=lambda t: -t[1])
    summed = sum(t for _, t in tests)
    lines = [
        "# The test suite's time",
        "",
        f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, mecanum_mpc {__version__}",
        f"- command: `.venv/bin/python -m pytest -q -n {args.workers}` (the README's), the whole suite",
        f"- CPU: {cpu_model()} ({os.cpu_count()} logical CPUs, shared with other jobs; load average {load})",
        f"- outcome: {counts['tests']} tests, {counts['failures']} failed, {counts['errors']} errors, "
        f"{counts['skipped']} skipped",
        *(f"- note: {note}" for note in args.note),
        "",
        "| measure | value |",
        "|---|---|",
        f"| wall time | {wall / 60:.1f} min |",
        f"| processor time (user + system, every process of the run) | {cpu / 60:.1f} min |",
        f"| processor time / {args.workers} (the wall time on {args.workers} otherwise idle cores, the work split "
        f"evenly) | {cpu / 60 / args.workers:.1f} min |",
        f"| the tests' own times, summed (wall, each on its worker) | {summed / 60:.1f} min |",
        "",
        f"The {args.slowest} slowest tests (setup + call + teardown, wall time on their worker):",
        "",
        "| s | test |",
        "|---|---|",
        *(f"| {t:.1f} | `{_cell(nodeid)}` |" for nodeid, t in tests[: args.slowest]),
        "",
    ]
    (RESULTS / "test_suite.md").write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
