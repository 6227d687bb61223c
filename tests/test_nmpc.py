"""The NMPC against independent oracles: the reference problem's published closed loop, the backends against
each other, the LQR gain of the linearized model near a straight line, finite-difference Jacobians, the exact
penalty of the slacks, spinning and wrapped headings, infeasible starts, fallbacks and bad input."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from mecanum_mpc import MecanumModel, RobotParams, metrics, simulate, trajectory
from mecanum_mpc.control.base import Controller, Feedforward
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP
from mecanum_mpc.control.nmpc.rti import stage_linearization

# The reference problem (docs/reference_problem.md): lemniscate, start at rest off the path, 400 steps.
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
DURATION = 20.0
# An independent implementation of the same problem measured 0.05785 m (every converged solver).
REFERENCE_RMSE = 0.0578
TMAX, WMAX = 0.5, 40.0


@pytest.fixture(scope="module")
def model():
    return MecanumModel()


@pytest.fixture(scope="module")
def ocp(model):
    return TrackingOCP(model)


@pytest.fixture(scope="module")
def reference_ocp(model):
    """The reference problem: its torque cost is u'Ru (no input reference)."""
    return TrackingOCP(model, input_reference="zero")


@pytest.fixture(scope="module")
def lemniscate():
    return trajectory.lemniscate()


@pytest.fixture(scope="module")
def ipopt_run(reference_loop):
    """IPOPT on the reference problem: reference_ocp from X0 on the lemniscate for DURATION (tests/conftest.py)."""
    return reference_loop("ipopt")


def first_step(ocp, reference, solver, x0=X0, t=0.0, **kwargs):
    ctrl = NMPC(ocp, solver, **kwargs)
    ctrl.reset(x0)
    return ctrl.step(t, x0, reference), ctrl


# -- the reference problem ------------------------------------------------------------------------------------
def test_reference_problem_with_ipopt(ipopt_run):
    s = metrics.summarize(ipopt_run)
    assert s["steps"] == 400
    assert s["rmse_position"] == pytest.approx(REFERENCE_RMSE, abs=0.002)
    assert s["failures"] == 0 and s["fallbacks"] == 0 and s["clamps"] == 0
    assert s["max_abs_torque"] <= TMAX
    assert np.max(np.abs(ipopt_run.wheel_speeds)) <= WMAX + 1e-3
    # the torque cost's offset: measured 8.2e-6 m (the input reference removes it, tests/test_input_reference.py)
    assert 1e-6 <= s["rmse_position_settled"] <= 1e-4


def test_reference_problem_records_predictions(ipopt_run, reference_ocp):
    info = ipopt_run.info[7]
    assert info.success and not info.fallback
    assert info.x_pred.shape == (reference_ocp.horizon + 1, 6)
    # the prediction starts at the measured state (the nominal plant: no noise)
    np.testing.assert_allclose(info.x_pred[0], ipopt_run.x[7], atol=1e-9)


@pytest.mark.parametrize("backend", ["sqp", "fatrop", "rti", "rti-hpipm"],
                         ids=["sqp", "fatrop", "rti-osqp", "rti-hpipm"])
def test_every_backend_gives_the_same_closed_loop(reference_loop, ipopt_run, backend):
    # the backend's closed loop on the reference problem, as ipopt_run's (tests/conftest.py runs it once a session)
    res = reference_loop(backend)
    s = metrics.summarize(res)
    reference = metrics.position_rmse(ipopt_run)
    assert s["failures"] == 0
    assert abs(s["rmse_position"] - reference) <= 0.01 * reference
    assert s["max_abs_torque"] <= TMAX
    assert np.max(np.abs(res.wheel_speeds)) <= WMAX + 1e-3


def test_rti_with_daqp_gives_the_same_closed_loop(reference_loop, ipopt_run):
    res = reference_loop("rti-daqp")  # also the parity reference of tests/test_readme_figures.py
    reference = metrics.position_rmse(ipopt_run)
    assert res.failures == 0
    assert abs(metrics.position_rmse(res) - reference) <= 0.01 * reference


# -- the same first input on a fixed problem ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def converged_first_step(ocp, lemniscate):
    """IPOPT at tol 1e-12 on the reference problem's first step (cold start): the NLP's solution."""
    return first_step(ocp, lemniscate, "ipopt", ipopt_options={"tol": 1e-12})


