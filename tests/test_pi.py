"""The cascaded PI+Sat baseline: the wheel modes against the document's matrices, the pole placement against the
closed loop of the model's own Jacobians, the wheel PIs (steady state, limits, windup), the frame rotation,
and the reference problem (the tuner: test_tuning.py)."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, metrics, simulate, trajectory
from mecanum_mpc.control.base import Controller, Feedforward
from mecanum_mpc.control.pi import (
    AntiWindup,
    CascadedPI,
    GlobalSpeedController,
    RobotSpeedController,
    WheelPI,
    default_gains,
    design_wheel_gains,
    wheel_modes,
)

R, L, M, I = 0.05, 0.2, 10.0, 0.4
S2 = math.sqrt(2.0)
# The document's matrices, typed from the text (inverse kinematics, "direct dynamics" torque mapping).
DOC_INVERSE = (1 / R) * np.array([[1, -1, -2 * L], [1, 1, 2 * L], [1, 1, -2 * L], [1, -1, 2 * L]])
DOC_TORQUE = (1 / R) * np.array([[1, 1, 1, 1], [-1, 1, 1, -1], [-S2 * L, S2 * L, -S2 * L, S2 * L]])
DT = 0.005  # the baseline's rate, 200 Hz


@pytest.fixture(scope="module")
def model():
    return MecanumModel(RobotParams(), "seed")


@pytest.fixture(scope="module")
def plant_step(model):
    """The plant over one control period, as the simulator integrates it (RK4, 10 substeps)."""
    return model.discretize(DT, steps=10)


def run_wheel_pi(pi, plant_step, omega_ref, steps, x0=None):
    """A closed loop of the wheel PIs alone: wheel speeds (steps, 4) after each period and torques (steps, 4)."""
    pi.reset()
    x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
    J = pi.J
    speeds, torques = np.empty((steps, 4)), np.empty((steps, 4))
    for k in range(steps):
        out = pi.step(k * pi.dt, x, omega_ref)
        assert out.info.success
        torques[k] = out.u
        x = np.asarray(plant_step(x, out.u)).ravel()
        speeds[k] = J @ x[3:6]
    return speeds, torques


# -- the modes --------------------------------------------------------------------------------------------------
def test_wheel_modes_of_the_document(model):
    A_w = DOC_INVERSE @ np.diag([1 / M, 1 / M, 1 / I]) @ DOC_TORQUE
    eig = np.sort(np.linalg.eigvals(A_w).real)
    # 4 / (R^2 M) for vx and vy, 4 (2L)(sqrt2 L) / (R^2 I) for yaw, and the zero mode
    expected = [0.0, 4 / (R**2 * M), 4 / (R**2 * M), 8 * S2 * L**2 / (R**2 * I)]
    np.testing.assert_allclose(eig, expected, atol=1e-9)
    np.testing.assert_allclose(expected[1:], [160.0, 160.0, 452.548], rtol=1e-5)
    np.testing.assert_allclose(A_w @ np.array([1.0, 1.0, -1.0, -1.0]), 0.0, atol=1e-12)

    modes = wheel_modes(model)
    np.testing.assert_allclose(modes.wheel_matrix, A_w, rtol=1e-13)
    np.testing.assert_allclose(modes.gains, expected[1:], rtol=1e-12)
    np.testing.assert_allclose(modes.zero_mode, [0.5, 0.5, -0.5, -0.5], atol=1e-14)
    np.testing.assert_allclose(A_w @ modes.vectors, modes.vectors * modes.gains, atol=1e-9)
    np.testing.assert_allclose(modes.decays, [1.0 / M, 1.0 / M, 0.2 / I])


def test_wheel_gains_act_on_no_zero_mode(model):
    pi = WheelPI(model, DT)
    n = np.array([1.0, 1.0, -1.0, -1.0])
    np.testing.assert_allclose(pi.Kp @ n, 0.0, atol=1e-14)
    np.testing.assert_allclose(pi.Ki @ n, 0.0, atol=1e-12)
    np.testing.assert_allclose(pi.Kp, pi.Kp.T, atol=1e-15)


@pytest.mark.parametrize("damping", [0.7, 1.0])
def test_pole_placement_against_the_closed_loop(model, damping):
    """Closed loop of the model's own discretization (Jacobians at rest) with the modal PI matrices: its
    eigenvalues are the placed ones, exp(s dt), two per mode."""
    bandwidth = 60.0
    kp, ki = design_wheel_gains(model, DT, bandwidth, damping)
    gains = default_gains(model, DT).replace(wheel_kp=tuple(kp), wheel_ki=tuple(ki))
    pi = WheelPI(model, DT, gains)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
    v_next = model.discretize(DT, steps=20)(x, u)[3:6]
    jac = ca.Function("velocity_jacobians", [x, u], [ca.jacobian(v_next, x[3:6]), ca.jacobian(v_next, u)])
    A, B = (np.asarray(m_) for m_ in jac(np.zeros(6), np.zeros(4)))
    Q = pi.modes.vectors
    J = pi.J
    # state [v (3), zeta (3)] with the integrator z = Q zeta kept in the modes (zero reference)
    top = np.hstack([A - B @ pi.Kp @ J, B @ Q])
    bottom = np.hstack([-Q.T @ pi.Ki @ J * DT, np.eye(3)])
    closed = np.linalg.eigvals(np.vstack([top, bottom]))
    s = np.roots([1.0, 2 * damping * bandwidth, bandwidth**2]).astype(complex)
    placed = np.tile(np.exp(s * DT), 3)
    # a double pole (damping 1) is sensitive to round-off (error ~ sqrt(eps)); compare the polynomials too
    np.testing.assert_allclose(np.poly(closed), np.poly(placed).real, atol=1e-9)
    tol = 1e-6 if damping == 1.0 else 1e-9
    for p in placed:
        assert np.min(np.abs(closed - p)) < tol


def test_default_gains_method(model):
    g = default_gains(model, DT)
    bandwidth = 2 * math.pi / DT / 20  # a twentieth of the sampling frequency
    kp, ki = design_wheel_gains(model, DT, bandwidth, 1.0)
    np.testing.assert_allclose(g.wheel_kp, kp, rtol=1e-14)
    np.testing.assert_allclose(g.wheel_ki, ki, rtol=1e-14)
    assert g.position_kp == pytest.approx(bandwidth / 5)
    assert g.tracking_gain == pytest.approx(bandwidth)
    # the worst direction is the diagonal, where two wheels push: (4 Tmax / R) / sqrt(2) / M
    assert g.accel_limit == pytest.approx(4 * 0.5 / R / S2 / M, rel=1e-9)
    # the vx and vy modes are alike, the yaw mode needs 160/452 of the torque gain
    assert g.wheel_kp[0] == pytest.approx(g.wheel_kp[1])
    assert g.wheel_kp[2] < g.wheel_kp[0]


def test_gains_and_options_are_validated(model):
    g = default_gains(model, DT)
    with pytest.raises(ValueError, match="position_kp"):
        g.replace(position_kp=-1.0)
    with pytest.raises(ValueError, match="wheel_kp"):
        g.replace(wheel_kp=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="wheel_ki"):
        g.replace(wheel_ki=(1.0, float("nan"), 1.0))
    with pytest.raises(ValueError, match="accel_limit"):
        g.replace(accel_limit=0.0)
    assert g.replace(accel_limit=math.inf).accel_limit == math.inf
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.position_kp = 3.0
    with pytest.raises(ValueError, match="back_calculation, conditional, none"):
        WheelPI(model, DT, anti_windup="clamp")
    assert WheelPI(model, DT, anti_windup="conditional").anti_windup is AntiWindup.CONDITIONAL
    with pytest.raises(ValueError, match="tracking_gain"):
        WheelPI(model, DT, g.replace(tracking_gain=1000.0))
    with pytest.raises(ValueError, match="gains"):
        CascadedPI(model, gains={"position_kp": 1.0})


# -- the wheel PIs ----------------------------------------------------------------------------------------------
def test_measured_wheel_speeds_are_the_models(model):
    pi = WheelPI(model, DT)
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    np.testing.assert_allclose(pi.wheel_speeds(x), np.asarray(model.wheel_speeds(x)).ravel(), rtol=1e-14)


@pytest.mark.parametrize("body", [(0.3, 0.2, 0.5), (1.8, 0.0, 0.0), (0.0, 0.0, -4.0)])
def test_wheel_speed_step_zero_steady_error_within_limits(model, plant_step, body):
    omega_ref = DOC_INVERSE @ np.array(body)
    speeds, torques = run_wheel_pi(WheelPI(model, DT), plant_step, omega_ref, 600)
    np.testing.assert_allclose(speeds[-1], omega_ref, atol=1e-8)  # friction is overcome by the integrators
    assert np.max(np.abs(torques)) <= 0.5 + 1e-12
    # friction needs a steady torque, which only the integral action supplies: P alone leaves an error
    g = default_gains(model, DT)
    p_only = WheelPI(model, DT, g.replace(wheel_ki=(0.0, 0.0, 0.0)))
    speeds_p, _ = run_wheel_pi(p_only, plant_step, omega_ref, 600)
    assert np.max(np.abs(speeds_p[-1] - omega_ref)) > 1e-3 * np.max(np.abs(omega_ref))


def test_unrealizable_wheel_command_reaches_its_projection(model, plant_step):
    """Wheel speeds not of a rigid body: the loops reach the realizable part and nothing winds up in the zero mode."""
    omega_ref = np.array([10.0, 0.0, 0.0, 0.0])
    pi = WheelPI(model, DT)
    speeds, torques = run_wheel_pi(pi, plant_step, omega_ref, 600)
    np.testing.assert_allclose(speeds[-1], pi.P @ omega_ref, atol=1e-8)
    assert abs(pi.integrator @ np.array([1.0, 1.0, -1.0, -1.0])) < 1e-10
    assert np.max(np.abs(torques)) <= 0.5 + 1e-12


def test_anti_windup_reduces_overshoot_after_long_saturation(model, plant_step):
    omega_ref = DOC_INVERSE @ np.array([1.8, 0.0, 0.0])  # 36 rad/s: about 0.45 s at the torque limit
    overshoot, saturated = {}, {}
    for mode in ("back_calculation", "conditional", "none"):
        speeds, torques = run_wheel_pi(WheelPI(model, DT, anti_windup=mode), plant_step, omega_ref, 800)
        overshoot[mode] = float(np.max(speeds - omega_ref))
        saturated[mode] = float(np.sum(np.any(np.abs(torques) >= 0.5 - 1e-9, axis=1)) * DT)
        assert np.max(np.abs(torques)) <= 0.5 + 1e-12
    assert saturated["back_calculation"] > 0.3  # a long saturation indeed
    assert overshoot["none"] > 5.0  # rad/s: the wound-up integrator overshoots by far
    assert overshoot["back_calculation"] < 0.05 * overshoot["none"]
    assert overshoot["conditional"] < 0.05 * overshoot["none"]


def test_zero_mode_is_used_before_clipping(model):
    pi = WheelPI(model, DT)
    B = DOC_TORQUE
    # a wrench the least-norm torques cannot give within the limit, but a zero-mode shift can
    u = np.array([0.7, 0.1, 0.3, 0.1])
    u_sat, clipped = pi.saturate(u)
    assert not clipped
    assert np.max(np.abs(u_sat)) <= 0.5 + 1e-15
    np.testing.assert_allclose(B @ u_sat, B @ u, atol=1e-12)
    # beyond what any shift can do: clipped, and the peak torque is at the limit
    u_sat, clipped = pi.saturate(np.array([2.0, 0.0, 0.0, -2.0]))
    assert clipped and np.max(np.abs(u_sat)) == pytest.approx(0.5)


# -- speed control in the robot and the global frame ------------------------------------------------------------
def global_velocity(x):
    th = x[:, 2]
    c, s = np.cos(th), np.sin(th)
    return np.column_stack([c * x[:, 3] - s * x[:, 4], s * x[:, 3] + c * x[:, 4], x[:, 5]])


def test_global_velocity_tracked_while_rotating(model, plant_step):
    command = np.array([0.3, -0.2, 0.8])  # global frame, m/s and rad/s
    ref = trajectory.line(start=(0.0, 0.0, 0.3), velocity=command[:2], yaw_rate=command[2])
    ctrl = GlobalSpeedController(model, DT)
    assert isinstance(ctrl, Controller)
    res = simulate(ctrl, ref, np.zeros(6), duration=6.0, dt=0.05)
    after = res.t >= 1.0
    assert res.x[-1, 2] > 4.0  # the robot turned through more than 4 rad meanwhile
    np.testing.assert_allclose(global_velocity(res.x)[after], np.tile(command, (after.sum(), 1)), atol=2e-4)
    assert res.failures == 0

    # the same numbers as a robot-frame command: the global velocity turns with the robot
    robot = RobotSpeedController(model, DT)
    robot.reset()
    x, xs = np.zeros(6), []
    for k in range(1200):
        x = np.asarray(plant_step(x, robot.step(k * DT, x, command).u)).ravel()
        xs.append(x)
    xs = np.array(xs)
    np.testing.assert_allclose(xs[200:, 3:6], np.tile(command, (1000, 1)), atol=2e-4)  # body frame tracked
    assert np.max(np.abs(global_velocity(xs)[200:, :2] - command[:2])) > 0.3


def test_robot_speed_command_scaled_to_the_wheel_limit(model):
    ctrl = RobotSpeedController(model, DT)
    v = np.array([3.0, 1.0, 2.0])  # needs 100 rad/s
    omega_ref = ctrl.wheel_references(v)
    assert np.max(np.abs(omega_ref)) == pytest.approx(40.0)
    np.testing.assert_allclose(omega_ref, ctrl.scale * DOC_INVERSE @ v, rtol=1e-14)  # direction kept
    off = RobotSpeedController(model, DT, limit_wheel_speed=False)
    np.testing.assert_allclose(off.wheel_references(v), DOC_INVERSE @ v, rtol=1e-14)


# -- the cascade ------------------------------------------------------------------------------------------------
def test_feedforward_is_the_cores(model):
    ref = trajectory.lemniscate()
    for variant in ("seed", "rigid_body"):
        m = MecanumModel(model.params, variant)
        pi, core = CascadedPI(m, DT), Feedforward(m, DT, mode="interval")
        for t in (0.0, 0.005, 3.14, 7.5, 19.995, 0.0012):  # on and off the control grid
            _, _, u_ff = pi.reference_at(t, ref)
            np.testing.assert_allclose(u_ff, core.torques(t, ref)[0], atol=1e-9)
    pose, vel, _ = pi.reference_at(2.5, ref)
    s = ref.sample(2.5)
    np.testing.assert_allclose(pose, s.pose, atol=1e-15)
    np.testing.assert_allclose(vel, s.velocity_global, atol=1e-15)
    t = 0.0
    for _ in range(301):  # a time accumulated step by step still hits the cached grid
        t += DT
    pose, _, u_ff = pi.reference_at(t, ref)
    np.testing.assert_allclose(pose, ref.sample(t).pose, atol=1e-12)
    np.testing.assert_allclose(u_ff, core.torques(t, ref)[0], atol=1e-9)


def test_cascade_follows_the_protocol(model):
    ctrl = CascadedPI(model)
    assert isinstance(ctrl, Controller)
    assert ctrl.name == "pi" and ctrl.dt == 0.005 and ctrl.model is model
    ref = trajectory.lemniscate()
    x0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
    ctrl.reset(x0)
    out = ctrl.step(0.0, x0, ref)
    assert out.u.shape == (4,) and np.all(np.abs(out.u) <= 0.5)
    info = out.info
    assert (info.success, info.status, info.iterations, info.fallback) == (True, "ok", 0, False)
    assert info.solve_time_s > 0.0
    with pytest.raises(ValueError, match="x0"):
        ctrl.reset([0.0, float("nan"), 0.0])


def test_bad_measurement_is_a_safe_failed_step(model):
    ctrl = CascadedPI(model)
    ref = trajectory.lemniscate()
    ctrl.reset(np.zeros(6))
    ctrl.step(0.0, np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]), ref)
    z = ctrl.speed.robot.wheel.integrator
    for bad in ([0.0, np.nan, 0.0, 0.0, 0.0, 0.0], [np.inf] * 6):
        out = ctrl.step(0.005, np.array(bad), ref)
        assert not out.info.success and out.info.fallback
        assert np.all(np.isfinite(out.u)) and np.all(np.abs(out.u) <= 0.5)
    with pytest.raises(ValueError, match="x has 2 entries, expected 6"):  # a programming error, as in the NMPC
        ctrl.step(0.005, np.array([1.0, 2.0]), ref)
    np.testing.assert_array_equal(ctrl.speed.robot.wheel.integrator, z)  # the integrators held
    for layer in (WheelPI(model, DT), GlobalSpeedController(model, DT)):
        out = layer.step(0.0, np.full(6, np.nan), np.zeros(4 if isinstance(layer, WheelPI) else 3))
        assert not out.info.success and out.info.fallback and np.all(out.u == 0.0)

    # in closed loop: a burst of NaN measurements is counted, not raised
    def faulty(t, x):
        return np.full(6, np.nan) if 1.0 <= t < 1.05 else x

    res = simulate(CascadedPI(model), ref, np.zeros(6), duration=3.0, dt=0.05, measurement=faulty)
    assert res.failures == res.fallbacks == 10
    assert metrics.position_rmse(res, 2.5) < 1e-3


def test_reference_problem(model):
    """The reference lemniscate from the reference's initial offset, default gains at 200 Hz, state recorded
    every 0.05 s (ratio 10). A hand-tuned cascade measured 0.064 m and 1.0e-3 m."""
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    ctrl = CascadedPI(model)
    res = simulate(ctrl, ref, x0, duration=20.0, dt=0.05, keep_predictions=False)
    s = metrics.summarize(res)
    assert res.u.shape == (4000, 4) and res.t.shape == (401,) and s["control_dt"] == 0.005
    assert s["rmse_position"] <= 0.07
    assert s["rmse_position_settled"] <= 3e-3
    assert s["rmse_position"] < 0.064 and s["rmse_position_settled"] < 1e-3  # better than the hand-tuned one
    assert np.max(np.abs(res.u)) <= 0.5 + 1e-12  # every step
    assert s["failures"] == 0 and s["clamps"] == 0
    assert s["wheel_speed_violation"] <= 0.05  # rad/s: the command limit keeps the wheels at their limit


def test_wheel_speed_limit_switch(model):
    ref = trajectory.line(velocity=(2.4, 0.0))  # 48 rad/s on every wheel, beyond the 40 rad/s limit
    peaks = {}
    for on in (True, False):
        res = simulate(CascadedPI(model, limit_wheel_speed=on), ref, np.zeros(6), duration=2.0, dt=0.05)
        peaks[on] = float(np.max(np.abs(res.wheel_speeds_u)))
    assert peaks[True] <= 40.0 + 0.05
    assert peaks[False] > 45.0


@pytest.mark.parametrize(
    "plant",
    [MecanumModel(variant="rigid_body"), MecanumModel(RobotParams(mass=12.0, inertia=0.5, viscous_friction=3.0))],
    ids=["rigid_body", "heavier"],
)
def test_model_mismatch(model, plant):
    """The integrators absorb a plant that differs from the controller's model."""
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    for pose_integral in (False, True):
        res = simulate(CascadedPI(model, pose_integral=pose_integral), ref, x0, 10.0, plant=plant)
        assert metrics.position_rmse(res) < 0.1
        assert metrics.position_rmse(res, 5.0) < 1e-3
