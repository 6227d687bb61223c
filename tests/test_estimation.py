"""The EKF against the model it is built on, against bad data, and in closed loops under the realistic sensor suite
(2048-count encoders at 500 Hz, a consumer gyro, a 20 Hz pose 60 ms late with 3 mm of noise)."""

import dataclasses
import functools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.stats import chi2

from mecanum_mpc import NMPC, CascadedPI, MecanumModel, TrackingOCP, metrics, simulate, trajectory
from mecanum_mpc.estimation import EKF, Estimator, make_estimator, nees
from mecanum_mpc.estimation.mhe import MHE
from mecanum_mpc.estimation.models import StateLayout, process_step
from mecanum_mpc.plants import SlipPlant
from mecanum_mpc.sensing import AppliedTorques, EncoderReading, GyroReading, PoseReading, realistic

DURATION = 7.0  # the settled metrics use t >= 5 s
MODEL = MecanumModel()
SENSORS = realistic(seed=0)
NEES_BAND = (chi2.ppf(0.025, 6), chi2.ppf(0.975, 6))  # one 6-dof NEES sample's 95 % interval


def nees_series(res, t_min=5.0):
    """The NEES e' C^-1 e of every control step with t >= t_min (the metric's samples), heading error wrapped."""
    k = res.t_u >= t_min - 1e-12
    e = res.x_true_u[k] - res.x_estimated[k]
    e[:, 2] = np.arctan2(np.sin(e[:, 2]), np.cos(e[:, 2]))
    return np.array([ej @ np.linalg.solve(cj, ej) for ej, cj in zip(e, res.estimate_covariance[k])])


def independent_samples(series):
    """How many independent samples a correlated series is worth: n / tau, tau = 1 + 2 sum rho_k, its integrated
    autocorrelation time (the autocorrelations summed up to the first that is not positive)."""
    x = np.asarray(series, float) - np.mean(series)
    n = x.shape[0]
    rho = np.correlate(x, x, "full")[n - 1:] / float(x @ x)
    tau = 1.0
    for r in rho[1:]:
        if r <= 0:
            break
        tau += 2.0 * r
    return n / tau


def honest_band(series, dim, level=0.95):
    """The ``level`` band of the mean of NEES samples of dimension ``dim`` for a consistent estimator: that of
    chi2(n dim) / n with n the independent samples (:func:`independent_samples`)."""
    n = independent_samples(series)
    return chi2.ppf((1 - level) / 2, n * dim) / n, chi2.ppf((1 + level) / 2, n * dim) / n, n


def normalized_errors(res, t_min=5.0):
    """Each state's mean normalized squared error e_i^2 / P_ii over the control steps with t >= t_min (6,)."""
    k = res.t_u >= t_min - 1e-12
    e = res.x_true_u[k] - res.x_estimated[k]
    e[:, 2] = np.arctan2(np.sin(e[:, 2]), np.cos(e[:, 2]))
    return np.mean(e**2 / np.array([np.diag(c) for c in res.estimate_covariance[k]]), axis=0)


@functools.cache
def _run(controller: str, **kind):
    """One closed loop on the nominal lemniscate through an EKF: (metrics, result, estimator)."""
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    sensors = SENSORS
    if kind.get("outliers"):
        sensors = SENSORS.replace(pose=dataclasses.replace(SENSORS.pose, outlier_rate=0.02, outlier_size=0.3))
    ekf_options = {"latency_aware": False, "gate": 1.0} if kind.get("on_arrival") else {}
    if kind.get("small_noise"):  # the process noise a hundred times smaller
        ekf_options = {"accel_noise": 2e-4, "yaw_accel_noise": 5e-4, "pose_noise": 1e-6, "wheel_noise": 1e-5}
    est = MHE(MODEL, sensors) if kind.get("mhe") else EKF(MODEL, sensors, **ekf_options)
    ctrl = NMPC(TrackingOCP(MODEL, horizon=20, dt=0.05), solver="rti") if controller == "mpc" else CascadedPI(MODEL)
    plant = SlipPlant(MODEL.params) if kind.get("slip") else None
    res = simulate(ctrl, ref, x0, duration=DURATION, sensors=sensors, estimator=est, plant=plant)
    return metrics.summarize(res), res, est


