"""The generated C EKF (``generate(..., estimator=EKF(...))``, ``mmpc_est.h``) against the Python EKF it is generated
from: the same state and covariance to 1e-12 over closed loops (the realistic sensor suite with its late poses,
outliers, the slip plant), the same rejection counts for bad data, no heap call after create, and the example,
the C++ and CMake consumers and the aarch64 build with the estimator in them."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, TrackingOCP, codegen, simulate, trajectory
from mecanum_mpc.codegen import layout
from mecanum_mpc.estimation import EKF, Estimator
from mecanum_mpc.plants import SlipPlant
from mecanum_mpc.sensing import AppliedTorques, EncoderReading, GyroReading, PoseReading, Sensors

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or shutil.which("cc") is None,
                                reason="needs a C compiler on Linux")

ROOT = Path(__file__).resolve().parents[1]
MODEL = MecanumModel()
SENSORS = Sensors.from_toml(ROOT / "examples" / "sensors.toml")  # the realistic suite: a pose 60 ms late
#: With 5 % outliers of 0.3 m: the gate rejects some, the max_gated rule takes some.
OUTLIERS = SENSORS.replace(pose=dataclasses.replace(SENSORS.pose, outlier_rate=0.05, outlier_size=0.3))
DT = 0.05
#: Warnings are errors; -O1 compiles faster than the default -O3 (and computes the same: no contraction on x86-64).
STRICT = ("-Werror", "-Wextra", "-Wno-unused-parameter", "-O1")
#: The C filter's arithmetic is the Python filter's in the same order, but numpy's BLAS may sum a product in
#: another order (and fuse multiply-adds): entries agree to this, relative to their size (at least 1).
TOL = 1e-12


def _build(root: Path, name: str, **ekf_options: Any) -> Path:
    out = root / name
    codegen.generate(TrackingOCP(MODEL, horizon=10, dt=DT), out, estimator=EKF(MODEL, OUTLIERS, **ekf_options))
    codegen.build(out, extra_cflags=STRICT)
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _build(tmp_path_factory.mktemp("est"), "ekf")


class Twin:
    """Runs a leading estimator (whose estimates the loop uses) and a shadow on the same readings, and records
    the largest difference of their states and covariances, relative to the entries' size (at least 1)."""

    name = "twin"

    def __init__(self, lead: Any, shadow: Any) -> None:
        self.lead, self.shadow = lead, shadow
        self.dz: list[float] = []
        self.dP: list[float] = []
        self.dx: list[float] = []  # the entries before the wrench

    @property
    def rejected(self) -> dict[str, int]:
        return self.lead.rejected

    def reset(self, x0: Any, t0: float = 0.0) -> None:
        self.lead.reset(x0, t0)
        self.shadow.reset(x0, t0)

    def update(self, t: float, measurements: Any) -> Any:
        ms = list(measurements) if isinstance(measurements, (list, tuple)) else measurements
        a, b = self.lead.update(t, ms), self.shadow.update(t, ms)
        self.record(a, b)
        return a

    def record(self, a: Any, b: Any) -> None:
        assert a.t == b.t
        dz = np.abs(a.z - b.z) / np.maximum(1.0, np.abs(a.z))
        self.dz.append(float(np.max(dz)))
        self.dx.append(float(np.max(dz[:11])))
        self.dP.append(float(np.max(np.abs(a.P - b.P) / np.maximum(1.0, np.abs(a.P)))))
        assert np.all(np.isfinite(b.z)) and np.all(np.isfinite(b.P))


def _fused(ekf: EKF) -> dict[str, int]:
    return {kind: len(ekf.nis[kind]) for kind in ("encoders", "gyro", "pose")}


def _loop(compiled: Any, python: EKF, *, lead: str, plant: Any = None, duration: float = 4.0,
          controller: Any = None) -> tuple[Twin, Any]:
    twin = Twin(compiled, python) if lead == "c" else Twin(python, compiled)
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    res = simulate(controller, ref, x0, duration=duration, sensors=OUTLIERS, estimator=twin, plant=plant)
    return twin, res


