"""Identification from logs: accuracy and interval coverage on synthetic logs of plants the test draws (not the
defaults), the multiple-shooting problem against finite differences and a direct Schur complement, and every bad
log as a ValueError (Python) and as exit status 2 with one line (command line)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mecanum_mpc import MecanumModel, RobotParams, identify, logs, simulate, trajectory
from mecanum_mpc.cli.main import main
from mecanum_mpc.control.base import ControlOutput, StepInfo
from mecanum_mpc.identify import problem as ms

NOISE = (0.005, 0.005, 0.005, 0.02, 0.02, 0.05)  # every state column: m, m, rad, m/s, m/s, rad/s
DT = 0.02  # 50 Hz
FOUR = ("mass", "inertia", "viscous_friction", "rotational_friction")


class Torques:
    """The test's own excitation: random piecewise-constant torques within the limits, held 0.1-0.5 s."""

    def __init__(self, model, seed, dt=DT, scale=1.0):
        self.model, self.dt, self.seed, self.scale = model, dt, seed, scale

    def reset(self, x0):
        self.rng = np.random.default_rng(self.seed)
        self.until, self.u = -1.0, np.zeros(4)

    def step(self, t, x, reference):
        if t >= self.until - 1e-9:
            tmax = self.model.params.torque_max
            self.u = self.scale * self.rng.uniform(-tmax, tmax, 4)
            self.until = t + self.rng.uniform(0.1, 0.5)
        return ControlOutput(self.u.copy(), StepInfo(True, "playback"))


def drawn_plant(seed):
    """A robot unknown to the identification: parameters drawn from a range that excludes nothing near the
    defaults by design, but is not them."""
    rng = np.random.default_rng(1000 + seed)
    return RobotParams(mass=rng.uniform(6.0, 16.0), inertia=rng.uniform(0.2, 0.8),
                       viscous_friction=rng.uniform(0.5, 2.0), rotational_friction=rng.uniform(0.1, 0.4))


def synthetic_log(params, variant, seed, duration=20.0, noise=NOISE, controller=None, dt=DT, x0=None):
    plant = MecanumModel(params, variant)
    ctrl = controller if controller is not None else Torques(plant, seed, dt)
    res = simulate(ctrl, trajectory.line(), np.zeros(6) if x0 is None else x0, duration=duration, dt=dt,
                   plant=plant, noise_std=noise, seed=seed, keep_predictions=False)
    return logs.from_result(res)


RUNS = [(variant, seed) for variant in ("seed", "rigid_body") for seed in (0, 1, 2)]


@pytest.fixture(scope="module")
def fits():
    out = {}
    for variant, seed in RUNS:
        truth = drawn_plant(seed)
        out[(variant, seed)] = (truth, identify.identify(synthetic_log(truth, variant, seed), variant=variant,
                                                         level=0.99))
    return out


@pytest.mark.parametrize("variant, seed", RUNS)
def test_fitted_parameters_are_within_tolerance(fits, variant, seed):
    truth, result = fits[(variant, seed)]
    err = result.relative_error(truth)
    assert abs(err["mass"]) < 0.02 and abs(err["inertia"]) < 0.02, err
    assert abs(err["viscous_friction"]) < 0.15 and abs(err["rotational_friction"]) < 0.15, err
    # the fields not fitted come from known (the defaults)
    assert result.params.wheel_radius == RobotParams().wheel_radius
    # the fit explains the log down to its noise (the plant has none of its own)
    np.testing.assert_allclose(result.rms_fit, NOISE, rtol=0.15)


def test_intervals_cover_the_truth_and_are_not_inflated(fits):
    z = []
    for (variant, seed), (truth, result) in fits.items():
        for name in FOUR:
            lo, hi = result.interval[name]
            value = getattr(truth, name)
            assert lo <= value <= hi, (variant, seed, name, lo, value, hi)
            se_log = result.standard_error[name] / getattr(result.params, name)
            z.append(np.log(getattr(result.params, name) / value) / se_log)
    # standardized errors of a calibrated covariance have unit RMS: neither optimistic nor vacuous
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.4 < rms < 1.6, rms