def test_the_process_is_the_controllers_rk4_step():
    layout = StateLayout(disturbance=True)
    z, u, h, z_next = process_step(MODEL, layout)
    f = ca.Function("f", [z, u, h], [z_next])
    rng = np.random.default_rng(0)
    zz = rng.normal(size=layout.nz)
    uu = rng.normal(scale=0.3, size=4)
    out = np.asarray(f(zz, uu, 0.01)).ravel()
    x_ref = np.asarray(MODEL.discretize(0.01, disturbance=True)(zz[:6], uu, zz[11:14])).ravel()
    np.testing.assert_allclose(out[:6], x_ref, atol=1e-12)
    np.testing.assert_allclose(out[6], zz[6])  # the bias is a random walk: constant in the mean
    np.testing.assert_allclose(out[11:14], zz[11:14])
    # the wheel angles integrate the wheel speeds: against a fine quadrature of J v along the RK4 path
    fine = MODEL.discretize(0.0001, disturbance=True)
    x, angle = zz[:6].copy(), np.zeros(4)
    for _ in range(100):
        w0 = np.asarray(MODEL.wheel_speeds(x)).ravel()
        x = np.asarray(fine(x, uu, zz[11:14])).ravel()
        angle += 0.0001 * (w0 + np.asarray(MODEL.wheel_speeds(x)).ravel()) / 2
    np.testing.assert_allclose(out[7:11] - zz[7:11], angle, atol=1e-9)


def test_the_ekf_fuses_better_than_the_pose_sensor_and_is_consistent():
    m, res, est = _run("mpc")
    assert m["estimation_rmse_position_settled"] < SENSORS.pose.noise[0]
    assert m["nees_dim"] == 6
    assert NEES_BAND[0] <= m["nees_mean"] <= NEES_BAND[1]
    lo, hi, n = honest_band(nees_series(res), 6)
    assert n >= 3 and m["nees_mean"] == pytest.approx(float(np.mean(nees_series(res))), rel=1e-9)
    assert m["nees_mean"] <= hi  # never overconfident
    assert est.rejected["outlier"] == 0 and sum(res.rejected.values()) == 0
    # the pose's normalized innovations: chi-squared(3), mean 3
    assert 2.5 < np.mean(est.nis["pose"]) < 3.5
    # the estimate's own x equals what the controller was given
    np.testing.assert_array_equal(res.x_estimated, res.x_measured)


def test_the_honest_band_counts_independent_samples():
    """Independent chi2(6) draws count about once each; each draw held for 5 samples counts once in 5; the band
    of the mean of n independent draws holds their mean about 95 % of the time (500 trials)."""
    rng = np.random.default_rng(0)
    iid = rng.chisquare(6, 2000)
    assert 0.85 * 2000 < independent_samples(iid) <= 2000
    assert independent_samples(np.repeat(iid[:400], 5)) == pytest.approx(400, rel=0.2)
    held = [lo <= m <= hi for m, (lo, hi, _) in ((s.mean(), honest_band(s, 6)) for s in rng.chisquare(6, (500, 40)))]
    assert 0.9 <= np.mean(held) <= 0.99


@pytest.mark.xfail(strict=True, reason="overcautious on the noise-free model plant: mean NEES 1.86 against the "
                   "honest band [3.2, 9.6] (seed 1: 3.3 against [4.1, 8.3]); a filter with process noise on a plant "
                   "without any is overcautious by a factor no noise level removes (docs/estimation.md, "
                   "'Consistency, honestly counted')")