@pytest.mark.parametrize("solver", ["ipopt", "sqp", "fatrop"])
def test_nlp_backends_find_the_same_first_input(ocp, lemniscate, converged_first_step, solver):
    # each converges to the same local solution; 1e-6 N m covers their tolerances (1e-8 / 1e-6)
    out, _ = first_step(ocp, lemniscate, solver)
    reference, _ = converged_first_step
    assert out.info.success
    np.testing.assert_allclose(out.u, reference.u, atol=1e-6)


@pytest.mark.parametrize(
    "qp_solver, kwargs",
    [("hpipm", {}), ("daqp", {}), ("osqp", {"osqp_settings": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True}})],
)
def test_rti_iterated_to_convergence_is_the_nlp_solution(ocp, lemniscate, converged_first_step, qp_solver, kwargs):
    # Full Gauss-Newton steps on the RTI's QP converge to the NLP's solution: the oracle for the QP itself.
    out, ctrl = first_step(ocp, lemniscate, "rti", qp_solver=qp_solver, rti_iterations=12, **kwargs)
    reference, ipopt = converged_first_step
    assert out.info.success
    np.testing.assert_allclose(out.u, reference.u, atol=1e-6)
    np.testing.assert_allclose(ctrl.solution.x, ipopt.solution.x, atol=1e-5)


def test_one_rti_step_is_the_same_qp_for_every_qp_solver(ocp, lemniscate):
    # the exact solvers agree to their tolerances, OSQP with tight settings too (the C solver's parity check)
    u = {}
    for qp_solver, kwargs in [
        ("daqp", {}),
        ("hpipm", {}),
        ("osqp", {"osqp_settings": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True}}),
    ]:
        out, _ = first_step(ocp, lemniscate, "rti", qp_solver=qp_solver, **kwargs)
        assert out.info.success
        u[qp_solver] = out.u
    np.testing.assert_allclose(u["hpipm"], u["daqp"], atol=1e-6)
    np.testing.assert_allclose(u["osqp"], u["daqp"], atol=1e-6)


def test_rti_guess_after_reset_is_the_initial_state_at_rest(ocp, lemniscate):
    # one full Gauss-Newton step from x0 repeated with zero torques: the QP linearized at (x0, 0) on every stage
    ctrl = NMPC(ocp, "rti", qp_solver="daqp")
    ctrl.reset(X0)
    ctrl.prepare(0.0, lemniscate)
    z = ctrl._backend.z_bar
    x, u, s = ctrl._layout.split(z)
    np.testing.assert_array_equal(x, np.tile(X0, (ocp.horizon + 1, 1)))
    assert not u.any() and not s.any()


# -- the linearization against finite differences ------------------------------------------------------------
def test_rti_linearization_matches_finite_differences(ocp):
    ctrl = NMPC(ocp, "rti")
    rng = np.random.default_rng(3)
    z = rng.normal(size=ctrl._layout.nz) * 0.3
    A, B, a = _linearization(ctrl, z)
    F = ocp.model.discretize(ocp.dt)
    h = 1e-6
    for k in (0, 7, ocp.horizon - 1):
        x, u = z[ctrl._layout.x[k]], z[ctrl._layout.u[k]]
        fx = np.column_stack(
            [(np.asarray(F(x + h * e, u)) - np.asarray(F(x - h * e, u))).ravel() / (2 * h) for e in np.eye(6)]
        )
        fu = np.column_stack(
            [(np.asarray(F(x, u + h * e)) - np.asarray(F(x, u - h * e))).ravel() / (2 * h) for e in np.eye(4)]
        )
        np.testing.assert_allclose(A[k], fx, atol=1e-8)
        np.testing.assert_allclose(B[k], fu, atol=1e-8)
        np.testing.assert_allclose(a[k] + A[k] @ x + B[k] @ u, np.asarray(F(x, u)).ravel(), atol=1e-12)


def _linearization(ctrl, z):
    """(A (N, 6, 6), B (N, 6, 4), a (N, 6)): the RTI's stage linearization at the stages of z (with the wrench
    estimate its backend holds)."""
    lin = stage_linearization(ctrl._F)
    d = [ctrl._backend.d] if ctrl._backend.has_disturbance else []
    A, B, a = [], [], []
    for k in range(ctrl.horizon):
        Ak, Bk, ak = lin(z[ctrl._layout.x[k]], z[ctrl._layout.u[k]], ctrl._p, *d)[:3]
        A.append(np.asarray(ca.densify(Ak)))
        B.append(np.asarray(ca.densify(Bk)))
        a.append(np.asarray(ak).ravel())
    return np.array(A), np.array(B), np.array(a)


