"""The model against the document: matrices typed from the text, power balance, Coriolis terms,
Jacobians against finite differences, the discretization against scipy's solve_ivp."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mecanum_mpc import MecanumModel, RobotParams, kinematics
from mecanum_mpc.params import NUMERIC_FIELDS

R, L = 0.05, 0.2
S2 = math.sqrt(2.0)

# The document's matrices, typed from the text (slides "Final Transformation Matrix" and
# "Transformation Matrix, Direct Dynamics").
DOC_INVERSE = (1 / R) * np.array([[1, -1, -2 * L], [1, 1, 2 * L], [1, 1, -2 * L], [1, -1, 2 * L]])
DOC_DIRECT = (R / 4) * np.array(
    [[1, 1, 1, 1], [-1, 1, 1, -1], [-1 / (2 * L), 1 / (2 * L), -1 / (2 * L), 1 / (2 * L)]]
)
DOC_TORQUE = (1 / R) * np.array([[1, 1, 1, 1], [-1, 1, 1, -1], [-S2 * L, S2 * L, -S2 * L, S2 * L]])


@pytest.fixture(scope="module")
def params():
    return RobotParams()


def test_matrices_equal_the_document(params):
    np.testing.assert_allclose(kinematics.inverse_kinematics_matrix(params), DOC_INVERSE, rtol=1e-15, atol=0)
    np.testing.assert_allclose(kinematics.direct_kinematics_matrix(params), DOC_DIRECT, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(kinematics.torque_to_wrench_matrix(params), DOC_TORQUE, rtol=1e-15, atol=0)


def test_direct_times_inverse_is_identity(params):
    D = kinematics.direct_kinematics_matrix(params)
    J = kinematics.inverse_kinematics_matrix(params)
    np.testing.assert_allclose(D @ J, np.eye(3), atol=1e-13)


def test_single_wheel_relation_assembles_the_matrix(params):
    # the document's single-wheel relation omega_i R = v_ix + v_iy tan(gamma_i), row by row
    gammas = (-math.pi / 4, math.pi / 4, math.pi / 4, -math.pi / 4)
    positions = ((L, L), (L, -L), (-L, L), (-L, -L))
    J = kinematics.inverse_kinematics_from_wheels(R, gammas, positions)
    np.testing.assert_allclose(J, DOC_INVERSE, rtol=1e-15)
    rng = np.random.default_rng(1)
    for _ in range(5):
        vx, vy, wz = rng.normal(size=3)
        for i, ((x, y), g) in enumerate(zip(positions, gammas)):
            vix, viy = vx - wz * y, vy + wz * x
            assert J[i] @ [vx, vy, wz] == pytest.approx((vix + viy * math.tan(g)) / R, rel=1e-12)


def test_other_geometry_is_assembled_from_the_wheels():
    # an asymmetric layout: the assembly still satisfies each wheel's relation
    gammas = (-0.6, 0.7, 0.8, -0.5)
    positions = ((0.3, 0.2), (0.3, -0.25), (-0.2, 0.2), (-0.25, -0.2))
    J = kinematics.inverse_kinematics_from_wheels(0.04, gammas, positions)
    v = np.array([0.3, -0.2, 0.7])
    for i, ((x, y), g) in enumerate(zip(positions, gammas)):
        assert J[i] @ v == pytest.approx(((v[0] - v[2] * y) + (v[1] + v[2] * x) * math.tan(g)) / 0.04, rel=1e-12)


def test_symbolic_matrices_equal_numeric(params):
    sym = type("P", (), {})()
    sym.wheel_radius, sym.half_length, sym.torque_mapping = ca.SX.sym("R"), ca.SX.sym("L"), "seed"
    for fn in (
        kinematics.inverse_kinematics_matrix,
        kinematics.direct_kinematics_matrix,
        kinematics.torque_to_wrench_matrix,
    ):
        f = ca.Function("f", [sym.wheel_radius, sym.half_length], [fn(sym)])
        np.testing.assert_allclose(np.asarray(f(R, L)), fn(params), rtol=1e-13, atol=1e-15)


def test_power_consistent_mapping_balances_power():
    p = RobotParams(torque_mapping="power_consistent")
    J = kinematics.inverse_kinematics_matrix(p)
    B = kinematics.torque_to_wrench_matrix(p)
    np.testing.assert_allclose(B, J.T, rtol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = rng.normal(size=3)
        T = rng.uniform(-0.5, 0.5, size=4)
        wheel_power = T @ (J @ v)
        body_power = (B @ T) @ v
        assert wheel_power == pytest.approx(body_power, rel=1e-12, abs=1e-12)


def test_seed_mapping_breaks_power_balance_by_the_yaw_lever_arm(params):
    # Documented: with the document's sqrt(2) L yaw arm, pure rotation returns only sqrt(2)/2 of
    # the wheels' power; translation balances exactly.
    J = kinematics.inverse_kinematics_matrix(params)
    B = kinematics.torque_to_wrench_matrix(params)
    T = np.array([-0.5, 0.5, -0.5, 0.5])
    spin = np.array([0.0, 0.0, 1.0])
    ratio = ((B @ T) @ spin) / (T @ (J @ spin))
    assert ratio == pytest.approx(S2 / 2, rel=1e-12)
    move = np.array([0.4, -0.3, 0.0])
    assert (B @ T) @ move == pytest.approx(T @ (J @ move), abs=1e-12)


def test_rotation_is_orthogonal_and_round_trips():
    rng = np.random.default_rng(2)
    for theta in rng.uniform(-10, 10, size=10):
        Rm = kinematics.rotation(theta)
        np.testing.assert_allclose(Rm @ Rm.T, np.eye(2), atol=1e-15)
        assert np.linalg.det(Rm) == pytest.approx(1.0)
        np.testing.assert_allclose(Rm, [[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        v = rng.normal(size=3)
        g = kinematics.local_to_global(theta, v)
        np.testing.assert_allclose(g[:2], Rm @ v[:2], atol=1e-14)
        assert g[2] == v[2]
        np.testing.assert_allclose(kinematics.global_to_local(theta, g), v, atol=1e-14)
    # batched numpy and CasADi symbols agree with the scalar version
    th = rng.uniform(-3, 3, size=4)
    V = rng.normal(size=(4, 3))
    np.testing.assert_allclose(
        kinematics.global_to_local(th, V), [kinematics.global_to_local(a, b) for a, b in zip(th, V)]
    )
    ts, vs = ca.SX.sym("t"), ca.SX.sym("v", 3)
    f = ca.Function("f", [ts, vs], [kinematics.global_to_local(ts, vs)])
    np.testing.assert_allclose(np.asarray(f(th[0], V[0])).ravel(), kinematics.global_to_local(th[0], V[0]))


def test_rigid_body_minus_seed_is_exactly_the_coriolis_terms(params):
    seed = MecanumModel(params, "seed")
    rigid = MecanumModel(params, "rigid_body")
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = rng.normal(size=6)
        u = rng.uniform(-0.5, 0.5, size=4)
        diff = np.asarray(rigid.dynamics(x, u)).ravel() - np.asarray(seed.dynamics(x, u)).ravel()
        vx, vy, w = x[3], x[4], x[5]
        np.testing.assert_allclose(diff, [0, 0, 0, w * vy, -w * vx, 0], atol=1e-14)


def test_seed_dynamics_are_the_document_equations(params):
    model = MecanumModel(params)
    rng = np.random.default_rng(4)
    M, I, b, beta = params.mass, params.inertia, params.viscous_friction, params.rotational_friction
    for _ in range(10):
        x = rng.normal(size=6)
        u = rng.uniform(-0.5, 0.5, size=4)
        Fx, Fy, T = DOC_TORQUE @ u
        th = x[2]
        expected = [
            math.cos(th) * x[3] - math.sin(th) * x[4],
            math.sin(th) * x[3] + math.cos(th) * x[4],
            x[5],
            -b / M * x[3] + Fx / M,
            -b / M * x[4] + Fy / M,
            -beta / I * x[5] + T / I,
        ]
        np.testing.assert_allclose(np.asarray(model.dynamics(x, u)).ravel(), expected, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(np.asarray(model.wheel_speeds(x)).ravel(), DOC_INVERSE @ x[3:6], rtol=1e-14)


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
def test_jacobians_match_finite_differences(params, variant):
    model = MecanumModel(params, variant)
    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
    f = model.dynamics(xs, us)
    jac = ca.Function("jacobians", [xs, us], [ca.jacobian(f, xs), ca.jacobian(f, us)])
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(5):
        x = rng.normal(size=6)
        u = rng.uniform(-0.5, 0.5, size=4)
        A, B = (np.asarray(m) for m in jac(x, u))
        fd_A = np.column_stack(
            [(np.asarray(model.dynamics(x + h * e, u)) - np.asarray(model.dynamics(x - h * e, u))).ravel() / (2 * h) for e in np.eye(6)]
        )
        fd_B = np.column_stack(
            [(np.asarray(model.dynamics(x, u + h * e)) - np.asarray(model.dynamics(x, u - h * e))).ravel() / (2 * h) for e in np.eye(4)]
        )
        np.testing.assert_allclose(A, fd_A, atol=1e-7)
        np.testing.assert_allclose(B, fd_B, atol=1e-7)


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
def test_discretize_matches_solve_ivp(params, variant):
    model = MecanumModel(params, variant)
    dt = 0.05
    F = model.discretize(dt, steps=4)
    rng = np.random.default_rng(6)
    for _ in range(5):
        x = rng.normal(size=6)
        u = rng.uniform(-0.5, 0.5, size=4)
        sol = solve_ivp(
            lambda t, y: np.asarray(model.dynamics(y, u)).ravel(), (0, dt), x, rtol=1e-12, atol=1e-13, method="DOP853"
        )
        # RK4 with h = dt/4: local error ~ h^5 |f^(5)|, well below 1e-8 here
        np.testing.assert_allclose(np.asarray(F(x, u)).ravel(), sol.y[:, -1], atol=1e-8)


def test_rk4_on_linear_decay_has_fourth_order_error():
    # oracle: the rotational velocity obeys omega' = -(beta/I) omega with zero torque: exp(-k dt)
    p = RobotParams(rotational_friction=0.4, inertia=0.4)  # k = 1 /s
    model = MecanumModel(p)
    x = np.array([0, 0, 0, 0, 0, 1.0])
    errs = []
    for dt in (0.4, 0.2):
        w = float(model.discretize(dt)(x, np.zeros(4))[5])
        errs.append(abs(w - math.exp(-dt)))
        assert w == pytest.approx(1 - dt + dt**2 / 2 - dt**3 / 6 + dt**4 / 24, rel=1e-14)
    assert errs[0] / errs[1] == pytest.approx(32, rel=0.1)  # local error O(dt^5)


def test_parametric_model_takes_new_parameters_without_rebuilding(params):
    model = MecanumModel(params)
    Fp = model.discretize(0.05, parametric=True)
    other = RobotParams(mass=13.0, inertia=0.32, wheel_radius=0.06)
    Fo = MecanumModel(other).discretize(0.05)
    rng = np.random.default_rng(7)
    x, u = rng.normal(size=6), rng.uniform(-0.5, 0.5, size=4)
    np.testing.assert_allclose(np.asarray(Fp(x, u, other.to_vector())), np.asarray(Fo(x, u)), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(Fp(x, u, params.to_vector())), np.asarray(model.discretize(0.05)(x, u)), rtol=1e-14)
    assert model.n_params == len(NUMERIC_FIELDS) == 8


def test_disturbance_is_a_global_frame_wrench(params):
    model = MecanumModel(params)
    x = np.array([0, 0, math.pi / 2, 0, 0, 0])
    xdot = np.asarray(model.dynamics_disturbed(x, np.zeros(4), params.to_vector(), [2.0, 0.0, 0.0])).ravel()
    # a global +x push on a robot facing +y is a body -y force
    np.testing.assert_allclose(xdot[3:5], [0.0, -2.0 / params.mass], atol=1e-15)


def test_names_and_units():
    model = MecanumModel()
    assert model.state_names == ("X", "Y", "theta", "vx", "vy", "omega")
    assert model.state_units == ("m", "m", "rad", "m/s", "m/s", "rad/s")
    assert model.input_names == ("T1", "T2", "T3", "T4")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"variant": "rigid"}, "variant='rigid' is not one of: seed, rigid_body"),
    ],
)
def test_model_rejects_bad_variant(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MecanumModel(RobotParams(), **kwargs)


def test_discretize_rejects_bad_arguments():
    model = MecanumModel()
    with pytest.raises(ValueError, match="dt=0.0"):
        model.discretize(0.0)
    with pytest.raises(ValueError, match="steps=0"):
        model.discretize(0.05, steps=0)
    with pytest.raises(ValueError, match="method='rk45'"):
        model.discretize(0.05, method="rk45")
