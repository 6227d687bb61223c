"""Time-optimal timing of a path (trajectory.time_optimal) against independent oracles: the model's inverse
dynamics evaluated on the returned trajectory, an analytic profile on a straight line, the best uniform time
scaling found by bisection, and IPOPT on the exact nonlinear program."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from mecanum_mpc import CascadedPI, MecanumModel, NMPC, RobotParams, TrackingOCP, metrics, simulate
from mecanum_mpc import kinematics
from mecanum_mpc import trajectory as tr
from mecanum_mpc.control.base import Feedforward
from mecanum_mpc.trajectory import timing
from mecanum_mpc.trajectory.path_dynamics import normalised_coefficients

#: The timing's torques and wheel speeds, checked on grids it did not see, stay within (1 - margin) of the limits
#: up to this fraction of them (the planner keeps 1e-5 of each limit in reserve for what its checks cannot see).
LIMIT_TOL = 1e-6

#: A path with straight segments and tight turns (0.25 m radius, the robot being 0.4 m across).
ZIGZAG = tr.rounded_polyline([[0, 0], [3, 0], [3, 1.5], [0.5, 1.5], [0.5, 3], [3, 3]], radius=0.25, spacing=0.05)


def limits_used(traj: tr.Trajectory, times: np.ndarray, variant: str = "seed",
                params: RobotParams = RobotParams()) -> tuple[float, float]:
    """Largest |torque| (N m) and |wheel speed| (rad/s) that make the model follow ``traj`` at ``times``.

    The torques are the least-norm ones of the model's velocity equations (``Feedforward`` in instantaneous mode)
    for the body acceleration typed here from the rotating frame: ``d/dt (Rot^T v_g) = Rot^T a_g +
    [omega vy, -omega vx, 0]``; the wheel speeds are ``J @ [vx, vy, omega]``.
    """
    model = MecanumModel(params, variant)
    sample = traj.sample(times)
    x = sample.state
    w = x[:, 5]
    target = kinematics.global_to_local(x[:, 2], sample.acceleration_global) + np.column_stack(
        [w * x[:, 4], -w * x[:, 3], np.zeros_like(w)])
    ff = Feedforward(model, mode="instantaneous").function.map(times.shape[0])
    u = np.asarray(ff(x.T, target.T)).T
    wheels = x[:, 3:6] @ kinematics.inverse_kinematics_matrix(params).T
    return float(np.max(np.abs(u))), float(np.max(np.abs(wheels)))


def fine_times(timed: tr.TimedPath, factor: int = 10) -> np.ndarray:
    """A uniform time grid with ``factor`` times as many points as the planner's grid, and the grid times."""
    grid = timed.timing.t
    return np.union1d(np.linspace(0.0, grid[-1], factor * grid.shape[0] + 1), grid)


# -- feasibility, checked independently of the planner ---------------------------------------------------------
@pytest.mark.parametrize("variant, margin", [("seed", 0.1), ("rigid_body", 0.1), ("seed", 0.3)])
def test_limits_hold_on_a_grid_ten_times_finer(variant: str, margin: float) -> None:
    p = RobotParams()
    timed = tr.time_optimal(ZIGZAG, p, variant=variant, margin=margin)
    torque, wheel = limits_used(timed, fine_times(timed), variant, p)
    assert torque <= (1 - margin) * p.torque_max * (1 + LIMIT_TOL)
    assert wheel <= (1 - margin) * p.wheel_speed_max * (1 + LIMIT_TOL)
    # and the timing is limit-bound, not slack: both limits are reached to within 0.1 %
    assert torque >= (1 - margin) * p.torque_max * 0.999
    assert wheel >= (1 - margin) * p.wheel_speed_max * 0.999
    assert timed.timing.fraction("torque") > 0.05 and timed.timing.fraction("wheel_speed") > 0.05


