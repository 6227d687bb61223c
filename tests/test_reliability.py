"""Reliability: a catalog of bad inputs to the API (the command line's is tests/test_cli_catalog.py), and a
closed-loop fault matrix over every controller. A controller that crashes, or lies, under bad input is worse than
none."""

import dataclasses
import math
import os
import stat

import numpy as np
import pytest

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, RobotParams, TrackingOCP, codegen, kinematics, simulate, trajectory
from mecanum_mpc.control.base import ControlOutput, StepInfo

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


# -- closed-loop fault matrix -------------------------------------------------------------------
# Every controller under every fault, 2.5 s from the reference problem's offset start: it must keep the torques
# within the limits, the wheels within theirs, and track. The bounds come from the physics of the robot and of the
# fault and from two stated requirements (FLOOR, LOOP_RATE), not from the runs; docs/limits.md derives each. The real
# controllers (the generated C solver included) pass every cell; four degraded ones fail the cells listed in
# ADVERSARY_FAILURES, exactly.
CONTROLLERS = ["ipopt", "sqp", "fatrop", "rti", "pi", "codegen"]
REF = trajectory.lemniscate()
X0 = REF.sample(0.0).state + np.array([0.3, -0.3, 0.2, 0, 0, 0])
DURATION = 2.5
SETTLED_FROM = 2.0  # s: the settled window is [2.0, 2.5] s
NOISE_POS = 0.01  # m, the noise fault's position standard deviation
PULSE = np.array([15.0, -10.0, 1.0])  # the force pulses' wrench (N, N, N m), 0.2 s of every second
PULSE_LENGTH = 0.2


#: When the NaN burst blinds the loop (s).
BURST = (1.0, 1.3)


def _nan_burst(t, x):
    return np.full(6, np.nan) if BURST[0] <= t < BURST[1] else x


FAULTS = {
    "mass+30%": dict(plant=MecanumModel(RobotParams(mass=13.0, inertia=0.52))),
    "mass-30%": dict(plant=MecanumModel(RobotParams(mass=7.0, inertia=0.28, viscous_friction=0.7))),
    "rigid_body": dict(plant=MecanumModel(variant="rigid_body")),
    "noise": dict(noise_std=[NOISE_POS, NOISE_POS, 0.01, 0.05, 0.05, 0.1]),
    "force_pulses": dict(disturbance=lambda t: PULSE if (t % 1.0) < PULSE_LENGTH else np.zeros(3)),
    "one_step_delay": dict(delay="one_step"),
    "nan_burst": dict(measurement=_nan_burst),
    "above_wheel_limit": dict(x0=np.array([0.0, 0.0, 0.0, 2.5, 0.0, 0.0])),
}

#: The matrix: the fault-free run and every fault.
MATRIX = ["nominal", *FAULTS]

# The reference's scales over the run: top speed (0.89 m/s), top acceleration (0.42 m/s^2), top yaw rate.
_S = REF.sample(np.linspace(0.0, DURATION, 501))
V_REF = float(np.linalg.norm(_S.velocity_global[:, :2], axis=1).max())
A_REF = float(np.linalg.norm(_S.acceleration_global[:, :2], axis=1).max())
W_REF = float(np.abs(_S.velocity_global[:, 2]).max())
#: Settled error of the nominal run (m): the precision asked of a controller on its own model. Both families settle
#: below 4e-7 m (the MPC, through its input reference) and 4e-8 m (the PI): docs/limits.md, "The fault matrix".
FLOOR = 1e-6
#: The closed-loop natural frequency asked of a controller (rad/s): a critically damped loop at 5 rad/s settles
#: to 1 % in 1.3 s, well inside the 2 s before the settled window. It holds an unmodelled acceleration da to within
#: da / LOOP_RATE^2, and an error e0 left at t0 decays to e0 (1 + LOOP_RATE t) exp(-LOOP_RATE t) at t0 + t.
LOOP_RATE = 5.0
#: Wheel-speed excess the soft limit may leave (rad/s), as elsewhere in the tests.
WHEEL_TOL = 1e-3


def _physics(plant):
    """The plant's acceleration the torque limits guarantee in every direction at zero yaw torque (m/s^2), and its
    fastest wheel-speed change (rad/s^2), from the document's matrices."""
    p = plant.params
    B = kinematics.torque_to_wrench_matrix(p)
    # zero yaw torque and |T_i| <= T_max leave |Fx + Fy|, |Fx - Fy| <= 4 T_max / R: a square whose inscribed
    # circle has the radius 4 T_max / (sqrt 2 R)
    assert np.allclose(np.abs(B[0] + B[1]).sum() / 2, 2 / p.wheel_radius)  # the square's side, from the matrix
    a_min = 4 * p.torque_max / (math.sqrt(2) * p.wheel_radius * p.mass)
    W = kinematics.inverse_kinematics_matrix(p) @ np.diag([1 / p.mass, 1 / p.mass, 1 / p.inertia]) @ B
    return a_min, float(np.abs(W).sum(axis=1).max() * p.torque_max)