# -- the LQR gain near a straight line ---------------------------------------------------------------------------
def test_first_move_is_the_lqr_gain_near_a_straight_line(model):
    # At heading 0 along a line at constant speed, with no bound active, the linearized discretized model is LTI:
    # for a long horizon the NMPC's first move is the infinite-horizon LQR feedback u0 = u_ff - K (x0 - x_ref).
    # The gap shrinks geometrically with the horizon (measured: 6e-4 at N = 10, 3e-7 at 20) down to the finite
    # differences' own error, 9e-11, from N = 40 on (N = 200 too): N = 60 is as long as any for this check.
    line = trajectory.line(start=(0.0, 0.0, 0.0), velocity=(0.2, 0.0))
    ocp = TrackingOCP(model, horizon=60)
    ctrl = NMPC(ocp, "ipopt", ipopt_options={"tol": 1e-12, "acceptable_tol": 1e-12})
    x_ref = line.sample(0.0).state
    u_ref, _ = Feedforward(model, ocp.dt, substeps=ocp.substeps).torques(0.0, line)
    F = ocp.model.discretize(ocp.dt)
    h = 1e-6  # the linearization by central differences of the discretized model
    A = np.column_stack([(_F(F, x_ref + h * e, u_ref) - _F(F, x_ref - h * e, u_ref)) / (2 * h) for e in np.eye(6)])
    B = np.column_stack([(_F(F, x_ref, u_ref + h * e) - _F(F, x_ref, u_ref - h * e)) / (2 * h) for e in np.eye(4)])
    P = solve_discrete_are(A, B, ocp.Q, ocp.R)
    K = np.linalg.solve(ocp.R + B.T @ P @ B, B.T @ P @ A)

    def u0(x0):
        ctrl.reset(x0)
        out = ctrl.step(0.0, x0, line)
        assert out.info.success
        # no bound may be active: torques and wheel speeds well inside their limits
        assert np.max(np.abs(out.u)) < 0.5 * TMAX
        assert np.max(np.abs(ctrl.solution.x[:, 3:6] @ _ik(model).T)) < 0.5 * WMAX
        return out.u

    h = 1e-5
    dU = np.column_stack([(u0(x_ref + h * e) - u0(x_ref - h * e)) / (2 * h) for e in np.eye(6)])
    error = np.linalg.norm(dU + K) / np.linalg.norm(K)
    assert error <= 1e-3, error


def _F(F, x, u):
    return np.asarray(F(x, u)).ravel()


def _ik(model):
    from mecanum_mpc import kinematics

    return kinematics.inverse_kinematics_matrix(model.params)


# -- slacks: exact penalty ---------------------------------------------------------------------------------------
def test_slacks_are_zero_when_the_hard_limits_can_be_met(model, ocp, lemniscate):
    # the first step of the reference problem drives a wheel to its limit within the horizon
    soft, soft_ctrl = first_step(ocp, lemniscate, "ipopt", ipopt_options={"tol": 1e-10})
    hard_ocp = TrackingOCP(model, soft_wheel_speed=False)
    hard, _ = first_step(hard_ocp, lemniscate, "ipopt", ipopt_options={"tol": 1e-10})
    wheel = soft_ctrl.solution.x[1:, 3:6] @ _ik(model).T
    assert np.max(np.abs(wheel)) >= WMAX - 1e-4  # the limit is active
    assert np.max(soft_ctrl.solution.slack) <= 1e-7
    np.testing.assert_allclose(soft.u, hard.u, atol=1e-6)


def test_slacks_absorb_a_start_above_the_limit(ocp, lemniscate):
    # vx = 2.4 m/s puts every wheel at 48 rad/s: stage 1 cannot get below 40, the soft problem stays solvable
    x0 = np.array([0.0, 0.0, 0.0, 2.4, 0.0, 0.0])
    out, ctrl = first_step(ocp, lemniscate, "ipopt", x0=x0)
    assert out.info.success
    assert ctrl.solution.slack[0].max() > 1.0
    assert np.max(ctrl.solution.slack[5:]) <= 1e-7


