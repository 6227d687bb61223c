"""The generated C solver: generation, offline build, loading, parity with the Python RTI, memory, errors.

Oracles: the Python "rti" backend with DAQP (an exact active-set QP solver) running the same algorithm, an
independent QP assembled here from the model and solved by qpOASES, the example binary's own closed loop, and
a malloc-counting harness compiled here. Tolerances are stated where they are used.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, codegen, kinematics, metrics, simulate, trajectory
from mecanum_mpc.control.base import Controller
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="needs a C compiler")

N = 20
DT = 0.05
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
PARITY_U = 1e-6  # N m: the acceptance bound; both sides solve the QP exactly (active set), so far below it
PARITY_LOOP = 1e-9  # N m: a closed loop against the Python rti backend with DAQP (measured: 1e-13 to 3e-13)
OBSERVER_GAIN = 0.5
STRICT = ("-Werror", "-Wextra", "-Wno-unused-parameter")


# -- fixtures: generate and build once per variant -------------------------------------------------------------
def _build(tmp_path_factory: pytest.TempPathFactory, name: str, ocp: TrackingOCP, **kw: Any) -> Path:
    out = tmp_path_factory.mktemp("codegen") / name
    codegen.generate(ocp, out, **kw)
    result = codegen.build(out, extra_cflags=STRICT)
    assert result.warnings == ""
    return out


@pytest.fixture(scope="module")
def ocp() -> TrackingOCP:
    return TrackingOCP(MecanumModel(), horizon=N, dt=DT)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP) -> Path:
    return _build(tmp_path_factory, "reference", ocp)


@pytest.fixture(scope="module")
def python_rti(ocp: TrackingOCP) -> NMPC:
    return NMPC(ocp, solver="rti", qp_solver="daqp")


@pytest.fixture(scope="module")
def built_observer(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP) -> Path:
    return _build(tmp_path_factory, "observer", ocp, disturbance_observer=OBSERVER_GAIN)


@pytest.fixture(scope="module")
def reference_runs(built: Path, reference_loop: Any) -> dict[str, Any]:
    """The default problem's closed loop from X0, compiled (through Python) and Python RTI (DAQP; tests/conftest.py
    runs it once a session, for tests/test_codegen_deploy.py too)."""
    python = reference_loop("default-daqp")
    assert python.t[-1] == 20.0 and np.array_equal(python.x[0], X0)
    return {"compiled": simulate(codegen.load(built), trajectory.lemniscate(), X0), "python": python}


class FixedWindow:
    """A reference whose horizon window is a given (N + 1, 6) array at every time (for random references)."""

    name = "fixed"

    def __init__(self, window: np.ndarray) -> None:
        self.w = np.asarray(window, dtype=float)

    def sample(self, t: Any) -> Any:
        return _Sample(self.w.copy())

    def window(self, t0: float, dt: float, n: int) -> Any:
        assert n == self.w.shape[0]
        return _Sample(self.w.copy())


class _Sample:
    def __init__(self, state: np.ndarray) -> None:
        self.state = state


def random_case(rng: np.random.Generator, i: int) -> tuple[np.ndarray, np.ndarray]:
    """A random state and reference window; every 5th state has wheel speeds beyond the limit (slacks needed),
    every 3rd reference has wrapped headings, the references spin and may demand large wheel speeds."""
    x = np.concatenate([rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1, 1, 2),
                        rng.uniform(-2, 2, 1)])
    if i % 5 == 0:
        x[3:5] = rng.uniform(-2.5, 2.5, 2)
    tk = DT * np.arange(N + 1)
    v, w = rng.uniform(-1.5, 1.5, 2), rng.uniform(-2, 2)
    ref = np.zeros((N + 1, 6))
    ref[:, 0] = rng.uniform(-1, 1) + v[0] * tk
    ref[:, 1] = rng.uniform(-1, 1) + v[1] * tk
    ref[:, 2] = rng.uniform(-10, 10) + w * tk
    if i % 3 == 0:
        ref[:, 2] = np.mod(ref[:, 2] + np.pi, 2 * np.pi) - np.pi
    ref[:, 3:5] = rng.uniform(-1.5, 1.5, 2)
    ref[:, 5] = w
    return x, ref


# -- generation ----------------------------------------------------------------------------------------------
def test_generated_files_and_manifest(built: Path, ocp: TrackingOCP) -> None:
    for name in ("mmpc_solver.h", "mmpc_solver.c", "mmpc_config.h", "mmpc_model.c", "mmpc_model.h",
                 "example_main.c", "Makefile", "CMakeLists.txt", "manifest.json", "README.md",
                 "libmmpc.so", "example_main"):
        assert (built / name).is_file(), name
    m = json.loads((built / "manifest.json").read_text())
    assert m["horizon"] == N and m["dt"] == DT and m["substeps"] == 1
    np.testing.assert_array_equal(m["weights"]["Q"], np.diag([100, 100, 50, 1, 1, 1]))
    np.testing.assert_array_equal(m["weights"]["Qf"], 10 * np.diag([100, 100, 50, 1, 1, 1]))
    np.testing.assert_array_equal(m["weights"]["R"], 0.1 * np.eye(4))
    assert m["weights"]["slack_l1"] == ocp.slack_l1 and m["weights"]["slack_l2"] == ocp.slack_l2
    assert m["limits"] == {"torque_max": 0.5, "wheel_speed_max": 40.0}
    assert m["model_variant"] == "seed" and m["model_fingerprint"] == ocp.model.fingerprint()
    assert m["qp_solver"] == "daqp" and "libdaqpstat.a" in " ".join(m["build"]["link"])
    assert {"casadi", "osqp", "numpy", "mecanum_mpc"} <= set(m["versions"])
    assert "-std=c99" in m["build"]["cflags"] and "-O3" in m["build"]["cflags"]
    assert "DAQP" in m["rebuild_for_another_target"]
    header = (built / "mmpc_solver.h").read_text()
    assert 'extern "C"' in header
    # the daqp route links DAQP statically: the library needs only libc and libm
    needed = subprocess.run(["readelf", "-d", str(built / "libmmpc.so")], capture_output=True, text=True).stdout
    libs = {line.split("[")[1].split("]")[0] for line in needed.splitlines() if "(NEEDED)" in line}
    assert libs <= {"libm.so.6", "libc.so.6"}


def test_existing_out_dir_is_refused(tmp_path: Path, ocp: TrackingOCP) -> None:
    out = tmp_path / "solver"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="already exists"):
        codegen.generate(ocp, out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    codegen.generate(ocp, out, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"  # overwrite replaces only the generator's files
    assert (out / "manifest.json").is_file()


def test_bad_parent_and_bad_arguments(tmp_path: Path, ocp: TrackingOCP, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="parent directory .* does not exist"):
        codegen.generate(ocp, tmp_path / "missing" / "solver")
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == tmp_path else real_access(p, mode))
    with pytest.raises(ValueError, match="not writable"):
        codegen.generate(ocp, tmp_path / "solver")
    monkeypatch.undo()
    with pytest.raises(ValueError, match="qp_solver='osqp' is not one of"):
        codegen.generate(ocp, tmp_path / "a", qp_solver="osqp")
    with pytest.raises(ValueError, match="qp_options key 'tol'"):
        codegen.generate(ocp, tmp_path / "b", qp_options={"tol": 1e-9})
    with pytest.raises(ValueError, match="is not a TrackingOCP"):
        codegen.generate(object(), tmp_path / "c")  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing was left behind
    with pytest.raises(ValueError, match="no generated solver"):
        codegen.build(tmp_path)
    with pytest.raises(ValueError, match="not a directory"):
        codegen.load(tmp_path / "nowhere")


def test_an_interrupted_generate_leaves_the_folder_as_it_was(tmp_path: Path, ocp: TrackingOCP,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # Ctrl-C (or a full disk) while the files are written: a new folder does not appear, an existing one keeps
    # its files; nothing half-written is left anywhere
    real_write = Path.write_bytes

    def interrupted(self: Path, data: bytes) -> int:
        if self.suffix in (".a", ".h"):  # the QP library's copy, written last
            raise KeyboardInterrupt
        return real_write(self, data)

    monkeypatch.setattr(Path, "write_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        codegen.generate(ocp, tmp_path / "solver")
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    out = codegen.generate(ocp, tmp_path / "solver")
    (out / "notes.txt").write_text("mine")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    monkeypatch.setattr(Path, "write_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        codegen.generate(TrackingOCP(MecanumModel(), horizon=7), out, overwrite=True)
    monkeypatch.undo()
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["solver"]
    # and a finished overwrite replaces the owned files only, with the folder's usual permissions
    again = codegen.generate(TrackingOCP(MecanumModel(), horizon=7), out, overwrite=True)
    assert json.loads((again / "manifest.json").read_text())["horizon"] == 7
    assert (again / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in again.iterdir() if p.name.startswith(".")) == []
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert (codegen.generate(ocp, tmp_path / "other").stat().st_mode & 0o777) == (fresh.stat().st_mode & 0o777)


def test_nothing_written_outside_out_dir(tmp_path: Path, ocp: TrackingOCP, monkeypatch: pytest.MonkeyPatch) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    parent = tmp_path / "parent"
    parent.mkdir()
    out = parent / "solver"
    codegen.generate(TrackingOCP(MecanumModel(), horizon=5), out)
    codegen.build(out)
    assert list(cwd.iterdir()) == []
    assert [p.name for p in parent.iterdir()] == ["solver"]
    assert not list(out.glob("*.o"))


def test_build_failure_reports_the_compiler(tmp_path: Path, built: Path) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(built, broken)
    (broken / "mmpc_solver.c").write_text("int this is not C;\n")
    with pytest.raises(ValueError, match=r"compiling the generated solver .* failed: .*mmpc_solver\.c.*error") as info:
        codegen.build(broken)
    # the first line, all the command line prints, names the file and the compiler's error
    assert "mmpc_solver.c:1" in str(info.value).splitlines()[0]


def test_a_failed_link_leaves_no_library(tmp_path: Path, built: Path) -> None:
    # a compiler that writes half a library and dies (as an interrupted link would): the folder keeps no
    # libmmpc.so, and no temporary file either
    folder = tmp_path / "solver"
    shutil.copytree(built, folder)
    for name in ("libmmpc.so", "example_main"):
        (folder / name).unlink()
    real = shutil.which("cc") or shutil.which("gcc")
    assert real is not None
    dying = tmp_path / "dying-cc"
    dying.write_text(f"""#!/bin/sh
