"""Tests of mecanum_mpc.trajectory against independent oracles (formulas typed here, finite differences)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import trajectory as tr

H = 1e-5  # finite-difference step, s
# Central differences with h = 1e-5 have truncation error ~ h^2 f'''/6 ~ 1e-11 and round-off ~ 1e-16 |f| / h
# ~ 1e-10 for these trajectories; 1e-6 (absolute + relative) leaves a wide margin.
FD_TOL = 1e-6


def rot(theta: float) -> np.ndarray:
    """Rot(theta), typed from the document: [[c, -s], [s, c]]."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def csv_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def good_rows(n: int = 6) -> list[str]:
    return [f"{0.5 * k},{0.1 * k},{0.05 * k * k},{0.01 * k}" for k in range(n)]


# Smooth times of each builder: away from square corners (every 5 s) and waypoint knots.
SMOOTH_CASES = {
    "lemniscate": (tr.lemniscate(), np.linspace(-7.3, 43.1, 23)),
    "lemniscate_tangent": (tr.lemniscate(heading="tangent"), np.linspace(-7.3, 43.1, 23)),
    "lemniscate_fixed": (tr.lemniscate(amplitude=1.0, period=7.0, heading=0.3), np.linspace(0.1, 9.9, 9)),
    "circle": (tr.circle(), np.linspace(-3.1, 47.9, 17)),
    "circle_cw_centered": (tr.circle(radius=0.7, period=9.0, center=(1.0, -2.0), clockwise=True),
                           np.linspace(0.2, 19.5, 11)),
    "circle_fixed": (tr.circle(heading=0.4), np.linspace(0.2, 19.5, 7)),
    "line": (tr.line(start=(1.0, -0.5, 0.3), velocity=(0.3, -0.1), yaw_rate=0.2), np.linspace(-5.0, 30.0, 8)),
    "line_tangent": (tr.line(velocity=(-0.2, 0.1), heading="tangent"), np.linspace(0.0, 10.0, 5)),
    "square": (tr.square(), np.array([0.7, 2.5, 4.9 - 0.01, 5.3, 7.7, 11.1, 14.2, 16.0, 19.5])),
    "square_tangent": (tr.square(heading="tangent", laps=2), np.array([1.0, 6.0, 12.0, 18.0, 23.0, 39.0])),
    "waypoints": (tr.waypoints([0.0, 2.0, 5.0, 7.0], [[0, 0], [1, 0.5], [2, -0.5], [3, 0]]),
                  np.array([0.3, 1.0, 1.7, 3.5, 4.2, 6.0, 6.8])),
    "s_curve": (tr.s_curve(), None),  # times: midpoints of its knots, below
}


def s_curve_times() -> np.ndarray:
    traj = tr.s_curve()
    # knots: the spline's breakpoints, recovered through a second build here (same formula as the builder)
    k = np.arange(7.0)
    pts = np.column_stack([k * 4.0 / 6.0, 0.75 * np.sin(2 * np.pi * k / 6.0)])
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    knots = traj.t_end * d / d[-1]
    return np.concatenate([0.5 * (knots[:-1] + knots[1:]), 0.25 * knots[1:] + 0.75 * knots[:-1]])


def smooth_case(name: str) -> tuple[tr.Trajectory, np.ndarray]:
    traj, times = SMOOTH_CASES[name]
    return traj, (s_curve_times() if times is None else times)


def assert_fd(value: np.ndarray, fd: np.ndarray, what: str) -> None:
    np.testing.assert_allclose(value, fd, rtol=FD_TOL, atol=FD_TOL, err_msg=what)


# -- derivatives, frames, shapes -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(SMOOTH_CASES))
def test_derivatives_match_finite_differences(name: str) -> None:
    traj, t = smooth_case(name)
    s, plus, minus = traj.sample(t), traj.sample(t + H), traj.sample(t - H)
    assert_fd(s.velocity_global, (plus.pose - minus.pose) / (2 * H), f"{name}: velocity vs d(pose)/dt")
    assert_fd(s.acceleration_global, (plus.velocity_global - minus.velocity_global) / (2 * H),
              f"{name}: acceleration vs d(velocity)/dt")