def bounds(fault, ctrl_dt):
    """(settled error m, max error m, wheel-speed excess rad/s, from t s) the fault allows, from physics."""
    kwargs = FAULTS.get(fault, {})
    plant = kwargs.get("plant", MODEL)
    a_min, wheel_accel = _physics(plant)
    x0 = kwargs.get("x0", X0)
    p, q = MODEL.params, plant.params
    allowance = FLOOR
    if "plant" in kwargs:  # model mismatch: the acceleration the controller's model leaves out
        da = abs(p.mass / q.mass - 1) * A_REF + abs(p.viscous_friction - q.viscous_friction) / q.mass * V_REF
        if plant.variant.value == "rigid_body":
            da += W_REF * V_REF  # the rotating-frame terms |omega x v|
        allowance += da / LOOP_RATE**2
    elif fault == "noise":
        allowance += 3 * NOISE_POS  # three standard deviations of the measured position
    elif fault == "force_pulses":
        # the pulse's free displacement, as if the controller did not react at all
        allowance += 0.5 * np.linalg.norm(PULSE[:2]) / q.mass * PULSE_LENGTH**2
    elif fault == "one_step_delay":
        allowance += V_REF * ctrl_dt  # a command one period late: the reference's travel in that period
    elif fault == "nan_burst":
        # blind for the burst (a coasting robot against an accelerating reference, friction included), then the
        # loop decays that error from the burst's end to the settled window
        blind = BURST[1] - BURST[0]
        drift = 0.5 * (A_REF + q.viscous_friction / q.mass * V_REF) * blind**2
        allowance += drift * _decay(SETTLED_FROM - BURST[1])
    # the start: the offset, plus the distance the relative velocity needs to be cancelled at the acceleration the
    # torques guarantee (less what the reference asks for itself)
    start = REF.sample(0.0)
    v0 = kinematics.local_to_global(x0[2], x0[3:5]) - start.velocity_global[:2]
    max_error = np.linalg.norm(x0[:2] - start.pose[:2]) + v0 @ v0 / (2 * (a_min - A_REF)) + allowance
    # a late command moves the wheels at most at their fastest rate for a period; a start above the limit (a pure
    # translation) brakes its wheels at a_min / R at least: (w0 - w_max) R / a_min, plus one control period
    excess = WHEEL_TOL + (wheel_accel * ctrl_dt if fault == "one_step_delay" else 0.0)
    w0 = np.abs(kinematics.inverse_kinematics_matrix(q) @ x0[3:6]).max()
    from_t = max(0.0, w0 - q.wheel_speed_max) * q.wheel_radius / a_min + ctrl_dt
    if fault == "above_wheel_limit":
        # the start's extra error (beyond the nominal start's), decayed from the end of the braking on
        allowance += (max_error - bounds("nominal", ctrl_dt)[1]) * _decay(SETTLED_FROM - from_t)
    return allowance, max_error, excess, from_t


def _decay(t):
    """What is left after t s of an error of a critically damped loop at LOOP_RATE (from rest at its peak)."""
    return (1.0 + LOOP_RATE * t) * math.exp(-LOOP_RATE * t)


def violations(res, fault, ctrl_dt):
    """What the run breaks of the fault's bounds (empty: it passes)."""
    settled, max_error, excess, from_t = bounds(fault, ctrl_dt)
    err = np.hypot(*(res.x[:, :2] - res.reference[:, :2]).T)
    wheel = np.abs(res.wheel_speeds_u[res.t_u >= from_t]).max() - res.wheel_speed_max
    found = []
    if not np.all(np.isfinite(res.u)) or np.abs(res.u).max() > res.torque_max + 1e-12:
        found.append(f"torque {np.abs(res.u).max():.6g} N m beyond the limit {res.torque_max}")
    if wheel > excess:
        found.append(f"wheel speed {wheel:.3g} rad/s beyond the limit after {from_t:.3g} s (allowed {excess:.3g})")
    if err[res.t >= SETTLED_FROM].max() > settled:
        found.append(f"settled error {err[res.t >= SETTLED_FROM].max():.3g} m > {settled:.3g} m")
    if err.max() > max_error:
        found.append(f"max error {err.max():.3g} m > {max_error:.3g} m")
    return found


def _run(ctrl, fault):
    kwargs = dict(FAULTS.get(fault, {}))
    x0 = kwargs.pop("x0", X0)
    if kwargs.get("delay") == "one_step":
        kwargs["delay"] = ctrl.dt
    return simulate(ctrl, REF, x0, duration=DURATION, keep_predictions=False, **kwargs)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """The generated C solver of the default problem (N = 20, dt = 0.05 s), built once for the module."""
    out = tmp_path_factory.mktemp("codegen") / "solver"
    codegen.generate(TrackingOCP(MODEL, horizon=20, dt=0.05), out)
    codegen.build(out)
    return out