def test_the_ekfs_mean_nees_lies_within_the_honest_band():
    """The issue's bound, honestly counted: the mean of the settled NEES within the 95 % band of chi2(n d)/n, n the
    independent samples (40 steps at 0.05 s with an integrated autocorrelation time of about 8 steps: about 5)."""
    m, res, _ = _run("mpc")
    lo, hi, _ = honest_band(nees_series(res), 6)
    assert lo <= m["nees_mean"] <= hi


def test_process_noise_a_plant_lacks_makes_a_kalman_filter_overcautious_by_a_fixed_factor():
    """A Kalman filter on a double integrator, its position measured every 10 ms, that assumes white acceleration
    noise of density qa on a plant that has none: its true error covariance (the Lyapunov equation of the filter's
    error driven by the measurement noise alone) over the covariance it reports is about 3/4 in position and 1/4
    in velocity, whatever qa (four decades)."""
    from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

    dt, r = 0.01, np.array([[1e-6]])
    A, H = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[1.0, 0.0]])
    ratios = []
    for qa in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        Q = qa**2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        P_prior = solve_discrete_are(A.T, H.T, Q, r)
        K = P_prior @ H.T / (H @ P_prior @ H.T + r)[0, 0]
        P = (np.eye(2) - K @ H) @ P_prior
        F = (np.eye(2) - K @ H) @ A
        true = solve_discrete_lyapunov(F, K @ r @ K.T)  # no process noise: the measurement noise alone
        ratios.append(np.diag(true) / np.diag(P))
    ratios = np.array(ratios)
    np.testing.assert_allclose(ratios, np.tile([0.75, 0.25], (5, 1)), atol=0.02)


def test_the_ekfs_overcaution_on_the_noise_free_plant_is_its_process_noise():
    """The EKF's velocities on the noise-free model plant: their normalized squared errors about the double
    integrator's 1/4, with the default process noise and with one a hundred times smaller alike."""
    for kind in ({}, {"small_noise": True}):
        _, res, _ = _run("mpc", **kind)
        velocities = normalized_errors(res)[3:6]
        assert 0.05 < np.mean(velocities) < 0.5, velocities
        lo, hi, _ = honest_band(nees_series(res), 6)
        assert np.mean(nees_series(res)) <= hi  # never overconfident


def _on_its_own_model(seed, duration=8.0, dt=0.001):
    """The EKF fed the realistic suite's readings of a robot that follows the EKF's own process model with its
    process noise realized (the RK4 step every dt, then white noise of the filter's densities on every state),
    driven by the lemniscate's feed-forward torques: the NEES samples of the updates at t >= 5 s and the states'
    mean normalized squared errors."""
    from mecanum_mpc import Feedforward

    sensors = realistic(seed=seed)
    est = EKF(MODEL, sensors)
    z_sym, u_sym, h_sym, z_next = process_step(MODEL, est.layout)
    step = ca.Function("step", [z_sym, u_sym, h_sym], [z_next])
    rng = np.random.default_rng(seed + 100)
    q, noise_std = sensors.encoders.quantum, np.sqrt(np.diag(est.constants()["Qc"]) * dt)
    ref, ff = trajectory.lemniscate(), Feedforward(MODEL, dt=0.05)
    z = np.concatenate([ref.sample(0.0).pose, np.zeros(3), [sensors.gyro.bias], rng.uniform(0.0, q, 4)])
    est.reset(z[:6])
    u = ff.step(0.0, z[:6], ref).u
    pending, late, samples, normalized = [AppliedTorques(0.0, u)], [], [], []
    for i in range(1, int(round(duration / dt)) + 1):
        z = np.asarray(step(z, u, dt)).ravel() + noise_std * rng.standard_normal(z.size)
        t = i * dt
        if i % 2 == 0:  # 500 Hz
            pending.append(EncoderReading(t, np.floor(z[7:11] / q).astype(np.int64)))
        if i % 5 == 0:  # 200 Hz
            pending.append(GyroReading(t, z[5] + z[6] + sensors.gyro.sample_std * rng.standard_normal()))
        if i % 50 == 0:  # 20 Hz, 60 ms late
            pose = z[0:3] + np.asarray(sensors.pose.noise) * rng.standard_normal(3)
            late.append(PoseReading(t, pose, t + sensors.pose.latency))
        if i % 5 == 0:  # the estimator updated every 5 ms
            arrived = [p for p in late if p.arrival <= t + 1e-9]
            late = [p for p in late if p.arrival > t + 1e-9]
            e = est.update(t, pending + arrived)
            if i % 50 == 0:
                u = ff.step(t, z[:6], ref).u
            pending = [AppliedTorques(t, u)]
            if t >= 5.0 - 1e-9:
                err = z[:6] - e.x
                err[2] = math.atan2(math.sin(err[2]), math.cos(err[2]))
                samples.append(float(err @ np.linalg.solve(e.covariance, err)))
                normalized.append(err**2 / np.diag(e.covariance))
    assert sum(est.rejected.values()) == est.rejected["outlier"] <= 2, est.rejected  # the gate: 1 pose in 1000
    return np.array(samples), np.mean(normalized, axis=0)


