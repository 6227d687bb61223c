"""The MuJoCo robot with rollers: its MJCF against RobotParams, its steady speeds against the lecture's model, the
rollers' sideways motion, the closed loop and the command line on it."""

import json
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo plant needs the [mujoco] extra")

from mecanum_mpc import CascadedPI, MecanumModel, RobotParams, kinematics, metrics, simulate, trajectory  # noqa: E402
from mecanum_mpc.cli.main import main  # noqa: E402
from mecanum_mpc.mujoco import MujocoOptions, MujocoPlant, mjcf, roller_geometry  # noqa: E402

# tau = M / b = 2 s and I / beta = 0.4 s: 10 s reach the steady state to 7e-3 of it
FAST = RobotParams(viscous_friction=5.0, rotational_friction=1.0)


def _hold(plant, u, seconds, dt=0.01):
    plant.reset(np.zeros(6), dt)
    x = plant.state()
    for _ in range(int(round(seconds / dt))):
        x = plant.step(np.asarray(u, float), np.zeros(3))
    return x


def _model_steady_state(params, u):
    """The lecture's model at rest under constant torques: v = F / b, w = T / beta (body frame)."""
    F = kinematics.torque_to_wrench_matrix(params) @ np.asarray(u, float)
    return np.array([F[0] / params.viscous_friction, F[1] / params.viscous_friction, F[2] / params.rotational_friction])


def _mass_matrix(m, d):
    """MuJoCo's joint-space mass matrix (nv, nv); its signature changed with MuJoCo 4."""
    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)
    return M


@pytest.fixture(scope="module")
def plant():
    return MujocoPlant(FAST)


def test_the_mjcf_has_the_robots_mass_inertia_wheels_and_rollers():
    params = RobotParams(mass=12.0, inertia=0.5, wheel_radius=0.06, half_length=0.25)
    options = MujocoOptions(rollers=10)
    m = mujoco.MjModel.from_xml_string(mjcf(params, options))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = _mass_matrix(m, d)
    x, y, yaw = (m.joint(n).dofadr[0] for n in ("x", "y", "yaw"))
    # MuJoCo's own mass matrix: the planar slides carry the whole mass, the yaw hinge the whole inertia
    assert M[x, x] == pytest.approx(12.0, rel=1e-9) and M[y, y] == pytest.approx(12.0, rel=1e-9)
    assert M[yaw, yaw] == pytest.approx(0.5, rel=1e-9)
    # ... at any wheel angle (the rollers' share does not depend on it)
    d.qpos[[m.joint(f"wheel{i}").qposadr[0] for i in range(1, 5)]] = [0.3, 1.1, -2.0, 0.7]
    mujoco.mj_forward(m, d)
    M = _mass_matrix(m, d)
    assert M[yaw, yaw] == pytest.approx(0.5, rel=1e-9)
    assert m.nu == 4 and np.allclose(m.actuator_ctrlrange, [[-0.5, 0.5]] * 4)
    assert sum(1 for j in range(m.njnt) if m.joint(j).name.startswith("roller")) == 40
    for i, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)], start=1):
        np.testing.assert_allclose(m.body(f"wheel{i}").pos, [sx * 0.25, sy * 0.25, 0.0])
    assert m.dof_damping[x] == params.viscous_friction and m.dof_damping[yaw] == params.rotational_friction
    # the wheel is round: the lowest point of a wheel's rollers, over a roller's turn, stays within 1 % of R
    # below the axle (inside it at the seams, a hair outside between them)
    g = roller_geometry(params, options)
    assert g.radius + g.axis_radius == pytest.approx(0.06)
    lowest = []
    rollers = [j for j in range(m.ngeom) if m.body(m.geom_bodyid[j]).name.startswith("roller1_")]
    for phi in np.linspace(0.0, 2 * math.pi / 10, 41):
        d.qpos[m.joint("wheel1").qposadr[0]] = phi
        mujoco.mj_kinematics(m, d)
        axle = d.xpos[m.body("wheel1").id][2]
        reach = []
        for j in rollers:  # support of an ellipsoid downwards: sqrt(z' A z), A = Rot diag(a^2) Rot'
            rot = d.geom_xmat[j].reshape(3, 3)
            A = rot @ np.diag(m.geom_size[j] ** 2) @ rot.T
            reach.append(axle - d.geom_xpos[j][2] + math.sqrt(A[2, 2]))
        lowest.append(max(reach))
    assert 0.99 * 0.06 < min(lowest) and max(lowest) < 1.005 * 0.06


