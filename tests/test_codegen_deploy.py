"""The generated solver as a deployable artifact: a folder that builds anywhere, only the C API exported, the
same closed loop next to casadi's own QP plugins, C++ and CMake consumers, and a cross build run under emulation.

Oracles: the Python "rti" backend with DAQP (the same algorithm, exact QP) for closed loops, the example built
in place for the moved folder, the native build for the emulated one, a fresh process for the crowded one,
decoy libraries (which abort or do not load) for what must not be picked up, and the C API as
``mmpc_solver.h`` declares it. Tolerances are stated where they are used.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc import MecanumModel, codegen, simulate, trajectory
from mecanum_mpc.codegen import layout, qplib
from mecanum_mpc.control.nmpc import TrackingOCP

pytestmark = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                                reason="needs a C compiler and make")

N, DT = 20, 0.05
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
PARITY_M = 1e-6  # m: the compiled closed loop against the Python rti (DAQP) one (both exact; far below it)
CLEAN_ENV = {"PATH": "/usr/bin:/bin"}  # no virtual environment, no casadi, nothing else on any path
CROSS = "aarch64-linux-gnu-gcc"
QEMU = ("qemu-aarch64", "-L", "/usr/aarch64-linux-gnu")


# -- helpers and fixtures ----------------------------------------------------------------------------------
def run_example(folder: Path, tmp: Path, *prefix: str, env: dict[str, str] | None = None) -> np.ndarray:
    """The example's closed loop (its -o trajectory): states, shape (401, 6)."""
    traj = tmp / f"traj_{folder.name}_{len(list(tmp.glob('traj_*')))}.csv"
    subprocess.run([*prefix, "./example_main", "-q", "-o", str(traj)], cwd=folder, env=env or CLEAN_ENV,
                   check=True, capture_output=True, timeout=300)
    data = np.genfromtxt(traj, delimiter=",", names=True)
    return np.column_stack([data[n] for n in ("X", "Y", "theta", "vx", "vy", "omega")])


def make(folder: Path, *args: str) -> None:
    subprocess.run(["make", "-s", *args], cwd=folder, env=CLEAN_ENV, check=True, capture_output=True, timeout=300)


def moved(folder: Path, tmp: Path, name: str) -> Path:
    """A copy of a generated folder elsewhere, without its build outputs."""
    dest = tmp / name
    shutil.copytree(folder, dest, ignore=shutil.ignore_patterns(layout.LIBRARY_NAME, layout.EXAMPLE_NAME))
    return dest


@pytest.fixture(scope="module")
def ocp() -> TrackingOCP:
    return TrackingOCP(MecanumModel(), horizon=N, dt=DT)


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory, ocp: TrackingOCP) -> dict[str, Path]:
    """Both routes, generated and built in place (native)."""
    root = tmp_path_factory.mktemp("deploy")
    out = {}
    for route in codegen.QP_SOLVERS:
        out[route] = codegen.generate(ocp, root / route, qp_solver=route)
        codegen.build(out[route])
    return out


@pytest.fixture(scope="module")
def python_loop(reference_loop: Any) -> np.ndarray:
    """The Python rti (DAQP) closed loop of the default problem from X0: states, shape (401, 6) (tests/conftest.py
    runs it once a session, for tests/test_codegen.py too)."""
    run = reference_loop("default-daqp")
    assert np.array_equal(run.x[0], X0) and run.t[-1] == 20.0
    return run.x