@pytest.mark.parametrize("name", list(SMOOTH_CASES))
def test_velocity_body_is_rotated_global_velocity(name: str) -> None:
    traj, t = smooth_case(name)
    s = traj.sample(t)
    for k in range(t.shape[0]):
        theta = s.pose[k, 2]
        expected = rot(theta).T @ s.velocity_global[k, :2]
        np.testing.assert_allclose(s.velocity_body[k, :2], expected, rtol=0, atol=1e-14)
        assert s.velocity_body[k, 2] == s.velocity_global[k, 2]
    np.testing.assert_array_equal(s.state, np.column_stack([s.pose, s.velocity_body]))


@pytest.mark.parametrize("name", list(SMOOTH_CASES))
def test_shapes_and_array_rows_equal_scalar_samples(name: str) -> None:
    traj, t = smooth_case(name)
    t = np.concatenate([t, [-100.0, 1e4]])  # also far outside any finite span
    many = traj.sample(t)
    assert isinstance(many, tr.ReferenceSample)
    for field in ("pose", "velocity_global", "velocity_body", "acceleration_global"):
        assert getattr(many, field).shape == (t.shape[0], 3)
    assert many.state.shape == (t.shape[0], 6)
    for k, tk in enumerate(t):
        one = traj.sample(float(tk))
        assert one.t == tk
        assert one.pose.shape == one.velocity_global.shape == one.velocity_body.shape == (3,)
        assert one.acceleration_global.shape == (3,) and one.state.shape == (6,)
        for field in ("pose", "velocity_global", "velocity_body", "acceleration_global"):
            np.testing.assert_allclose(getattr(one, field), getattr(many, field)[k], rtol=0, atol=1e-13)