def test_on_a_robot_with_the_process_noise_it_assumes_the_ekfs_velocities_are_consistent():
    """The diagnosis of the overcaution above, on the filter itself: fed a robot that has the process noise it
    assumes, the same EKF with the same sensor models (quantized counts, gyro windows, late poses) is consistent
    in the velocities: their normalized squared errors are about 1 (0.8-1.06 over three seeds), against 0.13-0.29
    on the noise-free plant. Its mean NEES lies within one sample's 95 % interval."""
    samples, normalized = _on_its_own_model(seed=0)
    assert NEES_BAND[0] <= np.mean(samples) <= NEES_BAND[1]
    assert np.all((0.6 <= normalized[3:6]) & (normalized[3:6] <= 1.5)), normalized


def test_the_mpc_through_the_ekf_settles_within_twice_the_estimation_error():
    m, _, _ = _run("mpc")
    assert m["rmse_position_settled"] <= 2 * m["estimation_rmse_position_settled"]


@pytest.mark.slow
def test_the_pi_through_the_ekf_settles_within_twice_the_estimation_error():
    m, _, _ = _run("pi")
    assert m["estimation_rmse_position_settled"] < SENSORS.pose.noise[0]
    assert m["rmse_position_settled"] <= 2 * m["estimation_rmse_position_settled"]


def test_outliers_are_gated_and_grow_the_error_by_at_most_half():
    clean, _, _ = _run("mpc")
    m, res, est = _run("mpc", outliers=True)
    assert est.rejected["outlier"] >= 1
    assert m["estimation_rmse_position_settled"] <= 1.5 * clean["estimation_rmse_position_settled"]


def test_fusing_a_late_pose_at_its_time_beats_fusing_it_on_arrival():
    at_time, _, est = _run("mpc")
    assert est.rejected["outlier"] == 0  # the gate never acted: the same filter as the ungated one below
    on_arrival, _, _ = _run("mpc", on_arrival=True)
    ratio = on_arrival["estimation_rmse_position_settled"] / at_time["estimation_rmse_position_settled"]
    assert ratio > 10  # docs/estimation.md states the measured ratio


def test_on_the_slip_plant_the_slip_is_flagged_and_the_error_stays_within_three_times():
    clean, _, _ = _run("mpc")
    m, res, est = _run("mpc", slip=True)
    flagged = [t for t, _, slipping in est.slip_log if slipping]
    assert flagged and min(flagged) < 1.0  # the start's saturated torques exceed the grip
    none, _, no_slip_est = _run("mpc")
    assert not any(s for _, _, s in no_slip_est.slip_log)  # no false alarm without slip
    assert m["estimation_rmse_position_settled"] <= 3 * clean["estimation_rmse_position_settled"]
    assert res.plant_variant == "slip"