def test_summary_and_dict_agree_with_the_result(fits):
    _, result = fits[("seed", 0)]
    data = json.loads(json.dumps(result.to_dict()))
    for name in FOUR:
        assert data["params"][name] == getattr(result.params, name)
        assert data["interval"][name] == list(result.interval[name])
        assert f"{getattr(result.params, name):.6g}" in result.summary()


def test_figure_shows_measured_and_predicted_velocities(fits):
    from matplotlib.figure import Figure

    _, result = fits[("seed", 0)]
    fig = result.figure()
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    measured = fig.axes[0].lines[0].get_ydata()
    np.testing.assert_array_equal(measured, result.measured[:, 3])
    first = result.segment_starts[1]
    np.testing.assert_array_equal(fig.axes[2].lines[1].get_ydata(), result.predicted[:first, 5])


def test_known_parameters_stay_and_a_subset_is_fitted():
    truth = drawn_plant(5)
    known = RobotParams(viscous_friction=truth.viscous_friction, rotational_friction=truth.rotational_friction)
    result = identify.identify(synthetic_log(truth, "seed", 5), fit=("inertia", "mass"), known=known)
    assert result.fitted == ("mass", "inertia")
    assert result.params.viscous_friction == truth.viscous_friction
    assert set(result.standard_error) == {"mass", "inertia"}
    err = result.relative_error(truth)
    assert abs(err["mass"]) < 0.02 and abs(err["inertia"]) < 0.02


def test_non_uniform_sampling():
    # 100 Hz rows with the torques held 0.1-0.5 s; dropping rows where the torque does not change keeps every
    # row's meaning (the torque held until the next row), with intervals of 10 to 50 ms
    truth = drawn_plant(7)
    full = synthetic_log(truth, "seed", 7, dt=0.01)
    rng = np.random.default_rng(7)
    same = np.r_[False, np.all(full.u[1:] == full.u[:-1], axis=1)]
    keep = np.ones(len(full), dtype=bool)
    dropped = 0
    for k in range(1, len(full) - 1):
        if same[k] and dropped < 4 and rng.uniform() < 0.6:
            keep[k], dropped = False, dropped + 1
        else:
            dropped = 0
    log = logs.RunLog(full.t[keep], full.x[keep], full.u[keep], source="non-uniform")
    steps = np.diff(log.t)
    assert steps.max() > 2.5 * steps.min()  # not uniform
    err = identify.identify(log).relative_error(truth)
    assert abs(err["mass"]) < 0.02 and abs(err["inertia"]) < 0.02, err
    assert abs(err["viscous_friction"]) < 0.15 and abs(err["rotational_friction"]) < 0.15, err


def test_a_wrapped_heading_is_unwrapped():
    truth = drawn_plant(3)
    log = synthetic_log(truth, "seed", 3)
    wrapped = log.x.copy()
    wrapped[:, 2] = np.angle(np.exp(1j * wrapped[:, 2]))
    assert np.ptp(log.x[:, 2]) > 2 * np.pi  # the robot turns more than once
    a = identify.identify(log)
    b = identify.identify(logs.RunLog(log.t, wrapped, log.u))
    for name in FOUR:
        assert getattr(b.params, name) == pytest.approx(getattr(a.params, name), rel=1e-6)


# -- the problem against independent computations -----------------------------------------------------------------
@pytest.fixture(scope="module")
def small_problem():
    truth = drawn_plant(2)
    log = synthetic_log(truth, "rigid_body", 2, duration=2.0)
    data = ms.prepare(log, segment=0.3)
    problem = ms.Problem(MecanumModel(RobotParams(), "rigid_body"), data, FOUR, RobotParams().to_vector())
    rng = np.random.default_rng(0)
    z = problem.initial() + np.r_[0.01 * rng.standard_normal(problem.n_variables - 4), 0.1 * rng.standard_normal(4)]
    return problem, z, 1.0 / np.asarray(NOISE)


