"""The generated C solver under AddressSanitizer and UndefinedBehaviorSanitizer: a seeded random driver
(tests/fuzz/fuzz_mmpc.c) over mmpc_step, mmpc_reset and mmpc_set_params with random and adversarial input; valgrind's
memcheck on the example; the C API's statuses, limits and thresholds against the Python side's."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from mecanum_mpc import MecanumModel, codegen
from mecanum_mpc.codegen.layout import STATUS_TEXT
from mecanum_mpc.control import base
from mecanum_mpc.control.nmpc import TrackingOCP

ROOT = Path(__file__).resolve().parents[1]
TEMPLATES = ROOT / "mecanum_mpc" / "codegen" / "templates"
DRIVER = Path(__file__).resolve().parent / "fuzz" / "fuzz_mmpc.c"
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
GCC = shutil.which("gcc")


def _header() -> str:
    return (TEMPLATES / "mmpc_solver.h").read_text(encoding="utf-8")


def _statuses() -> dict[int, str]:
    """The status enum of mmpc_solver.h: code -> name."""
    enum = _header().split("enum mmpc_status {", 1)[1].split("};", 1)[0]
    return {int(code): name for name, code in re.findall(r"(MMPC_\w+) = (\d+)", enum)}


def test_every_status_is_named_documented_and_known_to_python():
    statuses = _statuses()
    assert sorted(statuses) == sorted(STATUS_TEXT)
    solver_c = (TEMPLATES / "mmpc_solver.c").read_text(encoding="utf-8")
    docs = (ROOT / "docs" / "codegen.md").read_text(encoding="utf-8")
    for code, name in statuses.items():
        assert f'case {name}: return "{STATUS_TEXT[code]}";' in solver_c or (code == 0 and "MMPC_SUCCESS" in name)
        assert f"| {code} | `{name}` |" in docs, name
        assert f"/* " in _header().split(name, 1)[1].splitlines()[0], f"{name} has no comment in the header"


def test_the_c_limits_are_the_python_ones():
    header = _header()
    defines = dict(re.findall(r"#define (MMPC_\w+) (\S+)", header))
    assert float(defines["MMPC_POSITION_LIMIT"]) == base.POSITION_LIMIT
    assert float(defines["MMPC_SPEED_FACTOR"]) == base.SPEED_FACTOR
    # the clamp's threshold the header states is the code's
    assert "beyond +-torque_max by more than\n                              1e-6 relative" in header
    assert "fabs(u) > tmax * (1.0 + 1e-6)" in (TEMPLATES / "mmpc_solver.c").read_text(encoding="utf-8")


CONFIGS = {"default": {}, "observer": {"disturbance_observer": 0.5}}


@pytest.fixture(scope="module")
def fuzz_binary(tmp_path_factory):
    """``fuzz_binary(name)``: the driver linked with a generated solver of CONFIGS (N = 10: the default problem, or
    with the disturbance observer, the fallback's wrench branch), instrumented; built once, on first use."""
    if GCC is None:
        pytest.skip("no gcc")
    built: dict[str, Path] = {}

    def make(name: str) -> Path:
        if name not in built:
            folder = tmp_path_factory.mktemp(f"fuzz_{name}") / "solver"
            codegen.generate(TrackingOCP(MecanumModel(), horizon=10), folder, **CONFIGS[name])
            sources = [str(folder / f) for f in ("mmpc_solver.c", "mmpc_qp_daqp.c", "mmpc_ldp.c", "mmpc_riccati.c",
                                                  "mmpc_held.c", "mmpc_model.c")]
            binary = folder / "fuzz_mmpc"
            cmd = [GCC, "-std=c99", *SANITIZE, "-I", str(folder), "-I", str(folder / "qp" / "include"), "-o",
                   str(binary), str(DRIVER), *sources, str(folder / "qp" / "lib" / "libdaqpstat.a"), "-lm"]
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            if done.returncode != 0 and "sanitize" in done.stderr:
                pytest.skip(f"gcc cannot build with the sanitizers here: {done.stderr.strip().splitlines()[-1]}")
            assert done.returncode == 0, done.stderr
            built[name] = binary
        return built[name]

    return make


def _fuzz(binary: Path, seed: int, steps: int, seconds: float) -> int:
    done = subprocess.run([str(binary), str(seed), str(steps), str(seconds)], capture_output=True, text=True,
                          timeout=seconds * 10 + 120)
    report = done.stdout + done.stderr
    assert "ERROR: AddressSanitizer" not in report and "runtime error" not in report, report[-4000:]
    assert done.returncode == 0 and "FINDING" not in report, report[-4000:]
    found = re.search(r"RESULT steps (\d+) findings 0", done.stdout)
    assert found, report[-4000:]
    print(f"{binary.parent.parent.name}: {found.group(1)} fuzzed steps, 0 findings")
    return int(found.group(1))


def test_a_short_fuzz_run_has_no_findings(fuzz_binary):
    # a short run of the observer configuration: every adversarial kind of input occurs (see the driver's rates)
    assert _fuzz(fuzz_binary("observer"), seed=1, steps=1500, seconds=60.0) == 1500


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CONFIGS))
def test_a_long_fuzz_run_has_no_findings(fuzz_binary, name):
    # 30 000 steps (every adversarial kind of input occurs within the short run's 1500), or one minute of processor
    # time for each configuration, whichever comes first; the count is printed
    steps = _fuzz(fuzz_binary(name), seed=20261221, steps=30_000, seconds=60.0)
    assert steps >= 10_000


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="no valgrind")
def test_valgrind_memcheck_on_the_example(fuzz_binary):
    folder = fuzz_binary("observer").parent  # its generated sources, built as shipped
    codegen.build(folder)
    done = subprocess.run(["valgrind", "--error-exitcode=3", "--leak-check=full", "--errors-for-leak-kinds=all",
                           str(folder / "example_main"), "-q", "-n", "40", "-r", "1"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in done.stderr and "RESULT failures 0" in done.stdout
