"""The online parameter estimator and the adaptive MPC: the regression against the model's own dynamics,
convergence to a plant it was not told, its bounds under adversarial input, and every backend adapting."""

import pickle
import shutil

import numpy as np
import pytest

from mecanum_mpc import (CascadedPI, MecanumModel, NMPC, ParameterEstimator, RobotParams, TrackingOCP, metrics,
                         simulate, sweep, trajectory)
from mecanum_mpc.control.base import ControlOutput, StepInfo
from mecanum_mpc.control.nmpc import Adaptive
from mecanum_mpc.control.nmpc.estimator import ESTIMATED, _regression, resolve_estimator

NOMINAL = RobotParams()
MISMATCH = NOMINAL.replace(mass=NOMINAL.mass * 1.3, inertia=NOMINAL.inertia * 0.8)
X0 = np.array([0.3, -0.3, 0.2, 0.0, 0.0, 0.0])


def _physical(theta):
    return {"mass": 1 / theta[0], "viscous_friction": theta[1] / theta[0], "inertia": 1 / theta[2],
            "rotational_friction": theta[3] / theta[2]}


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
def test_the_velocity_dynamics_are_affine_in_theta(variant):
    # oracle: the model's own dynamics at the physical parameters of a random theta
    model = MecanumModel(NOMINAL, variant)
    regression = _regression(model)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=6), rng.uniform(-0.5, 0.5, 4)
        theta = rng.uniform(0.05, 3.0, 4)
        h = 0.1
        y, phi = (np.asarray(v) for v in regression(x, x, u, h))  # x_a = x_b: y = -h f0, Phi = h Phi(x)
        p = NOMINAL.replace(**_physical(theta)).to_vector()
        vdot = np.asarray(model.dynamics_parametric(x, u, p)).ravel()[3:6]
        np.testing.assert_allclose(-y.ravel() / h + phi @ theta / h, vdot, rtol=1e-12, atol=1e-12)


def _excited_run(plant_params, variant, seed=0, steps=400, dt=0.05, noise=None, level=1.0):
    """(states (steps + 1, 6), torques (steps, 4)) of the plant under random piecewise-constant torques."""
    F = MecanumModel(plant_params, variant).discretize(dt, steps=10)
    rng = np.random.default_rng(seed)
    x, xs, us = np.zeros(6), [np.zeros(6)], []
    u = np.zeros(4)
    for k in range(steps):
        if k % 4 == 0:
            u = level * rng.uniform(-0.5, 0.5, 4)
        x = np.asarray(F(x, u)).ravel()
        xs.append(x)
        us.append(u)
    xs = np.array(xs)
    if noise is not None:
        xs = xs + noise * rng.standard_normal(xs.shape)
    return xs, np.array(us)


def _feed(estimator, xs, us, dt=0.05):
    estimator.update(xs[0], np.zeros(4), dt)
    for k in range(1, xs.shape[0]):
        estimator.update(xs[k], us[k - 1], dt)


@pytest.mark.parametrize("variant, level, tolerance", [("seed", 1.0, 1e-4), ("rigid_body", 0.3, 5e-3)])
def test_converges_to_a_plant_it_was_not_told(variant, level, tolerance):
    # noise-free: the seed model's rows are exact (Tustin's factor); the rotating-frame terms of the rigid body
    # leave an error growing with (omega h)^2 (docs/identification.md); level 0.3 keeps |omega| h below 0.14 rad
    truth = RobotParams(mass=13.4, inertia=0.29, viscous_friction=1.6, rotational_friction=0.27)
    est = ParameterEstimator(MecanumModel(NOMINAL, variant))
    _feed(est, *_excited_run(truth, variant, level=level))
    for name in ESTIMATED:
        assert est.estimate[name] == pytest.approx(getattr(truth, name), rel=tolerance), name
    assert est.params.wheel_radius == NOMINAL.wheel_radius


def test_noisy_measurements_still_converge():
    truth = RobotParams(mass=8.0, inertia=0.5, viscous_friction=0.7, rotational_friction=0.3)
    est = ParameterEstimator(MecanumModel(NOMINAL), forgetting=1.0, noise_std=(0.03, 0.03, 0.07))
    xs, us = _excited_run(truth, "seed", seed=3, steps=2000, noise=np.array([0, 0, 0, 0.02, 0.02, 0.05]))
    _feed(est, xs, us)
    assert est.estimate["mass"] == pytest.approx(truth.mass, rel=0.03)
    assert est.estimate["inertia"] == pytest.approx(truth.inertia, rel=0.03)