def test_jacobian_matches_finite_differences(small_problem):
    problem, z, w = small_problem
    _, Js, Jq, _ = problem.evaluate(z, w)
    J = problem.jacobian(Js, Jq).toarray()
    fd = np.empty_like(J)
    for i in range(z.size):
        e = np.zeros(z.size)
        e[i] = 1e-6
        fd[:, i] = (problem.evaluate(z + e, w)[0] - problem.evaluate(z - e, w)[0]) / 2e-6
    np.testing.assert_allclose(J, fd, atol=1e-5 * max(1.0, np.abs(J).max()))


def test_segments_predict_with_the_model_discretization(small_problem):
    problem, z, w = small_problem
    states, q = problem.split(z)
    _, _, _, X = problem.evaluate(z, w)
    F = MecanumModel(RobotParams(), "rigid_body").discretize(DT, steps=2, parametric=True)
    d = problem.data
    x = states[:, 1]
    k0 = d.length
    for k in range(k0, min(k0 + d.length, d.n)):
        np.testing.assert_allclose(X[k], x, atol=1e-12)
        x = np.asarray(F(x, d.u[k], problem.params(q))).ravel()


def test_reduced_sensitivity_is_the_schur_complement(small_problem):
    problem, z, w = small_problem
    _, Js, Jq, _ = problem.evaluate(z, w)
    J = problem.jacobian(Js, Jq).toarray()
    S = ms.reduced_sensitivity(Js, Jq)
    # oracle: the q-block of the inverse of the full Gauss-Newton matrix, by dense linear algebra
    full_inverse = np.linalg.inv(J.T @ J)[-4:, -4:]
    np.testing.assert_allclose(np.linalg.inv(S.T @ S), full_inverse, rtol=1e-6)


def test_variable_interval_discretization_matches_the_fixed_one():
    model = MecanumModel(RobotParams(), "rigid_body")
    x, u, p = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 1.2]), np.array([0.2, -0.1, 0.4, -0.3]), model.p_nominal
    for h in (0.01, 0.05):
        fixed = np.asarray(model.discretize(h, steps=3, parametric=True)(x, u, p)).ravel()
        variable = np.asarray(model.discretize(None, steps=3, parametric=True)(x, u, p, h)).ravel()
        np.testing.assert_allclose(variable, fixed, rtol=0, atol=1e-15)


# -- excitation ---------------------------------------------------------------------------------------------------
def test_excitation_is_within_limits_and_played_back_exactly():
    t, u = identify.excitation(10.0, DT, 0.5, hold=(0.1, 0.3), seed=4)
    assert t.shape == (500,) and u.shape == (500, 4)
    assert np.abs(u).max() <= 0.5
    switches = np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1
    holds = np.diff(np.r_[0, switches]) * DT
    assert holds.min() >= 0.1 - 1e-9 and holds.max() <= 0.3 + 1e-9
    plant = MecanumModel()
    res = simulate(identify.OpenLoop(plant, t, u), trajectory.line(), np.zeros(6), duration=10.0, dt=DT,
                   plant=plant, keep_predictions=False)
    np.testing.assert_array_equal(res.u_applied, u)


# -- bad logs -----------------------------------------------------------------------------------------------------
P0 = RobotParams()


def _play(u, x0=None, noise=NOISE):
    t = np.arange(len(u)) * DT
    plant = MecanumModel(P0)
    return synthetic_log(P0, "seed", 0, duration=len(u) * DT, noise=noise, x0=x0,
                         controller=identify.OpenLoop(plant, t, u))


def _no_rotation():
    rng = np.random.default_rng(1)
    a, b = np.repeat(rng.uniform(-0.25, 0.25, (50, 2)), 20, axis=0).T
    return _play(np.column_stack([a - b, a + b, a + b, a - b]))  # Fx and Fy, no yaw torque


