"""The closed-loop simulator and the Feedforward controller."""

import math

import numpy as np
import pytest

from mecanum_mpc import Feedforward, MecanumModel, RobotParams, metrics, simulate, trajectory
from mecanum_mpc.control.base import ControlOutput, StepInfo
from mecanum_mpc.sim import force_pulse


@pytest.fixture(scope="module")
def model():
    return MecanumModel()


@pytest.fixture(scope="module")
def lemniscate():
    return trajectory.lemniscate()


def test_feedforward_follows_the_lemniscate_on_the_nominal_plant(model, lemniscate):
    ff = Feedforward(model, dt=0.05)
    res = simulate(ff, lemniscate, lemniscate.sample(0.0).state, duration=20.0, dt=0.05)
    assert res.x.shape == (401, 6) and res.u.shape == (400, 4)
    assert np.max(metrics.position_errors(res)) < 1e-3
    assert np.max(np.abs(res.u)) <= model.params.torque_max
    assert res.failures == 0


def test_torque_sampled_at_the_interval_start_lags(model, lemniscate):
    # the same inverse dynamics evaluated at the start of each interval drifts by centimetres
    ff = Feedforward(model, dt=0.05, mode="instantaneous")
    res = simulate(ff, lemniscate, lemniscate.sample(0.0).state, duration=20.0)
    assert 0.02 < np.max(metrics.position_errors(res)) < 0.1


def test_rigid_body_plant_drifts_under_the_seed_feedforward(model, lemniscate):
    ff = Feedforward(model, dt=0.05)
    res = simulate(ff, lemniscate, lemniscate.sample(0.0).state, duration=20.0, plant=MecanumModel(variant="rigid_body"))
    assert np.max(metrics.position_errors(res)) > 0.1


class _Constant:
    """A controller applying constant torques, recording what it was given."""

    name = "constant"

    def __init__(self, model, u, dt):
        self.model, self.dt, self._u = model, dt, np.asarray(u, float)
        self.seen = []

    def reset(self, x0):
        self.seen.clear()

    def step(self, t, x, reference):
        self.seen.append((t, np.array(x)))
        return ControlOutput(self._u.copy(), StepInfo(True, "ok", 1, 1e-4 * (1 + len(self.seen) % 3)))


def test_zero_order_hold_and_recording_grid(model, lemniscate):
    u = np.array([0.3, 0.2, 0.1, -0.1])
    ctrl = _Constant(model, u, dt=0.01)
    x0 = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0])
    res = simulate(ctrl, lemniscate, x0, duration=1.0, dt=0.05, substeps=4)
    assert res.t.shape == (21,) and res.t_u.shape == (100,)
    np.testing.assert_allclose(res.t_u[:3], [0.0, 0.01, 0.02])
    # oracle: the discretized model stepped by hand with the same held torque
    F = model.discretize(0.01, steps=4)
    x = x0.copy()
    for j in range(100):
        if j % 5 == 0:
            np.testing.assert_allclose(res.x[j // 5], x, atol=1e-12)
        x = np.asarray(F(x, u)).ravel()
    np.testing.assert_allclose(res.x[-1], x, atol=1e-12)
    np.testing.assert_allclose(res.reference, lemniscate.sample(res.t).state)
    np.testing.assert_allclose(res.wheel_speeds[7], np.asarray(model.wheel_speeds(res.x[7])).ravel(), atol=1e-12)
    assert len(res.info) == 100 and res.info[0].status == "ok"


def test_record_period_must_be_a_multiple_of_the_control_period(model, lemniscate):
    with pytest.raises(ValueError, match="integer multiple of the control period"):
        simulate(_Constant(model, np.zeros(4), 0.03), lemniscate, np.zeros(6), duration=1.0, dt=0.05)


def test_bad_initial_state_is_rejected(model, lemniscate):
    with pytest.raises(ValueError, match="x0=.* must be finite"):
        simulate(Feedforward(model), lemniscate, [0, 0, math.nan, 0, 0, 0], duration=1.0)
    with pytest.raises(ValueError, match="x0 has 5 entries"):
        simulate(Feedforward(model), lemniscate, [0, 0, 0, 0, 0], duration=1.0)


def test_actuation_delay_shifts_the_applied_torque(model, lemniscate):
    ff = Feedforward(model, dt=0.05)
    res = simulate(ff, lemniscate, lemniscate.sample(0.0).state, duration=2.0, delay=0.1)
    np.testing.assert_array_equal(res.u_applied[:2], 0.0)
    np.testing.assert_array_equal(res.u_applied[2:], res.u[:-2])
    with pytest.raises(ValueError, match="delay=0.07"):
        simulate(ff, lemniscate, np.zeros(6), duration=1.0, delay=0.07)


def test_measurement_noise_is_seeded_and_reaches_only_the_controller(model, lemniscate):
    runs = []
    for seed in (1, 1, 2):
        ctrl = _Constant(model, np.zeros(4), 0.05)
        res = simulate(ctrl, lemniscate, np.zeros(6), duration=1.0, noise_std=0.01, seed=seed)
        runs.append(np.array([x for _, x in ctrl.seen]))
        np.testing.assert_array_equal(res.x, 0.0)  # zero torque from rest: the true state stays put
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])
    assert 0.005 < np.std(runs[0]) < 0.02


