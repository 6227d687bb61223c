"""`mecanum-mpc plan` on waypoints: the planned path stays within the tolerance of the polyline through them (the
distance measured here, point to segment, from the trajectory CSV the command writes), corners rounded by arcs
whose cut at each corner is the circle's; reversals refused; the figure's x-y view."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from mecanum_mpc import trajectory as tr
from mecanum_mpc.cli.main import main
from mecanum_mpc.trajectory import corridor

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "path.csv"


def distance_to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The test's own oracle: for every point, the smallest distance to any segment (projection clipped to it)."""
    best = np.full(p.shape[0], np.inf)
    for a, b in zip(poly[:-1], poly[1:]):
        d = b - a
        tau = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + tau[:, None] * d), axis=1))
    return best


def plan(tmp_path: Path, capsys, *args: str) -> tuple[int, str, str]:
    status = main(["plan", *args])
    out, err = capsys.readouterr()
    return status, out, err


def planned_positions(path: Path) -> np.ndarray:
    """Every row of the timed CSV, and the trajectory read back on a grid ten times finer."""
    back = tr.from_csv(path)
    rows = np.loadtxt(path, delimiter=",", skiprows=1)[:, 1:3]
    fine = back.sample(np.linspace(0.0, back.t_end, 10 * rows.shape[0])).pose[:, :2]
    return np.vstack([rows, fine])