# -- headings: tests/test_headings.py ------------------------------------------------------------------------------
# -- infeasible starts -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["ipopt", "sqp", "fatrop", "rti"])
def test_start_above_the_wheel_speed_limit_and_off_the_path(ocp, lemniscate, solver):
    # 1 m off the path, moving at 2.4 m/s (48 rad/s on every wheel, the limit is 40)
    x0 = np.array([1.0, 0.0, 0.0, 2.4, 0.0, 0.0])
    res = simulate(NMPC(ocp, solver), lemniscate, x0, duration=3.0)
    if solver == "rti":
        # OSQP's cold first QP stops at max_iter with "solved inaccurate": a failed step of its own, which brakes
        # (no plan yet): full reverse torque on every wheel against the forward motion
        assert [(k, i.status) for k, i in enumerate(res.info) if not i.success] == [(0, "solved inaccurate")]
        np.testing.assert_allclose(res.u[0], np.full(4, -TMAX), rtol=1e-12)
    else:
        assert res.failures == 0
    assert np.max(np.abs(res.wheel_speeds[0])) > WMAX + 5
    # full braking takes 48 -> 40 rad/s in about two steps; from the fourth sample on the limit holds
    assert np.max(np.abs(res.wheel_speeds[4:])) <= WMAX + 1e-3
    assert np.max(np.abs(res.u)) <= TMAX


# -- safety: fallbacks, clamps, bad measurements ------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["ipopt", "rti"])
def test_nan_measurement_is_a_failed_step_not_an_exception(ocp, lemniscate, solver):
    ctrl = NMPC(ocp, solver)
    ctrl.reset(X0)
    first = ctrl.step(0.0, X0, lemniscate)
    plan = ctrl.solution.u.copy()
    bad = X0.copy()
    bad[3] = np.nan
    out = ctrl.step(0.05, bad, lemniscate)
    assert not out.info.success and out.info.fallback
    assert "not finite" in out.info.status
    np.testing.assert_allclose(out.u, np.clip(plan[1], -TMAX, TMAX))
    assert np.all(np.isfinite(out.u)) and np.max(np.abs(out.u)) <= TMAX
    # and the controller recovers at the next good measurement
    x1 = np.asarray(ocp.model.discretize(0.05)(X0, first.u)).ravel()
    again = ctrl.step(0.1, x1, lemniscate)
    assert again.info.success and not again.info.fallback


def test_solver_exception_applies_the_shifted_plan_then_brakes(ocp, lemniscate, monkeypatch):
    ctrl = NMPC(ocp, "rti")
    res = simulate(ctrl, lemniscate, X0, duration=0.5, dt=0.05)
    assert res.failures == 0
    plan = ctrl.solution.u.copy()

    def broken(*args, **kwargs):
        raise RuntimeError("injected")

    monkeypatch.setattr(ctrl._backend, "solve", broken)
    x = res.x[-1]
    for j in range(1, ocp.horizon + 2):
        out = ctrl.step(0.5 + 0.05 * j, x, lemniscate)
        assert not out.info.success and out.info.fallback
        assert "injected" in out.info.status
        expected = plan[j] if j < ocp.horizon else ctrl.braking_input(x)  # tests/test_fallback.py checks it
        np.testing.assert_allclose(out.u, np.clip(expected, -TMAX, TMAX))
        assert out.info.x_pred is None


def test_torques_are_within_the_limits_and_the_clamp_is_counted(ocp, lemniscate, monkeypatch):
    ctrl = NMPC(ocp, "rti")
    ctrl.reset(X0)
    ctrl.step(0.0, X0, lemniscate)
    real = ctrl._backend.solve

    def overshoot(*args, **kwargs):
        outcome = real(*args, **kwargs)
        outcome.z[ctrl._layout.u[0]] = [0.9, -0.9, 0.1, 0.0]
        return outcome

    monkeypatch.setattr(ctrl._backend, "solve", overshoot)
    out = ctrl.step(0.05, X0, lemniscate)
    assert out.info.clamped and out.info.success
    np.testing.assert_allclose(out.u, [0.5, -0.5, 0.1, 0.0])


# -- the interface ---------------------------------------------------------------------------------------------
def test_nmpc_is_a_controller(ocp):
    ctrl = NMPC(ocp, "rti")
    assert isinstance(ctrl, Controller)
    assert ctrl.dt == ocp.dt and ctrl.model is ocp.model
    assert ctrl.name == "mpc-rti"
    assert NMPC(ocp, "rti", qp_solver="hpipm").name == "mpc-rti-hpipm"