def test_force_pulse_moves_the_robot_in_the_global_frame(model, lemniscate):
    ctrl = _Constant(model, np.zeros(4), 0.05)
    x0 = np.array([0, 0, math.pi / 2, 0, 0, 0])
    res = simulate(ctrl, lemniscate, x0, duration=1.0, disturbance=force_pulse(0.0, 0.5, (10.0, 0.0, 0.0)))
    # 10 N on 10 kg for 0.5 s with friction b = 1: v(0.5) = 10 (1 - exp(-0.05)); the push is global +x
    v_expected = 10.0 * (1 - math.exp(-0.1 * 0.5))
    k = int(round(0.5 / 0.05))
    np.testing.assert_allclose(res.x[k, 3:5], [0.0, -v_expected], atol=1e-9)  # body frame: -y
    assert res.x[k, 0] > 0 and abs(res.x[k, 1]) < 1e-9


def test_plant_parameters_may_differ_from_the_controller(model, lemniscate):
    ff = Feedforward(model, dt=0.05)
    heavy = MecanumModel(RobotParams(mass=13.0))
    res = simulate(ff, lemniscate, lemniscate.sample(0.0).state, duration=5.0, plant=heavy)
    assert np.max(metrics.position_errors(res)) > 0.01
    assert res.plant_variant == "seed" and res.controller == "feedforward" and res.trajectory == "lemniscate"


def test_measurement_hook_and_keep_predictions(model, lemniscate):
    class Predicting(_Constant):
        def step(self, t, x, reference):
            out = super().step(t, x, reference)
            return ControlOutput(out.u, StepInfo(True, "ok", x_pred=np.full((3, 6), t)))

    ctrl = Predicting(model, np.zeros(4), 0.05)
    res = simulate(ctrl, lemniscate, np.zeros(6), duration=0.5, measurement=lambda t, x: x + 1.0)
    np.testing.assert_array_equal(ctrl.seen[0][1], np.ones(6))
    assert res.info.x_pred.shape == (10, 3, 6)
    np.testing.assert_array_equal(res.info[4].x_pred, 0.2)
    res = simulate(ctrl, lemniscate, np.zeros(6), duration=0.5, keep_predictions=False)
    assert res.info.x_pred is None and res.info[4].x_pred is None


def test_delay_compensation_restores_the_undelayed_loop(model, lemniscate, reference_loop):
    from mecanum_mpc import NMPC, TrackingOCP
    from mecanum_mpc.control.base import DelayCompensation

    x0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])
    mpc = NMPC(TrackingOCP(model))
    undelayed = reference_loop("default")  # simulate(mpc, lemniscate, x0, duration=20.0), run once (tests/conftest.py)
    assert np.array_equal(undelayed.x[0], x0) and undelayed.t[-1] == 20.0
    base = metrics.summarize(undelayed)
    late = metrics.summarize(simulate(mpc, lemniscate, x0, duration=20.0, delay=0.05))
    comp = metrics.summarize(simulate(DelayCompensation(mpc, 0.05), lemniscate, x0, duration=20.0, delay=0.05))
    # uncompensated, a one-period delay costs three orders of magnitude of settled error and hits the limits
    assert late["rmse_position_settled"] > 100 * base["rmse_position_settled"]
    assert comp["rmse_position_settled"] < 2 * base["rmse_position_settled"]
    assert comp["wheel_speed_violation"] <= 1e-3 and comp["failures"] == 0
    with pytest.raises(ValueError, match="delay=0.03 s must be a non-negative integer multiple"):
        DelayCompensation(mpc, 0.03)


def test_delay_compensation_predicts_with_the_commands_in_flight(model, lemniscate):
    from mecanum_mpc.control.base import DelayCompensation

    inner = _Constant(model, np.array([0.2, 0.1, -0.1, 0.3]), 0.05)
    comp = DelayCompensation(inner, 0.1)
    comp.reset(np.zeros(6))
    x = np.array([0.0, 0.0, 0.1, 0.2, 0.0, 0.1])
    comp.step(0.0, x, lemniscate)
    comp.step(0.05, x, lemniscate)
    # oracle: two periods of the model under the two commands issued before
    F = model.discretize(0.05, steps=4)
    expected = np.asarray(F(F(x, inner._u), inner._u)).ravel()
    comp.step(0.1, x, lemniscate)
    t_seen, x_seen = inner.seen[-1]
    assert t_seen == pytest.approx(0.2)
    np.testing.assert_allclose(x_seen, expected, atol=1e-12)