def test_constant_forward_torque_reaches_the_models_steady_speed(plant):
    u = np.full(4, 0.05)
    x = _hold(plant, u, 10.0)
    expected = _model_steady_state(FAST, u)  # 4 T / (R b) = 0.8 m/s
    assert expected[0] == pytest.approx(0.8)
    assert x[3] == pytest.approx(expected[0], rel=0.10)
    assert abs(x[4]) < 0.02 * expected[0] and abs(x[5]) < 0.05
    # the wheels roll: their speed is v / R (no slip at this torque)
    np.testing.assert_allclose(plant.wheel_speeds(), x[3] / FAST.wheel_radius, rtol=0.05)


def test_a_pure_sideways_command_moves_it_sideways_on_its_rollers(plant):
    u = 0.05 * np.array([-1.0, 1.0, 1.0, -1.0])  # Fy > 0, Fx = 0, T = 0 in the lecture's mapping
    x = _hold(plant, u, 10.0)
    expected = _model_steady_state(FAST, u)
    # 0.8 m/s to the left in the model; the rollers, which spin now, lose some of it at each hand-over from one
    # roller to the next (docs/mujoco.md gives the measured share)
    assert 0.8 * expected[1] < x[4] < 1.02 * expected[1]
    assert abs(x[3]) < 0.05 * expected[1] and abs(x[2]) < 0.05
    assert x[1] > 4.0 and abs(x[0]) < 0.3
    # the wheels turn at the kinematic speeds (v_y / R, alternating), the rollers take the sideways slip
    np.testing.assert_allclose(plant.wheel_speeds(), np.array([-1, 1, 1, -1]) * x[4] / FAST.wheel_radius, rtol=0.05)


def test_yaw_follows_the_power_consistent_lever_arm(plant):
    # MuJoCo's rollers turn a wheel torque into a yaw moment with the lever arm 2L (the kinematics' transpose);
    # the lecture's default matrix says sqrt(2) L
    u = 0.02 * np.array([-1.0, 1.0, -1.0, 1.0])
    x = _hold(plant, u, 4.0)
    consistent = _model_steady_state(FAST.replace(torque_mapping="power_consistent"), u)[2]  # 0.64 rad/s
    document = _model_steady_state(FAST, u)[2]  # 0.45 rad/s
    # the spinning rollers lose a little, as sideways; the document's lever arm would be 30 % short
    assert 0.8 * consistent < x[5] < 1.02 * consistent and x[5] > 1.15 * document


def test_a_pi_closed_loop_on_the_mujoco_plant_tracks_the_circle():
    pi = CascadedPI(MecanumModel())
    ref = trajectory.circle()
    res = simulate(pi, ref, ref.sample(0.0).state, duration=4.0, dt=0.05, plant="mujoco", seed=3)
    assert res.plant_variant == "mujoco" and res.failures == 0
    errors = metrics.position_errors(res)
    assert np.max(errors) < 0.05
    again = simulate(pi, ref, ref.sample(0.0).state, duration=4.0, dt=0.05, plant="mujoco", seed=3)
    np.testing.assert_array_equal(res.x, again.x)  # reproducible


