"""Property-based tests (hypothesis): kinematics identities, finite model outputs, sampling
consistency, and a CSV parser that fails only with ValueError."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mecanum_mpc import MecanumModel, RobotParams, kinematics, trajectory

finite = st.floats(min_value=-50, max_value=50, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=1e-2, max_value=10, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-20, max_value=20, allow_nan=False, allow_infinity=False)
quick = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@quick
@given(R=positive, L=positive, v=st.tuples(finite, finite, finite))
def test_direct_inverts_inverse_kinematics(R, L, v):
    p = RobotParams(wheel_radius=R, half_length=L)
    J = kinematics.inverse_kinematics_matrix(p)
    D = kinematics.direct_kinematics_matrix(p)
    np.testing.assert_allclose(D @ (J @ np.array(v)), v, rtol=1e-9, atol=1e-9 * (1 + np.abs(v).max()))


@quick
@given(
    R=positive,
    gammas=st.lists(st.floats(min_value=-1.2, max_value=1.2), min_size=4, max_size=4),
    xy=st.lists(st.floats(min_value=-1, max_value=1), min_size=8, max_size=8),
    v=st.tuples(finite, finite, finite),
)
def test_each_row_is_the_single_wheel_relation(R, gammas, xy, v):
    positions = [(xy[2 * i], xy[2 * i + 1]) for i in range(4)]
    J = kinematics.inverse_kinematics_from_wheels(R, gammas, positions)
    for i, ((x, y), g) in enumerate(zip(positions, gammas)):
        vix, viy = v[0] - v[2] * y, v[1] + v[2] * x
        expected = (vix + viy * math.tan(g)) / R
        assert J[i] @ np.array(v) == pytest.approx(expected, rel=1e-9, abs=1e-9 * (1 + abs(expected)))


@quick
@given(R=positive, L=positive, v=st.tuples(finite, finite, finite), T=st.lists(finite, min_size=4, max_size=4))
def test_power_consistent_mapping_balances_power(R, L, v, T):
    p = RobotParams(wheel_radius=R, half_length=L, torque_mapping="power_consistent")
    J, B = kinematics.inverse_kinematics_matrix(p), kinematics.torque_to_wrench_matrix(p)
    wheel = np.array(T) @ (J @ np.array(v))
    body = (B @ np.array(T)) @ np.array(v)
    assert wheel == pytest.approx(body, rel=1e-9, abs=1e-9 * (1 + abs(wheel)))


@quick
@given(theta=angle, v=st.tuples(finite, finite, finite))
def test_rotation_round_trip_preserves_norm(theta, v):
    g = kinematics.local_to_global(theta, np.array(v))
    assert np.hypot(g[0], g[1]) == pytest.approx(np.hypot(v[0], v[1]), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(kinematics.global_to_local(theta, g), v, atol=1e-10)


_MODELS = {v: MecanumModel(variant=v) for v in ("seed", "rigid_body")}
_STEPS = {v: m.discretize(0.05) for v, m in _MODELS.items()}


@quick
@given(
    variant=st.sampled_from(["seed", "rigid_body"]),
    x=st.lists(st.floats(min_value=-100, max_value=100), min_size=6, max_size=6),
    u=st.lists(st.floats(min_value=-0.5, max_value=0.5), min_size=4, max_size=4),
)
def test_model_outputs_are_finite_for_bounded_inputs(variant, x, u):
    model = _MODELS[variant]
    assert np.all(np.isfinite(np.asarray(model.dynamics(x, u))))
    assert np.all(np.isfinite(np.asarray(_STEPS[variant](x, u))))
    assert np.all(np.isfinite(np.asarray(model.wheel_speeds(x))))


_TRAJECTORIES = {
    "lemniscate": trajectory.lemniscate(),
    "circle": trajectory.circle(),
    "square": trajectory.square(),
    "s_curve": trajectory.s_curve(),
    "line": trajectory.line(yaw_rate=0.3),
}


@quick
@given(name=st.sampled_from(sorted(_TRAJECTORIES)), t=st.lists(st.floats(min_value=-5, max_value=60), min_size=1, max_size=8))
def test_sampling_is_consistent(name, t):
    traj = _TRAJECTORIES[name]
    batch = traj.sample(np.array(t))
    assert batch.pose.shape == (len(t), 3) and batch.state.shape == (len(t), 6)
    for i, ti in enumerate(t):
        one = traj.sample(ti)
        np.testing.assert_allclose(one.pose, batch.pose[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one.velocity_body, batch.velocity_body[i], rtol=1e-12, atol=1e-12)
        # the body velocity is the global one seen from the reference heading
        np.testing.assert_allclose(kinematics.local_to_global(one.pose[2], one.velocity_body), one.velocity_global, atol=1e-9)
    assert np.all(np.isfinite(batch.state)) and np.all(np.isfinite(batch.acceleration_global))


@quick
@given(t0=st.floats(min_value=0, max_value=30), dt=st.floats(min_value=1e-3, max_value=0.5), n=st.integers(1, 30))
def test_window_equals_sampling_the_grid(t0, dt, n):
    traj = _TRAJECTORIES["lemniscate"]
    w = traj.window(t0, dt, n)
    np.testing.assert_allclose(w.state, traj.sample(t0 + dt * np.arange(n)).state, rtol=1e-12, atol=1e-12)


cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**12), 10**12).map(str),
    st.text(alphabet="0123456789.-+eEnaif x,", max_size=8),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(
    header=st.lists(st.sampled_from(["t", "x", "y", "theta", "vx", "vy", "omega", "z", "T"]), min_size=0, max_size=8),
    rows=st.lists(st.lists(cell, min_size=0, max_size=8), min_size=0, max_size=8),
    raw=st.binary(max_size=40),
    use_raw=st.booleans(),
)
def test_csv_parser_fails_only_with_value_error(tmp_path_factory, header, rows, raw, use_raw):
    path = tmp_path_factory.mktemp("csv") / "f.csv"
    if use_raw:
        path.write_bytes(raw)
    else:
        path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    try:
        traj = trajectory.from_csv(path)
    except ValueError:
        return
    # whatever parses must sample to finite values
    s = traj.sample(np.linspace(traj.t_start - 1, traj.t_end + 1, 7))
    assert np.all(np.isfinite(s.state))


@quick
@given(t=st.lists(st.floats(min_value=0, max_value=100), min_size=4, max_size=12, unique=True))
def test_valid_csv_round_trips(tmp_path_factory, t):
    t = np.sort(np.array(t))
    assume(np.min(np.diff(t)) > 1e-3)
    path = tmp_path_factory.mktemp("csv") / "ok.csv"
    path.write_text("t,x,y,theta\n" + "\n".join(f"{a!r},{math.sin(a)!r},{math.cos(a)!r},{0.1 * a!r}" for a in t.tolist()) + "\n")
    traj = trajectory.from_csv(path)
    np.testing.assert_allclose(traj.sample(t).pose[:, 0], np.sin(t), atol=1e-9)