def _no_translation():
    c = np.repeat(np.random.default_rng(2).uniform(-0.5, 0.5, 50), 20)
    return _play(c[:, None] * np.array([-1.0, 1.0, -1.0, 1.0]))  # yaw torque only


def _constant_speed():
    v = 0.5  # torques that balance the friction at 0.5 m/s forward
    u = np.full((1000, 4), P0.viscous_friction * v * P0.wheel_radius / 4)
    return _play(u, x0=np.array([0.0, 0.0, 0.0, v, 0.0, 0.0]))


UNIDENTIFIABLE = [
    ("no_rotation", _no_rotation, {}, ["inertia, rotational_friction cannot be identified", "never rotates"]),
    ("no_translation", _no_translation, {}, ["mass, viscous_friction cannot be identified", "never translates"]),
    ("constant_speed", _constant_speed, {"fit": ("mass", "viscous_friction")},
     ["mass", "cannot be identified", "speed never changes"]),
    ("at_rest", lambda: _play(np.zeros((1000, 4))), {}, ["never rotates", "never translates"]),
]


@pytest.mark.parametrize("name, make, kwargs, phrases", UNIDENTIFIABLE, ids=[u[0] for u in UNIDENTIFIABLE])
def test_unidentifiable_logs_say_what_and_why(name, make, kwargs, phrases):
    log = make()
    with pytest.raises(ValueError) as info:
        identify.identify(log, **kwargs)
    for phrase in phrases:
        assert phrase in str(info.value)
    assert "--known" in str(info.value)


def test_without_rotation_the_translation_alone_is_identified():
    # the same log with the yaw parameters known: what it does show is fitted
    err = identify.identify(_no_rotation(), fit=("mass", "viscous_friction")).relative_error(P0)
    assert abs(err["mass"]) < 0.02 and abs(err["viscous_friction"]) < 0.15


def _csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def _good_rows(n=40):
    log = _no_rotation()
    return np.column_stack([log.t, log.x, log.u])[:n]


HEADER = ["t", "x", "y", "theta", "vx", "vy", "omega", "T1", "T2", "T3", "T4"]


def _bad_csv(kind, tmp_path):
    rows = _good_rows()
    header = list(HEADER)
    if kind == "missing_column":
        header, rows = header[:-1], rows[:, :-1]
    elif kind == "misnamed_column":
        header[5] = "v_y"
    elif kind == "nan":
        rows = rows.astype(object)
        rows[7, 4] = "nan"
    elif kind == "non_increasing_t":
        rows[10, 0] = rows[9, 0]
    elif kind == "too_few_rows":
        rows = rows[:8]
    elif kind == "gap":
        rows[20:, 0] += 5.0
    return _csv(tmp_path / "log.csv", header, rows)


BAD_FILES = [
    ("missing_column", "missing column(s) 'T4'"),
    ("misnamed_column", "unknown column(s) 'v_y'"),
    ("nan", "'vx': 'nan' is not finite"),
    ("non_increasing_t", "does not increase"),
    ("too_few_rows", "8 rows; identification needs at least 20"),
    ("gap", "is 5.02 s, more than 10 times the median 0.02 s: a gap in the log"),
]