def test_limits_hold_for_another_robot_and_the_power_consistent_mapping() -> None:
    p = RobotParams(mass=14.0, inertia=0.7, viscous_friction=3.0, rotational_friction=0.5, torque_max=0.8,
                    wheel_speed_max=25.0, torque_mapping="power_consistent")
    timed = tr.time_optimal(ZIGZAG, p, variant="rigid_body", margin=0.15, grid=120)
    torque, wheel = limits_used(timed, fine_times(timed), "rigid_body", p)
    assert torque <= 0.85 * p.torque_max * (1 + LIMIT_TOL)
    assert wheel <= 0.85 * p.wheel_speed_max * (1 + LIMIT_TOL)
    assert torque >= 0.85 * p.torque_max * 0.999


@pytest.mark.parametrize("variant", ["seed", "rigid_body"])
def test_path_coefficients_give_the_feedforward_torques(variant: str) -> None:
    """alpha sddot + beta sdot^2 + gamma sdot equals the least-norm torques of the model (1e-9 N m) at random
    points of the path and random (sdot, sddot)."""
    p = RobotParams(torque_mapping="power_consistent") if variant == "rigid_body" else RobotParams()
    geometry = tr.path_geometry(ZIGZAG, "tangent", intervals=150)
    rng = np.random.default_rng(7)
    s = rng.uniform(0.0, geometry.length, 40)
    sd, sdd = rng.uniform(0.0, 2.0, 40), rng.uniform(-3.0, 3.0, 40)
    c = normalised_coefficients(geometry, s, p, variant, margin=0.0) * p.torque_max
    u_path = c[:, 0:4] * sdd[:, None] + c[:, 4:8] * (sd**2)[:, None] + c[:, 8:12] * sd[:, None]
    q, q1, q2, _ = geometry.evaluate(s)
    theta, v_global, a_global = q[:, 2], q1 * sd[:, None], q2 * (sd**2)[:, None] + q1 * sdd[:, None]
    body = kinematics.global_to_local(theta, v_global)
    w = body[:, 2]
    target = kinematics.global_to_local(theta, a_global) + np.column_stack([w * body[:, 1], -w * body[:, 0], 0 * w])
    ff = Feedforward(MecanumModel(p, variant), mode="instantaneous").function.map(40)
    u_ff = np.asarray(ff(np.column_stack([q, body]).T, target.T)).T
    np.testing.assert_allclose(u_path, u_ff, rtol=0, atol=1e-9)


# -- optimality ------------------------------------------------------------------------------------------------
def test_straight_line_follows_the_analytic_profile_with_friction() -> None:
    """On a straight line at heading 0 the four wheels share the force: accelerate at F = 4 (0.9 T_max) / R against
    friction b v, cruise at the wheel-speed limit v_max = 0.9 w_max R, brake at -F - b v. From M v dv/ds:
    s_acc(v) = M (-v/b - F/b^2 ln(1 - b v/F)), s_brake(v) = M (v/b - F/b^2 ln(1 + b v/F))."""
    p = RobotParams()
    length = 4.0
    timed = tr.time_optimal([[0.0, 0.0], [length, 0.0]], p)
    prof = timed.timing
    M, b = p.mass, p.viscous_friction
    F, v_max = 4 * 0.9 * p.torque_max / p.wheel_radius, 0.9 * p.wheel_speed_max * p.wheel_radius

    def s_acc(v: np.ndarray) -> np.ndarray:
        return M * (-v / b - F / b**2 * np.log(1 - b * v / F))

    def s_brake(v: np.ndarray) -> np.ndarray:
        return M * (v / b - F / b**2 * np.log(1 + b * v / F))

    def inverse(f, x: np.ndarray) -> np.ndarray:  # f increasing on [0, v_max]
        lo, hi = np.zeros_like(x), np.full_like(x, v_max)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = np.where(f(mid) <= x, mid, lo), np.where(f(mid) <= x, hi, mid)
        return lo

    s = prof.s
    v = np.minimum(np.minimum(inverse(s_acc, s), inverse(s_brake, length - s)), v_max)
    # grid of 200 points: constant sddot per 2 cm interval; 3e-3 m/s is 0.17 % of v_max
    np.testing.assert_allclose(prof.sdot, v, rtol=0, atol=3e-3)
    frictionless = np.minimum(np.sqrt(2 * F / M * np.minimum(s, length - s)), v_max)
    assert np.max(np.abs(frictionless - v)) > 0.02  # the test tells friction from none
    cruise = length - s_acc(v_max) - s_brake(v_max)
    duration = M / b * math.log(F / (F - b * v_max)) + M / b * math.log((F + b * v_max) / F) + cruise / v_max
    assert prof.duration == pytest.approx(duration, rel=1e-3)
    assert prof.fraction("wheel_speed") == pytest.approx(cruise / length, abs=2 * length / 199 / length)