def test_the_readme_path_stays_within_the_default_tolerance_of_its_polyline(tmp_path, capsys):
    out = tmp_path / "timed.csv"
    status, stdout, err = plan(tmp_path, capsys, str(EXAMPLE), "--out", str(out), "--plot", str(tmp_path / "p.png"))
    assert status == 0, err
    waypoints = np.loadtxt(EXAMPLE, delimiter=",", skiprows=1)
    xy = planned_positions(out)
    gap = distance_to_polyline(xy, waypoints)
    assert gap.max() <= corridor.TOLERANCE  # 0.05 m, the stated default
    # the path reaches both ends, and passes each right-angle corner at the arc's cut r (sec 45 deg - 1) with
    # r = 0.8 tolerance / (1 - cos 45 deg): 0.0566 m
    np.testing.assert_allclose(xy[[0, xy.shape[0] // 11 - 1]], waypoints[[0, -1]], atol=1e-9)
    cut = 0.8 * corridor.TOLERANCE / (1 - math.cos(math.pi / 4)) * (1 / math.cos(math.pi / 4) - 1)
    to_points = distance_to_polyline(waypoints[1:-1], xy[: xy.shape[0] // 11])  # the rows, as a polyline
    np.testing.assert_allclose(to_points, cut, rtol=2e-3)
    said = re.search(r"within ([0-9.e-]+) m of the segments .* within ([0-9.e-]+) m of the points", stdout)
    assert said, stdout
    assert float(said.group(1)) == pytest.approx(gap.max(), rel=0.05)
    assert float(said.group(2)) == pytest.approx(cut, rel=0.05)
    assert "corners rounded (arc radii 0.137 m)" in stdout
    # docs/planning.md's figures: 6.27 m long, 0.040 m from the segments (the arcs' 80 % of the tolerance)
    assert float(re.search(r": ([0-9.]+) m, planned", stdout).group(1)) == pytest.approx(6.27, abs=0.005)
    assert gap.max() == pytest.approx(0.040, abs=5e-4)


def test_the_spline_through_the_readme_points_leaves_them():
    # what the corners replace (docs/planning.md): the cubic through the six points, 8.3 m, y from -0.64 to 3.03
    spline = tr.path_geometry(EXAMPLE, "tangent", intervals=199)
    y = spline.evaluate(np.linspace(0.0, spline.length, 20001))[0][:, 1]
    assert spline.length == pytest.approx(8.3, abs=0.05)
    assert y.min() == pytest.approx(-0.64, abs=0.01) and y.max() == pytest.approx(3.03, abs=0.01)


@pytest.mark.parametrize("options, tolerance", [(["--tolerance", "0.01"], 0.01),
                                                (["--corner-radius", "0.05"], corridor.TOLERANCE)])
def test_a_tighter_tolerance_or_a_given_radius_is_kept(tmp_path, capsys, options, tolerance):
    out = tmp_path / "timed.csv"
    status, stdout, err = plan(tmp_path, capsys, str(EXAMPLE), "--out", str(out), *options)
    assert status == 0, err
    gap = distance_to_polyline(planned_positions(out), np.loadtxt(EXAMPLE, delimiter=",", skiprows=1))
    assert gap.max() <= tolerance
    if "--corner-radius" in options:
        assert "arc radii 0.05 m" in stdout
        assert gap.max() == pytest.approx(0.05 * (1 - math.cos(math.pi / 4)), rel=0.05)  # the arc's own offset


def test_a_dense_path_keeps_its_spline(tmp_path, capsys):
    # a circle drawn by 200 points: the spline through them is within the tolerance, so it is timed as given
    a = np.linspace(0.0, 1.5 * math.pi, 200)
    src = tmp_path / "arc.csv"
    src.write_text("x,y\n" + "\n".join(f"{math.cos(v)!r},{math.sin(v)!r}" for v in a) + "\n")
    status, stdout, err = plan(tmp_path, capsys, str(src), "--out", str(tmp_path / "t.csv"), "--grid", "60")
    assert status == 0, err
    assert "path: a spline through the points" in stdout
    back, given = tr.from_csv(tmp_path / "t.csv"), tr.time_optimal(src, grid=60)
    assert back.t_end == pytest.approx(given.duration, rel=1e-12)


def test_the_figure_shows_the_input_points_and_the_planned_path():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    timed = tr.time_optimal(corridor.plan_corners(pts).points, grid=60)
    from mecanum_mpc import plotting

    fig = plotting.plot_planned_path(timed, pts)
    ax = fig.axes[0]
    marked = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert len(marked) == 1 and np.array_equal(marked[0].get_xydata(), pts)
    drawn = ax.lines[-1].get_xydata()
    assert distance_to_polyline(drawn, pts).max() <= corridor.TOLERANCE


def test_corner_radii_shrink_on_short_segments_and_reversals_are_refused():
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 1.0]])  # a 0.1 m segment holds an arc of at most 0.05 m tangent
    plan_ = corridor.plan_corners(pts, tolerance=0.05)
    assert plan_.radii[0] == pytest.approx(0.05, rel=1e-12)  # tangent length = r tan(45 deg) = half the segment
    with pytest.raises(ValueError, match=r"reverses at point 1 \(1, 0\).*split the path"):
        corridor.plan_corners([[0, 0], [1, 0], [0.2, 0.0]])


def test_waypoints_with_headings_carry_them_along_the_rounded_path(tmp_path, capsys):
    src = tmp_path / "turning.csv"
    src.write_text("x,y,theta\n0,0,0\n1.5,0,0\n1.5,1,1\n0.5,1,2\n")
    out = tmp_path / "timed.csv"
    status, stdout, err = plan(tmp_path, capsys, str(src), "--out", str(out), "--grid", "120")
    assert status == 0 and err == "", err
    assert "corners rounded" in stdout
    pose = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1:4]
    assert distance_to_polyline(pose[:, :2], np.array([[0, 0], [1.5, 0], [1.5, 1], [0.5, 1]])).max() <= 0.05
    # linear in the polyline's arc length between the given headings: 0.5 rad halfway up the second segment
    middle = int(np.argmin(np.hypot(pose[:, 0] - 1.5, pose[:, 1] - 0.5)))
    assert pose[middle, 2] == pytest.approx(0.5, abs=0.01)
    assert pose[-1, 2] == pytest.approx(2.0, abs=1e-6)