@pytest.fixture(scope="session")
def wheel_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One cache of downloaded wheels for the whole run."""
    return tmp_path_factory.mktemp("wheel_cache")


# -- a folder that builds anywhere -------------------------------------------------------------------------
@pytest.mark.parametrize("route", codegen.QP_SOLVERS)
def test_folder_holds_everything_and_no_absolute_path(generated: dict[str, Path], route: str) -> None:
    out = generated[route]
    manifest = json.loads((out / "manifest.json").read_text())
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert set(manifest["files"]) <= on_disk
    assert on_disk - set(manifest["files"]) == {layout.LIBRARY_NAME, layout.EXAMPLE_NAME}  # build outputs
    lib = manifest["qp_library"]
    for name, digest in lib["files"].items():  # the libraries are the casadi wheel's, byte for byte
        assert digest == "sha256:" + hashlib.sha256((out / name).read_bytes()).hexdigest()
        original = codegen.casadi_paths()["root"] / Path(name).name
        assert (out / name).read_bytes() == original.read_bytes()
    assert lib["casadi_version"] == ca.__version__ and lib["licenses"]
    assert all((out / name).stat().st_size > 100 for name in lib["licenses"])
    assert manifest["target"] == "native" and manifest["versions"][lib["name"].lower()]
    forbidden = {str(out), str(out.resolve()), str(Path(ca.__file__).resolve().parent), sys.prefix, "site-packages"}
    texts = [p for p in out.rglob("*") if p.is_file() and p.read_bytes()[:4] not in (b"\x7fELF", b"!<ar")]
    assert {"Makefile", "CMakeLists.txt", "manifest.json", "mmpc.map", "mmpc_model.c"} <= {p.name for p in texts}
    for path in texts:  # every generated file, the copied headers and licences
        text = path.read_text(encoding="utf-8", errors="replace")
        assert not [f for f in forbidden if f in text], path


def test_moved_folder_builds_with_make_alone(generated: dict[str, Path], tmp_path: Path,
                                              python_loop: np.ndarray) -> None:
    """Moved to a fresh directory, built with no virtual environment on any path: the same closed loop."""
    in_place = run_example(generated["daqp"], tmp_path)
    folder = moved(generated["daqp"], tmp_path, "elsewhere")
    make(folder)
    x = run_example(folder, tmp_path)
    np.testing.assert_allclose(x, in_place, rtol=0, atol=1e-12)
    assert x.shape == python_loop.shape
    np.testing.assert_allclose(x[:, :2], python_loop[:, :2], rtol=0, atol=PARITY_M)


DECOY = "int mmpc_test_decoy = 1; /* a library of the expected name that provides none of its symbols */\n"


def test_hpipm_libraries_are_found_next_to_the_solver(generated: dict[str, Path], tmp_path: Path) -> None:
    """With decoys of libhpipm.so and libblasfeo.so.0 on LD_LIBRARY_PATH the moved folder still runs its own
    copies (DT_RPATH $ORIGIN comes first); a build with DT_RUNPATH, searched after LD_LIBRARY_PATH, loads the
    decoys and fails: the check can fail."""
    decoys = tmp_path / "decoys"
    decoys.mkdir()
    (decoys / "decoy.c").write_text(DECOY)
    for soname in ("libhpipm.so", "libblasfeo.so.0"):
        subprocess.run(["cc", "-shared", "-fPIC", f"-Wl,-soname,{soname}", "-o", str(decoys / soname),
                        str(decoys / "decoy.c")], check=True, capture_output=True)
    folder = moved(generated["hpipm"], tmp_path, "hpipm_elsewhere")
    make(folder)
    crowded = {**CLEAN_ENV, "LD_LIBRARY_PATH": str(decoys)}
    x = run_example(folder, tmp_path, env=crowded)
    rc = simulate(codegen.load(generated["hpipm"]), trajectory.lemniscate(), X0)  # the same library, in Python
    np.testing.assert_allclose(x, rc.x, rtol=0, atol=1e-9)
    runpath = moved(generated["hpipm"], tmp_path, "hpipm_runpath")
    make(runpath, "LDFLAGS=-Wl,--no-as-needed -Wl,--enable-new-dtags -Wl,-rpath,'$$ORIGIN'")
    failed = subprocess.run(["./example_main", "-q"], cwd=runpath, env=crowded, capture_output=True, text=True)
    assert failed.returncode != 0 and "symbol" in failed.stderr


# -- symbols -----------------------------------------------------------------------------------------------
def dynamic_symbols(library: Path, nm: str = "nm") -> set[str]:
    out = subprocess.run([nm, "-D", "--defined-only", str(library)], capture_output=True, text=True,
                         check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


@pytest.mark.skipif(shutil.which("nm") is None, reason="needs nm (binutils)")
@pytest.mark.parametrize("route", codegen.QP_SOLVERS)
def test_only_the_c_api_is_exported(generated: dict[str, Path], route: str) -> None:
    library = generated[route] / layout.LIBRARY_NAME
    exported = dynamic_symbols(library)
    header = (generated[route] / "mmpc_solver.h").read_text()
    declared = {name for name in exported if f" {name}(" in header or f"*{name}(" in header}
    assert exported == declared == set(layout.api_functions())  # every symbol is a function the header declares
    manifest = json.loads((generated[route] / "manifest.json").read_text())
    assert set(manifest["api"]) <= exported and set(manifest["build"]["exported"]) == exported
    # what is linked in but hidden: the model functions, the route's internals, DAQP's solver
    everything = subprocess.run(["nm", str(library)], capture_output=True, text=True, check=True).stdout
    hidden = {"mmpc_lin", "mmpc_route_solve", *(("daqp_solve", "update_ldp") if route == "daqp" else ())}
    assert hidden <= {line.split()[-1] for line in everything.splitlines() if len(line.split()) == 3}
    assert not hidden & exported


CROWDED = r"""
import ctypes, sys
import numpy as np
from mecanum_mpc import codegen, simulate, trajectory
mode, out, decoy, folders = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
if mode == "crowded":
    # casadi's own DAQP and HPIPM conic plugins, loaded and used (by the Python rti backend), then a DAQP whose
    # functions abort, in the global scope
    from mecanum_mpc import MecanumModel, NMPC, TrackingOCP
    for plugin in ("daqp", "hpipm"):
        nmpc = NMPC(TrackingOCP(MecanumModel(), horizon=5), solver="rti", qp_solver=plugin)
        nmpc.reset([0.3, -0.3, 0.2])
        assert nmpc.step(0.0, [0.3, -0.3, 0.2, 0, 0, 0], trajectory.lemniscate()).info.success
    loaded = open("/proc/self/maps").read()
    assert "libcasadi_conic_daqp" in loaded and "libcasadi_conic_hpipm" in loaded and "libhpipm" in loaded
    ctypes.CDLL(decoy, mode=ctypes.RTLD_GLOBAL)