@pytest.mark.slow
def test_the_mhe_is_as_accurate_as_the_ekf_under_outliers():
    ekf, _, _ = _run("mpc", outliers=True)
    m, _, est = _run("mpc", outliers=True, mhe=True)
    assert est.solves >= 20 and est.failed_solves == 0
    assert m["estimation_rmse_position_settled"] < SENSORS.pose.noise[0]
    assert m["estimation_rmse_position_settled"] <= 1.25 * ekf["estimation_rmse_position_settled"]
    assert m["rmse_position_settled"] <= 2 * m["estimation_rmse_position_settled"]
    assert isinstance(est, Estimator)
    with pytest.raises(ValueError, match="estimator='ukf' is not one of: ekf, mhe"):
        make_estimator("ukf", MODEL, SENSORS)


def test_the_augmented_ekf_estimates_a_constant_wrench():
    from mecanum_mpc import Feedforward

    est = EKF(MODEL, SENSORS, disturbance=True)
    wrench = np.array([1.5, -1.0, 0.05])  # global frame, N, N, N m
    simulate(Feedforward(MODEL, dt=0.05), trajectory.line(), np.zeros(6), duration=4.0, sensors=SENSORS,
             estimator=est, disturbance=lambda t: wrench)
    e = est.update(4.0, [])
    assert np.all(np.abs(e.disturbance - wrench) <= [0.3, 0.3, 0.03]), e.disturbance
    assert np.all(np.abs(e.disturbance - wrench) <= 3 * np.sqrt(np.diag(e.P)[11:14]))


def _ekf():
    return EKF(MODEL, SENSORS)


def _assert_finite(estimate):
    assert np.all(np.isfinite(estimate.x)) and np.all(np.isfinite(estimate.covariance))


def test_bad_data_is_rejected_with_a_count_and_never_makes_a_nan():
    est = _ekf()
    est.reset(np.zeros(6))
    u = AppliedTorques(0.0, np.zeros(4))
    e = est.update(0.01, [u, EncoderReading(0.0, np.zeros(4, int)), EncoderReading(0.01, np.zeros(4, int)),
                          GyroReading(0.005, 0.0)])
    _assert_finite(e)
    assert sum(est.rejected.values()) == 0
    # non-monotone stamps, NaNs, a pose from the future, a wrong shape, an update back in time
    e = est.update(0.02, [EncoderReading(0.005, np.zeros(4, int)),          # older than the last encoder reading
                          GyroReading(0.015, math.nan),                     # NaN reading
                          PoseReading(math.nan, np.zeros(3), 0.02),         # NaN stamp
                          PoseReading(0.5, np.zeros(3), 0.5),               # from the future
                          PoseReading(0.015, np.array([0.0, math.inf, 0.0]), 0.02),
                          EncoderReading(0.02, np.zeros(3, int))])          # three wheels
    _assert_finite(e)
    assert est.rejected["non_monotone"] == 1 and est.rejected["non_finite"] == 3
    assert est.rejected["future"] == 1 and est.rejected["malformed"] == 1
    e = est.update(0.02, None)  # not even a list
    _assert_finite(e)
    assert est.rejected["malformed"] == 2
    before = est.rejected_total
    assert est.update(0.01, []) is e and est.rejected["non_monotone"] == 2
    # a pose older than the filter's history cannot be fused at its time
    est.update(2.0, [])
    est.update(2.01, [PoseReading(0.5, np.zeros(3), 2.01)])
    assert est.rejected["too_old"] == 1 and est.rejected_total == before + 2
    # a gap of seconds: the covariance grows, the next readings are fused, nothing is NaN
    e_gap = est.update(5.0, [EncoderReading(5.0, np.zeros(4, int)), GyroReading(5.0, 0.0),
                             PoseReading(4.95, np.array([0.001, 0.0, 0.0]), 5.0)])
    _assert_finite(e_gap)
    assert e_gap.covariance[0, 0] < 0.01**2 and est.rejected["outlier"] == 0