@pytest.mark.parametrize("kind, message", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_log_files_are_value_errors(tmp_path, kind, message):
    path = _bad_csv(kind, tmp_path)
    with pytest.raises(ValueError, match="log.csv") as info:
        identify.identify(path)
    assert message in str(info.value)


def _cli_fails_cleanly(args, tmp_path, capsys, message):
    # these logs record no robot: --assume-reference lets the case reach what it is about
    out = tmp_path / "robot.toml"
    status = main(["identify", *args, "--assume-reference", "--out", str(out), "--json", str(tmp_path / "fit.json"),
                   "--plot", str(tmp_path / "fit.png")])
    captured = capsys.readouterr()
    err = captured.err
    assert status == 2, err
    assert captured.out == ""  # nothing printed before the refusal
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and message in lines[0], err
    assert not out.exists() and not (tmp_path / "fit.json").exists() and not (tmp_path / "fit.png").exists()


@pytest.mark.parametrize("kind, message", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_cli_bad_log_files_exit_2(tmp_path, capsys, kind, message):
    _cli_fails_cleanly([str(_bad_csv(kind, tmp_path))], tmp_path, capsys, message)


@pytest.mark.parametrize("name, make, kwargs, phrases", UNIDENTIFIABLE, ids=[u[0] for u in UNIDENTIFIABLE])
def test_cli_unidentifiable_logs_exit_2(tmp_path, capsys, name, make, kwargs, phrases):
    path = logs.write_log(make(), tmp_path / "log.csv")
    args = [str(path)] + (["--fit", ",".join(kwargs["fit"])] if "fit" in kwargs else [])
    _cli_fails_cleanly(args, tmp_path, capsys, phrases[-1])


@pytest.mark.parametrize("args, message", [
    (["--fit", "mass,wheel_radius"], "fit entry 'wheel_radius' is not one of"),
    (["--fit", ","], "is empty"),
    (["--variant", "rigid"], "invalid choice: 'rigid'"),
    (["--known", "nope.toml"], "does not exist"),
    (["--segment", "0"], "segment '0' must be a positive"),
])
def test_cli_bad_options_exit_2(tmp_path, capsys, args, message):
    path = logs.write_log(_no_rotation(), tmp_path / "log.csv")
    try:
        _cli_fails_cleanly([str(path), *args], tmp_path, capsys, message)
    except SystemExit as exc:  # argparse's own errors
        assert exc.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and message in err
        assert not (tmp_path / "robot.toml").exists()


def test_cli_writes_a_toml_that_params_reads(tmp_path):
    truth = drawn_plant(4)
    log = logs.write_log(synthetic_log(truth, "seed", 4), tmp_path / "run.npz")
    known = tmp_path / "known.toml"
    RobotParams(wheel_radius=0.05, half_length=0.2, torque_max=0.5).to_toml(known)
    out, js, png = tmp_path / "robot.toml", tmp_path / "fit.json", tmp_path / "fit.png"
    r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", "identify", str(log), "--known", str(known),
                        "--out", str(out), "--json", str(js), "--plot", str(png)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    fitted = RobotParams.from_toml(out)
    data = json.loads(js.read_text())
    for name in FOUR:
        assert getattr(fitted, name) == data["params"][name]
        assert f"{data['params'][name]:.6g}" in r.stdout
    assert abs(fitted.mass / truth.mass - 1) < 0.02
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same log with two parameters known: those are marked in the table
    r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", "identify", str(log), "--fit", "mass,inertia",
                        "--assume-reference", "--out", str(tmp_path / "two.toml")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "(known)" in r.stdout and r.stdout.count("(known)") == 2


def test_the_readme_identification_commands_run_as_written(tmp_path):
    import re
    import shlex
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    section = text.split("## Run logs and identification", 1)[1].split("\n## ", 1)[0]
    lines = [ln.strip() for ln in re.findall(r"```bash\n(.*?)```", section, re.S)[0].splitlines() if ln.strip()]
    assert any(" identify " in f" {ln} " for ln in lines)
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "mecanum-mpc"
        r = subprocess.run([sys.executable, "-m", "mecanum_mpc.cli", *words[1:]], cwd=tmp_path, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, (line, r.stderr)
        if "--out" in words:
            out = RobotParams.from_toml(tmp_path / words[words.index("--out") + 1])  # a TOML that --params reads
            if "--variant" not in words:  # the log's plant: the default robot, seed model, no noise
                assert out.mass == pytest.approx(RobotParams().mass, rel=1e-6)
    assert json.loads((tmp_path / "fit.json").read_text())["fitted"] == list(FOUR)