runs = {}
for folder in folders:
    c = codegen.load(folder)
    runs[folder.rsplit("/", 1)[-1]] = simulate(c, trajectory.lemniscate(), [0.3, -0.3, 0.2], duration=10.0).u
np.savez(out, **runs)
"""

DECOY_DAQP = "#include <stdlib.h>\n" + "".join(
    f"void {name}(void) {{ abort(); }}\n" for name in layout.ROUTES[layout.QPRoute.DAQP].functions)


def test_same_closed_loop_next_to_casadis_qp_plugins(generated: dict[str, Path], tmp_path: Path) -> None:
    """In a process that has loaded and used casadi's DAQP and HPIPM plugins, and has another DAQP (one whose
    functions abort) in its global scope, the solvers give the closed loop of a fresh process, bit for bit; a
    library that exports DAQP's symbols (built here without the version script) binds to the decoy and dies."""
    script = tmp_path / "crowded.py"
    script.write_text(CROWDED)
    (tmp_path / "decoy.c").write_text(DECOY_DAQP)
    decoy = tmp_path / "libdecoy.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(decoy), str(tmp_path / "decoy.c")], check=True)
    folders = [str(generated[r]) for r in codegen.QP_SOLVERS]

    def run(mode: str, *dirs: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, str(script), mode, str(tmp_path / f"{mode}.npz"), str(decoy), *dirs],
                              capture_output=True, text=True, timeout=600)

    for mode in ("fresh", "crowded"):
        assert run(mode, *folders).returncode == 0, mode
    fresh, crowded = np.load(tmp_path / "fresh.npz"), np.load(tmp_path / "crowded.npz")
    for route in codegen.QP_SOLVERS:
        assert fresh[route].shape == (200, 4)
        np.testing.assert_array_equal(crowded[route], fresh[route])
    exposed = moved(generated["daqp"], tmp_path, "exposed")
    make(exposed, "SHARED_LDFLAGS=-shared")  # all of DAQP's symbols exported
    assert "daqp_solve" in dynamic_symbols(exposed / layout.LIBRARY_NAME)
    assert run("crowded", str(exposed)).returncode != 0