def test_estimators_follow_the_protocol_and_nees_is_the_quadratic_form():
    est = _ekf()
    assert isinstance(est, Estimator)
    e = est.update(0.0, [])
    err = np.array([0.01, -0.02, 0.03, 0.1, 0.0, -0.05])
    assert nees(e.x + err, e) == pytest.approx(float(err @ np.linalg.inv(e.covariance) @ err), rel=1e-9)
    with pytest.raises(ValueError, match="x0"):
        est.reset([0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="an estimator needs sensors"):
        simulate(CascadedPI(MODEL), trajectory.line(), np.zeros(6), duration=0.1, estimator=est)
    with pytest.raises(ValueError, match="the sensors' own noise applies"):
        simulate(CascadedPI(MODEL), trajectory.line(), np.zeros(6), duration=0.1, sensors=SENSORS, estimator=est,
                 noise_std=0.01)


def test_the_slip_states_turn_the_wheels_and_decay_as_the_rollers_regrip():
    """With slip states, a wheel at rest on a body at rest turns at its slip speed, which decays with the regrip
    time: against s(h) = s0 exp(-h / tau) and the angle s0 tau (1 - exp(-h / tau)), RK4's error at h / tau = 0.1."""
    layout = StateLayout(disturbance=False, slip=True)
    assert layout.nz == 15 and layout.names[11:] == ("s1", "s2", "s3", "s4")
    tau, h = 0.1, 0.01
    z, u, hh, z_next = process_step(MODEL, layout, regrip_time=tau)
    f = ca.Function("f", [z, u, hh], [z_next])
    s0 = np.array([2.0, -1.0, 0.5, 0.0])
    z0 = np.concatenate([np.zeros(11), s0])
    out = np.asarray(f(z0, np.zeros(4), h)).ravel()
    np.testing.assert_allclose(out[11:15], s0 * math.exp(-h / tau), rtol=1e-7)
    np.testing.assert_allclose(out[7:11], s0 * tau * (1 - math.exp(-h / tau)), rtol=2e-6, atol=1e-12)
    np.testing.assert_allclose(out[:6], 0.0, atol=1e-15)  # slip moves no body
    z, u, hh, z_next = process_step(MODEL, layout)  # no regrip: the slip is a random walk, constant in the mean
    out = np.asarray(ca.Function("g", [z, u, hh], [z_next])(z0, np.zeros(4), h)).ravel()
    np.testing.assert_allclose(out[11:15], s0)
    np.testing.assert_allclose(out[7:11], s0 * h, rtol=1e-12)


def test_the_slip_states_are_the_python_ekfs_alone():
    from mecanum_mpc.codegen.estimator import estimator_code

    with pytest.raises(ValueError, match="slip_states=True cannot be generated"):
        estimator_code(EKF(MODEL, SENSORS, slip_states=True), MODEL, 0.05)
    with pytest.raises(ValueError, match="the MHE has no slip states"):
        MHE(MODEL, SENSORS, slip_states=True)
    with pytest.raises(ValueError, match="regrip_time"):
        EKF(MODEL, SENSORS, slip_states=True, regrip_time=-1.0)


def test_with_slip_states_the_pis_ekf_on_the_slip_plant_is_no_longer_overconfident():
    """Without slip states it is (mean NEES 35 over this 7 s run): the encoders report slip as motion. With them
    its mean NEES stays below the honest band's top and its error falls (1.47 mm without, 0.91 mm with)."""
    model = MecanumModel()
    ref = trajectory.lemniscate()
    x0 = np.concatenate([ref.sample(0.0).pose + [0.3, -0.3, 0.2], np.zeros(3)])
    est = EKF(model, SENSORS, slip_states=True)
    res = simulate(CascadedPI(model), ref, x0, duration=DURATION, sensors=SENSORS, estimator=est,
                   plant=SlipPlant(model.params))
    m = metrics.summarize(res)
    lo, hi, _ = honest_band(nees_series(res), 6)
    assert m["nees_mean"] <= hi
    assert m["estimation_rmse_position_settled"] < 1.2e-3  # without slip states: 1.47 mm
    assert any(flagged for _, _, flagged in est.slip_log) and est.rejected["slip"] == 0  # flagged, and fused
