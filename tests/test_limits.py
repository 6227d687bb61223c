"""What is refused before any work: states and references far outside anything physical (no solver ever sees them),
runs too large to record (nothing is allocated), control periods the robot cannot be controlled at."""

import math
import tracemalloc

import numpy as np
import pytest

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, RobotParams, TrackingOCP, simulate, trajectory
from mecanum_mpc import sim
from mecanum_mpc.control.base import check_period, check_plausible, fastest_time_constant, state_limits

MODEL = MecanumModel()
REF = trajectory.lemniscate()


def test_state_limits_follow_the_wheel_speed_limit():
    p = RobotParams()
    # by hand from the document's inverse kinematics: a pure vx (or vy) turns every wheel at v / R, a pure rotation
    # at 2 L omega / R; each alone at 40 rad/s: 2 m/s and 5 rad/s, times 100
    vmax = p.wheel_speed_max * p.wheel_radius
    wmax = p.wheel_speed_max * p.wheel_radius / (2 * p.half_length)
    assert np.allclose(state_limits(p), [1e6, 1e6, 1e6, 100 * vmax, 100 * vmax, 100 * wmax], rtol=1e-12)
    assert np.allclose(state_limits(p)[3:], [200.0, 200.0, 500.0])


@pytest.mark.parametrize(
    "x, message",
    [
        ([1e308, 0, 0], r"X=1e\+308 m is far outside anything physical \(\|X\| <= 1e\+06 m\)"),
        ([0, -2e6, 0], r"Y=-2e\+06 m"),
        ([0, 0, 0, 0, 250.0, 0], r"vy=250 m/s .*\|vy\| <= 200 m/s"),
        ([0, 0, 0, 0, 0, -600.0], r"omega=-600 rad/s"),
    ],
)
def test_a_start_far_outside_anything_physical_is_refused(x, message):
    with pytest.raises(ValueError, match="x0: " + message):
        check_plausible(x, RobotParams())
    with pytest.raises(ValueError, match=message):
        simulate(CascadedPI(MODEL), REF, x, duration=1.0)
    with pytest.raises(ValueError, match=message):
        NMPC(TrackingOCP(MODEL, horizon=5)).reset(x)


def test_a_reference_far_outside_anything_physical_is_refused():
    fast = trajectory.line(velocity=(300.0, 0.0))  # 300 m/s: 150 times the robot's top speed
    with pytest.raises(ValueError, match=r"the reference at t=0 s: vx=300 m/s is far outside"):
        simulate(CascadedPI(MODEL), fast, np.zeros(6), duration=1.0)
    leaving = trajectory.line(start=(999_990.0, 0.0, 0.0), velocity=(1.0, 0.0))  # beyond 1e6 m after 10 s
    with pytest.raises(ValueError, match=r"the reference at t=20 s: X=1.00001e\+06 m is far outside"):
        # found in the recorded samples, before the first step
        simulate(CascadedPI(MODEL, dt=0.05), leaving, [999_990.0, 0.0, 0.0], duration=30.0, dt=10.0)


def test_the_mpc_never_hands_an_implausible_state_to_its_solver(capfd):
    # OSQP, handed a state of 1e308, prints "ERROR in osqp_update_data_vec" from C and its workspace stays broken;
    # the step fails before the solver instead, with the fallback, and the next plausible state solves again
    ctrl = NMPC(TrackingOCP(MODEL, horizon=10))
    x = REF.sample(0.0).state
    ctrl.reset(x)
    assert ctrl.step(0.0, x, REF).info.success
    for bad in ([1e308, 0, 0, 0, 0, 0], [0, 0, 0, 1e50, 0, 0]):
        out = ctrl.step(0.05, np.array(bad, dtype=float), REF)
        assert not out.info.success and out.info.fallback and "far outside anything physical" in out.info.status
        assert np.all(np.abs(out.u) <= MODEL.params.torque_max)
    far = trajectory.line(start=(2e6, 0.0, 0.0))
    out = ctrl.step(0.1, x, far)
    assert not out.info.success and "the reference window: X=2e+06 m" in out.info.status
    assert ctrl.step(0.15, REF.sample(0.15).state, REF).info.success
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""


def _record_bytes(res):
    arrays = [res.t, res.x, res.reference, res.wheel_speeds, res.t_u, res.u, res.u_applied, res.wheel_speeds_u,
              res.x_measured, res.reference_u, res.step_time_s, *res.info.columns()]
    if res.info.x_pred is not None:
        arrays.append(res.info.x_pred)
    return sum(a.nbytes for a in arrays)


@pytest.mark.parametrize("keep", [False, True])
def test_the_size_estimate_bounds_the_record_simulate_allocates(keep):
    ctrl = NMPC(TrackingOCP(MODEL, horizon=8))
    res = simulate(ctrl, REF, REF.sample(0.0).state, duration=1.0, dt=0.1, keep_predictions=keep)
    size = sim.run_size(1.0, 0.1, ctrl.dt, horizon=8, keep_predictions=keep)
    assert (size.samples, size.steps) == (res.t.size, res.t_u.size) == (11, 20)
    # the estimate holds the record and the reference's samples made on the way: above it, within 2.5 times
    actual = _record_bytes(res)
    assert actual <= size.nbytes <= 2.5 * actual


def test_a_run_too_large_is_refused_before_anything_is_allocated():
    ctrl = CascadedPI(MODEL)
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"a run of 1e\+09 s at a control period of 0.005 s has 2e\+11 control "
                                             r"steps, more than the cap of 1e\+07"):
            simulate(ctrl, REF, np.zeros(6), duration=1e9)
        with pytest.raises(ValueError, match=r"the run's record needs 0.03\d* GiB \(1e\+05 control steps\), more "
                                             r"than 0.00931 GiB \(the given limit\)"):
            simulate(ctrl, REF, np.zeros(6), duration=500.0, max_memory=10**7)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2**20  # numpy reports its allocations to tracemalloc: less than 1 MiB was allocated
    with pytest.raises(ValueError, match=r"200 control steps, more than the cap of 100"):
        simulate(ctrl, REF, np.zeros(6), duration=1.0, max_steps=100)


def test_the_memory_limit_is_a_share_of_the_available_memory():
    with open("/proc/meminfo") as fh:
        info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in fh}
    limit = sim.memory_limit()
    # MemAvailable moves while the test runs; the limit is half of it, so within half of the total
    assert 0 < limit <= 0.5 * info["MemTotal"]
    assert limit == pytest.approx(0.5 * info["MemAvailable"], rel=0.2)


def test_the_fastest_time_constant_sets_the_periods_refused_and_warned_about():
    p = RobotParams()
    assert fastest_time_constant(p) == pytest.approx(min(10.0 / 1.0, 0.4 / 0.2))  # I/beta = 2 s
    assert fastest_time_constant(p.replace(viscous_friction=10.0)) == pytest.approx(1.0)  # M/b = 1 s
    with pytest.raises(ValueError, match=r"control period 10 s is longer than the robot's fastest mechanical time "
                                         r"constant min\(M/b, I/beta\) = 2 s"):
        check_period(10.0, p)
    assert "longer than 1/10 of the robot's fastest mechanical time constant (2 s)" in check_period(0.5, p)
    assert check_period(0.2, p) is None and check_period(0.05, p) is None
    assert math.isclose(fastest_time_constant(p) / 10, 0.2)
