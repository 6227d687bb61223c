"""Reliability: a catalog of bad inputs (API and CLI), and a closed-loop fault matrix over every
controller. A controller that crashes, or lies, under bad input is worse than none."""

import math
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, RobotParams, TrackingOCP, codegen, simulate, trajectory

MODEL = MecanumModel()
NAN = math.nan


def _csv(tmp_path, text, name="ref.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD_ROWS = "".join(f"{0.5 * k},{0.1 * k},{0.0},{0.0}\n" for k in range(6))

# (id, callable taking tmp_path, regex the message must contain)
API_CATALOG = [
    ("mass_negative", lambda p: RobotParams(mass=-1.0), r"mass=-1.0 must be positive"),
    ("inertia_nan", lambda p: RobotParams(inertia=NAN), r"inertia=nan must be positive and finite"),
    ("radius_inf", lambda p: RobotParams(wheel_radius=math.inf), r"wheel_radius=inf"),
    ("torque_max_zero", lambda p: RobotParams(torque_max=0.0), r"torque_max=0.0"),
    ("unknown_mapping", lambda p: RobotParams(torque_mapping="magic"), r"torque_mapping='magic' is not one of"),
    ("unknown_variant", lambda p: MecanumModel(variant="flexible"), r"variant='flexible' is not one of"),
    ("unknown_solver", lambda p: NMPC(TrackingOCP(MODEL), solver="ipop"), r"solver='ipop' is not one of: ipopt, sqp, fatrop, rti"),
    ("horizon_zero", lambda p: TrackingOCP(MODEL, horizon=0), r"horizon=0"),
    ("dt_zero", lambda p: TrackingOCP(MODEL, dt=0.0), r"dt=0.0"),
    ("dt_negative", lambda p: TrackingOCP(MODEL, dt=-0.05), r"dt=-0.05"),
    ("Q_shape", lambda p: TrackingOCP(MODEL, Q=np.eye(5)), r"Q.*\(5, 5\).*\(6, 6\)"),
    ("R_shape", lambda p: TrackingOCP(MODEL, R=np.eye(3)), r"R.*\(3, 3\).*\(4, 4\)"),
    ("Q_not_psd", lambda p: TrackingOCP(MODEL, Q=np.diag([1, 1, 1, 1, 1, -1.0])), r"Q.*positive semidefinite"),
    ("anti_windup_unknown", lambda p: CascadedPI(MODEL, anti_windup="magic"), r"anti_windup='magic'"),
    ("pi_dt_negative", lambda p: CascadedPI(MODEL, dt=-1.0), r"dt=-1.0"),
    ("csv_missing_file", lambda p: trajectory.from_csv(p / "nope.csv"), r"nope.csv.*(no such file|does not exist)"),
    ("csv_empty", lambda p: trajectory.from_csv(_csv(p, "")), r"empty"),
    ("csv_missing_column", lambda p: trajectory.from_csv(_csv(p, "t,x,y\n0,0,0\n1,1,1\n2,2,2\n3,3,3\n")), r"theta"),
    ("csv_non_numeric", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n" + GOOD_ROWS + "3.0,abc,0,0\n")), r"row 8.*'x'.*abc"),
    ("csv_nan", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n" + GOOD_ROWS + "3.0,nan,0,0\n")), r"row 8.*(NaN|nan|finite)"),
    ("csv_non_increasing", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n" + GOOD_ROWS + "1.0,0,0,0\n")), r"row 8.*(increasing)"),
    ("csv_duplicated_t", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n" + GOOD_ROWS + "2.5,0,0,0\n")), r"row 8.*(increasing|duplicate)"),
    ("csv_single_row", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n0,0,0,0\n")), r"(1 data row|at least 4)"),
    ("csv_huge_value", lambda p: trajectory.from_csv(_csv(p, "t,x,y,theta\n" + GOOD_ROWS + "3.0,1e300,0,0\n")), r"out of range"),
    ("toml_unknown_key", lambda p: RobotParams.from_toml(_csv(p, "weight = 3.0\n", "r.toml")), r"unknown key 'weight'"),
    ("toml_wrong_type", lambda p: RobotParams.from_toml(_csv(p, 'inertia = "big"\n', "r.toml")), r"inertia='big' must be a real number"),
    ("sim_x0_nan", lambda p: simulate(CascadedPI(MODEL), trajectory.circle(), [0, 0, NAN, 0, 0, 0], 1.0), r"x0=.*must be finite"),
    ("sim_dt_not_multiple", lambda p: simulate(CascadedPI(MODEL), trajectory.circle(), np.zeros(6), 1.0, dt=0.0123), r"dt=0.0123"),
    ("reset_x0_nan", lambda p: NMPC(TrackingOCP(MODEL, horizon=5)).reset([NAN] * 6), r"x0=.*must be finite"),
    ("codegen_existing_dir", lambda p: codegen.generate(TrackingOCP(MODEL, horizon=5), p), r"exists"),
]


@pytest.mark.parametrize("make, pattern", [c[1:] for c in API_CATALOG], ids=[c[0] for c in API_CATALOG])
def test_api_catalog(tmp_path, make, pattern):
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(ValueError, match=pattern) as info:
        make(tmp_path)
    assert "\n" not in str(info.value).strip(), "error messages are one line"
    created = set(os.listdir(tmp_path)) - set(before)
    assert all(name.endswith((".csv", ".toml")) for name in created), f"half-written output: {created}"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere: an unwritable directory cannot be made")
def test_codegen_unwritable_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(stat.S_IRUSR | stat.S_IXUSR)
    with pytest.raises(ValueError, match="not writable|cannot"):
        codegen.generate(TrackingOCP(MODEL, horizon=5), locked / "out")


def test_codegen_output_under_a_file_is_refused(tmp_path):
    # works as root too: a path below a regular file can never be created
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="cannot|not a directory|not writable"):
        codegen.generate(TrackingOCP(MODEL, horizon=5), blocker / "out")
    assert blocker.read_text() == "x"


CLI_CATALOG = [
    (["track", "--solver", "ipop"], "solver 'ipop'"),
    (["track", "--controller", "lqr"], "invalid choice"),
    (["track", "--horizon", "0"], "horizon '0'"),
    (["track", "--dt", "0"], "dt '0'"),
    (["track", "--duration", "nan"], "duration 'nan'"),
    (["track", "--trajectory", "CSV"], "missing.csv"),
    (["track", "--trajectory", "BADCOL"], "theta"),
    (["track", "--params", "TOML"], "unknown key 'weight'"),
    (["codegen", "--out", "EXISTING"], "exists"),
]


@pytest.mark.parametrize("args, message", CLI_CATALOG, ids=[" ".join(a) for a, _ in CLI_CATALOG])
def test_cli_catalog(tmp_path, args, message):
    existing = tmp_path / "existing"
    existing.mkdir()
    _csv(tmp_path, "t,x,y\n0,0,0\n1,1,1\n2,2,2\n3,3,3\n", "badcol.csv")
    _csv(tmp_path, "weight = 3.0\n", "bad.toml")
    subst = {"CSV": str(tmp_path / "missing.csv"), "BADCOL": str(tmp_path / "badcol.csv"),
             "TOML": str(tmp_path / "bad.toml"), "EXISTING": str(existing)}
    argv = [subst.get(a, a) for a in args]
    out = tmp_path / "out.json"
    if argv[0] == "track":
        argv += ["--duration", "1", "--json", str(out)]
    before = sorted(os.listdir(tmp_path))
    r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *argv], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert message in r.stderr
    assert sorted(os.listdir(tmp_path)) == before and os.listdir(existing) == []


# -- closed-loop fault matrix -------------------------------------------------------------------
CONTROLLERS = ["ipopt", "sqp", "fatrop", "rti", "pi"]
REF = trajectory.lemniscate()
X0 = REF.sample(0.0).state + np.array([0.3, -0.3, 0.2, 0, 0, 0])


def _nan_burst(t, x):
    return np.full(6, np.nan) if 1.0 <= t < 1.3 else x


FAULTS = {
    "mass+30%": dict(plant=MecanumModel(RobotParams(mass=13.0, inertia=0.52))),
    "mass-30%": dict(plant=MecanumModel(RobotParams(mass=7.0, inertia=0.28, viscous_friction=0.7))),
    "rigid_body": dict(plant=MecanumModel(variant="rigid_body")),
    "noise": dict(noise_std=[0.01, 0.01, 0.01, 0.05, 0.05, 0.1]),
    "force_pulses": dict(disturbance=lambda t: np.array([15.0, -10.0, 1.0]) if (t % 1.0) < 0.2 else np.zeros(3)),
    "one_step_delay": dict(delay="one_step"),
    "nan_burst": dict(measurement=_nan_burst),
    "above_wheel_limit": dict(x0=np.array([0.0, 0.0, 0.0, 2.5, 0.0, 0.0])),
}


@pytest.fixture(scope="module")
def controllers():
    built = {}
    for name in CONTROLLERS:
        if name == "pi":
            built[name] = CascadedPI(MODEL)
        else:
            built[name] = NMPC(TrackingOCP(MODEL), solver=name)
    return built


@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.parametrize("name", CONTROLLERS)
def test_fault_matrix(controllers, name, fault):
    ctrl = controllers[name]
    kwargs = dict(FAULTS[fault])
    x0 = kwargs.pop("x0", X0)
    if kwargs.get("delay") == "one_step":
        kwargs["delay"] = ctrl.dt
    res = simulate(ctrl, REF, x0, duration=2.5, keep_predictions=False, **kwargs)
    u_max = MODEL.params.torque_max
    assert np.all(np.isfinite(res.u)) and np.max(np.abs(res.u)) <= u_max + 1e-12
    assert res.failures == int(np.count_nonzero(~res.info.success))
    assert res.fallbacks == int(np.count_nonzero(res.info.fallback))
    if fault == "nan_burst":
        bad_steps = int(np.count_nonzero((res.t_u >= 1.0) & (res.t_u < 1.3)))
        assert res.failures >= bad_steps and res.fallbacks >= bad_steps
        # and it recovers: the last second tracks again
        assert np.all(res.info.success[res.t_u >= 1.6])
    if fault == "above_wheel_limit":
        assert np.abs(res.wheel_speeds[0]).max() > 40.0
        if name != "pi":  # the MPC brings the wheels back within the limit in a few steps
            assert np.abs(res.wheel_speeds[5:]).max() <= 40.0 + 1e-3
    assert np.all(np.isfinite(res.x))