def test_prepare_and_feedback_equal_step(ocp, lemniscate):
    a, b = NMPC(ocp, "rti"), NMPC(ocp, "rti")
    a.reset(X0)
    b.reset(X0)
    F = ocp.model.discretize(ocp.dt)
    xa = X0
    for j in range(5):
        t = j * ocp.dt
        out_a = a.step(t, xa, lemniscate)
        b.prepare(t, lemniscate)
        out_b = b.feedback(xa)
        np.testing.assert_array_equal(out_a.u, out_b.u)
        xa = np.asarray(F(xa, out_a.u)).ravel()
    with pytest.raises(RuntimeError, match="prepare"):
        b.feedback(xa)


def test_step_without_reset_starts_from_the_measurement(ocp, lemniscate):
    fresh = NMPC(ocp, "rti")
    out = fresh.step(0.0, X0, lemniscate)
    reset, _ = first_step(ocp, lemniscate, "rti")
    np.testing.assert_allclose(out.u, reset.u, atol=1e-12)


@pytest.mark.parametrize("solver", ["ipopt", "rti"])
def test_set_params_equals_a_rebuilt_controller(model, lemniscate, solver):
    slow = RobotParams(torque_max=0.3, wheel_speed_max=30.0, mass=12.0)
    ctrl = NMPC(TrackingOCP(model), solver)
    ctrl.set_params(slow)
    assert ctrl.params == slow
    ctrl.reset(X0)
    changed = ctrl.step(0.0, X0, lemniscate)
    rebuilt, _ = first_step(TrackingOCP(MecanumModel(slow)), lemniscate, solver)
    np.testing.assert_allclose(changed.u, rebuilt.u, atol=1e-7)
    assert np.max(np.abs(changed.u)) <= 0.3


def test_reset_validates_and_clears(ocp, lemniscate):
    ctrl = NMPC(ocp, "rti")
    with pytest.raises(ValueError, match="finite"):
        ctrl.reset([0, 0, np.nan, 0, 0, 0])
    ctrl.reset(X0)
    first = ctrl.step(0.0, X0, lemniscate)
    ctrl.reset(X0)
    assert ctrl.solution is None
    np.testing.assert_array_equal(ctrl.step(0.0, X0, lemniscate).u, first.u)


# -- validation --------------------------------------------------------------------------------------------------
def test_ocp_defaults(ocp):
    np.testing.assert_array_equal(ocp.Q, np.diag([100, 100, 50, 1, 1, 1]))
    np.testing.assert_array_equal(ocp.R, 0.1 * np.eye(4))
    np.testing.assert_array_equal(ocp.Qf, 10 * ocp.Q)
    np.testing.assert_array_equal(ocp.S, np.zeros((4, 4)))
    assert ocp.horizon == 20 and ocp.dt == 0.05 and ocp.soft_wheel_speed and ocp.substeps == 1
    assert not ocp.Q.flags.writeable