# -- consumers -----------------------------------------------------------------------------------------------
CPP_CONSUMER = r"""
// A C++17 program that runs the generated solver against the generated plant (mmpc_plant, compiled as C).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "mmpc_model.h"
#include "mmpc_solver.h"

namespace {
using State = std::array<double, MMPC_NX>;

State lemniscate(double t) {  // the reference of example_main.c
    const double a = 2.0 * M_PI / 20.0, xd = 2.0 * a * std::cos(a * t), yd = 2.0 * a * std::cos(2.0 * a * t);
    const double th = 0.5 * std::sin(a * t), c = std::cos(th), s = std::sin(th);
    return {2.0 * std::sin(a * t), std::sin(2.0 * a * t), th, c * xd + s * yd, -s * xd + c * yd,
            0.5 * a * std::cos(a * t)};
}

class Solver {
  public:
    Solver() : s_(mmpc_create(), &mmpc_free) {}
    int step(const State &x, const std::vector<double> &ref, std::array<double, MMPC_NU> &u) {
        return mmpc_step(s_.get(), x.data(), ref.data(), u.data(), &info_);
    }
    void reset(const State &x) { mmpc_reset(s_.get(), x.data()); }
    void params(double *p) const { mmpc_get_params(s_.get(), p); }

  private:
    std::unique_ptr<mmpc_solver, decltype(&mmpc_free)> s_;
    mmpc_info info_{};
};
}  // namespace

int main() {
    Solver solver;
    State x{0.3, -0.3, 0.2, 0.0, 0.0, 0.0};
    std::array<double, MMPC_NP> p{};
    solver.params(p.data());
    solver.reset(x);
    std::vector<double> ref((MMPC_N + 1) * MMPC_NX);
    int failures = 0;
    for (int k = 0; k <= 400; ++k) {
        std::printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", x[0], x[1], x[2], x[3], x[4], x[5]);
        if (k == 400) break;
        for (int j = 0; j <= MMPC_N; ++j) {
            const auto r = lemniscate((k + j) * MMPC_DT);
            std::copy(r.begin(), r.end(), ref.begin() + j * MMPC_NX);
        }
        std::array<double, MMPC_NU> u{};
        if (const int status = solver.step(x, ref, u); status != MMPC_SUCCESS) ++failures;
        State next{};
        const double *arg[mmpc_plant_SZ_ARG + 1] = {x.data(), u.data(), p.data()};
        double *res[mmpc_plant_SZ_RES + 1] = {next.data()};
        casadi_int iw[mmpc_plant_SZ_IW + 1];
        double w[mmpc_plant_SZ_W + 1];
        mmpc_plant(arg, res, iw, w, 0);
        x = next;
    }
    return failures;
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_cpp17_consumer_runs_the_closed_loop(generated: dict[str, Path], tmp_path: Path,
                                             python_loop: np.ndarray) -> None:
    out = generated["daqp"]
    (tmp_path / "consumer.cpp").write_text(CPP_CONSUMER)
    model = tmp_path / "mmpc_model.o"
    subprocess.run(["cc", "-std=c99", "-O2", "-c", str(out / "mmpc_model.c"), "-o", str(model)], check=True)
    exe = tmp_path / "consumer"
    subprocess.run(["g++", "-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{out}",
                    str(tmp_path / "consumer.cpp"), str(model), str(out / layout.LIBRARY_NAME), "-lm",
                    f"-Wl,-rpath,{out}", "-o", str(exe)], check=True, capture_output=True)
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0  # no failed step
    x = np.loadtxt(run.stdout.splitlines())
    assert x.shape == python_loop.shape
    np.testing.assert_allclose(x[:, :2], python_loop[:, :2], rtol=0, atol=PARITY_M)


CMAKE_CONSUMER = """\
cmake_minimum_required(VERSION 3.14)
project(consumer C)
find_package(mmpc REQUIRED)
add_executable(consumer main.c)
target_link_libraries(consumer PRIVATE mmpc::mmpc)
"""

C_CONSUMER = r"""
#include <stdio.h>
#include "mmpc_solver.h"
int main(void) {  /* one step from x0 towards a reference at rest at the origin */
    double x[MMPC_NX] = {0.3, -0.3, 0.2, 0, 0, 0}, ref[(MMPC_N + 1) * MMPC_NX] = {0}, u[MMPC_NU];
    mmpc_info info;
    mmpc_solver *s = mmpc_create();
    int status;
    mmpc_reset(s, x);
    status = mmpc_step(s, x, ref, u, &info);
    printf("%.17g %.17g %.17g %.17g\n", u[0], u[1], u[2], u[3]);
    mmpc_free(s);
    return status;
}
"""


class AtRest:
    """A reference window at rest at the origin, whatever the time."""

    def window(self, t0: float, dt: float, n: int) -> Any:
        return trajectory.ReferenceSample(np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
                                          np.zeros((n, 3)))


@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_cmake_install_and_find_package(generated: dict[str, Path], tmp_path: Path) -> None:
    """Configure, build, install to a prefix; a consumer project finds the package and runs a step."""
    src = moved(generated["daqp"], tmp_path, "src")
    build, prefix = tmp_path / "build", tmp_path / "prefix"
    for cmd in (["cmake", "-S", str(src), "-B", str(build)], ["cmake", "--build", str(build)],
                ["cmake", "--install", str(build), "--prefix", str(prefix)]):
        subprocess.run(cmd, env=CLEAN_ENV, check=True, capture_output=True, timeout=300)
    installed = {p.relative_to(prefix).as_posix() for p in prefix.rglob("*") if p.is_file()}
    assert {"lib/libmmpc.so", "include/mmpc/mmpc_solver.h", "include/mmpc/mmpc_config.h",
            "lib/cmake/mmpc/mmpcConfig.cmake"} <= installed
    consumer = tmp_path / "consumer"
    consumer.mkdir()
    (consumer / "CMakeLists.txt").write_text(CMAKE_CONSUMER)
    (consumer / "main.c").write_text(C_CONSUMER)
    for cmd in (["cmake", "-S", str(consumer), "-B", str(consumer / "b"), f"-DCMAKE_PREFIX_PATH={prefix}"],
                ["cmake", "--build", str(consumer / "b")]):
        subprocess.run(cmd, env=CLEAN_ENV, check=True, capture_output=True, timeout=300)
    run = subprocess.run([str(consumer / "b" / "consumer")], env=CLEAN_ENV, capture_output=True, text=True,
                         check=True)
    c = codegen.load(generated["daqp"])  # the same solver through Python
    c.reset(X0)
    expected = c.step(0.0, X0, AtRest()).u  # type: ignore[arg-type]
    np.testing.assert_allclose([float(v) for v in run.stdout.split()], expected, rtol=0, atol=1e-12)


# -- the cross build ---------------------------------------------------------------------------------------
def _elf_machine(path: Path) -> int | None:
    return qplib.elf_machine(path.read_bytes())


@pytest.mark.skipif(shutil.which(CROSS) is None or shutil.which(QEMU[0]) is None,
                    reason="needs aarch64-linux-gnu-gcc and qemu-aarch64 (apt-get install gcc-aarch64-linux-gnu "
                           "qemu-user)")
def test_cross_build_runs_under_qemu_like_the_native_one(ocp: TrackingOCP, generated: dict[str, Path],
                                                         tmp_path: Path, wheel_cache: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Generated for aarch64 (DAQP from the casadi wheel of that platform, downloaded into the cache, nothing
    in the working directory), cross-built, run under qemu: the closed loop of the native build to 1e-9 m."""
    monkeypatch.chdir(tmp_path)
    out = codegen.generate(ocp, tmp_path / "arm", target="aarch64-linux-gnu", cache_dir=wheel_cache)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm"]
    wheels = sorted((wheel_cache / "wheels").glob("casadi-*aarch64*.whl"))
    assert len(wheels) == 1 and ca.__version__ in wheels[0].name
    built = codegen.build(out)
    assert Path(built.commands[0].split()[0]).name == CROSS
    assert _elf_machine(built.library) == _elf_machine(built.example) == 183  # EM_AARCH64
    assert _elf_machine(out / "qp/lib/libdaqpstat.a") == 183
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["target"] == "aarch64-linux-gnu" and manifest["build"]["cc"].startswith(CROSS)
    assert manifest["qp_library"]["source"] == f"the wheel {wheels[0].name}"
    if shutil.which("aarch64-linux-gnu-nm"):
        assert dynamic_symbols(built.library, "aarch64-linux-gnu-nm") == set(layout.api_functions())
    x_arm = run_example(out, tmp_path, *QEMU)
    x_native = run_example(generated["daqp"], tmp_path)
    assert np.max(np.abs(x_arm[:, :2] - x_native[:, :2])) <= 1e-9
    with pytest.raises(ValueError, match="built for aarch64"):
        codegen.load(out)
    # the cached wheel is used again (no download), and it is refused for the native target
    monkeypatch.setattr(qplib.subprocess, "run", lambda *a, **k: pytest.fail("downloaded again"))
    codegen.generate(ocp, tmp_path / "again", target="aarch64-linux-gnu", cache_dir=wheel_cache)
    with pytest.raises(ValueError, match="built for aarch64, not for target='native'"):
        codegen.generate(ocp, tmp_path / "native", qp_lib=wheels[0])
    assert not (tmp_path / "native").exists()


