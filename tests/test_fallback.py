"""What a control step does when it cannot do its job: the braking input against the analytic solution of the
seed model's velocity dynamics, the fallback order (shifted plan, then brake), OSQP's inaccurate solutions as a
status of their own, and which exceptions are failed steps and which propagate (docs/limits.md)."""

import logging
import math
from types import SimpleNamespace

import numpy as np
import pytest

from mecanum_mpc import CascadedPI, MecanumModel, RobotParams, kinematics, trajectory
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP

P = RobotParams()
DT = 0.05
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def ocp():
    return TrackingOCP(MecanumModel(P), horizon=10, dt=DT)


@pytest.fixture(scope="module")
def ctrl(ocp):
    return NMPC(ocp, "rti")


def _velocity_after(params, v0, u, dt):
    """Oracle: the seed model's body velocities after dt under the held torques u, solved in closed form.

    With the wrench W = B u (the document's torque mapping) each velocity obeys m v' = -c v + W, so
    v(dt) = v0 exp(-c dt / m) + (W / c) (1 - exp(-c dt / m))."""
    W = kinematics.torque_to_wrench_matrix(params) @ u
    m = np.array([params.mass, params.mass, params.inertia])
    c = np.array([params.viscous_friction, params.viscous_friction, params.rotational_friction])
    decay = np.exp(-c * dt / m)
    return v0 * decay + W / c * (1.0 - decay)


@pytest.mark.parametrize("v0", [[0.05, -0.02, 0.1], [-0.01, 0.03, -0.2], [0.0, 0.0, 0.0]])
def test_the_brake_stops_the_seed_model_in_one_period(ctrl, v0):
    x = np.concatenate([[1.0, -2.0, 0.7], v0])
    u = ctrl.braking_input(x)
    assert np.max(np.abs(u)) < P.torque_max  # small speeds: not scaled
    # RK4 (one step of 50 ms) against the exact exponential: agreement to 1e-9 of the speeds
    np.testing.assert_allclose(_velocity_after(P, np.array(v0), u, DT), 0.0, atol=1e-9 * (1 + np.abs(v0).max()))
    # the least-norm torques: nothing along the mapping's null direction [1, 1, -1, -1]
    assert abs(u @ np.array([1.0, 1.0, -1.0, -1.0])) <= 1e-12


def test_a_saturated_brake_keeps_its_direction_and_takes_energy_out(ctrl):
    ctrl_big = ctrl
    v0 = np.array([1.5, -0.8, 3.0])  # far beyond what 0.5 N m stops in one period
    x = np.concatenate([[0.0, 0.0, 0.0], v0])
    u = ctrl_big.braking_input(x)
    assert math.isclose(np.max(np.abs(u)), P.torque_max, rel_tol=1e-12)
    # the wrench opposes every velocity component, so the kinetic energy falls (beyond what friction takes)
    W = kinematics.torque_to_wrench_matrix(P) @ u
    assert np.all(W * v0 < 0)
    m = np.array([P.mass, P.mass, P.inertia])
    coast = _velocity_after(P, v0, np.zeros(4), DT)
    braked = _velocity_after(P, v0, u, DT)
    assert np.sum(m * braked**2) < np.sum(m * coast**2) < np.sum(m * v0**2)
    # held step after step (re-computed from each state), it brings every wheel to rest within the torque limit
    v = v0.copy()
    for _ in range(400):
        v = _velocity_after(P, v, ctrl_big.braking_input(np.concatenate([[0.0, 0.0, 0.0], v])), DT)
    wheels = kinematics.inverse_kinematics_matrix(P) @ v
    assert np.max(np.abs(wheels)) < 1e-9


def test_no_brake_from_a_state_it_cannot_trust(ctrl):
    for bad in ([np.nan, 0, 0, 1, 0, 0], [0, 0, 0, 1e300, 0, 0], [2e6, 0, 0, 1, 0, 0]):
        np.testing.assert_array_equal(ctrl.braking_input(np.array(bad, dtype=float)), np.zeros(4))