def _uniformly_timed(geometry: tr.PathGeometry, duration: float) -> tr.Trajectory:
    """The path traversed with s(tau) = L (10 tau^3 - 15 tau^4 + 6 tau^5), tau = t / duration."""
    L, T = geometry.length, duration

    def law(t: np.ndarray) -> tuple[np.ndarray, ...]:
        u = np.clip(t / T, 0.0, 1.0)
        return (L * (10 * u**3 - 15 * u**4 + 6 * u**5), L / T * (30 * u**2 - 60 * u**3 + 30 * u**4),
                L / T**2 * (60 * u - 180 * u**2 + 120 * u**3), L / T**3 * (60 - 360 * u + 360 * u**2))

    def pose(t: np.ndarray) -> tuple[np.ndarray, ...]:
        s, v, a, j = law(t)
        q, q1, q2, q3 = geometry.evaluate(s)
        v, a, j = v[:, None], a[:, None], j[:, None]
        return q, q1 * v, q2 * v**2 + q1 * a, q3 * v**3 + 3 * q2 * v * a + q1 * j

    def path(t: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(x[:, :2] for x in pose(t))

    def heading(t: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(x[:, 2] for x in pose(t)[:3])

    return tr.Trajectory("uniform", path, heading, t_end=T)


def test_faster_than_the_best_uniform_time_scaling() -> None:
    """Baseline: the same path and limits with the fixed smooth profile s(tau) above, its duration bisected to the
    shortest with every torque and wheel speed within 0.9 of the limits on 4001 samples."""
    p = RobotParams()
    timed = tr.time_optimal(ZIGZAG, p)

    def feasible(T: float) -> bool:
        torque, wheel = limits_used(_uniformly_timed(timed.geometry, T), np.linspace(0.0, T, 4001))
        return torque <= 0.9 * p.torque_max and wheel <= 0.9 * p.wheel_speed_max

    lo, hi = timed.timing.duration, 10.0 * timed.timing.duration
    assert not feasible(lo) and feasible(hi)
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    assert timed.timing.duration <= 0.8 * hi, (timed.timing.duration, hi)


def test_as_fast_as_ipopt_on_the_exact_nonlinear_program() -> None:
    """IPOPT minimises the time sum 2 ds / (sdot_i + sdot_(i+1)) over the speeds sdot_i, friction exact
    (sdot = sqrt(b) at every constrained sub-point), the same constraints; the linear programs' fixed point must
    match its optimum (up to the planner's reserve of 1e-5 and its tightening, 1e-3 relative)."""
    grid, k = 60, timing.CONSTRAINED_SUBINTERVALS
    p = RobotParams()
    timed = tr.time_optimal(tr.s_curve(), p, grid=grid)
    geometry, n = timed.geometry, grid - 1
    ds = geometry.length / n
    sub = timed.timing.s[:-1, None] + np.linspace(0.0, 1.0, k + 1)[None, :] * ds
    c = normalised_coefficients(geometry, sub.ravel(), p, "seed", 0.1).reshape(n, k + 1, 13)
    w = ca.MX.sym("w", n - 1)
    speeds = ca.vertcat(0, w, 0)
    time_sum, rows = 0, []
    for i in range(n):
        b0, b1 = speeds[i] ** 2, speeds[i + 1] ** 2
        a = (b1 - b0) / (2 * ds)
        time_sum += 2 * ds / (speeds[i] + speeds[i + 1])
        for j, tau in enumerate(np.linspace(0.0, 1.0, k + 1)):
            b = (1 - tau) * b0 + tau * b1
            v = speeds[i] if j == 0 else (speeds[i + 1] if j == k else ca.sqrt(b))
            rows += [ca.DM(c[i, j, 0:4]) * a + ca.DM(c[i, j, 4:8]) * b + ca.DM(c[i, j, 8:12]) * v, c[i, j, 12] * b]
    g = ca.vertcat(*rows)
    lbg = np.tile(np.r_[-np.ones(4), -np.inf], n * (k + 1))
    solver = ca.nlpsol("exact", "ipopt", {"x": w, "f": time_sum, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10})
    sol = solver(x0=0.5 * timed.timing.sdot[1:-1], lbg=lbg, ubg=1.0, lbx=0.0)
    assert solver.stats()["success"]
    optimum = float(sol["f"])
    assert optimum * (1 - 1e-6) <= timed.timing.duration <= optimum * (1 + 1e-3)


# -- the trajectory contract -----------------------------------------------------------------------------------
def test_at_rest_at_both_ends_and_held_outside() -> None:
    timed = tr.time_optimal(ZIGZAG)
    T = timed.timing.duration
    assert timed.t_start == 0.0 and timed.t_end == T == timed.duration
    ends = timed.sample(np.array([-1.0, 0.0, T, T + 1.0]))
    np.testing.assert_array_equal(ends.velocity_global, 0.0)
    np.testing.assert_allclose(ends.pose[:2, :2], [ZIGZAG[0]] * 2, atol=1e-9)
    np.testing.assert_allclose(ends.pose[2:, :2], [ZIGZAG[-1]] * 2, atol=1e-9)
    np.testing.assert_array_equal(ends.acceleration_global[[0, 3]], 0.0)
    assert timed.timing.sdot[0] == timed.timing.sdot[-1] == 0.0
    assert np.all(timed.timing.sdot[1:-1] > 0.0)


def test_derivatives_are_consistent_and_the_heading_continuous() -> None:
    """Velocity = d(pose)/dt everywhere, acceleration = d(velocity)/dt away from the grid times (central
    differences, h = 1e-6 s: 1e-6 absolute); the tangent heading is atan2 of the velocity, unwrapped."""
    timed = tr.time_optimal(ZIGZAG)
    grid = timed.timing.t
    t = 0.5 * (grid[1:] + grid[:-1])  # mid-interval: no acceleration step within h
    h = 1e-6
    now, plus, minus = timed.sample(t), timed.sample(t + h), timed.sample(t - h)
    np.testing.assert_allclose(now.velocity_global, (plus.pose - minus.pose) / (2 * h), rtol=0, atol=1e-6)
    np.testing.assert_allclose(now.acceleration_global, (plus.velocity_global - minus.velocity_global) / (2 * h),
                               rtol=0, atol=1e-5)
    v = now.velocity_global
    wrapped = np.angle(np.exp(1j * (now.pose[:, 2] - np.arctan2(v[:, 1], v[:, 0]))))
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
    dense = timed.sample(np.linspace(0.0, timed.duration, 20001)).pose[:, 2]
    assert np.max(np.abs(np.diff(dense))) < 0.01  # continuous: no 2 pi jumps
    # the zigzag's five corners turn by +90, +90, -90, -90 degrees: net 0
    assert dense[-1] - dense[0] == pytest.approx(0.0, abs=1e-6)


def test_fixed_and_given_headings() -> None:
    fixed = tr.time_optimal(ZIGZAG, heading=0.7)
    np.testing.assert_allclose(fixed.sample(np.linspace(0, fixed.duration, 101)).pose[:, 2], 0.7, atol=1e-12)
    # a given heading column: from 0 to 3 pi (wrapped in the input), followed continuously
    theta = np.linspace(0.0, 3 * math.pi, ZIGZAG.shape[0])
    given = tr.time_optimal(np.column_stack([ZIGZAG, np.angle(np.exp(1j * theta))]), heading=None)
    th = given.sample(np.linspace(0.0, given.duration, 5001)).pose[:, 2]
    assert th[0] == pytest.approx(0.0, abs=1e-6) and th[-1] == pytest.approx(3 * math.pi, abs=1e-6)
    assert np.all(np.diff(th) > -1e-6)
    torque, wheel = limits_used(given, fine_times(given))
    assert torque <= 0.45 * (1 + LIMIT_TOL) and wheel <= 36.0 * (1 + LIMIT_TOL)


def test_retimes_the_geometry_of_a_trajectory() -> None:
    """The square (sharp corners, 20 s at 0.4 m/s) retimed keeping its heading: the same corners within the fit's
    deviation, feasible, and much faster; a trajectory without an end is refused."""
    square = tr.square()
    timed = tr.time_optimal(square, heading=None)
    assert timed.name == "square_time_optimal"
    assert timed.geometry.deviation < 0.01
    corners = np.array([[0, 0], [2, 0], [2, 2], [0, 2]])
    xy = timed.sample(np.linspace(0.0, timed.duration, 4001)).pose[:, :2]
    nearest = np.min(np.linalg.norm(xy[:, None, :] - corners[None, :, :], axis=2), axis=0)
    assert np.all(nearest < 0.01)
    torque, wheel = limits_used(timed, fine_times(timed))
    assert torque <= 0.45 * (1 + LIMIT_TOL) and wheel <= 36.0 * (1 + LIMIT_TOL)
    assert timed.duration < 0.5 * square.duration
    with pytest.raises(ValueError, match="neither a last time nor a period"):
        tr.time_optimal(tr.line())


def test_a_csv_path_gives_the_same_timing_as_its_points(tmp_path: Path) -> None:
    path = tmp_path / "zigzag.csv"
    path.write_text("X,y\n" + "\n".join(f"{float(x)!r},{float(y)!r}" for x, y in ZIGZAG) + "\n", encoding="utf-8")
    from_file, from_points = tr.time_optimal(path), tr.time_optimal(ZIGZAG)
    assert from_file.name == "zigzag_time_optimal"
    assert from_file.timing.duration == pytest.approx(from_points.timing.duration, rel=1e-12)


def test_repeated_points_are_dropped_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    doubled = np.insert(ZIGZAG, [10, 40, 40], ZIGZAG[[10, 40, 40]], axis=0)
    with caplog.at_level(logging.WARNING, logger="mecanum_mpc.trajectory.paths"):
        timed = tr.time_optimal(doubled)
    assert "repeats 3 consecutive point(s)" in caplog.text
    assert timed.timing.duration == pytest.approx(tr.time_optimal(ZIGZAG).timing.duration, rel=1e-12)


# -- bad input -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "path, kwargs, match",
    [
        ([[0.0, 0.0]], {}, "1 point"),
        ([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]], {}, "fewer than two distinct points"),
        ([[0.0, 0.0], [1.0, np.nan], [2.0, 0.0]], {}, "point 1 has a non-finite y"),
        ([[0.0, 0.0], [np.inf, 1.0]], {}, "point 1 has a non-finite x"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, np.nan]], {"heading": None}, "non-finite heading"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1]], {}, "contradicts the heading column"),
        ([[0.0, 0.0], [1.0, 0.0]], {"heading": None}, "has no heading column"),
        ([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], {"heading": None}, "turns on the spot"),
        ([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], {}, r"shape \(n, 2\) or \(n, 3\)"),
        ([0.0, 1.0, 2.0], {}, r"shape \(n, 2\) or \(n, 3\)"),
        ([["a", "b"], ["c", "d"]], {}, "must be points"),
        (ZIGZAG, {"heading": "north"}, "heading='north'"),
        (ZIGZAG, {"heading": float("nan")}, "heading=nan"),
        (ZIGZAG, {"margin": -0.1}, "margin=-0.1"),
        (ZIGZAG, {"margin": 1.0}, "margin=1.0"),
        (ZIGZAG, {"margin": float("nan")}, "margin=nan"),
        (ZIGZAG, {"margin": True}, "margin=True"),
        (ZIGZAG, {"grid": 2}, "grid=2"),
        (ZIGZAG, {"grid": 50.5}, "grid=50.5"),
        (ZIGZAG, {"grid": True}, "grid=True"),
        (ZIGZAG, {"variant": "rigid"}, "variant='rigid'"),
        (ZIGZAG, {"params": {"mass": 10.0}}, "must be a RobotParams"),
    ],
)
def test_bad_paths_and_options_raise_value_error(path: object, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        tr.time_optimal(path, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,x,y\n0,0,0\n1,1,0\n", "has a 't' column"),
        ("x,y\n0,0\n1,nan\n", "row 3, column 'y'.*not finite"),
        ("x,y,theta\n0,0,0\n1,0,inf\n", "row 3, column 'theta'.*not finite"),
        ("x,y\n0,0\n", "1 data row.*at least 2"),
        ("x\n0\n1\n", "missing column.*'y'"),
        ("x,y,speed\n0,0,1\n1,0,1\n", "unknown column.*'speed'"),
        ("", "empty file"),
    ],
)
def test_bad_csv_paths_raise_value_error(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=match):
        tr.time_optimal(path, heading=None if "theta" in text else "tangent")