# -- version drift and bad input ---------------------------------------------------------------------------
def test_headers_without_what_the_solver_uses_are_refused(ocp: TrackingOCP, tmp_path: Path) -> None:
    root = codegen.casadi_paths()["root"]
    lib = tmp_path / "qp_lib"
    shutil.copytree(root / "include" / "daqp", lib / "include" / "daqp")
    shutil.copy(root / "libdaqpstat.a", lib)
    out = codegen.generate(ocp, tmp_path / "ok", qp_lib=lib)  # the same files from a folder: accepted
    assert json.loads((out / "manifest.json").read_text())["qp_library"]["source"] == "the folder 'qp_lib'"
    utils, constants = lib / "include/daqp/utils.h", lib / "include/daqp/constants.h"
    utils.write_text(utils.read_text().replace("int update_ldp(", "int update_ldp_v2("))
    constants.write_text(constants.read_text().replace("#define LOWER 2", "#define DAQP_LOWER 2"))
    with pytest.raises(ValueError, match=r"do not declare function update_ldp\(\), macro LOWER"):
        codegen.generate(ocp, tmp_path / "drift", qp_lib=lib)
    (lib / "libdaqpstat.a").unlink()
    with pytest.raises(ValueError, match="has no libdaqpstat.a"):
        codegen.generate(ocp, tmp_path / "drift", qp_lib=lib)
    assert not (tmp_path / "drift").exists()