def test_a_window_removes_the_closed_loop_bias_of_noise():
    # in closed loop the torques react to the measurement noise, which a one-period regression then mistakes
    # for the torques' effect (the mass comes out about 30 % low here); summed over a window of periods the noise
    # telescopes to the window's ends and the correlation is diluted
    noise = (0.005, 0.005, 0.005, 0.02, 0.02, 0.05)
    for seed in (0, 1):
        errors = {}
        for window in (1, 10):
            est = ParameterEstimator(MecanumModel(NOMINAL), window=window)
            simulate(NMPC(TrackingOCP(MecanumModel(NOMINAL)), estimator=est), trajectory.lemniscate(), X0,
                     duration=40.0, plant=MecanumModel(MISMATCH), noise_std=noise, seed=seed, keep_predictions=False)
            errors[window] = abs(est.estimate["mass"] / MISMATCH.mass - 1)
        assert errors[10] < 0.05 and errors[10] < errors[1], errors


def _inside(est):
    for name in ESTIMATED:
        value = est.estimate[name]
        assert np.isfinite(value) and est.low[name] <= value <= est.high[name], (name, value)
    assert np.all(np.isfinite(est.P)) and np.allclose(est.P, est.P.T)
    assert np.min(np.linalg.eigvalsh(est.P)) >= -1e-12
    assert np.all(np.diag(est.P) <= est.prior**2 + 1e-12)
    assert isinstance(est.params, RobotParams)  # positive and finite: its constructor validates


def test_adversarial_input_never_leaves_the_bounds():
    est = ParameterEstimator(MecanumModel(NOMINAL, "rigid_body"), bounds=(0.7, 1.5))
    rng = np.random.default_rng(7)
    xs, us = _excited_run(MISMATCH, "rigid_body", steps=300)
    kinds = []
    for k in range(3000):
        x, u, dt = xs[k % 300].copy(), us[k % 300].copy(), 0.05
        kind = rng.integers(8)
        if kind == 0:
            x[rng.integers(6)] = np.nan
        elif kind == 1:
            u[rng.integers(4)] = np.inf
        elif kind == 2:
            x[3 + rng.integers(3)] += rng.choice([-1, 1]) * 10.0 ** rng.uniform(2, 8)  # a spike
        elif kind == 3:
            x[3:6], u[:] = 0.0, 0.0  # at rest, no excitation
        elif kind == 4:
            dt = rng.choice([0.0, -0.05, np.nan, 1e6])
        elif kind == 5:
            x = rng.normal(scale=1e3, size=6)  # garbage
        est.update(x, u, dt)
        kinds.append(kind)
        _inside(est)
    assert est.rejected > 0 and est.clipped > 0 and est.updates > 0


