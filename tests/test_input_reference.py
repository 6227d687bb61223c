"""The input reference of the torque cost: u_ff against the Feedforward controller and against the discretized model
itself, the cost against a hand-written one, every backend on the same problem, and the settled error it buys."""

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, metrics, trajectory
from mecanum_mpc.control.base import Feedforward, interval_inverse_dynamics
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP
from mecanum_mpc.control.nmpc.problem import Layout, expressions

X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])  # the reference problem's start
N = 20
DT = 0.05


@pytest.fixture(scope="module")
def lemniscate():
    return trajectory.lemniscate()


def window(reference, t=1.3, n=N + 1, dt=DT):
    return reference.sample(t + dt * np.arange(n)).state


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
@pytest.mark.parametrize("substeps", [1, 3])
def test_input_reference_is_the_feedforward_of_the_window(lemniscate, variant, substeps):
    model = MecanumModel(variant=variant)
    ocp = TrackingOCP(model, horizon=N, dt=DT, substeps=substeps)
    ex = expressions(ocp, Layout(N, True))
    t0 = 1.3
    w = window(lemniscate, t0)
    u_ff = np.asarray(ex.feedforward(w.ravel(), model.p_nominal)).reshape(N, 4)
    ff = Feedforward(model, DT, substeps=substeps)
    expected = np.array([ff.torques(t0 + k * DT, lemniscate)[0] for k in range(N)])
    np.testing.assert_allclose(u_ff, expected, atol=1e-12)
    # the oracle: the discretized model takes r_k with u_ff to r_{k+1}'s velocity
    F = model.discretize(DT, steps=substeps)
    reached = np.array([np.asarray(F(w[k], u_ff[k])).ravel()[3:6] for k in range(N)])
    np.testing.assert_allclose(reached, w[1:, 3:6], atol=1e-10)
    # least norm: nothing along the direction of the torques that moves nothing ([1, 1, -1, -1])
    np.testing.assert_allclose(u_ff @ np.array([1.0, 1.0, -1.0, -1.0]), 0.0, atol=1e-12)


def test_input_reference_follows_the_parameters_and_the_wrench(lemniscate):
    # p and d are inputs of the function: other parameters give the other robot's feed-forward
    model = MecanumModel()
    heavy = RobotParams(mass=14.0, inertia=0.3, viscous_friction=2.0)
    w = window(lemniscate)
    f, _ = interval_inverse_dynamics(model, DT, 1)
    u = np.array([np.asarray(f(w[k], w[k + 1, 3:6], heavy.to_vector())).ravel() for k in range(N)])
    expected = np.array([Feedforward(model.with_params(heavy), DT, substeps=1).torques(1.3 + k * DT, lemniscate)[0]
                         for k in range(N)])
    np.testing.assert_allclose(u, expected, atol=1e-12)
    # with a global-frame wrench d: the disturbed model reaches the target velocity
    fd, iterations = interval_inverse_dynamics(model, DT, 1, disturbance=True)
    d = np.array([2.0, -1.5, 0.3])
    F = model.discretize(DT, parametric=True, disturbance=True)
    for k in (0, 9, N - 1):
        uk = np.asarray(fd(w[k], w[k + 1, 3:6], model.p_nominal, d)).ravel()
        reached = np.asarray(F(w[k], uk, model.p_nominal, d)).ravel()[3:6]
        np.testing.assert_allclose(reached, w[k + 1, 3:6], atol=1e-10)
    assert iterations == 4  # the wrench turns with the heading: not affine in u