def test_ocp_accepts_diagonal_vectors(model):
    o = TrackingOCP(model, Q=[1, 2, 3, 4, 5, 6], R=[1, 1, 1, 1], torque_rate_weight=[0.5] * 4)
    np.testing.assert_array_equal(o.Q, np.diag([1, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(o.Qf, 10 * np.diag([1, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(o.S, 0.5 * np.eye(4))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"Q": np.eye(5)}, r"Q has shape \(5, 5\), expected \(6, 6\)"),
        ({"R": np.ones(3)}, r"R has shape \(3,\), expected \(4, 4\)"),
        ({"Q": np.triu(np.ones((6, 6)))}, "Q=.* must be symmetric"),
        ({"Qf": -np.eye(6)}, "Qf=.* must be positive semidefinite"),
        ({"R": np.zeros(4)}, "R=.* must be positive definite"),
        ({"Q": [1, 1, np.nan, 1, 1, 1]}, "Q=.* must be finite"),
        ({"torque_rate_weight": -np.eye(4)}, "torque_rate_weight=.* must be positive semidefinite"),
        ({"horizon": 0}, "horizon=0 must be an integer >= 1"),
        ({"horizon": 2.5}, r"horizon=2.5 must be an integer >= 1"),
        ({"dt": 0.0}, "dt=0.0 must be positive"),
        ({"dt": float("nan")}, "dt=nan must be positive"),
        ({"substeps": 0}, "substeps=0 must be an integer >= 1"),
        ({"slack_l2": 0.0}, "slack_l2=0.0 must be positive"),
        ({"slack_l1": -1.0}, "slack_l1=-1.0 must be non-negative"),
    ],
)
def test_ocp_validation(model, kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrackingOCP(model, **kwargs)


def test_ocp_needs_a_model():
    with pytest.raises(ValueError, match="must be a MecanumModel"):
        TrackingOCP("robot")


def test_unknown_solver_names(ocp):
    with pytest.raises(ValueError, match=r"^solver='ipop' is not one of: ipopt, sqp, fatrop, rti$"):
        NMPC(ocp, "ipop")
    with pytest.raises(ValueError, match=r"qp_solver='qpoases' is not one of: osqp, hpipm, daqp"):
        NMPC(ocp, "rti", qp_solver="qpoases")


def test_options_for_another_backend_are_refused(model, ocp):
    with pytest.raises(ValueError, match="ipopt_options apply to solver='ipopt'"):
        NMPC(ocp, "rti", ipopt_options={"tol": 1e-6})
    with pytest.raises(ValueError, match="osqp_settings apply to qp_solver='osqp'"):
        NMPC(ocp, "rti", qp_solver="daqp", osqp_settings={"eps_abs": 1e-6})
    with pytest.raises(ValueError, match="rti_iterations=0"):
        NMPC(ocp, "rti", rti_iterations=0)
    with pytest.raises(ValueError, match="apply to solver='rti', not solver='ipopt'"):
        NMPC(ocp, "ipopt", qp_solver="hpipm")
    with pytest.raises(ValueError, match="No such IPOPT option: tol_typo"):
        NMPC(ocp, "ipopt", ipopt_options={"tol_typo": 1.0})
    with pytest.raises(ValueError, match="Fatrop option not supported: tol_typo"):
        NMPC(ocp, "fatrop", fatrop_options={"tol_typo": 1.0})
    rate = TrackingOCP(model, torque_rate_weight=[1.0] * 4)
    with pytest.raises(ValueError, match="solver='fatrop' cannot take a torque_rate_weight"):
        NMPC(rate, "fatrop")
    with pytest.raises(ValueError, match="qp_solver='hpipm' cannot take a torque_rate_weight"):
        NMPC(rate, "rti", qp_solver="hpipm")


def test_set_params_validation(ocp):
    ctrl = NMPC(ocp, "rti")
    with pytest.raises(ValueError, match="must be a RobotParams"):
        ctrl.set_params({"mass": 3.0})
    with pytest.raises(ValueError, match="torque_mapping='power_consistent' differs"):
        ctrl.set_params(RobotParams(torque_mapping="power_consistent"))


# -- the torque-rate weight ---------------------------------------------------------------------------------------
def test_torque_rate_weight_is_the_same_problem_for_ipopt_and_rti(model, lemniscate):
    rate = TrackingOCP(model, torque_rate_weight=[1.0] * 4)
    reference, _ = first_step(rate, lemniscate, "ipopt", ipopt_options={"tol": 1e-12})
    rti, _ = first_step(rate, lemniscate, "rti", qp_solver="daqp", rti_iterations=12)
    plain, _ = first_step(TrackingOCP(model), lemniscate, "ipopt")
    np.testing.assert_allclose(rti.u, reference.u, atol=1e-6)
    assert np.max(np.abs(reference.u - plain.u)) > 1e-3  # the weight changes the answer


# -- small horizons, hard limits, compilation ------------------------------------------------------------------
@pytest.mark.parametrize("solver, kwargs", [("ipopt", {}), ("rti", {}), ("rti", {"qp_solver": "hpipm"})])
@pytest.mark.parametrize("soft", [True, False], ids=["soft", "hard"])
def test_horizon_of_one_and_two(model, lemniscate, solver, kwargs, soft):
    for N in (1, 2):
        ocp = TrackingOCP(model, horizon=N, soft_wheel_speed=soft)
        res = simulate(NMPC(ocp, solver, **kwargs), lemniscate, X0, duration=0.5)
        assert res.failures == 0
        assert res.info[3].x_pred.shape == (N + 1, 6)


def test_hard_limits_are_the_same_qp_for_hpipm_and_daqp(model, lemniscate):
    hard = TrackingOCP(model, soft_wheel_speed=False)
    a, _ = first_step(hard, lemniscate, "rti", qp_solver="hpipm")
    b, _ = first_step(hard, lemniscate, "rti", qp_solver="daqp")
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)


def test_jit_compiles_the_same_linearization(ocp, lemniscate, tmp_path, monkeypatch):
    import shutil
    import tempfile

    if not (shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")):
        pytest.skip("no C compiler")
    temp, cwd = tmp_path / "temp", tmp_path / "cwd"
    temp.mkdir()
    cwd.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    monkeypatch.chdir(cwd)
    plain = simulate(NMPC(ocp, "rti"), lemniscate, X0, duration=0.5)
    compiled = simulate(NMPC(ocp, "rti", jit=True), lemniscate, X0, duration=0.5)
    np.testing.assert_allclose(compiled.u, plain.u, atol=1e-9)
    assert list(temp.iterdir()) == []  # the build directory is gone
    assert list(cwd.iterdir()) == []  # and nothing was written to the working directory


# -- offset-free MPC: the disturbance observer ----------------------------------------------------------------------
OBSERVER_GAIN = 0.5
# the settled error (t >= 5 s) the observer must remove, relative to the NMPC without one
OFFSET_REDUCTION = 10.0


@pytest.fixture(scope="module")
def mismatched_plants(model):
    p = model.params
    return {
        "rigid_body": MecanumModel(variant="rigid_body"),
        "mass_inertia": MecanumModel(p.replace(mass=1.3 * p.mass, inertia=0.8 * p.inertia)),
    }


@pytest.fixture(scope="module")
def rti_observer(ocp):
    return NMPC(ocp, "rti", disturbance_observer=OBSERVER_GAIN)


@pytest.mark.parametrize("plant_name", ["rigid_body", "mass_inertia"])
def test_disturbance_observer_removes_the_offset_of_a_mismatched_plant(
    ocp, lemniscate, mismatched_plants, rti_observer, plant_name
):
    plant = mismatched_plants[plant_name]
    without = simulate(NMPC(ocp, "rti"), lemniscate, X0, duration=DURATION, plant=plant)
    with_observer = simulate(rti_observer, lemniscate, X0, duration=DURATION, plant=plant)
    offset, settled = metrics.position_rmse(without, 5.0), metrics.position_rmse(with_observer, 5.0)
    # measured: rigid_body 9.97e-4 -> 4.98e-5 m, mass x1.3 and inertia x0.8 1.20e-3 -> 6.95e-5 m
    assert offset > 5e-4  # the mismatch does leave an offset without the observer
    assert settled * OFFSET_REDUCTION <= offset
    assert with_observer.failures == 0
    assert np.all(np.isfinite(rti_observer.disturbance_estimate))


def test_disturbance_observer_on_the_nominal_plant_changes_little(ocp, lemniscate, rti_observer, reference_loop):
    without = reference_loop("default")  # NMPC(ocp, "rti") from X0 for DURATION (tests/conftest.py)
    estimates = []

    def record(t, x):
        estimates.append(rti_observer.disturbance_estimate)
        return x

    with_observer = simulate(rti_observer, lemniscate, X0, duration=DURATION, measurement=record)
    a, b = metrics.position_rmse(without), metrics.position_rmse(with_observer)
    assert abs(b - a) <= 0.01 * a
    # the model is exact: the estimate is round-off (measured below 1e-9 N)
    assert np.max(np.abs(estimates)) <= 1e-6


def test_disturbance_observer_estimates_a_constant_wrench(ocp, lemniscate, rti_observer):
    wrench = np.array([3.0, -2.0, 0.2])
    res = simulate(rti_observer, lemniscate, X0, duration=DURATION, disturbance=lambda t: wrench)
    # the plant is the model plus exactly this wrench: the estimate converges to it (g = 0.5 per step)
    np.testing.assert_allclose(rti_observer.disturbance_estimate, wrench, atol=1e-6)
    assert metrics.position_rmse(res, 5.0) <= 1e-4


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_disturbance_observer_none_is_the_plain_nmpc(ocp, lemniscate, mismatched_plants, solver):
    plant = mismatched_plants["rigid_body"]
    plain = simulate(NMPC(ocp, solver), lemniscate, X0, duration=0.5, plant=plant)
    explicit = NMPC(ocp, solver, disturbance_observer=None)
    off = simulate(explicit, lemniscate, X0, duration=0.5, plant=plant)
    np.testing.assert_array_equal(off.u, plain.u)
    np.testing.assert_array_equal(explicit.disturbance_estimate, np.zeros(3))


def test_disturbance_observer_with_ipopt_removes_the_offset(ocp, lemniscate, mismatched_plants):
    plant = mismatched_plants["rigid_body"]
    without = simulate(NMPC(ocp, "ipopt"), lemniscate, X0, duration=10.0, plant=plant)
    ctrl = NMPC(ocp, "ipopt", disturbance_observer=OBSERVER_GAIN)
    with_observer = simulate(ctrl, lemniscate, X0, duration=10.0, plant=plant)
    # measured: 9.59e-4 -> 5.01e-5 m (sqp and fatrop alike)
    assert metrics.position_rmse(with_observer, 5.0) * OFFSET_REDUCTION <= metrics.position_rmse(without, 5.0)
    assert with_observer.failures == 0


@pytest.mark.parametrize("qp_solver", ["daqp", "hpipm"])
def test_disturbance_observer_with_conic_qp_solvers(ocp, lemniscate, qp_solver):
    wrench = np.array([3.0, -2.0, 0.2])
    ctrl = NMPC(ocp, "rti", qp_solver=qp_solver, disturbance_observer=1.0)
    res = simulate(ctrl, lemniscate, X0, duration=5.0, disturbance=lambda t: wrench)
    assert res.failures == 0
    np.testing.assert_allclose(ctrl.disturbance_estimate, wrench, atol=1e-4)


def test_rti_disturbance_update_moves_the_prediction_to_first_order(ocp, lemniscate):
    ctrl = NMPC(ocp, "rti", disturbance_observer=OBSERVER_GAIN)
    ctrl.reset(X0)
    ctrl.step(0.0, X0, lemniscate)
    ctrl.prepare(0.05, lemniscate)
    backend = ctrl._backend
    z = backend.z_bar.copy()
    A, B, _ = _linearization(ctrl, z)
    a_before = backend.a.copy()  # the prepared QP's affine terms, linearized at the guess
    d_new = np.array([0.3, -0.2, 0.01])
    backend.set_disturbance(d_new)
    a = backend.a.reshape(ocp.horizon, 6)
    xbar, ubar = z[ctrl._layout.x[:-1]], z[ctrl._layout.u]
    linear = np.einsum("kij,kj->ki", A, xbar) + np.einsum("kij,kj->ki", B, ubar) + a
    exact = np.array([np.asarray(ctrl._F(xk, uk, ctrl._p, d_new)).ravel() for xk, uk in zip(xbar, ubar)])
    before = np.einsum("kij,kj->ki", A, xbar) + np.einsum("kij,kj->ki", B, ubar) + a_before.reshape(ocp.horizon, 6)
    # the QP's prediction at the guess follows d to first order: the residual is second order (measured 1.4e-8 m
    # or m/s) against a move of 1.4e-3
    assert np.max(np.abs(exact - before)) >= 1e-3
    assert np.max(np.abs(linear - exact)) <= 1e-7


def test_disturbance_observer_skips_failed_steps_and_resets(ocp, lemniscate):
    ctrl = NMPC(ocp, "rti", disturbance_observer=1.0)
    plant = ocp.model.discretize(0.05, disturbance=True)  # the model plus a constant wrench
    wrench = np.array([3.0, -2.0, 0.2])
    ctrl.reset(X0)
    x = X0.copy()
    for k in range(5):
        u = ctrl.step(0.05 * k, x, lemniscate).u
        x = np.asarray(plant(x, u, wrench)).ravel()
    estimate = ctrl.disturbance_estimate
    assert np.linalg.norm(estimate - wrench) < 1e-6  # g = 1: exact after one update
    bad = x.copy()
    bad[4] = np.nan
    assert not ctrl.step(0.25, bad, lemniscate).info.success
    np.testing.assert_array_equal(ctrl.disturbance_estimate, estimate)  # non-finite: kept
    out = ctrl.step(0.3, x, lemniscate)  # the previous step failed: kept once more
    assert out.info.success
    np.testing.assert_array_equal(ctrl.disturbance_estimate, estimate)
    ctrl.reset(X0)
    np.testing.assert_array_equal(ctrl.disturbance_estimate, np.zeros(3))


@pytest.mark.parametrize("gain", [0.0, -0.5, 1.5, math.nan, math.inf, True, "0.5"])
def test_disturbance_observer_gain_is_validated(ocp, gain):
    with pytest.raises(ValueError, match=r"disturbance_observer=.* must be (in \(0, 1\]|a real number)"):
        NMPC(ocp, "rti", disturbance_observer=gain)