# -- the test paths --------------------------------------------------------------------------------------------
def test_rounded_polyline_has_straight_segments_and_arcs_of_the_radius() -> None:
    pts = tr.rounded_polyline([[0, 0], [2, 0], [2, 2]], radius=0.5, spacing=0.01)
    np.testing.assert_allclose(pts[[0, -1]], [[0, 0], [2, 2]], atol=1e-12)
    assert np.max(np.hypot(*np.diff(pts, axis=0).T)) <= 0.01 + 1e-12
    on_arc = (pts[:, 0] > 1.5) & (pts[:, 1] < 0.5)
    np.testing.assert_allclose(np.hypot(pts[on_arc, 0] - 1.5, pts[on_arc, 1] - 0.5), 0.5, atol=1e-12)
    straight = pts[:, 0] <= 1.5
    np.testing.assert_allclose(pts[straight, 1], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="reverses at corner 1"):
        tr.rounded_polyline([[0, 0], [1, 0], [0, 0]], radius=0.1)


# -- closed loops on a planned path ----------------------------------------------------------------------------
@pytest.mark.slow
def test_the_mpc_and_the_pi_track_a_planned_path() -> None:
    """Same controllers, same plant (the nominal model), each started at rest on its reference.

    The planned timing uses 90 % of the torque, so what a controller leaves is its zero-order hold of a torque
    that changes fast. The default MPC (20 Hz, the input reference): no wheel-speed violation and no failure,
    its settled error below the one it has on the badly timed fast lemniscate (period 12 s) and a tenth of what
    the cost u'Ru leaves. At 100 Hz (N = 50) its settled error is within 5x of the 200 Hz PI's, which has no
    violation and settles below 1e-5 m."""
    model = MecanumModel()
    planned = tr.time_optimal(ZIGZAG)
    fast = tr.lemniscate(period=12.0)

    def run(controller: object, ref: tr.Trajectory, duration: float) -> dict:
        return metrics.summarize(simulate(controller, ref, ref.sample(0.0).state, duration=duration))

    mpc = NMPC(TrackingOCP(model), solver="rti")
    on_planned = run(mpc, planned, planned.duration + 2.0)
    assert on_planned["wheel_speed_violation"] == 0 and on_planned["failures"] == 0
    assert on_planned["rmse_position_settled"] < run(mpc, fast, 20.0)["rmse_position_settled"]
    plain = run(NMPC(TrackingOCP(model, input_reference="zero"), solver="rti"), planned, planned.duration + 2.0)
    assert on_planned["rmse_position_settled"] <= 0.1 * plain["rmse_position_settled"]
    pi = run(CascadedPI(model), planned, planned.duration + 2.0)
    assert pi["wheel_speed_violation"] == 0 and pi["rmse_position_settled"] < 1e-5
    quick = run(NMPC(TrackingOCP(model, horizon=50, dt=0.01), solver="rti"), planned, planned.duration + 2.0)
    assert quick["wheel_speed_violation"] == 0 and quick["failures"] == 0
    assert quick["rmse_position_settled"] <= 5 * pi["rmse_position_settled"], (quick, pi)