def test_the_c_ekf_equals_the_python_ekf_over_a_closed_loop(built: Path) -> None:
    """The compiled NMPC through the compiled EKF on the slip plant, the Python EKF shadowing it on the same
    readings (late poses, 5 % outliers, slip): state and covariance agree to 1e-12 at every step; the same
    readings are fused, gated and rejected."""
    compiled, python = codegen.load_estimator(built), EKF(MODEL, OUTLIERS)
    assert isinstance(compiled, Estimator)
    twin, res = _loop(compiled, python, lead="c", plant=SlipPlant(MODEL.params), controller=codegen.load(built))
    assert len(twin.dz) == len(res.t_u) and res.plant_variant == "slip"
    assert max(twin.dz) < TOL and max(twin.dP) < TOL, (max(twin.dz), max(twin.dP))
    assert compiled.rejected == python.rejected
    info = compiled.info()
    assert info["fused"] == _fused(python)
    assert info["slip_checks"] == len(python.slip_log)
    assert info["overflow"] == 0 and info["dropped"] == 0
    # every path was taken: poses fused (at their time, 60 ms late) and gated out, slip flagged
    assert info["fused"]["pose"] > 0 and python.rejected["outlier"] > 0 and python.rejected["slip"] > 0
    assert res.failures == 0
    err = np.linalg.norm(res.x_estimated[:, :2] - res.x_true_u[:, :2], axis=1)
    assert np.sqrt(np.mean(err[len(err) // 2:] ** 2)) < 0.02  # the controller ran on a good estimate


def test_simulate_runs_the_compiled_ekf(built: Path) -> None:
    """simulate(..., estimator=<compiled>) on its own: its result's rejection counts are the C filter's."""
    compiled = codegen.load_estimator(built)
    ref = trajectory.lemniscate()
    res = simulate(codegen.load(built), ref, np.r_[ref.sample(0.0).pose, 0, 0, 0], duration=1.0, sensors=OUTLIERS,
                   estimator=compiled)
    assert res.estimator == "ekf-codegen"
    assert res.rejected == compiled.rejected
    assert np.all(np.isfinite(res.x_estimated))


class _NotAReading:
    t = 0.1


def _bad_data_script() -> list[tuple[Any, Any]]:
    """Updates (t, readings) of a robot at rest at the origin, with bad data among them: every reason but
    "numerical" (which needs a non-finite propagation of finite data) occurs."""
    zero4, updates = np.zeros(4), []
    def normal(t: float, counts: Any = zero4) -> list[Any]:
        return [AppliedTorques(t, zero4), EncoderReading(t, counts), GyroReading(t, 0.001),
                PoseReading(t - 0.06, np.zeros(3), t)]
    for k in range(8):
        updates.append((0.05 * k, normal(0.05 * k)))
    t = 0.4
    updates.append((t, [EncoderReading(0.2, zero4),                    # non_monotone: before the last encoders
                        GyroReading(t, math.nan),                      # non_finite value
                        PoseReading(t + 1.0, np.zeros(3), t),          # future: taken after this update
                        EncoderReading(math.nan, zero4),               # non_finite stamp
                        EncoderReading(t, np.zeros(3)),                # malformed: three counts
                        AppliedTorques(t, [0.0, math.inf, 0.0, 0.0]),  # non_finite torques
                        _NotAReading(),                                # malformed: not a reading
                        PoseReading(t - 2.0, np.zeros(3), t)]))        # too_old: before the history
    updates.append((0.3, normal(0.3)))                                 # an update back in time: non_monotone
    updates.append((math.nan, normal(0.45)))                           # an update at NaN: non_finite
    updates.append((0.45, None))                                       # not a sequence: malformed
    updates.append((0.5, normal(0.5)))
    updates.append((3.5, normal(3.5)))                                 # a gap of 3 s
    updates.append((3.55, [PoseReading(3.5, np.array([0.5, 0.0, 0.0]), 3.55)]))   # an outlier of 0.5 m
    updates.append((3.6, [EncoderReading(3.6, np.array([900, -900, 900, 900]))]))  # counts no rolling has: slip
    for k in range(1, 6):
        updates.append((3.6 + 0.05 * k, normal(3.6 + 0.05 * k, np.array([900, -900, 900, 900]))))
    return updates


def test_bad_data_is_rejected_as_python_rejects_it(built: Path) -> None:
    """Non-monotone stamps, NaN readings, a pose from the future, a gap of seconds, malformed readings, updates
    back in time or at NaN: the C filter counts each under the same reason as the Python filter, after every
    update, and its estimate stays finite and equal to the Python one."""
    compiled, python = codegen.load_estimator(built), EKF(MODEL, OUTLIERS)
    twin = Twin(python, compiled)
    twin.reset(np.zeros(6), 0.0)
    for t, readings in _bad_data_script():
        twin.update(t, readings)
        assert compiled.rejected == python.rejected, t
    assert max(twin.dz) < TOL and max(twin.dP) < TOL
    counts = python.rejected
    assert all(counts[reason] > 0 for reason in counts if reason != "numerical"), counts
    assert compiled.info()["fused"] == _fused(python)
    with pytest.raises(ValueError, match="x0"):
        compiled.reset([0.0, math.nan, 0.0])


# -- memory ------------------------------------------------------------------------------------------------------
MALLOC_HARNESS = r"""
#define _GNU_SOURCE
#include <math.h>
#include <stdio.h>
#include "mmpc_est.h"
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void __libc_free(void *);
extern void *__libc_memalign(size_t, size_t);
static int counting = 0;
static long calls = 0, init_calls = 0;
#define COUNT() do { if (counting) calls++; else init_calls++; } while (0)
void *malloc(size_t n) { COUNT(); return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { COUNT(); return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { COUNT(); return __libc_realloc(p, n); }
void free(void *p) { if (p) COUNT(); __libc_free(p); }
void *memalign(size_t a, size_t n) { COUNT(); return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { COUNT(); return __libc_memalign(a, n); }
int posix_memalign(void **p, size_t a, size_t n) { COUNT(); *p = __libc_memalign(a, n); return *p ? 0 : 12; }
int main(void) {
    double x0[6] = {0, 0, 0, 0.2, 0, 0}, z[MMPC_EST_NZ], P[MMPC_EST_NZ * MMPC_EST_NZ], u[4] = {0.1, 0.1, 0.1, 0.1};
    double counts[4], pose[3], bad[4] = {NAN, 0, 0, 0};
    mmpc_est_info info;
    int k, i, j, finite = 1;
    mmpc_est *e = mmpc_est_create();
    long created;
    if (!e) return 3;
    created = init_calls;
    counting = 1;
    mmpc_est_reset(e, x0, 0.0, NULL);
    for (k = 0; k < 400; k++) {
        double t = 0.05 * k + (k >= 300 ? 3.0 : 0.0);  /* a gap of 3 s at k = 300 */
        mmpc_est_torques(e, t, u);
        for (j = 0; j < 25; j++) {  /* encoders at 500 Hz, gyro at 200 Hz within the period */
            double tj = t - 0.05 + 0.002 * (j + 1);
            for (i = 0; i < 4; i++) counts[i] = floor(tj * 0.2 / 0.05 / 0.003068);
            mmpc_est_encoders(e, tj, counts);
            if (j % 5 == 0) mmpc_est_gyro(e, tj, 0.0);
        }
        pose[0] = 0.2 * (t - 0.06); pose[1] = 0.0; pose[2] = (k % 37 == 0) ? 2.0 : 0.0;  /* outliers */
        mmpc_est_pose(e, t - 0.06, pose);
        if (k % 50 == 7) { mmpc_est_encoders(e, t + 1.0, bad); mmpc_est_feed(e, 9, NAN, bad, 7); }
        mmpc_est_predict(e, (k == 123) ? t - 1.0 : t, z, P);
        for (i = 0; i < MMPC_EST_NZ; i++) finite = finite && isfinite(z[i]);
        if (k == 200) mmpc_est_reset(e, x0, t, NULL);
    }
    mmpc_est_get_info(e, &info);
    counting = 0;
    mmpc_est_free(e);
    printf("%ld %ld %d %d\n", created, calls, finite, info.fused[0]);
    return 0;
}
"""


def test_the_estimator_allocates_at_create_only(tmp_path: Path, built: Path) -> None:
    """A harness that counts every heap call (interposing malloc & co.) runs 400 updates of readings at the
    sensors' rates, with outliers, bad readings, an update back in time, a reset and a gap of 3 s: no heap call
    after mmpc_est_create; and in the filter's object code only mmpc_est_create references the allocator."""
    src = tmp_path / "count.c"
    src.write_text(MALLOC_HARNESS)
    sources = [str(built / name) for name in json.loads((built / "manifest.json").read_text())["build"]["sources"]
               if name.startswith("mmpc_est")]
    assert len(sources) == 2
    objects = [tmp_path / (Path(source).stem + ".o") for source in sources]
    for source, obj in zip(sources, objects):  # compiled once: linked into the harness and scanned
        subprocess.run(["cc", "-std=c99", "-O1", "-c", f"-I{built}", source, "-o", str(obj)], check=True)
    exe = tmp_path / "count"
    subprocess.run(["cc", "-std=c99", "-O2", f"-I{built}", str(src), *map(str, objects), "-lm", "-o", str(exe)],
                   check=True, capture_output=True)
    created, calls, finite, fused = map(int, subprocess.run([str(exe)], capture_output=True, text=True,
                                                            check=True).stdout.split())
    assert created > 0  # the counter sees mmpc_est_create's allocation
    assert calls == 0
    assert finite == 1 and fused > 100  # the filter ran
    callers: set[str] = set()
    for obj in objects:
        dump = subprocess.run(["objdump", "-dr", str(obj)], capture_output=True, text=True, check=True).stdout
        current = ""
        for line in dump.splitlines():
            if line.endswith(">:"):
                current = line.split("<")[1][:-2]
            elif any(f"R_X86_64_PLT32\t{fn}" in line or f"<{fn}" in line for fn in ("malloc", "calloc", "realloc")):
                callers.add(current)
    assert callers == {"mmpc_est_create"}, callers


# -- the example, the consumers, the cross build -------------------------------------------------------------
def _results(stdout: str) -> dict[str, str]:
    return {line.split()[1]: line.split()[2] for line in stdout.splitlines() if line.startswith("RESULT ")}


EXAMPLE_LINES = ("horizon", "dt", "qp_solver", "steps", "create_us", "first_step_us", "median_us", "p95_us", "p99_us",
                 "max_us", "failures", "memory_bytes", "rmse_position", "rmse_heading")


def test_example_main_runs_estimator_and_controller(built: Path) -> None:
    """The example's controller runs on the generated EKF's estimate (encoders, gyro, a pose one period late):
    its summary keeps every line and adds the filter's; the estimate is within 1 mm of the plant, the tracking
    as good as on the exact state (the reference problem's 0.0578 m RMSE over 20 s, within 1 %)."""
    out = subprocess.run([str(built / "example_main"), "-q"], capture_output=True, text=True, check=True,
                         timeout=120).stdout
    res = _results(out)
    assert set(EXAMPLE_LINES) <= set(res)
    assert res["failures"] == "0" and res["est_rejected"] == "0"
    assert float(res["est_rmse_position"]) < 1e-3
    assert abs(float(res["rmse_position"]) - 0.0578) < 0.01 * 0.0578
    assert float(res["est_median_us"]) > 0 and float(res["est_max_us"]) >= float(res["est_median_us"])
    assert int(res["est_memory_bytes"]) == codegen.load_estimator(built).memory_bytes


CPP_CONSUMER = r"""
#include <cmath>
#include <cstdio>
#include "mmpc_solver.h"
#include "mmpc_est.h"
int main() {
    mmpc_est *e = mmpc_est_create();
    mmpc_solver *s = mmpc_create();
    double x[MMPC_NX] = {0.1, 0.0, 0.0, 0.0, 0.0, 0.0}, z[MMPC_EST_NZ], u[MMPC_NU] = {0};
    static double r[(MMPC_N + 1) * MMPC_NX];
    double pose[3] = {0.1, 0.0, 0.0}, counts[4] = {0, 0, 0, 0};
    mmpc_est_reset(e, x, 0.0, nullptr);
    for (int k = 1; k <= 20; k++) {
        double t = 0.05 * k;
        mmpc_est_torques(e, t - 0.05, u);
        mmpc_est_encoders(e, t, counts);
        mmpc_est_gyro(e, t, 0.0);
        mmpc_est_pose(e, t - 0.05, pose);
        if (mmpc_est_predict(e, t, z, nullptr) != MMPC_EST_OK) return 2;
        mmpc_step(s, z, r, u, nullptr);
    }
    mmpc_est_info info;
    mmpc_est_get_info(e, &info);
    std::printf("%d %d %.6f\n", info.fused[2], info.rejected[MMPC_EST_OUTLIER], z[0]);
    mmpc_est_free(e);
    mmpc_free(s);
    return std::isfinite(z[0]) ? 0 : 1;
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_cpp_consumer_links_solver_and_estimator(tmp_path: Path, built: Path) -> None:
    """A C++17 program includes both headers, links libmmpc.so (which exports mmpc_est_*) and runs the
    estimator feeding the controller."""
    src = tmp_path / "use.cpp"
    src.write_text(CPP_CONSUMER)
    subprocess.run(["g++", "-std=c++17", "-Wall", "-Werror", f"-I{built}", str(src), str(built / "libmmpc.so"),
                    "-o", str(tmp_path / "use"), f"-Wl,-rpath,{built}"], check=True, capture_output=True)
    fused, outliers, x = subprocess.run([str(tmp_path / "use")], capture_output=True, text=True,
                                        check=True).stdout.split()
    assert int(fused) == 20 and int(outliers) == 0  # every pose fused (the first one late, at its time)
    assert abs(float(x)) < 1.0


@pytest.mark.skipif(shutil.which("nm") is None, reason="needs nm (binutils)")
def test_the_library_exports_the_estimators_api_and_nothing_else(built: Path) -> None:
    out = subprocess.run(["nm", "-D", "--defined-only", str(built / "libmmpc.so")], capture_output=True, text=True,
                         check=True).stdout
    exported = {line.split()[-1] for line in out.splitlines() if line.strip()}
    api = set(layout.api_functions(estimator=True))
    assert exported == api
    assert {name for name in api if name.startswith("mmpc_est_")} == set(
        json.loads((built / "manifest.json").read_text())["api"]) - set(layout.api_functions())


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="needs cmake")
def test_cmake_builds_and_installs_the_estimator(tmp_path: Path, built: Path) -> None:
    """CMake builds the folder with the estimator (its example runs the filter) and installs its headers."""
    src = tmp_path / "src"
    shutil.copytree(built, src, ignore=shutil.ignore_patterns("libmmpc.so", "example_main"))
    subprocess.run(["cmake", "-S", str(src), "-B", str(tmp_path / "b")], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(tmp_path / "b")], check=True, capture_output=True)
    subprocess.run(["cmake", "--install", str(tmp_path / "b"), "--prefix", str(tmp_path / "inst")], check=True,
                   capture_output=True)
    res = _results(subprocess.run([str(tmp_path / "b" / "example_main"), "-q", "-n", "100"], capture_output=True,
                                  text=True, check=True).stdout)
    assert res["failures"] == "0" and float(res["est_rmse_position"]) < 1e-3
    include = tmp_path / "inst" / "include" / "mmpc"
    assert {"mmpc_est.h", "mmpc_est_config.h", "mmpc_solver.h"} <= {p.name for p in include.iterdir()}


DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "mmpc_est.h"
/* a run of readings at the sensors' rates (a late pose, an outlier, a slip, a NaN): the final state */
int main(void) {
    double x0[6] = {0, 0, 0, 0.2, 0, 0}, z[MMPC_EST_NZ], u[4] = {0.1, 0.1, 0.1, 0.1}, counts[4], pose[3];
    double bad[4] = {NAN, 0, 0, 0};
    int k, i, j;
    mmpc_est *e = mmpc_est_create();
    mmpc_est_reset(e, x0, 0.0, NULL);
    for (k = 0; k < 200; k++) {
        double t = 0.05 * k;
        mmpc_est_torques(e, t, u);
        for (j = 0; j < 25; j++) {
            double tj = t - 0.05 + 0.002 * (j + 1);
            for (i = 0; i < 4; i++) counts[i] = floor(tj * 4.0 / 0.003068) + (k > 150 && i == 1 ? 400 : 0);
            mmpc_est_encoders(e, tj, counts);
            if (j % 5 == 0) mmpc_est_gyro(e, tj, 0.001);
        }
        pose[0] = 0.2 * (t - 0.06); pose[1] = 0.001 * sin(t); pose[2] = (k % 37 == 0) ? 2.0 : 0.0;
        mmpc_est_pose(e, t - 0.06, pose);
        if (k % 50 == 7) mmpc_est_gyro(e, t, bad[0]);
        mmpc_est_predict(e, t, z, NULL);
    }
    for (i = 0; i < MMPC_EST_NZ; i++) printf("%.17g\n", z[i]);
    mmpc_est_free(e);
    return 0;
}
"""


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("aarch64-linux-gnu-gcc") is None or shutil.which("qemu-aarch64") is None,
                    reason="needs aarch64-linux-gnu-gcc and qemu-aarch64")
def test_the_estimator_cross_builds_and_runs_under_qemu_like_the_native_one(tmp_path: Path, built: Path) -> None:
    """The filter's sources cross-compiled for aarch64 (with the folder's flags) run a stream of readings under
    qemu to the native build's state within 1e-9 (relative; the cross compiler fuses multiply-adds)."""
    (tmp_path / "drive.c").write_text(DRIVER)
    sources = [str(built / name) for name in ("mmpc_est.c", "mmpc_est_model.c")]
    states = []
    for cc, run in (("cc", ()), ("aarch64-linux-gnu-gcc", ("qemu-aarch64", "-L", "/usr/aarch64-linux-gnu"))):
        exe = tmp_path / f"drive_{cc}"
        subprocess.run([cc, *codegen.CFLAGS, f"-I{built}", str(tmp_path / "drive.c"), *sources, "-lm", "-o", str(exe)],
                       check=True, capture_output=True)
        out = subprocess.run([*run, str(exe)], capture_output=True, text=True, check=True, timeout=120).stdout
        states.append(np.array([float(v) for v in out.split()]))
    native, arm = states
    assert native.shape == (MODEL.nx + 5,) and np.all(np.isfinite(native))
    assert np.max(np.abs(arm - native) / np.maximum(1.0, np.abs(native))) < 1e-9


# -- the command line ----------------------------------------------------------------------------------------
def test_cli_codegen_estimator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``codegen --estimator ekf --sensors FILE`` writes the estimator for those sensors; ``--sensors`` alone
    is one line and exit status 2, nothing written."""
    from mecanum_mpc.cli.main import main

    sensors = ROOT / "examples" / "sensors.toml"
    assert main(["codegen", "--out", str(tmp_path / "est"), "--horizon", "5", "--estimator", "ekf",
                 "--sensors", str(sensors)]) == 0
    record = json.loads((tmp_path / "est" / "manifest.json").read_text())["estimator"]
    assert record["kind"] == "ekf" and record["nz"] == 11
    assert Sensors.from_dict(_toml(record["sensors"])["sensors"]) == SENSORS
    assert {"mmpc_est.c", "mmpc_est.h", "mmpc_est_model.c"} <= {p.name for p in (tmp_path / "est").iterdir()}
    capsys.readouterr()
    assert main(["codegen", "--out", str(tmp_path / "bad"), "--sensors", str(sensors)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--sensors needs --estimator ekf" in err
    assert not (tmp_path / "bad").exists()


def _toml(text: str) -> Any:
    import tomllib

    return tomllib.loads(text)


@pytest.mark.slow
def test_the_disturbance_estimating_filter_equals_python_too(tmp_path: Path) -> None:
    """The EKF with the wrench in its state (14 entries), its sources alone built into a library: a closed loop
    of the PI on the slip plant and the bad-data script give the Python filter's states and counts. The wrench
    (N, a slow random walk the readings see only through the accelerations) amplifies the rounding differences
    of the two filters' sums: it agrees to 1e-11 (measured: 2.3e-12 N), every other entry to 1e-12 in the loop."""
    from mecanum_mpc import CascadedPI

    out = codegen.generate(TrackingOCP(MODEL, horizon=5, dt=DT), tmp_path / "dist",
                           estimator=EKF(MODEL, OUTLIERS, disturbance=True))
    subprocess.run(["cc", *codegen.CFLAGS, "-shared", f"-I{out}", str(out / "mmpc_est.c"), str(out / "mmpc_est_model.c"),
                    "-lm", "-o", str(out / "libmmpc.so")], check=True, capture_output=True)
    compiled, python = codegen.load_estimator(out), EKF(MODEL, OUTLIERS, disturbance=True)
    assert compiled.nz == 14
    twin, _ = _loop(compiled, python, lead="python", plant=SlipPlant(MODEL.params), duration=2.0,
                    controller=CascadedPI(MODEL))
    assert compiled.rejected == python.rejected and compiled.info()["fused"] == _fused(python)
    bad = Twin(python, compiled)
    bad.reset(np.zeros(6), 0.0)
    for t, readings in _bad_data_script():
        bad.update(t, readings)
    assert compiled.rejected == python.rejected
    assert max(twin.dz) < 10 * TOL and max(twin.dx) < TOL and max(twin.dP) < TOL, (max(twin.dz), max(twin.dP))
    # after the script's gap of 3 s the wrench's random walk has grown the covariance by orders of magnitude, and
    # the next pose cancels most of it: the difference of the sums' rounding, relative to what is left, is larger
    assert max(bad.dz) < 10 * TOL and max(bad.dP) < 1e-9, (max(bad.dz), max(bad.dP))
    assert python.update(4.0, []).disturbance is not None


def _trajectory(folder: Path, tmp: Path, *prefix: str) -> np.ndarray:
    traj = tmp / f"traj_{folder.name}.csv"
    subprocess.run([*prefix, "./example_main", "-q", "-o", str(traj)], cwd=folder, check=True, capture_output=True,
                   timeout=600)
    data = np.genfromtxt(traj, delimiter=",", names=True)
    return np.column_stack([data[n] for n in ("X", "Y", "theta", "vx", "vy", "omega")])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("aarch64-linux-gnu-gcc") is None or shutil.which("qemu-aarch64") is None,
                    reason="needs aarch64-linux-gnu-gcc and qemu-aarch64")
def test_an_aarch64_folder_with_the_estimator_runs_under_qemu(tmp_path: Path, built: Path) -> None:
    """generate(..., target="aarch64-linux-gnu", estimator=...) (DAQP from the casadi wheel of that platform,
    downloaded into a cache here), cross-built: its example, estimator and controller, runs under qemu and
    follows the native build's closed loop. Not to 1e-9 m as without the estimator: the example's encoder counts
    are its wheel angles floored, and where a rounding difference (the cross compiler fuses multiply-adds) falls
    on a count's edge the two filters see counts one apart (measured: 8e-5 m apart at most)."""
    from mecanum_mpc.codegen import qplib

    out = codegen.generate(TrackingOCP(MODEL, horizon=10, dt=DT), tmp_path / "arm", target="aarch64-linux-gnu",
                           cache_dir=tmp_path / "cache", estimator=EKF(MODEL, OUTLIERS))
    result = codegen.build(out)
    assert qplib.elf_machine(result.library.read_bytes()[:64]) == 183  # EM_AARCH64
    qemu = ("qemu-aarch64", "-L", "/usr/aarch64-linux-gnu")
    x_arm = _trajectory(out, tmp_path, *qemu)
    x_native = _trajectory(built, tmp_path)
    assert np.max(np.abs(x_arm[:, :2] - x_native[:, :2])) <= 1e-3
    res = _results(subprocess.run([*qemu, "./example_main", "-q", "-n", "100"], cwd=out, capture_output=True,
                                  text=True, check=True, timeout=600).stdout)
    assert res["failures"] == "0" and res["est_rejected"] == "0" and float(res["est_rmse_position"]) < 1e-3