def test_zero_excitation_changes_nothing():
    est = ParameterEstimator(MecanumModel(NOMINAL), forgetting=0.9)
    _feed(est, *_excited_run(MISMATCH, "seed", steps=100))
    x_rest = np.array([1.0, 2.0, 0.3, 0.0, 0.0, 0.0])
    for _ in range(est.window):  # the last window that moves
        est.update(x_rest, np.zeros(4), 0.05)
    rho, P, skipped = est.rho.copy(), est.P.copy(), est.skipped
    for _ in range(500):
        assert not est.update(x_rest, np.zeros(4), 0.05)
    np.testing.assert_array_equal(est.rho, rho)
    np.testing.assert_array_equal(est.P, P)  # no wind-up: nothing forgotten without information
    assert est.skipped - skipped == 3 * (500 // est.window)


@pytest.mark.parametrize("window", [1, 10])
def test_a_spike_moves_the_estimate_a_bounded_amount(window):
    xs, us = _excited_run(MISMATCH, "seed", steps=400)
    spiked = xs.copy()
    spiked[250, 3] += 50.0  # one velocity sample 50 m/s off
    gated = ParameterEstimator(MecanumModel(NOMINAL), window=window)
    ungated = ParameterEstimator(MecanumModel(NOMINAL), window=window, gate=1e12)
    _feed(gated, spiked, us)
    _feed(ungated, spiked, us)

    def worst(est):
        return max(abs(est.estimate[n] / getattr(MISMATCH, n) - 1) for n in ESTIMATED)

    # oracle for what the spike would do: the same estimator without the gate
    assert worst(gated) < 0.2 * worst(ungated), (worst(gated), worst(ungated))
    assert abs(gated.estimate["mass"] / MISMATCH.mass - 1) < 0.01
    assert gated.clipped >= 1


def test_a_missing_sample_starts_a_new_pair():
    est = ParameterEstimator(MecanumModel(NOMINAL), window=1)
    xs, us = _excited_run(MISMATCH, "seed", steps=6)
    assert not est.update(xs[0], np.zeros(4), 0.05)
    assert est.update(xs[1], us[0], 0.05)
    assert not est.update(np.full(6, np.nan), us[1], 0.05)
    assert not est.update(xs[3], us[2], 0.05)  # no previous sample: xs[3] only starts the next pair
    rho = est.rho.copy()
    assert est.update(xs[4], us[3], 0.05)
    assert not np.array_equal(est.rho, rho)
    est.reset()
    np.testing.assert_array_equal(est.rho, np.ones(4))
    assert est.params == NOMINAL


def test_bad_options_are_value_errors():
    model = MecanumModel(NOMINAL)
    with pytest.raises(ValueError, match="forgetting=0"):
        ParameterEstimator(model, forgetting=0)
    with pytest.raises(ValueError, match="bounds of mass"):
        ParameterEstimator(model, bounds={"mass": (11.0, 20.0)})
    with pytest.raises(ValueError, match="bounds key 'wheel_radius'"):
        ParameterEstimator(model, bounds={"wheel_radius": (0.01, 0.1)})
    with pytest.raises(ValueError, match="noise_std"):
        ParameterEstimator(model, noise_std=(0.1, 0.1))
    with pytest.raises(ValueError, match="estimator='kalman' is not one of"):
        resolve_estimator("kalman", model)
    other = ParameterEstimator(MecanumModel(NOMINAL.replace(wheel_radius=0.06)))
    with pytest.raises(ValueError, match="differs from the controller's"):
        NMPC(TrackingOCP(model), estimator=other)
    with pytest.raises(ValueError, match="no set_params"):
        Adaptive(CascadedPI(model))
    with pytest.raises(ValueError, match="estimator='ekf' is not one of"):
        sweep.Case(estimator="ekf")


# -- the adaptive MPC ---------------------------------------------------------------------------------------------
BACKENDS = [("rti", {}), ("rti", {"qp_solver": "hpipm"}), ("rti", {"qp_solver": "daqp"}), ("ipopt", {}),
            ("sqp", {}), ("fatrop", {})]


@pytest.mark.parametrize("solver, kw", BACKENDS, ids=[f"{s}-{k.get('qp_solver', '')}" for s, k in BACKENDS])
def test_every_backend_adapts(solver, kw):
    ctrl = NMPC(TrackingOCP(MecanumModel(NOMINAL)), solver=solver, estimator="rls", **kw)
    res = simulate(ctrl, trajectory.lemniscate(), X0, duration=4.0, plant=MecanumModel(MISMATCH),
                   keep_predictions=False)
    assert res.failures == 0
    assert ctrl.params == ctrl.estimator.params  # handed to the problem
    assert ctrl.params.mass == pytest.approx(MISMATCH.mass, rel=5e-3)
    assert ctrl.params.inertia == pytest.approx(MISMATCH.inertia, rel=5e-3)
    ctrl.reset(X0)
    assert ctrl.params == NOMINAL and ctrl.estimator.updates == 0


def test_a_bad_measurement_is_a_failed_step_and_the_estimate_stays():
    ctrl = NMPC(TrackingOCP(MecanumModel(NOMINAL)), estimator="rls")

    def hook(t, x):
        return np.full(6, np.nan) if 1.0 <= t < 1.2 else x

    res = simulate(ctrl, trajectory.lemniscate(), X0, duration=4.0, plant=MecanumModel(MISMATCH),
                   measurement=hook, keep_predictions=False)
    assert res.failures == 4 and ctrl.estimator.rejected == 4
    assert ctrl.params.mass == pytest.approx(MISMATCH.mass, rel=5e-3)


def _settled(ctrl, plant):
    res = simulate(ctrl, trajectory.lemniscate(), X0, duration=20.0, plant=MecanumModel(plant), keep_predictions=False)
    assert res.failures == 0
    return metrics.summarize(res)["rmse_position_settled"]


@pytest.fixture(scope="module")
def settled():
    """Settled position RMSE (t >= 5 s) on the lemniscate: the adaptive MPC on the nominal and on the mismatched
    plant (30 % heavier, 20 % less inertia), the fixed MPC and the PI on the mismatched one."""
    model = MecanumModel(NOMINAL)
    adaptive = NMPC(TrackingOCP(model), estimator="rls")
    return {"nominal": _settled(adaptive, NOMINAL), "mismatched": _settled(adaptive, MISMATCH),
            "fixed": _settled(NMPC(TrackingOCP(model)), MISMATCH), "pi": _settled(CascadedPI(model), MISMATCH)}


def test_adaptive_mpc_under_mismatch_settles_like_its_nominal(settled):
    assert settled["mismatched"] <= 3.0 * settled["nominal"], settled
    assert settled["mismatched"] < 0.1 * settled["fixed"], settled


def test_adaptive_mpc_under_mismatch_settles_below_the_pi(settled):
    # with the input reference the torque cost (u - u_ff)'R(u - u_ff) costs nothing once the parameters are
    # right; with u'Ru alone the MPC stays about 1e-5 m off even with the true parameters, above the PI's 1.6e-6 m
    assert settled["mismatched"] < settled["pi"], settled


class _Recorder:
    """Any controller with set_params, recording what it is handed (the wrapper's contract)."""

    def __init__(self, model):
        self.model, self.dt, self.handed = model, 0.05, []

    def set_params(self, params):
        self.handed.append(params)

    def reset(self, x0):
        pass

    def step(self, t, x, reference):
        return ControlOutput(np.full(4, 0.1), StepInfo(True, "ok"))


def test_adaptive_wrapper_hands_the_estimate_before_each_step():
    inner = _Recorder(MecanumModel(NOMINAL))
    wrapped = Adaptive(inner, ParameterEstimator(inner.model, window=1))
    xs, _ = _excited_run(MISMATCH, "seed", steps=5)
    wrapped.reset(xs[0])
    assert inner.handed == [NOMINAL]
    wrapped.step(0.0, xs[0], None)
    assert len(inner.handed) == 1  # the first sample only starts a pair
    wrapped.step(0.05, xs[1], None)
    assert inner.handed[-1] == wrapped.estimator.params and len(inner.handed) == 2
    assert wrapped.name.endswith("+rls")


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="needs a C compiler")
def test_generated_solver_adapts_like_the_python_rti(tmp_path):
    # oracle: the same wrapper around the Python RTI with DAQP, which solves the same QP exactly
    from mecanum_mpc import codegen

    ocp = TrackingOCP(MecanumModel(NOMINAL))
    codegen.generate(ocp, tmp_path / "solver")
    codegen.build(tmp_path / "solver")
    compiled = Adaptive(codegen.load(tmp_path / "solver"))
    python = Adaptive(NMPC(ocp, solver="rti", qp_solver="daqp"))
    ref, plant = trajectory.lemniscate(), MecanumModel(MISMATCH)
    rc = simulate(compiled, ref, X0, duration=5.0, plant=plant, keep_predictions=False)
    rp = simulate(python, ref, X0, duration=5.0, plant=plant, keep_predictions=False)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-6)
    assert compiled.inner.params.mass == pytest.approx(MISMATCH.mass, rel=5e-3)
    # and through the sweep's case description
    case = sweep.Case(solver=f"codegen:{tmp_path / 'solver'}", estimator="rls", duration=2.0)
    assert isinstance(sweep.build_controller(case), Adaptive)


def test_sweep_case_with_estimator_pickles_and_builds():
    case = sweep.Case(estimator="rls", plant_scale=(("mass", 1.3), ("inertia", 0.8)), duration=2.0)
    again = pickle.loads(pickle.dumps(case))
    assert again == case and again.describe()["estimator"] == "rls"
    ctrl = sweep.build_controller(again)
    assert isinstance(ctrl, NMPC) and ctrl.estimator is not None
    assert sweep.build_controller(sweep.Case(controller="pi", estimator="rls")) is sweep.build_controller(
        sweep.Case(controller="pi"))
