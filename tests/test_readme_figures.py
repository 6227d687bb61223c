"""Every figure the README states, pinned at the level it states it; each test names the README line it reads.

The figures are read from the README itself, so a changed figure is checked as soon as it is written. Results are
recomputed (the reference problem's closed loops, the scenarios of the MPC-vs-PI prose) and compared with each
other (the converged backends agree, the real-time ones agree). Timings and sizes that depend on the machine or the
encoder are not measured here: they must equal, at the README's rounding, the benchmarks/results/ file the README
names, and a speed ratio must be the one that file's run measured (never a ratio of two runs). Other tools'
figures are external measurements (docs/reference_problem.md), never an oracle here. Figures pinned by other tests
are listed in ELSEWHERE.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, TrackingOCP, codegen, metrics, sweep, trajectory
from mecanum_mpc.control.base import StepBudget

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
RESULTS = ROOT / "benchmarks" / "results"
RESULTS_SECTION = README.split("## Results on the reference problem", 1)[1].split("\n## ", 1)[0]

#: README figures pinned by another test (figure: where).
ELSEWHERE = {
    "the step allocates no memory": "tests/test_codegen.py::test_memory_is_allocated_at_init_only",
    "a pure spin returns √2/2 of the wheels' power": "tests/test_model.py::test_seed_mapping_breaks_power_balance_by_the_yaw_lever_arm",
    "status 2 / 3 / 130, 10 million control steps, half the available memory, 2 s, a tenth":
        "tests/test_cli_catalog.py, tests/test_cli.py, tests/test_limits.py",
    "(+0.3 m, −0.3 m, +0.2 rad), --dt 0.05, --pi-dt 0.005, recorded every 0.05 s":
        "test_the_defaults_of_a_run (here)",
}


def _search(pattern: str, text: str = README) -> re.Match:
    found = re.search(pattern, text, re.S)
    assert found, f"the README no longer says {pattern!r}: update the test with it"
    return found


def _at_level(actual: float, stated: str) -> bool:
    """Whether ``actual`` rounds to the figure ``stated`` as it is written ("0.057847", "3e-8", "0.0585")."""
    value = float(stated)
    if "e" in stated.lower():  # mantissa digits: 3e-8 is 2.5e-8 .. 3.5e-8
        mantissa = stated.lower().split("e")[0]
        digits = len(mantissa.replace(".", "").lstrip("0")) - 1
        exponent = math.floor(math.log10(abs(value)))
        half = 0.5 * 10.0 ** (exponent - digits)
    else:
        decimals = len(stated.split(".")[1]) if "." in stated else 0
        half = 0.5 * 10.0**-decimals
    return abs(actual - value) <= half * (1 + 1e-9)


# -- the reference problem's closed loops (README: "Results on the reference problem") -------------------------
REF = trajectory.lemniscate()
X0 = np.concatenate([REF.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])

#: The rows of the README's results table: how each one runs.
ROWS = {
    "NMPC `ipopt`": "ipopt",
    "NMPC `sqp` (PIQP)": "sqp",
    "NMPC `fatrop`": "fatrop",
    "NMPC `rti` (OSQP, Python)": "rti",
    'NMPC `rti` with `qp_solver="daqp"` (the parity reference)': "rti-daqp",
    "generated C (`codegen`), through Python": "codegen",
    "generated C (`codegen`), its own clock": "codegen",
    "cascaded PI+Sat at 200 Hz (baseline)": "pi",
}


def _table() -> list[list[str]]:
    rows = [line.strip().strip("|").split("|") for line in RESULTS_SECTION.splitlines() if line.startswith("| ")]
    return [[c.strip() for c in r] for r in rows[1:]]  # without the header row


@pytest.fixture(scope="module")
def reference_runs(reference_loop):
    """Each controller of the table on the reference problem (its cost u'Ru: ``input_reference="zero"``): 400 steps
    of 0.05 s from the offset start; and "default", the default problem (the input reference) with rti. The runs
    are tests/conftest.py's, which tests/test_nmpc.py checks too."""
    runs = {name: reference_loop(name) for name in ("ipopt", "sqp", "fatrop", "rti", "rti-daqp", "codegen", "pi",
                                                    "default")}
    assert all(np.array_equal(run.x[0], X0) for run in runs.values())  # the README's start
    return runs


def test_every_row_of_the_results_table_is_run_here():
    labels = [row[0] for row in _table()]
    assert labels and all(label in ROWS for label in labels), set(labels) - set(ROWS)


def test_the_results_table_position_rmse(reference_runs):
    # README: "lemniscate, start (0.3 m, −0.3 m, 0.2 rad) off it at rest, N = 20, dt = 0.05 s, 400 steps, nominal
    # plant", the fixture's runs; the results table, column "position RMSE"
    _search(r"lemniscate, start \(0\.3 m, −0\.3 m, 0\.2 rad\) off it at rest, N = 20,\s+dt = 0\.05 s, 400 steps, "
            r"nominal plant, the torque cost u'Ru \(`input_reference=\"zero\"`\)")
    assert all(r.t_u.size == 400 and r.trajectory == "lemniscate" for r in reference_runs.values() if r.control_dt == 0.05)
    assert TrackingOCP(MecanumModel()).horizon == 20
    for label, rmse, *_ in _table():
        stated = rmse.removesuffix(" m")
        actual = metrics.summarize(reference_runs[ROWS[label]])["rmse_position"]
        assert _at_level(actual, stated), (label, actual, stated)
        assert reference_runs[ROWS[label]].failures == 0, label
    # the converged backends solve the same NLP, the real-time ones the same QP sequence: each group agrees
    stated = {ROWS[label]: rmse for label, rmse, *_ in _table()}
    assert stated["ipopt"] == stated["sqp"] == stated["fatrop"] == "0.057847 m"
    assert stated["rti"] == stated["rti-daqp"] == stated["codegen"] == "0.057837 m"


def test_the_python_example_prints_the_reference_figure(reference_runs):
    # README, Python: print(metrics.summarize(res)["rmse_position"])  # 0.0578 m  (an rti NMPC, 20 s)
    stated = _search(r'print\(metrics\.summarize\(res\)\["rmse_position"\]\)\s+# (\S+) m').group(1)
    assert _at_level(metrics.summarize(reference_runs["default"])["rmse_position"], stated)  # the default problem


def test_the_generated_solver_equals_the_parity_reference_to_the_stated_level(reference_runs):
    # README: "its inputs equal the Python `rti` backend's with `qp_solver="daqp"` to 1e-13"
    stated = float(_search(r'backend.s with `qp_solver="daqp"` to (1e-\d+)').group(1))
    du = np.abs(reference_runs["codegen"].u - reference_runs["rti-daqp"].u).max()
    assert du <= stated, du


def test_the_nominal_settled_errors(reference_runs):
    # README: "the settled error (t ≥ 5 s) is 3e-7 m for the default MPC (the input reference), 8e-6 m with u'Ru,
    # and 3e-8 m for the 200 Hz PI"
    found = _search(r"the settled error \(t ≥ 5 s\) is (\S+) m for the default MPC \(the input reference\), (\S+) m with"
                    r"\s+u'Ru, and (\S+) m for the 200 Hz PI")
    for run, stated in zip(("default", "rti", "pi"), found.groups()):
        settled = metrics.summarize(reference_runs[run])["rmse_position_settled"]
        assert _at_level(settled, stated), (run, settled, stated)


# -- the MPC-vs-PI section: the scenario matrix's results file ------------------------------------------------
MATRIX_SECTION = README.split("## MPC vs PI", 1)[1].split("\n## ", 1)[0]
MATRIX = (RESULTS / "mpc_vs_pi.md").read_text(encoding="utf-8")


def test_the_scenario_matrix_has_the_stated_size():
    # README: "5 trajectories × 7 conditions"
    found = _search(r"(\d+)\s+trajectories × (\d+) conditions", MATRIX_SECTION)
    assert (len(sweep.TRAJECTORIES), len(sweep.CONDITIONS)) == (int(found.group(1)), int(found.group(2)))


def test_the_lemniscate_table_is_the_results_file():
    # README: "Settled position RMSE [m] on the lemniscate": the results file's rows, cell for cell
    header = _search(r"\| condition \| (mpc[^\n]*) \|\n", MATRIX_SECTION).group(1)
    assert f"| trajectory | condition | {header} |" in MATRIX
    rows = [line for line in MATRIX_SECTION.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == len(sweep.CONDITIONS)
    for row in rows:
        assert f"| lemniscate {row}" in MATRIX, row


def test_the_win_counts_are_the_results_file():
    # README: "Over the 30 distinct scenarios `mpc` against the PI wins 12, ties 5 and loses 13, and `mpc-fast` wins
    # 14, ties 5 and loses 11; the adaptive `mpc-fast+rls` wins 6, ties 1 and loses 3 of the 10"
    found = _search(r"Over the (\d+) distinct scenarios `mpc` against the PI wins (\d+), ties (\d+) and loses\s+(\d+), "
                    r"and `mpc-fast` wins (\d+), ties (\d+) and loses (\d+); the adaptive `mpc-fast\+rls` wins (\d+), "
                    r"ties (\d+) and loses (\d+) of the (\d+)", MATRIX_SECTION)
    n, w, t, l, fw, ft, fl, rw, rt, rl, m = found.groups()
    assert f"- `mpc` against the PI over {n} distinct scenarios: wins {w}, ties {t}, losses {l}." in MATRIX
    assert f"- `mpc-fast` against the PI over {n} distinct scenarios: wins {fw}, ties {ft}, losses {fl}." in MATRIX
    assert f"- `mpc-fast+rls` against the PI over {m} distinct scenarios: wins {rw}, ties {rt}, losses {rl}." in MATRIX
    # each distinct scenario once: the duplicated condition is left out of the count, and said to be
    assert int(n) == len(sweep.TRAJECTORIES) * (len(sweep.CONDITIONS) - 1)
    assert "`delay_0.05s_compensated` reproduces `nominal` by construction and is reported below, not counted" in MATRIX
    assert "`delay_0.05s_compensated` gives the outcomes of `nominal` on 5 of 5 trajectories." in MATRIX
    # the noise condition over several seeds, as the results file ran it
    seeds = _search(r"The noise condition is the mean over (\d+) seeds", MATRIX_SECTION).group(1)
    assert f"`noise`: the mean over {seeds} seeds (the spread below)." in MATRIX and int(seeds) > 1
    # the tie rule the README states is the results file's
    assert "both settled errors below 1 µm, or within 10 % of each other" in MATRIX_SECTION
    assert "A tie: both settled RMSEs below 1e-06 m, or within 10 % of each other." in MATRIX
    # and the counts follow from the results file's own table with that rule (an independent recount)
    header = [c.strip() for c in _results_row("mpc_vs_pi.md", "| trajectory | condition |")]
    tally = {"mpc": [0, 0, 0], "mpc-fast": [0, 0, 0]}
    table = MATRIX.split("| trajectory | condition | mpc |", 1)[1].split("\n\n", 1)[0]  # the settled table alone
    for line in table.splitlines():
        cells = [c.strip().strip("*") for c in line.strip().strip("|").split("|")]
        if len(cells) != len(header) or cells[0] not in sweep.TRAJECTORIES or cells[1] == "delay_0.05s_compensated":
            continue
        pi = float(cells[header.index("pi")])
        for ctrl, counts in tally.items():
            a = float(cells[header.index(ctrl)])
            tie = (a < 1e-6 and pi < 1e-6) or max(a, pi) <= 1.1 * min(a, pi)
            counts[1 if tie else 0 if a < pi else 2] += 1
    assert tally == {"mpc": [int(w), int(t), int(l)], "mpc-fast": [int(fw), int(ft), int(fl)]}


def _settled(trajectory: str, condition: str, controller: str) -> float:
    header = [c.strip() for c in _results_row("mpc_vs_pi.md", "| trajectory | condition |")]
    row = _results_row("mpc_vs_pi.md", f"| {trajectory} | {condition} |")
    return float(row[header.index(controller)].strip("*"))


def test_the_observer_figures_are_the_results_file():
    # README: "where the model is wrong it cuts the offset about twentyfold"; "`disturbance_observer=0.5` at 20 Hz,
    # the same time constant at other rates: `1 - 0.5 ** (dt / 0.05)`" (the fast MPC's 0.13)
    assert "cuts the offset about twentyfold" in MATRIX_SECTION
    factor = _settled("lemniscate", "rigid_body_plant", "mpc") / _settled("lemniscate", "rigid_body_plant", "mpc+obs")
    assert abs(factor / 20 - 1) <= 0.1, factor
    assert "`mpc-fast`: the generated solver at 100 Hz with a 1 s preview on the default grid (27 intervals) and the " \
           "default step budget, one QP iteration a step and a 4 ms deadline (what `codegen --dt 0.01 --preview 1.0` " \
           "generates), with the observer at the same 72 ms time constant (gain 0.13)" in re.sub(r"\n\s*", " ",
                                                                                               MATRIX_SECTION)
    assert codegen.preview_budget(0.01) == StepBudget(iterations=1, deadline=0.004)
    assert round(1 - 0.5 ** (0.01 / 0.05), 2) == 0.13 and round(-0.05 / math.log(1 - 0.5) * 1e3) == 72
    assert "gain 0.13" in MATRIX and "(gain 0.5)" in MATRIX


def test_the_where_each_wins_bullets_are_the_results_file():
    text = re.sub(r"\s+", " ", MATRIX_SECTION)
    # "Nominal plant, smooth paths: both settle to nanometres or below a micrometre, a tie"
    assert "**Nominal plant, smooth paths**: both settle to nanometres or below a micrometre, a tie." in text
    for t in ("lemniscate", "circle", "s_curve"):
        assert all(_settled(t, "nominal", k) < 1e-6 for k in ("mpc", "mpc-fast", "pi")), t
    # "A heavier, less inert robot: the adaptive MPC, which ... tracks as on a nominal plant, below the PI (five to
    # seven times at 20 Hz, over a hundred times at 100 Hz); without adaptation the PI's integrators win" (on the
    # smooth paths that turn: lemniscate, s-curve)
    assert ("tracks as on a nominal plant, below the PI (five to seven times at 20 Hz, over a hundred times at "
            "100 Hz); without adaptation the PI's") in text
    heavy = "mass+30%_inertia-20%"
    for t in ("lemniscate", "s_curve"):
        pi = _settled(t, heavy, "pi")
        assert 5 <= pi / _settled(t, heavy, "mpc+rls") <= 7.5 and pi / _settled(t, heavy, "mpc-fast+rls") >= 100, t
        assert min(_settled(t, heavy, k) for k in ("mpc", "mpc+obs", "mpc-fast")) > pi, t
    # "Measurement noise: the fast MPC (on the square tied with the 20 Hz one, which is lowest on the fast
    # lemniscate)"
    assert ("**Measurement noise**: the fast MPC (on the square tied with the 20 Hz one, which is lowest on the fast "
            "lemniscate)") in text
    for t in sweep.TRAJECTORIES:
        fast, slow = _settled(t, "noise", "mpc-fast"), _settled(t, "noise", "mpc")
        others = [_settled(t, "noise", k) for k in ("mpc", "mpc+obs", "pi")]
        if t == "square":
            assert max(fast, slow) <= 1.1 * min(fast, slow) and min(fast, slow) < min(others[1:]), t
        elif t == "fast_lemniscate":
            assert slow < min(fast, *others[1:]), t
        else:
            assert fast < min(others), t
    # "The fast MPC ... settles lowest on the circle and on the s-curve (there tied with the 20 Hz MPC), ties the PI
    # on the lemniscate, and settles a tenth above the PI on the square and three tenths above it on the fast
    # lemniscate: its QPs stay hard, and its one QP iteration a step runs out on four steps in five and more there"
    assert ("settles lowest on the circle and on the s-curve (there tied with the 20 Hz MPC), ties the PI on the "
            "lemniscate, and settles a tenth above the PI on the square and three tenths above it on the fast "
            "lemniscate") in text
    assert "its one QP iteration a step runs out on four steps in five and more there" in text
    delay = "delay_0.05s"
    others = ("mpc", "mpc+obs", "pi")
    assert _settled("circle", delay, "mpc-fast") < min(_settled("circle", delay, k) for k in others)
    fast, slow = _settled("s_curve", delay, "mpc-fast"), _settled("s_curve", delay, "mpc")
    assert max(fast, slow) <= 1.1 * min(fast, slow) and min(fast, slow) < min(_settled("s_curve", delay, k)
                                                                                for k in others[1:])
    for t, low, high in (("lemniscate", 0.9, 1.1), ("square", 1.05, 1.15), ("fast_lemniscate", 1.25, 1.35)):
        assert low <= _settled(t, delay, "mpc-fast") / _settled(t, delay, "pi") <= high, t
    for t in ("square", "fast_lemniscate"):
        row = _results_row("mpc_vs_pi.md", f"| {t} | {delay} | mpc-fast | 0 |")
        assert int(row[4]) >= 0.75 * int(row[6]), row  # over budget, of the run's steps: four in five and more


def test_every_figure_of_the_matrix_prose_is_pinned():
    # the numbers of the MPC-vs-PI section outside its table, each pinned above or a setting of the matrix that
    # benchmarks/compare_mpc_pi.py states in the results file
    settings = {"5", "7", "30", "20", "0.05", "23", "1", "100", "27", "4", "72", "0.13", "0.5", "200", "03"}
    pinned = {"30", "12", "6", "15", "5", "1", "3", "10",  # the win counts
              "1.10", "1.00", "0.99"}  # the sensing bullet's: tests/test_matrix_sensing.py
    prose = "\n".join(line for line in MATRIX_SECTION.splitlines() if not line.startswith("|"))
    prose = re.sub(r"`[^`]*`|\[[^\]]*\]\([^)]*\)", "", prose)
    numbers = set(re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", prose))
    assert numbers <= settings | pinned, numbers - settings - pinned
    for setting in ("N = 20, dt = 0.05 s", "100 Hz, dt = 0.01 s, with a 1 s preview", "(27 intervals:",
                    "(1 QP iteration a step, a deadline of 4 ms", "`mecanum-mpc codegen --dt 0.01 --preview 1`", "23 s", "end at 20 s", "t >= 5 s", "at 200 Hz",
                    "'mass', 1.3), ('inertia', 0.8)", "'delay': 0.05"):
        assert setting in MATRIX, setting


# -- what is run by default (README: "Command line") -------------------------------------------------------------
def test_the_defaults_of_a_run():
    # README: "Every run starts at rest from the reference's first pose offset by (+0.3 m, −0.3 m, +0.2 rad) ...;
    # each controller runs at its own rate (MPC `--dt 0.05`, PI `--pi-dt 0.005`); the state is recorded every
    # 0.05 s"; Quick start: "the default trajectory (a lemniscate, 20 s, ...)"
    assert "offset by (+0.3 m, −0.3 m, +0.2 rad)" in README and "(MPC `--dt 0.05`, PI `--pi-dt 0.005`)" in README
    assert "the state is recorded\nevery 0.05 s" in README and "(a lemniscate, 20 s, from an offset start)" in README
    res = sweep.simulate_case(sweep.Case(controller="pi", duration=0.1))
    np.testing.assert_allclose(res.x[0], np.concatenate([REF.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)]))
    assert (res.trajectory, res.dt, res.control_dt) == ("lemniscate", 0.05, 0.005)
    assert sweep.Case().mpc_dt == 0.05 and sweep.case_size(sweep.Case()).duration == 20.0


# -- timings and sizes: the README's equal the results files' ----------------------------------------------------
def _results_row(file: str, first_cells: str) -> list[str]:
    for line in (RESULTS / file).read_text(encoding="utf-8").splitlines():
        if line.startswith(first_cells):
            return [c.strip() for c in line.strip().strip("|").split("|")]
    raise AssertionError(f"benchmarks/results/{file} has no row {first_cells!r}")


#: Where each row's time comes from: (file, the row's first cells, column, factor to ms, the run letter), and its
#: speed-up over IPOPT as that same run measured it: (column, or None when the run has no IPOPT on that clock).
TIME_SOURCES = {
    "ipopt": ("solve_time.md", "| ipopt |", 1, 1.0, "A", 10),
    "sqp": ("solve_time.md", "| sqp (PIQP) |", 1, 1.0, "A", 10),
    "fatrop": ("solve_time.md", "| fatrop |", 1, 1.0, "A", 10),
    "rti": ("solve_time.md", "| rti (OSQP) |", 1, 1.0, "A", 10),
    "rti-daqp": ("solve_time.md", "| rti (DAQP) |", 1, 1.0, "A", 10),
    "codegen, through Python": ("codegen.md", "| 20 | mpc-codegen (daqp) |", 2, 1e-3, "B", 6),
    "codegen, its own clock": ("codegen.md", "| 20 | daqp |", 2, 1e-3, "B", None),
    "pi": ("mpc_vs_pi.md", "| nominal | pi |", 11, 1.0, "C", None),  # the first such row is the lemniscate's
}
#: The runs the table names: (results file, what the README says of it, what the file says of it).
RUNS = {
    "A": ("solve_time.md", "2026-12-12, AMD EPYC", ("date: 2026-12-12", "CPU: AMD EPYC")),
    "B": ("codegen.md", "2026-12-15, Intel Xeon", ("Intel(R) Xeon(R) Processor",)),
    "C": ("mpc_vs_pi.md", "2026-12-21, AMD EPYC", ("2026-12-21", "CPU: AMD EPYC")),
}


def _stated_ms(cell: str) -> tuple[float, float]:
    """A time cell as (low, high) ms: "5.4 ms", "≈ 0.08–0.12 ms", "20 µs"."""
    unit = 1e-3 if cell.endswith("µs") else 1.0
    numbers = [float(v) for v in re.findall(r"\d+(?:\.\d+)?", cell)]
    return numbers[0] * unit, numbers[-1] * unit


def test_the_results_table_times_are_the_results_files():
    for label, _, cell, _, ratio, run in _table():
        key = ROWS[label] if ROWS[label] != "codegen" else f"codegen, {label.split('), ')[1]}"
        file, first, column, factor, letter, ratio_column = TIME_SOURCES[key]
        assert run == letter, (label, run)
        row = _results_row(file, first)
        recorded = float(row[column]) * factor
        low, high = _stated_ms(cell)
        if low == high:  # a single figure: the file's, as the README rounds it
            assert _at_level(recorded, re.search(r"\d+(?:\.\d+)?", cell).group(0)), (label, recorded, cell)
        else:  # a range (several runs): it holds the file's
            assert low <= recorded <= high, (label, recorded, cell)
        # "vs IPOPT, same run": the ratio that run's file records beside the time, at the README's rounding
        if ratio_column is None:
            assert ratio == "—", (label, ratio)
        else:
            stated = ratio.removesuffix("×")
            assert _at_level(float(row[ratio_column].removesuffix("x")), stated), (label, row[ratio_column], ratio)


def test_the_table_names_each_run_s_machine_and_date():
    for letter, (file, says, recorded) in RUNS.items():
        assert f"- run {letter}: `benchmarks/results/{file}`" in RESULTS_SECTION
        line = RESULTS_SECTION.split(f"- run {letter}: ", 1)[1].split("\n- run", 1)[0].replace("\n  ", " ")
        date, machine = says.split(", ")
        assert date in line and machine in line, (letter, line)
        text = (RESULTS / file).read_text(encoding="utf-8")
        assert all(r in text for r in recorded), (file, recorded)


def test_no_peer_figure_in_the_readme():
    # other tools' speed is stated once, dated, in docs/reference_problem.md; the README only points there
    for peer in ("acados", "do-mpc", "rockit"):
        for line in README.splitlines():
            if peer in line:
                assert not re.search(r"\d\s*(µs|ms)\b", line), line
    peers = (ROOT / "docs" / "reference_problem.md").read_text(encoding="utf-8")
    assert "## Peer tools on the same problem: external measurements" in peers and "December 2026" in peers


def test_the_animation_sizes_are_the_results_files():
    # README: "a 20 s run is about 1.3 MB as a GIF, 1.5 MB with compare's two robots"
    found = _search(r"a (\d+) s run is about (\S+) MB as a GIF, (\S+) MB with compare's two robots")
    table = (RESULTS / "animation.md").read_text(encoding="utf-8")
    assert f"the default lemniscate run, {found.group(1)} s" in table
    one, two = (float(_results_row("animation.md", f"| {name}")[2]) for name in ("track", "compare"))
    assert _at_level(one, found.group(2)) and _at_level(two, found.group(3)), (one, two)


def test_every_figure_of_the_results_prose_is_pinned():
    # the numbers of the results section outside its table, each pinned by a test above or named in ELSEWHERE;
    # a new figure fails here until it has a test
    pinned = {"0.3", "0.2", "20", "0.05", "400", "1e-13", "5", "200", "3e-7", "3e-8", "8e-6",
              "2026-12-12", "2026-12-15", "2026-12-21", "2026", "12", "15", "21",  # the runs' dates (test_the_table_names_each_run...)
              "2", "03"}  # "2 vCPU" (the machine), "notebook 03" (a name)
    prose = "\n".join(line for line in RESULTS_SECTION.splitlines() if not line.startswith("|"))
    prose = re.sub(r"`[^`]*`|\[[^\]]*\]\([^)]*\)", "", prose)  # code spans and links name files, not figures
    numbers = set(re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", prose))
    assert numbers <= pinned, numbers - pinned


def test_the_suites_time_is_the_results_files():
    # README, Quick start: "29.5 minutes of processor time, which the two share: about 15 minutes on a 2-vCPU machine"
    found = _search(r"processes \((\S+) minutes of processor time, which the two share: about (\d+) minutes on a "
                    r"2-vCPU machine that runs\s+nothing else, `benchmarks/results/test_suite\.md`")
    cpu = float(_results_row("test_suite.md", "| processor time (user + system")[1].removesuffix(" min"))
    shared = float(_results_row("test_suite.md", "| processor time / 2 ")[1].removesuffix(" min"))
    command = "`.venv/bin/python -m pytest -q -n 2` (the README's), the whole suite"
    assert command in (RESULTS / "test_suite.md").read_text(encoding="utf-8")
    assert _at_level(cpu, found.group(1)) and _at_level(shared, found.group(2)), (cpu, shared)