def test_the_control_period_must_be_a_multiple_of_the_timestep():
    plant = MujocoPlant(RobotParams(), MujocoOptions(timestep=0.002))
    with pytest.raises(ValueError, match=r"dt=0.005 s must be an integer multiple of the MuJoCo timestep 0.002 s"):
        plant.reset(np.zeros(6), 0.005)
    with pytest.raises(ValueError, match="rollers=2"):
        MujocoOptions(rollers=2)


def test_mujoco_model_writes_a_file_mujoco_loads(tmp_path, capsys):
    params = tmp_path / "robot.toml"
    params.write_text("mass = 8.0\nwheel_radius = 0.04\n")
    out = tmp_path / "robot.xml"
    assert main(["mujoco-model", "--params", str(params), "--rollers", "6", "--out", str(out)]) == 0
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == 4 and sum(1 for j in range(m.njnt) if m.joint(j).name.startswith("roller")) == 24
    assert m.body_subtreemass[m.body("chassis").id] == pytest.approx(8.0)
    capsys.readouterr()
    assert main(["mujoco-model", "--rollers", "2", "--out", str(tmp_path / "bad.xml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rollers=2" in err[0]
    assert not (tmp_path / "bad.xml").exists()
    assert main(["mujoco-model", "--out", str(tmp_path / "nowhere" / "robot.xml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_track_on_the_mujoco_plant_writes_its_json(tmp_path, capsys):
    out = tmp_path / "run.json"
    assert main(["track", "--plant", "mujoco", "--controller", "pi", "--trajectory", "circle", "--duration", "2",
                 "--json", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["meta"]["plant"] == "mujoco" and data["rmse_position"] < 0.5
    assert data["meta"]["versions"]["mujoco"] == mujoco.__version__
    capsys.readouterr()
    assert main(["track", "--plant", "mujoco", "--controller", "pi", "--pi-dt", "0.0025", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "multiple of its timestep" in err[0]


def test_a_scenario_of_the_matrix_runs_on_the_mujoco_plant():
    from mecanum_mpc import sweep

    [case] = sweep.matrix(["circle"], ["mujoco_plant"], ["pi"], duration=1.0)
    assert case.plant_variant == "mujoco" and all(c.label != "mujoco_plant" for c in sweep.matrix(["circle"]))
    row = sweep.run_case(case)
    assert row["plant_variant"] == "mujoco" and row["failures"] == 0 and 0 < row["rmse_position"] < 0.5


def _mujoco_log(seed):
    from mecanum_mpc import identify, logs

    params = RobotParams()
    t, u = identify.excitation(10.0, 0.02, params.torque_max, seed=seed)
    res = simulate(identify.OpenLoop(MecanumModel(params), t, u), trajectory.line(), np.zeros(6), duration=10.0,
                   dt=0.02, plant=MujocoPlant(params), keep_predictions=False)
    return logs.from_result(res)


def _one_second_position_error(model, log):
    """RMS over the log's whole seconds of the position error after 1 s of open-loop prediction, m."""
    step = model.discretize(0.02, steps=4)
    errors = []
    for k0 in range(0, log.u.shape[0] - 50, 50):
        x = log.x[k0]
        for k in range(k0, k0 + 50):
            x = np.asarray(step(x, log.u[k])).ravel()
        errors.append(np.linalg.norm(x[:2] - log.x[k0 + 50, :2]))
    return float(np.sqrt(np.mean(np.square(errors))))


@pytest.mark.slow
def test_parameters_identified_on_mujoco_predict_another_run_twice_as_well():
    from mecanum_mpc import identify

    train, test = _mujoco_log(1), _mujoco_log(2)
    fit = identify.identify(train, variant="rigid_body")
    nominal = _one_second_position_error(MecanumModel(RobotParams(), "rigid_body"), test)
    identified = _one_second_position_error(MecanumModel(fit.params, "rigid_body"), test)
    assert identified < 0.5 * nominal
    # the fit scales the yaw inertia by the lever arms' ratio, sqrt(2) L / 2 L (the rollers' is 2 L)
    assert fit.params.inertia == pytest.approx(0.4 / math.sqrt(2), rel=0.1)
