"""Two generated solvers in one C program: each under its own symbol prefix (``generate(..., prefix=)``,
``codegen --prefix``), each a static library (``make static``) whose only global symbols are its C API, so
that they link together (their CasADi model functions, the route's internals and DAQP would clash otherwise).
The program runs both, of different horizons; each first move equals the Python rti backend's with DAQP. One
library is built by the Makefile, the other by CMake (target mmpc_static) where cmake is installed."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import NMPC, MecanumModel, RobotParams, TrackingOCP, codegen, trajectory

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or any(shutil.which(t) is None for t in ("cc", "make", "nm", "objcopy")),
    reason="needs cc, make and binutils (nm, objcopy) on Linux")

X0 = (0.01, -0.01, 0.01, 0.0, 0.0, 0.0)  # close enough to the reference for unsaturated torques
HORIZONS = {"mpca": 10, "mpcb": 15}

UNIT = """#include <stddef.h>
#include "mmpc_solver.h"
/* one step of this folder's solver from X0 towards the reference at rest at the origin */
int step_{p}(double u[MMPC_NU], int *horizon)
{{
    double x[MMPC_NX] = {{{x0}}};
    static double ref[(MMPC_N + 1) * MMPC_NX];
    mmpc_solver *s = {p}_create();  /* the prefixed name; mmpc_create is the same function here */
    if (s == NULL)
        return -1;
    mmpc_reset(s, x);
    int status = mmpc_step(s, x, ref, u, NULL);
    *horizon = mmpc_horizon();
    mmpc_free(s);
    return status;
}}
"""
MAIN = """#include <stdio.h>
int step_mpca(double u[4], int *horizon);
int step_mpcb(double u[4], int *horizon);
int main(void)
{
    double ua[4], ub[4];
    int na = 0, nb = 0, sa = step_mpca(ua, &na), sb = step_mpcb(ub, &nb);
    printf("%d %d %d %d", sa, na, sb, nb);
    for (int i = 0; i < 4; i++)
        printf(" %.17g", ua[i]);
    for (int i = 0; i < 4; i++)
        printf(" %.17g", ub[i]);
    printf("\\n");
    return sa != 0 || sb != 0;
}
"""


def _run(cmd: list[str], cwd: Path) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{' '.join(cmd)}: {r.stdout}{r.stderr}"
    return r.stdout


def _python_first_move(horizon: int) -> np.ndarray:
    ocp = TrackingOCP(MecanumModel(RobotParams()), horizon=horizon, dt=0.05)
    nmpc = NMPC(ocp, solver="rti", qp_solver="daqp")
    nmpc.reset(np.array(X0))
    return np.asarray(nmpc.step(0.0, np.array(X0), trajectory.line(velocity=(0.0, 0.0))).u)


@pytest.mark.slow
def test_two_prefixed_static_solvers_link_into_one_program_and_run(tmp_path):
    folders, libraries = {}, {}
    for prefix, n in HORIZONS.items():
        ocp = TrackingOCP(MecanumModel(RobotParams()), horizon=n, dt=0.05)
        folders[prefix] = codegen.generate(ocp, tmp_path / prefix, prefix=prefix)
        if prefix == "mpcb" and shutil.which("cmake") is not None:
            _run(["cmake", "-S", str(folders[prefix]), "-B", str(tmp_path / "build")], tmp_path)
            _run(["cmake", "--build", str(tmp_path / "build"), "--target", "mmpc_static", "-j2"], tmp_path)
            libraries[prefix] = tmp_path / "build" / f"lib{prefix}.a"
        else:
            _run(["make", "-j2", "static"], folders[prefix])
            libraries[prefix] = folders[prefix] / f"lib{prefix}.a"
        library = libraries[prefix]
        manifest = codegen.layout.read_manifest(folders[prefix])
        assert manifest["prefix"] == prefix
        symbols = _run(["nm", "-g", "--defined-only", str(library)], tmp_path)
        defined = {line.split()[-1] for line in symbols.splitlines() if len(line.split()) == 3}
        assert defined == set(manifest["build"]["exported"])  # the C API only: no mmpc_lin, daqp_solve, ...
        assert all(name.startswith(prefix + "_") for name in defined)
        (tmp_path / f"{prefix}.c").write_text(UNIT.format(p=prefix, x0=", ".join(map(repr, X0))))
        _run(["cc", "-std=c99", "-Wall", "-Werror", f"-I{folders[prefix]}", "-c", f"{prefix}.c", "-o",
              f"{prefix}.o"], tmp_path)
    (tmp_path / "main.c").write_text(MAIN)
    _run(["cc", "-std=c99", "-Wall", "-o", "two", "main.c", "mpca.o", "mpcb.o", str(libraries["mpca"]),
          str(libraries["mpcb"]), "-lm"], tmp_path)
    words = _run(["./two"], tmp_path).split()
    assert [int(w) for w in words[:4]] == [0, 10, 0, 15]
    ua, ub = np.array(words[4:8], dtype=float), np.array(words[8:12], dtype=float)
    assert np.abs(ua).max() < 0.5 and np.abs(ub).max() < 0.5  # unsaturated: the horizons shape the moves
    np.testing.assert_allclose(ua, _python_first_move(10), rtol=0, atol=1e-9)
    np.testing.assert_allclose(ub, _python_first_move(15), rtol=0, atol=1e-9)
    assert np.abs(ua - ub).max() > 1e-6


@pytest.mark.slow
def test_a_prefixed_shared_library_loads_back(tmp_path):
    ocp = TrackingOCP(MecanumModel(RobotParams()), horizon=10, dt=0.05)
    out = codegen.generate(ocp, tmp_path / "solver", prefix="robot1")
    codegen.build(out)
    symbols = _run(["nm", "-D", "--defined-only", str(out / codegen.LIBRARY_NAME)], tmp_path)
    exported = {line.split()[-1] for line in symbols.splitlines() if " T " in line}
    assert exported == set(codegen.layout.read_manifest(out)["build"]["exported"])
    assert "robot1_step" in exported and "mmpc_step" not in exported
    solver = codegen.load(out)
    solver.reset(np.array(X0))
    u = solver.step(0.0, np.array(X0), trajectory.line(velocity=(0.0, 0.0))).u
    np.testing.assert_allclose(u, _python_first_move(10), rtol=0, atol=1e-9)