case " $* " in *" -shared "*)
  while [ "$1" != "-o" ]; do shift; done; printf 'half' > "$2"; exit 1;;
esac
exec {real} "$@"
""")
    dying.chmod(0o755)
    with pytest.raises(ValueError, match="compiling the generated solver"):
        codegen.build(folder, cc=str(dying))
    assert not (folder / "libmmpc.so").exists()
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".") or p.suffix == ".o"]


def test_load_refuses_an_unbuilt_solver(tmp_path: Path, ocp: TrackingOCP) -> None:
    out = codegen.generate(ocp, tmp_path / "solver")
    with pytest.raises(ValueError, match="run build"):
        codegen.load(out)


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_header_is_callable_from_cpp(tmp_path: Path, built: Path) -> None:
    src = tmp_path / "use.cpp"
    src.write_text(
        '#include "mmpc_solver.h"\n'
        "int main() { mmpc_solver *s = mmpc_create(); double x[MMPC_NX] = {0}; mmpc_reset(s, x);\n"
        "  double r[(MMPC_N + 1) * MMPC_NX] = {0}, u[MMPC_NU]; mmpc_info info;\n"
        "  int st = mmpc_step(s, x, r, u, &info); mmpc_free(s); return st; }\n"
    )
    subprocess.run(["g++", "-std=c++11", "-Wall", "-Werror", f"-I{built}", str(src), str(built / "libmmpc.so"),
                    "-o", str(tmp_path / "use"), f"-Wl,-rpath,{built}"], check=True, capture_output=True)
    assert subprocess.run([str(tmp_path / "use")]).returncode == 0


# -- the controller ----------------------------------------------------------------------------------------
def test_load_is_a_controller(built: Path, ocp: TrackingOCP) -> None:
    c = codegen.load(built)
    assert isinstance(c, Controller)
    assert c.name == "mpc-codegen" and c.dt == DT and c.horizon == N
    assert c.model.fingerprint() == ocp.model.fingerprint()
    assert c.params == RobotParams()
    assert c.ocp.horizon == N and np.array_equal(c.ocp.Q, ocp.Q) and c.ocp.slack_l1 == ocp.slack_l1
    c.reset(X0)
    out = c.step(0.0, X0, trajectory.lemniscate())
    assert out.info.success and out.info.status == "success" and not out.info.fallback
    assert out.u.shape == (4,) and np.all(np.abs(out.u) <= 0.5)
    assert out.info.x_pred.shape == (N + 1, 6)
    np.testing.assert_array_equal(out.info.x_pred[0], X0)
    assert out.info.solve_time_s > 0
    with pytest.raises(ValueError, match="must be finite"):
        c.reset([np.nan, 0, 0, 0, 0, 0])
    c.close()
    with pytest.raises(RuntimeError, match="closed"):
        c.step(0.0, X0, trajectory.lemniscate())


def test_closed_loop_parity_with_python_rti(reference_runs: dict[str, Any]) -> None:
    # the default problem: the torque cost weights u - u_ff, u_ff computed inside the C step
    rc, rp = reference_runs["compiled"], reference_runs["python"]
    assert rc.failures == 0 and rp.failures == 0
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=PARITY_LOOP)
    np.testing.assert_allclose(rc.x, rp.x, rtol=0, atol=1e-9)
    pred = np.array([i.x_pred for i in rc.info])
    pred_py = np.array([i.x_pred for i in rp.info])
    np.testing.assert_allclose(pred, pred_py, rtol=0, atol=1e-9)
    assert metrics.position_rmse(rc, 5.0) <= 5e-7  # the input reference at work (measured 2.6e-7 m)


def test_reference_problem_compiled(reference_loop: Any) -> None:
    # the reference problem's solver, generated and built with the warnings as errors, and the Python rti (DAQP),
    # each in the closed loop from X0 for 20 s: tests/conftest.py runs both once a session
    compiled, python = reference_loop.controller("codegen"), reference_loop.controller("rti-daqp")
    assert compiled.ocp.input_reference == "zero" and (compiled.horizon, compiled.dt) == (N, DT)
    assert python.ocp.input_reference == "zero" and python.horizon == N and python.qp_solver.value == "daqp"
    rc, rp = reference_loop("codegen"), reference_loop("rti-daqp")
    assert np.array_equal(rc.x[0], X0) and np.array_equal(rp.x[0], X0) and rc.t[-1] == rp.t[-1] == 20.0
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=PARITY_LOOP)
    rmse = metrics.summarize(rc)["rmse_position"]
    assert abs(rmse / 0.05785 - 1) < 0.01  # docs/reference_problem.md: every converged solver gives 0.05785 m
    assert metrics.position_rmse(rc, 5.0) >= 5e-6  # the torque cost's offset (measured 8.4e-6 m)


def test_observer_closed_loop_parity_with_python_rti(built_observer: Path, built: Path) -> None:
    # a plant 30 % heavier and 20 % less inertial: the estimate moves every step, the C step corrects the
    # affine terms of the linearization at the previous estimate by E_k (d_new - d_old) as Python does
    compiled = codegen.load(built_observer)
    assert compiled.disturbance_observer == OBSERVER_GAIN
    model = compiled.model
    plant = MecanumModel(model.params.replace(mass=13.0, inertia=0.32))
    py = NMPC(compiled.ocp, solver="rti", qp_solver="daqp", disturbance_observer=OBSERVER_GAIN)
    estimates: dict[str, list[np.ndarray]] = {"c": [], "py": []}

    def record(name: str, ctrl: Any) -> Any:
        def measurement(t: float, x: np.ndarray) -> np.ndarray:
            estimates[name].append(ctrl.disturbance_estimate)
            return x
        return measurement

    ref = trajectory.lemniscate()
    rc = simulate(compiled, ref, X0, duration=10.0, plant=plant, measurement=record("c", compiled))
    rp = simulate(py, ref, X0, duration=10.0, plant=plant, measurement=record("py", py))
    assert rc.failures == 0
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=PARITY_LOOP)
    np.testing.assert_allclose(estimates["c"], estimates["py"], rtol=0, atol=1e-9)
    assert np.max(np.abs(estimates["c"][-1])) > 0.1  # the observer did work (a wrench of order 0.5 N)
    without = simulate(codegen.load(built), ref, X0, duration=10.0, plant=plant)  # the same problem, no observer
    assert metrics.position_rmse(rc, 5.0) * 5 <= metrics.position_rmse(without, 5.0)


def test_observer_estimates_a_constant_wrench_and_resets(built_observer: Path) -> None:
    compiled = codegen.load(built_observer)
    wrench = np.array([3.0, -2.0, 0.2])
    res = simulate(compiled, trajectory.lemniscate(), X0, duration=10.0, disturbance=lambda t: wrench)
    assert res.failures == 0
    np.testing.assert_allclose(compiled.disturbance_estimate, wrench, atol=1e-6)
    compiled.reset(X0)
    np.testing.assert_array_equal(compiled.disturbance_estimate, np.zeros(3))


def test_example_binary_matches_the_python_closed_loop(built: Path, tmp_path: Path,
                                                       reference_runs: dict[str, Any]) -> None:
    traj = tmp_path / "traj.csv"
    out = subprocess.run([str(built / "example_main"), "-o", str(traj)], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert sum(line.startswith("step ") for line in out.splitlines()) == 400  # one timing line per step
    results = dict(line.split()[1:3] for line in out.splitlines() if line.startswith("RESULT"))
    data = np.genfromtxt(traj, delimiter=",", names=True)
    x = np.column_stack([data[n] for n in ("X", "Y", "theta", "vx", "vy", "omega")])
    rp = reference_runs["python"]
    assert x.shape == rp.x.shape
    np.testing.assert_allclose(x[:, :2], rp.x[:, :2], rtol=0, atol=1e-6)  # m
    assert float(results["rmse_position"]) == pytest.approx(metrics.summarize(rp)["rmse_position"], abs=1e-9)
    assert int(results["failures"]) == 0


def test_random_states_and_references_match_python_rti(built: Path, python_rti: NMPC) -> None:
    """>= 50 random states and references (two steps each: the cold guess and the shift), slacks included."""
    compiled = codegen.load(built)
    rng = np.random.default_rng(2)
    worst, soft = 0.0, 0
    for i in range(60):
        x, ref = random_case(rng, i)
        tr = FixedWindow(ref)
        compiled.reset(x)
        python_rti.reset(x)
        for j, xj in enumerate((x, x + rng.normal(0, 0.02, 6))):
            a = compiled.step(DT * j, xj, tr)
            b = python_rti.step(DT * j, xj, tr)
            assert a.info.success and b.info.success, (i, j, a.info.status, b.info.status)
            worst = max(worst, float(np.max(np.abs(a.u - b.u))))
            soft += compiled.info_record()["qp_soft"]
            np.testing.assert_allclose(a.info.x_pred, b.info.x_pred, rtol=0, atol=1e-6)
    assert worst <= PARITY_U
    assert soft >= 5  # the slack path was exercised


def _oracle_first_step(model: MecanumModel, x0: np.ndarray, x_hat: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """u_0 of the RTI QP at the cold guess (x0 repeated, zero torques), assembled here from the model and the
    spec (x_0 = x_hat, linearized dynamics, torque bounds, soft wheel rows with L1 + L2 slacks) and solved by
    qpOASES (dense active set), independently of nmpc.py and of the generated code."""
    F = model.discretize(DT, parametric=True)
    p = model.p_nominal
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
    lin = ca.Function("lin", [x, u], [F(x, u, p), ca.jacobian(F(x, u, p), x), ca.jacobian(F(x, u, p), u)])
    fk, A, B = (np.asarray(v) for v in lin(x0, np.zeros(4)))
    a = fk.ravel() - A @ x0
    J = kinematics.inverse_kinematics_matrix(model.params)
    Q = np.diag([100.0, 100, 50, 1, 1, 1])
    nX, nU, nS = 6 * (N + 1), 4 * N, 4 * N
    n = nX + nU + nS
    iX = lambda k: slice(6 * k, 6 * k + 6)  # noqa: E731
    iU = lambda k: slice(nX + 4 * k, nX + 4 * k + 4)  # noqa: E731
    iS = lambda k: slice(nX + nU + 4 * (k - 1), nX + nU + 4 * k)  # noqa: E731
    H, g = np.zeros((n, n)), np.zeros(n)
    for k in range(N + 1):
        W = Q if k < N else 10 * Q
        H[iX(k), iX(k)] = 2 * W
        g[iX(k)] = -2 * W @ ref[k]
    for k in range(N):
        H[iU(k), iU(k)] = 2 * 0.1 * np.eye(4)
        # the input reference: the least-norm torques that take F from r_k to r_{k+1}'s velocity (F's velocity
        # rows are affine in u for the seed model: one least-squares solve)
        fr, _, Br = (np.asarray(v) for v in lin(ref[k], np.zeros(4)))
        u_ff = np.linalg.lstsq(Br[3:6], ref[k + 1, 3:6] - fr.ravel()[3:6], rcond=None)[0]
        g[iU(k)] = -2 * 0.1 * u_ff
    for k in range(1, N + 1):
        H[iS(k), iS(k)] = 2 * 1e2 * np.eye(4)
        g[iS(k)] = 1e3
    rows, lo, up = [], [], []
    def row() -> np.ndarray:
        r = np.zeros(n)
        rows.append(r)
        return r
    for i in range(6):  # x_0 = x_hat
        r = row(); r[6 * 0 + i] = 1; lo.append(x_hat[i]); up.append(x_hat[i])
    for k in range(N):  # x_{k+1} = a + A x_k + B u_k
        for i in range(6):
            r = row(); r[iX(k + 1)][i] = 1; r[iX(k)] -= A[i]; r[iU(k)] -= B[i]; lo.append(a[i]); up.append(a[i])
    for k in range(1, N + 1):  # -wmax - s <= J v <= wmax + s
        for i in range(4):
            r = row(); r[6 * k + 3 : 6 * k + 6] = J[i]; r[iS(k)][i] = -1; lo.append(-np.inf); up.append(40.0)
            r = row(); r[6 * k + 3 : 6 * k + 6] = J[i]; r[iS(k)][i] = 1; lo.append(-40.0); up.append(np.inf)
    lbx = np.full(n, -np.inf)
    ubx = np.full(n, np.inf)
    lbx[nX:nX + nU], ubx[nX:nX + nU] = -0.5, 0.5
    lbx[nX + nU:] = 0.0
    Am = np.array(rows)
    solver = ca.conic("oracle", "qpoases", {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(*Am.shape)},
                      {"printLevel": "none", "error_on_fail": True})
    sol = solver(h=H, g=g, a=Am, lba=lo, uba=up, lbx=lbx, ubx=ubx)
    return np.asarray(sol["x"]).ravel()[iU(0)]


def test_first_step_matches_an_independent_qp(built: Path) -> None:
    compiled = codegen.load(built)
    model = compiled.model
    rng = np.random.default_rng(7)
    lemniscate = trajectory.lemniscate()
    saturated = 0
    for i in range(10):
        if i < 6:
            x0, ref = random_case(rng, i)
        else:  # near a reference the robot can follow: no bound active, the input reference decides
            ref = lemniscate.window(3.0 * i, DT, N + 1).state
            x0 = ref[0] + rng.normal(0, 0.01, 6)
        x_hat = x0 + rng.normal(0, 0.05 if i < 6 else 0.002, 6)  # x_0 = x_hat is not the linearization point
        x_hat[2] = x0[2]
        ref[:, 2] = np.unwrap(ref[:, 2])
        ref[:, 2] += 2 * np.pi * np.round((x_hat[2] - ref[0, 2]) / (2 * np.pi))  # the spec's re-anchoring
        compiled.reset(x0)
        u = compiled.step(0.0, x_hat, FixedWindow(ref)).u
        np.testing.assert_allclose(u, _oracle_first_step(model, x0, x_hat, ref), rtol=0, atol=1e-6)
        np.testing.assert_allclose(compiled.anchored_reference(), ref, rtol=0, atol=1e-12)
        saturated += int(np.max(np.abs(u)) >= 0.5 - 1e-9)
    assert saturated < 10  # some first inputs are inside the limits


def test_bad_measurement_falls_back_like_python(built: Path, python_rti: NMPC) -> None:
    compiled = codegen.load(built)
    ref = trajectory.lemniscate()
    compiled.reset(X0)
    python_rti.reset(X0)
    bad = np.array([np.nan, 0, 0, 0, 0, 0])
    # no plan yet: zero torque
    a, b = compiled.step(0.0, bad, ref), python_rti.step(0.0, bad, ref)
    assert not a.info.success and a.info.fallback and a.info.status == "bad_measurement"
    np.testing.assert_array_equal(a.u, np.zeros(4))
    np.testing.assert_array_equal(b.u, np.zeros(4))
    x = X0.copy()
    for k in range(3):
        a, b = compiled.step(DT * k, x, ref), python_rti.step(DT * k, x, ref)
        np.testing.assert_allclose(a.u, b.u, atol=PARITY_U)
    plan_next = compiled.prediction()[1][1].copy()
    for k in range(3, 6):  # consecutive failures walk along the last plan
        a, b = compiled.step(DT * k, bad, ref), python_rti.step(DT * k, bad, ref)
        assert a.info.fallback and not a.info.success and a.info.x_pred is None
        assert np.all(np.isfinite(a.u)) and np.all(np.abs(a.u) <= 0.5)
        np.testing.assert_allclose(a.u, b.u, atol=PARITY_U)
        if k == 3:
            np.testing.assert_allclose(a.u, plan_next, atol=1e-12)
    a, b = compiled.step(DT * 6, x, ref), python_rti.step(DT * 6, x, ref)  # and recover
    assert a.info.success
    np.testing.assert_allclose(a.u, b.u, atol=PARITY_U)


class _Vanishing:
    """The lemniscate until t_bad, a non-finite window after it (a failed step with a plausible measurement)."""

    def __init__(self, t_bad: float, horizon: int) -> None:
        self.inner, self.t_bad, self.n = trajectory.lemniscate(), t_bad, horizon + 1

    def sample(self, t: Any) -> Any:
        t0 = float(np.min(np.atleast_1d(t)))
        return self.window(t0, DT, self.n)

    def window(self, t0: float, dt: float, n: int) -> Any:
        state = np.array(self.inner.sample(t0 + dt * np.arange(n)).state, dtype=float)
        if t0 >= self.t_bad:
            state[:] = np.nan
        return _Sample(state)


def test_the_fallback_brakes_like_python(built: Path, python_rti: NMPC, ocp: TrackingOCP) -> None:
    # once the plan is used up (and before there is one), C and Python brake alike: the least-norm torques to
    # rest in one period, scaled to the limit (tests/test_fallback.py checks Python's against the closed form)
    compiled = codegen.load(built)
    x = np.array([0.31, -0.29, 0.21, 0.05, 0.02, -0.1])
    fast = np.array([0.31, -0.29, 0.21, 1.5, -0.8, 3.0])  # a brake beyond the torque limit: scaled
    for start in (x, fast):
        compiled.reset(start)
        python_rti.reset(start)
        ref = _Vanishing(0.0, ocp.horizon)  # no plan yet
        a, b = compiled.step(0.0, start, ref), python_rti.step(0.0, start, ref)
        assert a.info.status == "bad_reference" and a.info.fallback and not a.info.success
        np.testing.assert_allclose(b.u, python_rti.braking_input(start), atol=1e-12)
        np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    compiled.reset(X0)
    python_rti.reset(X0)
    ref = _Vanishing(DT, ocp.horizon)
    for k in range(ocp.horizon + 2):
        xk = X0 if k == 0 else x
        a, b = compiled.step(DT * k, xk, ref), python_rti.step(DT * k, xk, ref)
        assert a.info.success == b.info.success == (k == 0)
        np.testing.assert_allclose(a.u, b.u, atol=PARITY_U)
    np.testing.assert_allclose(a.u, python_rti.braking_input(x), atol=1e-9)


def test_implausible_input_is_a_status_of_its_own(built: Path) -> None:
    compiled = codegen.load(built)
    ref = trajectory.lemniscate()
    compiled.reset(X0)
    assert compiled.step(0.0, X0, ref).info.success
    for k, bad in enumerate(([0, 0, 0, 1e200, 0, 0], [2e6, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 501.0]), start=1):
        out = compiled.step(DT * k, np.array(bad, dtype=float), ref)
        assert out.info.status == "implausible_measurement" and not out.info.success and out.info.fallback
        assert np.all(np.isfinite(out.u)) and np.all(np.abs(out.u) <= 0.5)
    huge = FixedWindow(np.tile([1e7, 0, 0, 0, 0, 0], (compiled.horizon + 1, 1)))
    out = compiled.step(0.5, X0, huge)
    assert out.info.status == "implausible_reference" and not out.info.success
    with pytest.raises(ValueError, match="implausible_params"):
        compiled.set_params(RobotParams(mass=1e12).to_vector())
    assert compiled.params == RobotParams()  # nothing changed


def test_set_params_matches_python(built: Path, ocp: TrackingOCP) -> None:
    compiled = codegen.load(built)
    py = NMPC(ocp, solver="rti", qp_solver="daqp")
    other = RobotParams(mass=12.0, torque_max=0.35, wheel_speed_max=30.0)
    compiled.set_params(other)
    py.set_params(other)
    assert compiled.params == other
    ref = trajectory.lemniscate()
    rc = simulate(compiled, ref, X0, duration=3.0, plant=MecanumModel(other))
    rp = simulate(py, ref, X0, duration=3.0, plant=MecanumModel(other))
    assert np.max(np.abs(rc.u)) <= 0.35 + 1e-12
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=PARITY_U)
    with pytest.raises(ValueError, match="must be positive"):
        compiled.set_params(np.array([10, 0.4, 0.05, 0.2, 1, 0.2, -1, 40]))
    with pytest.raises(ValueError, match="torque_mapping"):
        compiled.set_params(RobotParams(torque_mapping="power_consistent"))


@pytest.mark.parametrize(
    "variant",
    [
        {"torque_rate_weight": np.full(4, 0.5)},
        {"soft_wheel_speed": False},
        {"substeps": 2, "Q": [50, 50, 20, 1, 1, 0.5], "R": [0.2, 0.1, 0.1, 0.2]},
    ],
    ids=["torque_rate", "hard_wheel_limits", "substeps_and_weights"],
)
def test_problem_variants_match_python(tmp_path_factory: pytest.TempPathFactory, variant: dict[str, Any]) -> None:
    ocp = TrackingOCP(MecanumModel(), horizon=12, dt=DT, **variant)
    compiled = codegen.load(_build(tmp_path_factory, "variant", ocp))
    py = NMPC(ocp, solver="rti", qp_solver="daqp")
    ref = trajectory.circle(1.0, 8.0)  # tangent heading: spins, through several turns
    rc = simulate(compiled, ref, [1.2, 0.1, 1.0], duration=4.0)
    rp = simulate(py, ref, [1.2, 0.1, 1.0], duration=4.0)
    assert rc.failures == rp.failures
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=PARITY_U)
    rng = np.random.default_rng(3)
    for i in range(10):
        x, window = random_case(rng, i)
        compiled.reset(x)
        py.reset(x)
        a = compiled.step(0.0, x, FixedWindow(window[: 13]))
        b = py.step(0.0, x, FixedWindow(window[: 13]))
        assert a.info.success == b.info.success
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=PARITY_U)


def test_hpipm_route_agrees(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP,
                            reference_runs: dict[str, Any]) -> None:
    """The HPIPM route solves the same QP to its interior-point tolerance (1e-8 residuals)."""
    out = _build(tmp_path_factory, "hpipm", ocp, qp_solver="hpipm")
    compiled = codegen.load(out)
    rc = simulate(compiled, trajectory.lemniscate(), X0, duration=5.0)
    ref_u = reference_runs["compiled"].u[: rc.u.shape[0]]
    assert rc.failures == 0
    np.testing.assert_allclose(rc.u, ref_u, rtol=0, atol=1e-5)


# -- memory ----------------------------------------------------------------------------------------------------
MALLOC_HARNESS = r"""
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include "mmpc_solver.h"
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void __libc_free(void *);
extern void *__libc_memalign(size_t, size_t);
static int counting = 0;
static long step_calls = 0, init_calls = 0;
#define COUNT() do { if (counting) step_calls++; else init_calls++; } while (0)
void *malloc(size_t n) { COUNT(); return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { COUNT(); return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { COUNT(); return __libc_realloc(p, n); }
void free(void *p) { if (p) COUNT(); __libc_free(p); }
void *memalign(size_t a, size_t n) { COUNT(); return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { COUNT(); return __libc_memalign(a, n); }
int posix_memalign(void **p, size_t a, size_t n) { COUNT(); *p = __libc_memalign(a, n); return *p ? 0 : 12; }
int main(void) {
    double x[MMPC_NX] = {0.3, -0.3, 0.2, 0, 0, 0}, ref[(MMPC_N + 1) * MMPC_NX], u[MMPC_NU], p[MMPC_NP];
    double xp[(MMPC_N + 1) * MMPC_NX], bad[MMPC_NX] = {NAN, 0, 0, 0, 0, 0};
    mmpc_info info;
    int k, j, i;
    mmpc_solver *s = mmpc_create();
    long created;
    if (!s) return 3;
    created = init_calls;
    mmpc_get_params(s, p);
    counting = 1;
    mmpc_reset(s, x);
    for (k = 0; k < 400; k++) {
        const double a = 2 * 3.14159265358979 / 20;
        for (j = 0; j <= MMPC_N; j++) {
            double t = 0.05 * (k + j), th = 0.5 * sin(a * t), xd = 2 * a * cos(a * t), yd = 2 * a * cos(2 * a * t);
            double *r = ref + j * MMPC_NX;
            r[0] = 2 * sin(a * t); r[1] = sin(2 * a * t); r[2] = th;
            r[3] = cos(th) * xd + sin(th) * yd; r[4] = -sin(th) * xd + cos(th) * yd; r[5] = 0.5 * a * cos(a * t);
        }
        mmpc_step(s, (k == 200) ? bad : x, ref, u, &info);
        mmpc_get_prediction(s, xp);
        for (i = 0; i < MMPC_NX; i++) x[i] = xp[MMPC_NX + i];
        if (k == 100) { p[6] = 0.4; mmpc_set_params(s, p); }
        if (k == 300) { x[3] = 3.0; mmpc_reset(s, x); }  /* fast: the slack path */
    }
    counting = 0;
    mmpc_free(s);
    printf("%ld %ld\n", created, step_calls);
    return 0;
}
"""


@pytest.mark.parametrize("which", ["built", "built_observer"])
def test_memory_is_allocated_at_init_only(tmp_path: Path, which: str, built: Path, built_observer: Path) -> None:
    """A harness that counts every heap call (interposing malloc & co.) runs 400 steps with set_params, a NaN
    measurement, a reset and a slack-needing state: no heap call after mmpc_create (with the observer too)."""
    # both module fixtures named: the test joins the module's worker and reuses its builds (tests/conftest.py)
    built = {"built": built, "built_observer": built_observer}[which]
    src = tmp_path / "count.c"
    src.write_text(MALLOC_HARNESS)
    paths = codegen.casadi_paths()
    sources = [str(built / name) for name in json.loads((built / "manifest.json").read_text())["build"]["sources"]]
    exe = tmp_path / "count"
    subprocess.run(["cc", "-std=c99", "-O2", f"-I{built}", f"-I{paths['include']}", str(src), *sources,
                    str(paths["root"] / "libdaqpstat.a"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    created, step_calls = map(int, subprocess.run([str(exe)], capture_output=True, text=True,
                                                  check=True).stdout.split())
    assert created > 0  # the counter sees the allocations of mmpc_create
    assert step_calls == 0
    # and statically: in the solver's object code only the lifecycle functions reference the allocator
    callers: set[str] = set()
    for source in sources:
        obj = tmp_path / (Path(source).stem + ".o")
        subprocess.run(["cc", "-std=c99", "-O3", "-c", f"-I{built}", f"-I{paths['include']}", source,
                        "-o", str(obj)], check=True)
        dump = subprocess.run(["objdump", "-dr", str(obj)], capture_output=True, text=True, check=True).stdout
        current = ""
        for line in dump.splitlines():
            if line.endswith(">:"):
                current = line.split("<")[1][:-2]
            elif any(f"R_X86_64_PLT32\t{fn}" in line or f"<{fn}" in line for fn in ("malloc", "calloc", "realloc")):
                callers.add(current)
    assert "mmpc_create" in callers  # the scan sees the allocator
    assert callers <= {"mmpc_create", "mmpc_route_create", "daqp_setup"}, callers


# -- other builds ------------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_cmake_build(tmp_path: Path, built: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(built, src, ignore=shutil.ignore_patterns("libmmpc.so", "example_main"))
    subprocess.run(["cmake", "-S", str(src), "-B", str(tmp_path / "b")], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(tmp_path / "b")], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "b" / "example_main"), "-q", "-n", "40"], capture_output=True, text=True,
                         check=True).stdout
    assert "RESULT failures 0" in out


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_makefile_build(tmp_path: Path, built: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(built, src, ignore=shutil.ignore_patterns("libmmpc.so", "example_main"))
    subprocess.run(["make", "-C", str(src), "CFLAGS=-std=c99 -O3 -Wall -Werror -fPIC"], check=True,
                   capture_output=True)
    assert (src / "libmmpc.so").is_file() and (src / "example_main").is_file()