@pytest.mark.parametrize("input_reference", ["feedforward", "zero"])
def test_cost_is_the_written_one(lemniscate, input_reference):
    # the graph's cost at a random point against the cost written out in numpy
    model = MecanumModel()
    ocp = TrackingOCP(model, horizon=N, dt=DT, input_reference=input_reference, torque_rate_weight=[0.03] * 4)
    layout = Layout(N, True)
    ex = expressions(ocp, layout)
    rng = np.random.default_rng(1)
    z = rng.normal(size=layout.nz)
    w = window(lemniscate)
    u_prev = rng.normal(size=4)
    x, u, s = layout.split(z)
    if input_reference == "feedforward":
        f = Feedforward(model, DT, substeps=1)
        u_ff = np.array([f.torques(1.3 + k * DT, lemniscate)[0] for k in range(N)])
    else:
        u_ff = np.zeros((N, 4))
    e = x - w
    du = u - u_ff
    rate = np.diff(np.vstack([u_prev, u]), axis=0)
    expected = (
        np.einsum("ki,ij,kj->", e[:N], ocp.Q, e[:N]) + e[N] @ ocp.Qf @ e[N]
        + np.einsum("ki,ij,kj->", du, ocp.R, du) + np.einsum("ki,ij,kj->", rate, ocp.S, rate)
        + ocp.slack_l1 * s.sum() + ocp.slack_l2 * (s**2).sum()
    )
    cost = ca.Function("cost", [ex.z, ex.ref, ex.p, ex.u_prev], [ex.cost()])
    value = float(cost(z, w.ravel(), model.p_nominal, u_prev))
    assert value == pytest.approx(expected, rel=1e-12)


# -- every backend on the same problem ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def converged(lemniscate):
    """IPOPT at tol 1e-12 on a step along the lemniscate with the input reference, from an offset state."""
    ocp = TrackingOCP(MecanumModel())
    ctrl = NMPC(ocp, "ipopt", ipopt_options={"tol": 1e-12})
    x = lemniscate.sample(2.0).state + np.array([0.05, -0.04, 0.03, 0.1, 0.0, -0.1])
    ctrl.reset(x)
    return ocp, x, ctrl.step(2.0, x, lemniscate), ctrl


@pytest.mark.parametrize(
    "solver, kwargs",
    [
        ("sqp", {}),
        ("fatrop", {}),
        ("rti", {"qp_solver": "hpipm", "rti_iterations": 12}),
        ("rti", {"qp_solver": "daqp", "rti_iterations": 12}),
        ("rti", {"rti_iterations": 12, "osqp_settings": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True}}),
    ],
    ids=["sqp", "fatrop", "rti-hpipm", "rti-daqp", "rti-osqp"],
)
def test_every_backend_solves_the_problem_with_the_input_reference(lemniscate, converged, solver, kwargs):
    ocp, x, reference, ipopt = converged
    ctrl = NMPC(ocp, solver, **kwargs)
    ctrl.reset(x)
    out = ctrl.step(2.0, x, lemniscate)
    assert out.info.success
    np.testing.assert_allclose(out.u, reference.u, atol=1e-6)
    np.testing.assert_allclose(ctrl.solution.u, ipopt.solution.u, atol=1e-5)


def test_the_input_reference_moves_the_solution(converged, lemniscate):
    # the same step without it is another problem, farther than the backends' agreement (measured: 1.7e-4 N m,
    # two torques at their limits): the oracle above is not vacuous
    ocp, x, reference, _ = converged
    ctrl = NMPC(TrackingOCP(ocp.model, input_reference="zero"), "ipopt", ipopt_options={"tol": 1e-12})
    ctrl.reset(x)
    assert np.max(np.abs(ctrl.step(2.0, x, lemniscate).u - reference.u)) > 5e-5


# -- what it buys ----------------------------------------------------------------------------------------------
def test_default_rti_settles_to_the_zero_order_hold(reference_loop):
    # rti on the default problem and on the one without input reference, from X0 on the lemniscate for 20 s
    # (tests/conftest.py: the runs tests/test_readme_figures.py checks too)
    res, zero = reference_loop("default"), reference_loop("rti")
    assert np.array_equal(res.x[0], X0) and np.array_equal(zero.x[0], X0) and res.t[-1] == zero.t[-1] == 20.0
    assert res.failures == 0
    # measured: 2.6e-7 m, against 8.4e-6 m with the torque cost u'Ru
    assert metrics.position_rmse(res, 5.0) <= 5e-7
    assert metrics.position_rmse(zero, 5.0) >= 5e-6
    # the transient is the same (the start-up error dominates the whole-run RMSE)
    assert metrics.position_rmse(res) == pytest.approx(metrics.position_rmse(zero), rel=1e-3)


def test_input_reference_is_validated():
    with pytest.raises(ValueError, match=r"input_reference='ff' is not one of: feedforward, zero"):
        TrackingOCP(MecanumModel(), input_reference="ff")
    assert "input_reference='zero'" in repr(TrackingOCP(MecanumModel(), input_reference="zero"))