class _Vanishing:
    """The lemniscate until t_bad, a non-finite reference after it (a failed step with a plausible measurement)."""

    def __init__(self, t_bad):
        self.inner = trajectory.lemniscate()
        self.t_bad = t_bad

    def sample(self, t):
        s = self.inner.sample(t)
        state = np.array(s.state, dtype=float)
        if np.min(np.atleast_1d(t)) >= self.t_bad:
            state[:] = np.nan
        return SimpleNamespace(state=state)


def test_the_fallback_is_the_plan_then_the_brake(ocp, ctrl):
    ref = _Vanishing(t_bad=0.05)
    ctrl.reset(X0)
    assert ctrl.step(0.0, X0, ref).info.success
    plan = ctrl.solution.u.copy()
    x = np.array([0.31, -0.29, 0.21, 0.05, 0.02, -0.1])
    for j in range(1, ocp.horizon + 3):
        out = ctrl.step(DT * j, x, ref)
        assert not out.info.success and out.info.fallback and "not finite" in out.info.status
        expected = np.clip(plan[j], -P.torque_max, P.torque_max) if j < ocp.horizon else ctrl.braking_input(x)
        np.testing.assert_allclose(out.u, expected, atol=1e-12)
    np.testing.assert_allclose(_velocity_after(P, x[3:], out.u, DT), 0.0, atol=1e-9)


def test_osqp_solved_inaccurate_is_a_status_of_its_own():
    # the default problem (N = 20), cold, from 1 m off the path at 2.4 m/s (48 rad/s on every wheel; the limit is
    # 40): OSQP stops at its max_iter with only the looser tolerances met -- not a success; with no plan yet the
    # step brakes. With twice the iterations it converges: the status was OSQP's, not ours
    x0 = np.array([1.0, 0.0, 0.0, 2.4, 0.0, 0.0])
    outs = {}
    for settings, status in (({"max_iter": 20000}, "solved"), ({}, "solved inaccurate")):
        ctrl = NMPC(TrackingOCP(MecanumModel(P)), "rti", osqp_settings=settings)
        ctrl.reset(x0)
        outs[status] = ctrl.step(0.0, x0, trajectory.lemniscate())
        assert outs[status].info.status == status
    out = outs["solved inaccurate"]
    assert outs["solved"].info.success and not out.info.success and out.info.fallback
    np.testing.assert_allclose(out.u, np.full(4, -P.torque_max), rtol=1e-12)


# -- exceptions in a step -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("error", [TypeError, AttributeError, IndexError, KeyError, ValueError])
def test_a_programming_error_in_the_nmpc_step_propagates(ctrl, monkeypatch, error):
    ctrl.reset(X0)

    def broken(*args, **kwargs):
        raise error("a bug")

    monkeypatch.setattr(ctrl._backend, "solve", broken)
    with pytest.raises(error, match="a bug"):
        ctrl.step(0.0, X0, trajectory.lemniscate())


@pytest.mark.parametrize("error", [RuntimeError, FloatingPointError, np.linalg.LinAlgError])
def test_a_solver_failure_is_a_failed_step_logged_with_its_traceback(ctrl, monkeypatch, caplog, error):
    ctrl.reset(X0)

    def broken(*args, **kwargs):
        raise error("numerics")

    monkeypatch.setattr(ctrl._backend, "solve", broken)
    with caplog.at_level(logging.WARNING, logger="mecanum_mpc"):
        out = ctrl.step(0.0, X0, trajectory.lemniscate())
    assert not out.info.success and out.info.fallback and "numerics" in out.info.status
    np.testing.assert_allclose(out.u, ctrl.braking_input(X0))  # no plan yet: brake (from rest: zero)
    records = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert records and records[0].exc_info is not None and records[0].exc_info[0] is error


class _Raising:
    def __init__(self, error):
        self.error = error

    def sample(self, t):
        raise self.error("inside the reference")


def test_the_pi_step_follows_the_same_rule(caplog):
    pi = CascadedPI(MecanumModel(P))
    pi.reset(X0)
    with pytest.raises(TypeError):
        pi.step(0.0, X0, _Raising(TypeError))
    with caplog.at_level(logging.WARNING, logger="mecanum_mpc"):
        out = pi.step(0.0, X0, _Raising(FloatingPointError))
    assert not out.info.success and out.info.fallback and np.all(out.u == 0.0)
    assert any(r.exc_info is not None for r in caplog.records)
