"""The animated run: a GIF with one frame per 1/fps s of the run, of the figure's size, the robot drawn where the
run put it, the MPC's plan drawn from its predictions, and a 20 s run small enough to share."""

import colorsys

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from mecanum_mpc import RobotParams, animation
from mecanum_mpc.plotting import COLORS
from mecanum_mpc.sweep import Case, simulate_case


@pytest.fixture(scope="module")
def run():
    return simulate_case(Case(controller="mpc", duration=3.0), keep_predictions=True)


@pytest.fixture(scope="module")
def saved(run, tmp_path_factory):
    anim = animation.RunAnimation(run, RobotParams(), fps=10)
    path = anim.save(tmp_path_factory.mktemp("anim") / "run.gif")
    return anim, path


def _frame(path, i):
    with Image.open(path) as img:
        img.seek(i)
        return np.asarray(img.convert("RGB"), dtype=float)


def _body_pixels(rgb, x, y, radius, color):
    """Pixels within ``radius`` of (x, y) (image coordinates) whose color is the robot body's."""
    h, w, _ = rgb.shape
    r0, r1 = max(int(y - radius), 0), min(int(y + radius) + 1, h)
    c0, c1 = max(int(x - radius), 0), min(int(x + radius) + 1, w)
    patch = rgb[r0:r1, c0:c1]
    # the body: the run's color at alpha 0.85 over the white axes
    body = 255.0 * (0.85 * np.array(to_rgb(color)) + 0.15)
    return int(np.count_nonzero(np.linalg.norm(patch - body, axis=2) < 30.0))


def test_the_gif_has_a_frame_per_tenth_of_a_second_at_the_figures_size(saved):
    anim, path = saved
    with Image.open(path) as img:
        assert img.format == "GIF"
        assert img.n_frames == len(anim.times) == 31  # t = 0, 0.1, ..., 3.0 s
        width, height = anim.fig.get_size_inches() * anim.dpi
        assert img.size == (round(width), round(height))
    assert np.allclose(np.diff(anim.times), 0.1)


@pytest.mark.parametrize("frame", [0, 15, 30])
def test_a_frame_shows_the_robot_where_the_run_put_it(saved, frame):
    anim, path = saved
    rgb = _frame(path, frame)
    height = rgb.shape[0]

    def pixel(pose):  # display coordinates have their origin at the bottom left, images at the top left
        x, y = anim.ax_path.transData.transform(pose[:2])
        return x, height - y

    pose = anim.robot_pose(frame)
    scale = abs(anim.ax_path.transData.transform((anim.params.half_length, 0))[0]
                - anim.ax_path.transData.transform((0, 0))[0])  # pixels per half length
    here = _body_pixels(rgb, *pixel(pose), 0.6 * scale, COLORS[0])
    assert here > 0.5 * (0.6 * scale) ** 2  # most of the disc is the body
    # where the robot is at a time far from this frame there is no body now (at most the trace crossing it)
    other = anim.robot_pose(30 if frame < 15 else 0)
    assert _body_pixels(rgb, *pixel(other), 0.6 * scale, COLORS[0]) < 0.05 * here


def test_the_plan_is_the_mpcs_prediction(saved, run):
    anim, _ = saved
    anim.draw(20)
    predicted = [line for line in anim.ax_path.get_lines() if line.get_label().endswith("predicted")]
    assert len(predicted) == 1
    j = int(np.floor(anim.times[20] / run.control_dt + 1e-9))
    assert np.array_equal(predicted[0].get_xdata(), run.info.x_pred[j][:, 0])
    assert np.array_equal(predicted[0].get_ydata(), run.info.x_pred[j][:, 1])


def test_wheel_bars_show_the_speeds_colored_by_the_limit(saved, run):
    anim, _ = saved
    pairs = []
    for frame in range(len(anim.times)):
        anim.draw(frame)
        k = int(round(anim.times[frame] / run.dt))
        bars = anim._bars[0]
        heights = np.array([b.get_height() for b in bars])
        assert np.array_equal(heights, run.wheel_speeds[k])
        pairs += [(abs(h) / run.wheel_speed_max, colorsys.rgb_to_hsv(*b.get_facecolor()[:3])[0] * 360.0)
                  for h, b in zip(heights, bars)]
    fraction, hue = np.array(sorted(pairs)).T
    hue = np.where(hue > 300.0, hue - 360.0, hue)  # the reds on both sides of 0 degrees
    # green far from the limit, through yellow, to red at it: the hue falls as the speed nears the limit
    assert np.all(np.diff(hue) <= 1e-6)
    assert fraction.max() > 0.95 and hue[-1] < 20.0  # the start-up transient reaches the limit: red
    assert fraction.min() < 0.1 and hue[0] > 90.0  # a wheel at rest: green


def test_a_twenty_second_gif_stays_under_two_megabytes(saved):
    anim, path = saved
    # the frames of a short run, extrapolated to the 201 frames of 20 s (later frames draw a longer trace, which
    # compresses as well as the rest), with a margin of 20 %
    per_frame = path.stat().st_size / len(anim.times)
    assert per_frame * 201 < 2e6 * 0.8


def test_formats_are_checked_before_any_work(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="must end in .gif or .mp4"):
        animation.check_writable(tmp_path / "run.avi")
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(ValueError, match="needs ffmpeg on the PATH"):
        animation.check_writable(tmp_path / "run.mp4")
    assert animation.check_writable(tmp_path / "run.gif") == tmp_path / "run.gif"


def test_two_runs_are_two_robots(run, tmp_path):
    pi = simulate_case(Case(controller="pi", duration=1.0))
    anim = animation.RunAnimation({"mpc": run, "pi": pi}, fps=5)
    assert len(anim.times) == 6  # the shorter run sets the length
    path = anim.save(tmp_path / "two.gif")
    rgb = _frame(path, 5)
    height = rgb.shape[0]
    scale = abs(anim.ax_path.transData.transform((anim.params.half_length, 0))[0]
                - anim.ax_path.transData.transform((0, 0))[0])
    for name, color in zip(("mpc", "pi"), COLORS):  # the first filled, the second outlined over it
        x, y = anim.ax_path.transData.transform(anim.robot_pose(5, name)[:2])
        window = rgb[int(height - y - scale):int(height - y + scale), int(x - scale):int(x + scale)]
        fill = 255.0 * (0.85 * np.array(to_rgb(color)) + 0.15)
        target = fill if name == "mpc" else 255.0 * np.array(to_rgb(color))
        assert np.count_nonzero(np.linalg.norm(window - target, axis=2) < 30.0) > 10, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.gif"]  # no temporary file left