def test_window_samples_a_grid() -> None:
    traj = tr.lemniscate()
    w = traj.window(3.0, 0.05, 21)
    assert w.pose.shape == (21, 3)
    np.testing.assert_allclose(w.t, 3.0 + 0.05 * np.arange(21), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(w.pose, traj.sample(w.t).pose)
    with pytest.raises(ValueError, match="dt"):
        traj.window(0.0, 0.0, 5)
    with pytest.raises(ValueError, match="n=0"):
        traj.window(0.0, 0.1, 0)


def test_sample_rejects_non_finite_and_2d_times() -> None:
    traj = tr.circle()
    with pytest.raises(ValueError, match="finite"):
        traj.sample(float("nan"))
    with pytest.raises(ValueError, match="shape"):
        traj.sample(np.zeros((2, 2)))


# -- builders against their formulas ---------------------------------------------------------------------------
def test_lemniscate_is_the_reference_problem_and_periodic() -> None:
    traj = tr.lemniscate()
    a = 2 * math.pi / 20
    assert traj.name == "lemniscate" and traj.period == 20.0 and traj.t_end is None and traj.duration is None
    for t in (0.0, 1.3, 5.0, 7.7, 12.25, 19.9, -4.0):
        s = traj.sample(t)
        expected_pose = [2 * math.sin(a * t), math.sin(2 * a * t), 0.5 * math.sin(a * t)]
        expected_vel = [2 * a * math.cos(a * t), 2 * a * math.cos(2 * a * t), 0.5 * a * math.cos(a * t)]
        expected_acc = [-2 * a * a * math.sin(a * t), -4 * a * a * math.sin(2 * a * t), -0.5 * a * a * math.sin(a * t)]
        np.testing.assert_allclose(s.pose, expected_pose, rtol=0, atol=1e-14)
        np.testing.assert_allclose(s.velocity_global, expected_vel, rtol=0, atol=1e-14)
        np.testing.assert_allclose(s.acceleration_global, expected_acc, rtol=0, atol=1e-14)
        later = traj.sample(t + 20.0)
        np.testing.assert_allclose(later.pose, s.pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(later.velocity_global, s.velocity_global, rtol=0, atol=1e-12)


def test_lemniscate_tangent_heading_is_continuous_and_periodic() -> None:
    traj = tr.lemniscate(heading="tangent")
    t = np.linspace(0.0, 60.0, 6001)
    s = traj.sample(t)
    # the heading is the direction of travel ...
    np.testing.assert_allclose(np.cos(s.pose[:, 2]) * s.velocity_global[:, 1],
                               np.sin(s.pose[:, 2]) * s.velocity_global[:, 0], rtol=0, atol=1e-12)
    assert np.all(np.cos(s.pose[:, 2]) * s.velocity_global[:, 0] + np.sin(s.pose[:, 2]) * s.velocity_global[:, 1] > 0)
    # ... without 2 pi jumps, and it repeats every period (the figure eight has zero net winding)
    assert np.max(np.abs(np.diff(s.pose[:, 2]))) < 0.05
    np.testing.assert_allclose(traj.sample(t + 20.0).pose, s.pose, rtol=0, atol=1e-9)


def test_circle_geometry_and_tangent_spin() -> None:
    traj = tr.circle(radius=1.5, period=20.0)
    start = traj.sample(0.0)
    np.testing.assert_allclose(start.pose, [0.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(start.velocity_global[:2], [1.5 * 2 * math.pi / 20, 0.0], atol=1e-15)
    s = traj.sample(np.linspace(0, 20, 41))
    np.testing.assert_allclose(np.hypot(s.pose[:, 0], s.pose[:, 1] - 1.5), 1.5, rtol=0, atol=1e-14)
    # body velocity of a tangent-heading circle is pure forward speed
    np.testing.assert_allclose(s.velocity_body[:, 1], 0.0, atol=1e-14)
    np.testing.assert_allclose(s.velocity_body[:, 0], 1.5 * 2 * math.pi / 20, rtol=1e-14)
    assert traj.sample(60.0).pose[2] - traj.sample(0.0).pose[2] == pytest.approx(6 * math.pi, abs=1e-12)
    cw = tr.circle(clockwise=True)
    assert cw.sample(60.0).pose[2] - cw.sample(0.0).pose[2] == pytest.approx(-6 * math.pi, abs=1e-12)
    np.testing.assert_allclose(cw.sample(5.0).pose[:2], [1.0, -1.0], atol=1e-14)
    shifted = tr.circle(radius=1.0, center=(2.0, 3.0))
    np.testing.assert_allclose(shifted.sample(0.0).pose[:2], [2.0, 2.0], atol=1e-15)
    assert tr.circle(heading=0.4).sample(13.0).pose[2] == 0.4


def test_line_formulas() -> None:
    traj = tr.line(start=(1.0, 2.0, 0.5), velocity=(0.3, -0.4), yaw_rate=0.1)
    s = traj.sample(10.0)
    np.testing.assert_allclose(s.pose, [4.0, -2.0, 1.5], atol=1e-14)
    np.testing.assert_allclose(s.velocity_global, [0.3, -0.4, 0.1], atol=0)
    np.testing.assert_array_equal(s.acceleration_global, [0.0, 0.0, 0.0])
    assert traj.t_end is None and traj.name == "line"
    tangent = tr.line(velocity=(0.0, -0.2), heading="tangent")
    assert tangent.sample(3.0).pose[2] == pytest.approx(-math.pi / 2, abs=1e-15)
    assert tr.line(velocity=(0.0, 0.0), heading="tangent").sample(1.0).pose[2] == 0.0


def test_square_speed_rest_and_end_pose() -> None:
    traj = tr.square(side=2.0, speed=0.4)
    assert traj.t_start == 0.0 and traj.t_end == pytest.approx(20.0) and traj.duration == pytest.approx(20.0)
    between = np.array([0.5, 2.5, 4.5, 5.5, 9.0, 11.0, 14.9, 15.1, 19.5])
    s = traj.sample(between)
    np.testing.assert_allclose(np.hypot(s.velocity_global[:, 0], s.velocity_global[:, 1]), 0.4, rtol=1e-14)
    np.testing.assert_array_equal(s.acceleration_global, 0.0)
    np.testing.assert_allclose(traj.sample(2.5).pose, [1.0, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(traj.sample(7.5).pose, [2.0, 1.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(traj.sample(12.5).pose, [1.0, 2.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(traj.sample(17.5).pose, [0.0, 1.0, 0.0], atol=1e-14)
    for t in (20.0 + 1e-9, 21.0, 100.0, -1e-9, -3.0):
        rest = traj.sample(t)
        np.testing.assert_allclose(rest.pose, [0.0, 0.0, 0.0], atol=1e-12)  # origin: after a lap and before start
        np.testing.assert_array_equal(rest.velocity_global, 0.0)
        np.testing.assert_array_equal(rest.acceleration_global, 0.0)


def test_square_tangent_heading_turns_a_quarter_at_each_corner() -> None:
    traj = tr.square(heading="tangent", laps=2)
    t = np.array([2.5, 7.5, 12.5, 17.5, 22.5, 37.5])
    np.testing.assert_allclose(traj.sample(t).pose[:, 2], np.array([0, 1, 2, 3, 4, 7]) * math.pi / 2, atol=1e-14)
    s = traj.sample(t)
    np.testing.assert_allclose(s.velocity_body[:, :2], np.tile([0.4, 0.0], (6, 1)), atol=1e-14)
    np.testing.assert_allclose(traj.sample(45.0).pose, [0.0, 0.0, 7 * math.pi / 2], atol=1e-12)


def test_waypoints_pass_through_points_and_rest_at_ends() -> None:
    times = [1.0, 3.0, 4.0, 7.0]
    points = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.5], [3.0, -1.0]])
    traj = tr.waypoints(times, points)
    s = traj.sample(times)
    np.testing.assert_allclose(s.pose[:, :2], points, rtol=0, atol=1e-14)
    np.testing.assert_allclose(s.velocity_global[[0, -1], :2], 0.0, atol=1e-14)
    assert traj.t_start == 1.0 and traj.t_end == 7.0 and traj.name == "waypoints"
    # at rest, at the end poses, outside the span; the held heading is the limiting tangent
    before, after = traj.sample(0.0), traj.sample(9.0)
    np.testing.assert_allclose(before.pose, traj.sample(1.0).pose, atol=1e-14)
    np.testing.assert_allclose(after.pose, traj.sample(7.0).pose, atol=1e-14)
    assert np.all(before.velocity_global == 0) and np.all(after.acceleration_global == 0)
    near_start = traj.sample(1.0 + 1e-4).pose[2]
    assert before.pose[2] == pytest.approx(near_start, abs=1e-3)
    assert after.pose[2] == pytest.approx(traj.sample(7.0 - 1e-4).pose[2], abs=1e-3)


def test_waypoints_with_heading_column_and_two_points() -> None:
    # heading given wrapped: 3.0 -> -3.0 is a small step through pi, not a turn back
    traj = tr.waypoints([0.0, 1.0, 2.0], [[0, 0, 3.0], [1, 0, -3.0], [2, 0, -2.5]], name="mine")
    s = traj.sample([0.0, 1.0, 2.0])
    np.testing.assert_allclose(s.pose[:, 2], [3.0, 2 * math.pi - 3.0, 2 * math.pi - 2.5], atol=1e-14)
    np.testing.assert_allclose(s.velocity_global[[0, -1], 2], 0.0, atol=1e-14)
    assert traj.name == "mine"
    two = tr.waypoints([0.0, 2.0], [[0.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(two.sample(1.0).pose[:2], [0.5, 1.0], atol=1e-14)  # clamped cubic: symmetric
    np.testing.assert_allclose(two.sample(1.0).pose[2], math.atan2(2.0, 1.0), atol=1e-14)


def test_s_curve_preset() -> None:
    traj = tr.s_curve(length=4.0, width=1.5, duration=20.0)
    assert traj.name == "s_curve" and traj.t_start == 0.0 and traj.t_end == pytest.approx(20.0)
    np.testing.assert_allclose(traj.sample(0.0).pose[:2], [0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(traj.sample(20.0).pose[:2], [4.0, 0.0], atol=1e-12)
    s = traj.sample(np.linspace(0, 20, 401))
    assert np.all(np.diff(s.pose[:, 0]) >= 0)  # always moving forward along x
    assert s.pose[:, 1].max() > 0.5 and s.pose[:, 1].min() < -0.5  # bends left, then right
    assert np.max(np.abs(np.diff(s.pose[:, 2]))) < 0.1  # continuous tangent heading


def test_get_by_name() -> None:
    for name in tr.TRAJECTORY_NAMES:
        assert tr.get(name).name == name
    with pytest.raises(ValueError, match="figure8.*lemniscate, circle, square, line, s_curve"):
        tr.get("figure8")


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: tr.circle(radius=-1.0), "radius=-1.0"),
        (lambda: tr.circle(radius=float("nan")), "radius"),
        (lambda: tr.circle(period=0.0), "period=0.0"),
        (lambda: tr.circle(heading="forward"), "heading='forward'"),
        (lambda: tr.lemniscate(period=0.0), "period=0.0"),
        (lambda: tr.lemniscate(amplitude=-2.0), "amplitude=-2.0"),
        (lambda: tr.square(side=0.0), "side=0.0"),
        (lambda: tr.square(speed=-0.1), "speed=-0.1"),
        (lambda: tr.square(laps=0), "laps=0"),
        (lambda: tr.line(velocity=(1.0,)), "velocity"),
        (lambda: tr.line(heading="tangent", yaw_rate=0.3), "yaw_rate=0.3"),
        (lambda: tr.waypoints([0.0, 2.0, 1.0], [[0, 0], [1, 1], [2, 2]]), r"strictly increasing.*times\[2\]"),
        (lambda: tr.waypoints([0.0, 1.0, 1.0], [[0, 0], [1, 1], [2, 2]]), "strictly increasing"),
        (lambda: tr.waypoints([0.0], [[0, 0]]), "at least 2"),
        (lambda: tr.waypoints([0.0, 1.0], [[0, 0, 0, 0], [1, 1, 1, 1]]), "points must have shape"),
        (lambda: tr.waypoints([0.0, 1.0], [[0, 0, 0], [1, 1, 1]], heading=0.5), "conflicts"),
        (lambda: tr.s_curve(duration=0.0), "duration=0.0"),
    ],
)
def test_builders_reject_bad_arguments(build, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build()


# -- CSV --------------------------------------------------------------------------------------------------------
def test_csv_round_trip_with_velocities(tmp_path: Path) -> None:
    truth = tr.lemniscate()
    grid = np.linspace(0.0, 20.0, 401)  # 0.05 s
    path = tr.to_csv(truth, tmp_path / "lemni.csv", grid)
    assert path.read_text().splitlines()[0] == "t,x,y,theta,vx,vy,omega"
    loaded = tr.from_csv(path)
    assert loaded.name == "lemni" and loaded.t_start == 0.0 and loaded.t_end == 20.0
    # repr floats round-trip exactly; the spline reproduces its knot values up to round-off
    np.testing.assert_allclose(loaded.sample(grid).pose, truth.sample(grid).pose, rtol=0, atol=1e-14)
    t = np.linspace(0.5, 19.5, 377) + 0.0123  # between the knots
    a, b = loaded.sample(t), truth.sample(t)
    # cubic Hermite with exact slopes, knot spacing 0.05 s: position error ~ h^4 |f''''| / 384 < 1e-9,
    # velocity ~ h^3 |f''''| / 72 < 1e-7, acceleration (piecewise linear) ~ h^2 |f''''| / 12 < 1e-5
    np.testing.assert_allclose(a.pose, b.pose, rtol=0, atol=1e-8)
    np.testing.assert_allclose(a.velocity_global, b.velocity_global, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.acceleration_global, b.acceleration_global, rtol=0, atol=1e-4)
    np.testing.assert_allclose(a.velocity_body, b.velocity_body, rtol=0, atol=1e-6)
    # finite: at rest at the last pose beyond the last time, at the first pose before the first
    end = loaded.sample(25.0)
    np.testing.assert_allclose(end.pose, truth.sample(20.0).pose, atol=1e-12)
    np.testing.assert_array_equal(end.velocity_global, 0.0)
    np.testing.assert_array_equal(loaded.sample(-1.0).velocity_global, 0.0)


def test_csv_without_velocities_differentiates_the_spline(tmp_path: Path) -> None:
    truth = tr.lemniscate()
    grid = np.linspace(0.0, 20.0, 201)  # 0.1 s
    s = truth.sample(grid)
    lines = ["theta,t,y,x"] + [f"{th},{t},{y},{x}" for t, (x, y, th) in zip(grid.tolist(), s.pose.tolist())]  # any order
    loaded = tr.from_csv(csv_text(tmp_path / "poses.csv", "\n".join(lines) + "\n"))
    t = np.linspace(1.0, 19.0, 181) + 0.037
    a, b = loaded.sample(t), truth.sample(t)
    # not-a-knot cubic spline, h = 0.1 s: derivative error ~ h^3 |f''''| ~ 1e-5 in the interior
    np.testing.assert_allclose(a.pose, b.pose, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.velocity_global, b.velocity_global, rtol=0, atol=1e-4)
    np.testing.assert_allclose(a.acceleration_global, b.acceleration_global, rtol=0, atol=2e-3)


def test_csv_wrapped_theta_is_unwrapped(tmp_path: Path) -> None:
    grid = np.linspace(0.0, 20.0, 201)
    theta_true = 0.3 + 1.3 * grid  # a bit over four turns
    wrapped = np.angle(np.exp(1j * theta_true))  # in (-pi, pi]
    assert np.max(np.abs(np.diff(wrapped))) > 6.0  # really wrapped
    lines = ["t,x,y,theta"] + [f"{t},{0.1 * t},0.0,{th}" for t, th in zip(grid.tolist(), wrapped.tolist())]
    loaded = tr.from_csv(csv_text(tmp_path / "spin.csv", "\n".join(lines)))
    t = np.linspace(0.0, 20.0, 2001)
    s = loaded.sample(t)
    np.testing.assert_allclose(s.pose[:, 2], 0.3 + 1.3 * t, rtol=0, atol=1e-9)
    assert np.max(np.abs(np.diff(s.pose[:, 2]))) < 0.02
    np.testing.assert_allclose(s.velocity_global[:, 2], 1.3, rtol=0, atol=1e-9)


HEADER = "t,x,y,theta"


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,x,y\n0,0,0\n1,1,0\n2,2,0\n3,3,0\n", "missing column.*'theta'"),
        ("x,y,theta\n0,0,0\n1,1,0\n2,2,0\n3,3,0\n", "missing column.*'t'"),
        ("0,0,0,0\n1,1,0,0\n2,2,0,0\n3,3,0,0\n", "missing column.*header"),
        (HEADER + ",speed,vx\n" + "0,0,0,0,0,0\n" * 4, "unknown column.*'speed'"),
        (HEADER + ",vx\n" + "\n".join(f"{k},0,0,0,0" for k in range(4)), "'vy', 'omega'"),
        (HEADER + "\n0,0,0,0\n1,1,0,0\n0.5,2,0,0\n3,3,0,0\n", "row 4.*strictly increasing"),
        (HEADER + "\n0,0,0,0\n1,1,0,0\n1,2,0,0\n3,3,0,0\n", "row 4: duplicated t"),
        (HEADER + "\n0,0,0,0\nnan,1,0,0\n2,2,0,0\n3,3,0,0\n", "row 3, column 't'.*not finite"),
        (HEADER + "\n0,0,0,0\n1,nan,0,0\n2,2,0,0\n3,3,0,0\n", "row 3, column 'x'.*not finite"),
        (HEADER + "\n0,0,0,0\n1,1,0,0\n2,2,0,inf\n3,3,0,0\n", "row 4, column 'theta'.*not finite"),
        (HEADER + "\n0,0,0,0\n1,1,0,0\n2,2,0,0\n", "3 data row.*at least 4"),
        (HEADER + "\n", "0 data row"),
        (HEADER + "\n0,0,0,0\n1,1,abc,0\n2,2,0,0\n3,3,0,0\n", "row 3, column 'y': 'abc' is not a number"),
        (HEADER + "\n0,0,0,0\n1,1,,0\n2,2,0,0\n3,3,0,0\n", "row 3, column 'y': '' is not a number"),
        (HEADER + "\n0,0,0,0\n1,1,0\n2,2,0,0\n3,3,0,0\n", "row 3 has 3 cells"),
        ("", "empty file"),
        ("\n  \n", "empty file"),
        (HEADER + "\n0,0,0,0\n1,2e6,0,0\n2,2,0,0\n3,3,0,0\n", "row 3, column 'x'.*out of range"),
        (HEADER + "\n0,0,0,0\n1,1,0,0\n2e9,2,0,0\n3e9,3,0,0\n", "row 4, column 't'.*out of range"),
        (HEADER + ",vx,vy,omega\n" + "\n".join(f"{k},0,0,0,{5e3 if k == 2 else 0},0,0" for k in range(4)),
         "row 4, column 'vx'.*out of range"),
    ],
)
def test_bad_csv_raises_value_error_naming_file_and_problem(tmp_path: Path, text: str, match: str) -> None:
    path = csv_text(tmp_path / "bad.csv", text)
    with pytest.raises(ValueError, match=match) as info:
        tr.from_csv(path)
    assert "bad.csv" in str(info.value)


def test_bad_csv_paths_and_bytes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing.csv: no such file"):
        tr.from_csv(tmp_path / "missing.csv")
    with pytest.raises(ValueError, match="directory"):
        tr.from_csv(tmp_path)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"t,x,y,theta\n0,0,\xff\xfe,0\n")
    with pytest.raises(ValueError, match="binary.csv: is not UTF-8"):
        tr.from_csv(binary)


def test_csv_header_case_whitespace_and_blank_lines(tmp_path: Path) -> None:
    text = " T , X ,y,Theta\n\n" + "\n".join(good_rows(6)) + "\n\n"
    traj = tr.from_csv(csv_text(tmp_path / "ok.csv", text))
    np.testing.assert_allclose(traj.sample(1.0).pose[:2], [0.2, 0.2], atol=1e-12)
    assert traj.t_end == 2.5


def test_to_csv_rejects_non_increasing_times(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        tr.to_csv(tr.circle(), tmp_path / "c.csv", [0.0, 1.0, 1.0])


@pytest.mark.parametrize("with_velocities", [True, False])
def test_csv_derivatives_match_finite_differences(tmp_path: Path, with_velocities: bool) -> None:
    grid = np.linspace(0.0, 10.0, 41)  # knots every 0.25 s
    path = tr.to_csv(tr.lemniscate(period=10.0), tmp_path / "l.csv", grid)
    if not with_velocities:
        kept = [",".join(row.split(",")[:4]) for row in path.read_text().splitlines()]
        path.write_text("\n".join(kept) + "\n")
    traj = tr.from_csv(path)
    t = grid[:-1] + 0.1  # away from the knots, where the acceleration (Hermite) or jerk (spline) jumps
    s, plus, minus = traj.sample(t), traj.sample(t + H), traj.sample(t - H)
    assert_fd(s.velocity_global, (plus.pose - minus.pose) / (2 * H), "csv: velocity vs d(pose)/dt")
    assert_fd(s.acceleration_global, (plus.velocity_global - minus.velocity_global) / (2 * H),
              "csv: acceleration vs d(velocity)/dt")


def test_empty_time_array_gives_empty_sample() -> None:
    s = tr.waypoints([0.0, 1.0], [[0.0, 0.0], [1.0, 0.0]]).sample(np.array([]))
    assert s.pose.shape == (0, 3) and s.state.shape == (0, 6)