@pytest.fixture(scope="module")
def controllers(generated):
    made = {name: CascadedPI(MODEL) if name == "pi" else NMPC(TrackingOCP(MODEL), solver=name)
            for name in CONTROLLERS if name != "codegen"}
    made["codegen"] = codegen.load(generated)
    return made


@pytest.mark.parametrize("fault", MATRIX)
@pytest.mark.parametrize("name", CONTROLLERS)
def test_fault_matrix(controllers, name, fault):
    ctrl = controllers[name]
    res = _run(ctrl, fault)
    assert violations(res, fault, ctrl.dt) == []
    assert np.all(np.isfinite(res.x))
    if fault == "nan_burst":  # every NaN measurement is a failed step with a fallback, and the loop recovers
        bad = (res.t_u >= BURST[0]) & (res.t_u < BURST[1])
        assert np.all(~res.info.success[bad]) and np.all(res.info.fallback[bad])
        assert np.all(res.info.success[res.t_u >= 1.6])
    else:
        assert res.failures == 0
    if fault == "above_wheel_limit":
        assert np.abs(res.wheel_speeds[0]).max() > 40.0  # the fault is real: the start is above the limit
    if fault == "nominal":
        err = np.hypot(*(res.x[:, :2] - res.reference[:, :2]).T)
        assert err[res.t >= SETTLED_FROM].max() <= FLOOR / 2  # the floor leaves a margin of two at least


# -- adversaries: degraded controllers the matrix must catch ---------------------------------------------------------
class DoNothing:
    """Zero torque, reported as a success: the controller the fault matrix must not pass."""

    name = "do-nothing"

    def __init__(self, model, dt=0.05):
        self.model, self.dt = model, dt

    def reset(self, x0):
        pass

    def step(self, t, x, reference):
        return ControlOutput(np.zeros(4), StepInfo(success=True, status="ok"))


class _PoseOnly:
    """A reference with its velocities and accelerations zeroed: what a pure feedback loop is told."""

    def __init__(self, inner):
        self.inner = inner

    def sample(self, t):
        s = self.inner.sample(t)
        zero = np.zeros_like(s.pose)
        return dataclasses.replace(s, velocity_global=zero, velocity_body=zero, acceleration_global=zero)


class FeedbackOnlyPI:
    """The cascaded PI without any feed-forward: no inverse-dynamics torques, no reference velocity (the pose
    error alone drives it)."""

    def __init__(self, model):
        self.inner = CascadedPI(model, feedforward=False)
        self.dt, self.model = self.inner.dt, model

    def reset(self, x0):
        self.inner.reset(x0)

    def step(self, t, x, reference):
        return self.inner.step(t, x, _PoseOnly(reference))


class OnePeriodLate:
    """A controller whose every command reaches the plant one control period late (zero torque first)."""

    def __init__(self, inner):
        self.inner, self.dt, self.model = inner, inner.dt, inner.model
        self._held = np.zeros(4)

    def reset(self, x0):
        self.inner.reset(x0)
        self._held = np.zeros(4)

    def step(self, t, x, reference):
        out = self.inner.step(t, x, reference)
        u, self._held = self._held, np.array(out.u, dtype=float)
        return ControlOutput(u, out.info)


#: What each adversary must fail, exactly (docs/limits.md says why each fails what it does).
ADVERSARY_FAILURES = {
    "do-nothing": set(MATRIX),
    "pi-feedback-only": set(MATRIX),
    "mpc-Q/100": {"nominal", "mass+30%", "mass-30%", "rigid_body", "force_pulses", "above_wheel_limit"},
    "codegen-one-period-late": set(MATRIX),
}


# the do-nothing controller is cheap; the three others run 27 closed loops: slow
@pytest.mark.parametrize("name", [n if n == "do-nothing" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in ADVERSARY_FAILURES])
def test_the_fault_matrix_catches_degraded_controllers(controllers, name):
    if name == "do-nothing":
        ctrl = DoNothing(MODEL)
    elif name == "pi-feedback-only":
        ctrl = FeedbackOnlyPI(MODEL)
    elif name == "mpc-Q/100":
        ctrl = NMPC(TrackingOCP(MODEL, Q=TrackingOCP(MODEL).Q / 100), solver="rti")
    else:
        ctrl = OnePeriodLate(controllers["codegen"])
    failed = {fault for fault in MATRIX if violations(_run(ctrl, fault), fault, ctrl.dt)}
    assert failed == ADVERSARY_FAILURES[name]
    assert len(failed) >= 5