def test_bad_target_and_qp_lib(ocp: TrackingOCP, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="target='armv7' is not one of: native, aarch64-linux-gnu"):
        codegen.generate(ocp, tmp_path / "a", target="armv7")
    with pytest.raises(ValueError, match="is neither a casadi wheel"):
        codegen.generate(ocp, tmp_path / "a", qp_lib=tmp_path / "nowhere")
    (tmp_path / "fake.whl").write_text("not a zip")
    with pytest.raises(ValueError, match="not a readable wheel"):
        codegen.generate(ocp, tmp_path / "a", qp_lib=tmp_path / "fake.whl")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fake.whl"]


def test_cli_target_and_qp_lib(tmp_path: Path) -> None:
    cli = [sys.executable, "-m", "mecanum_mpc.cli", "codegen", "--out", str(tmp_path / "s")]
    bad = subprocess.run([*cli, "--target", "armv7"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "target='armv7'" in bad.stderr
    root = codegen.casadi_paths()["root"]
    ok = subprocess.run([*cli, "--qp-lib", str(root), "--horizon", "5"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert json.loads((tmp_path / "s" / "manifest.json").read_text())["horizon"] == 5


# -- the reference through Python ----------------------------------------------------------------------------
class Windowed:
    """The lemniscate through ``window`` only (not a Trajectory): the loader samples it every step."""

    def __init__(self) -> None:
        self.inner = trajectory.lemniscate()

    def window(self, t0: float, dt: float, n: int) -> Any:
        return self.inner.window(t0, dt, n)


def test_cached_reference_windows_match_sampling_each_step(generated: dict[str, Path]) -> None:
    """On the control grid (cached block), off it (sampled on its own) and across blocks: the same inputs as
    with the window sampled every step, to rounding (the times differ by an ulp)."""
    a, b = codegen.load(generated["daqp"]), codegen.load(generated["daqp"])
    ref, windowed = trajectory.lemniscate(), Windowed()
    a.reset(X0)
    b.reset(X0)
    x = X0.copy()
    times = [DT * k for k in range(300)] + [15.0 + 0.013 * k for k in range(20)] + [2.0, 0.0]
    for t in times:
        ua, ub = a.step(t, x, ref), b.step(t, x, windowed)  # type: ignore[arg-type]
        np.testing.assert_allclose(ua.u, ub.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.anchored_reference(), b.anchored_reference(), rtol=0, atol=1e-12)
        x = ua.info.x_pred[1]
    outs = [a.step(DT * k, X0, ref) for k in range(3)]  # each step keeps its own u and plan
    assert len({o.u.ctypes.data for o in outs}) == 3 and outs[0].info.x_pred is not outs[1].info.x_pred
