"""Controller configuration files: the default file reproduces the classes' own defaults, a file's settings reach
the controllers, the keys follow the classes, and bad files are refused naming the file, the section and the key."""

import dataclasses
import inspect
import pickle
import tomllib

import numpy as np
import pytest

from mecanum_mpc import config
from mecanum_mpc.control.nmpc import NMPC, TrackingOCP
from mecanum_mpc.control.pi import CascadedPI, default_gains
from mecanum_mpc.model import MecanumModel
from mecanum_mpc.sweep import Case, Options, build_controller

MODEL = MecanumModel()


def _ocp_fields_equal(a, b):
    for name in config.OCP_KEYS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x is not None and y is not None and np.array_equal(x, y), name
        else:
            assert x == y, name


@pytest.fixture(scope="module")
def default_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "controller.toml"
    path.write_text(config.default_toml(), encoding="utf-8")
    return config.load(path)


def test_the_default_file_has_a_comment_line_before_every_key():
    lines = config.default_toml().splitlines()
    keys = [(i, line.split("=")[0].strip()) for i, line in enumerate(lines) if "=" in line and not line.startswith("#")]
    assert {k for _, k in keys} >= {"horizon", "dt", "Q", "R", "Qf", "slack_l1", "name", "qp_solver", "anti_windup"}
    for i, key in keys:
        assert lines[i - 1].startswith(f"# {key} ("), (key, lines[i - 1])
    # the keys without a plain default are there too, commented out
    for key in ("torque_rate_weight", "gain", "position_kp", "[solver.osqp_settings]"):
        assert any(line.startswith(f"# {key}") for line in lines), key


def test_the_default_file_reproduces_the_defaults_exactly(default_config):
    # oracle: the classes' own defaults, built without any file
    _ocp_fields_equal(default_config.tracking_ocp(MODEL), TrackingOCP(MODEL))
    fields = default_config.case_fields()
    mpc = build_controller(Case(controller="mpc", **fields))
    reference = NMPC(TrackingOCP(MODEL))
    _ocp_fields_equal(mpc.ocp, reference.ocp)
    for attribute in ("solver", "qp_solver", "rti_iterations", "jit", "disturbance_observer", "dt", "horizon"):
        assert getattr(mpc, attribute) == getattr(reference, attribute), attribute
    pi = build_controller(Case(controller="pi", **fields))
    pi_reference = CascadedPI(MODEL)
    assert pi.gains == pi_reference.gains == default_gains(MODEL, 0.005)
    for attribute in ("dt", "anti_windup", "pose_integral", "feedforward", "limit_wheel_speed", "lookahead"):
        assert getattr(pi, attribute) == getattr(pi_reference, attribute), attribute
    defaults = Case()
    assert (fields["horizon"], fields["mpc_dt"], fields["solver"], fields["pi_dt"]) == (
        defaults.horizon, defaults.mpc_dt, defaults.solver, defaults.pi_dt)


def test_the_keys_follow_the_classes():
    assert set(config.OCP_KEYS) == {f.name for f in dataclasses.fields(TrackingOCP)} - {"model"}
    signature = set(inspect.signature(NMPC.__init__).parameters) - {"self", "ocp", "disturbance_observer", "solver"}
    assert set(config.SOLVER_KEYS) == signature | {"name"}
    assert set(config.PI_KEYS) == set(inspect.signature(CascadedPI.__init__).parameters) - {"self", "model"}


def test_a_files_settings_reach_the_controllers(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        "[ocp]\nhorizon = 12\ndt = 0.1\nQ = [10.0, 10.0, 5.0, 0.5, 0.5, 0.5]\n"
        "R = [[0.2, 0.0, 0.0, 0.0], [0.0, 0.2, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0], [0.0, 0.0, 0.0, 0.2]]\n"
        "torque_rate_weight = [1.0, 1.0, 1.0, 1.0]\nsubsteps = 2\n"
        "[solver]\nqp_solver = \"daqp\"\n"
        "[observer]\ngain = 0.5\n"
        "[pi]\ndt = 0.01\npose_integral = true\nanti_windup = \"conditional\"\n"
        "[pi.gains]\nposition_kp = 5.0\nwheel_ki = 0.0\n"
    )
    cfg = config.load(path)
    fields = cfg.case_fields()
    mpc = build_controller(Case(controller="mpc", **fields))
    assert mpc.horizon == 12 and mpc.dt == 0.1 and mpc.ocp.substeps == 2
    assert np.array_equal(mpc.ocp.Q, np.diag([10.0, 10.0, 5.0, 0.5, 0.5, 0.5]))
    assert np.array_equal(mpc.ocp.R, 0.2 * np.eye(4)) and np.array_equal(mpc.ocp.S, np.eye(4))
    assert mpc.qp_solver.value == "daqp" and mpc.disturbance_observer == 0.5
    pi = build_controller(Case(controller="pi", **fields))
    reference = default_gains(MODEL, 0.01)
    assert pi.dt == 0.01 and pi.pose_integral and pi.anti_windup.value == "conditional"
    assert pi.gains.position_kp == 5.0 and pi.gains.wheel_ki == (0.0, 0.0, 0.0)
    assert pi.gains.heading_kp == reference.heading_kp and pi.gains.wheel_kp == reference.wheel_kp


def test_a_case_with_options_is_hashable_and_picklable(default_config):
    case = Case(controller="mpc", **default_config.case_fields())
    again = pickle.loads(pickle.dumps(case))
    assert again == case and hash(again) == hash(case)
    assert isinstance(again.ocp_options, Options) and again.ocp_options.to_dict()["Q"] == (100.0, 100.0, 50.0, 1.0, 1.0, 1.0)
    nested = Options.of({"osqp_settings": {"eps_abs": 1e-8}, "Q": np.ones(6)})
    assert nested.to_dict() == {"Q": (1.0,) * 6, "osqp_settings": {"eps_abs": 1e-8}}
    with pytest.raises(ValueError, match="a generated solver's problem and solver are fixed"):
        Case(solver="codegen:somewhere", ocp_options={"Q": [1.0] * 6})


def test_a_generated_solvers_problem_is_compared_key_by_key(default_config):
    generated = TrackingOCP(MODEL, horizon=20, dt=0.05)
    assert default_config.generated_conflicts(generated) == []
    other = TrackingOCP(MODEL, horizon=20, dt=0.05, Q=[1.0] * 6)
    conflicts = default_config.generated_conflicts(other)
    assert len(conflicts) == 2 and conflicts[0].startswith("[ocp] Q") and conflicts[1].startswith("[ocp] Qf")
    assert default_config.generated_conflicts(generated, horizon=10)[0].startswith("[ocp] horizon = 10")


@pytest.mark.parametrize(
    "text, message",
    [
        ("[ocpp]\nhorizon = 3\n", "c.toml: unknown section [ocpp] (expected: ocp, solver, observer, pi, codegen)"),
        ("[ocp]\nhorizon_ = 3\n", "c.toml: [ocp] unknown key 'horizon_' (expected: horizon, dt, Q"),
        ("[ocp]\nhorizon = 2.5\n", "c.toml: [ocp] horizon = 2.5: expected an integer"),
        ("[ocp]\nsoft_wheel_speed = 1\n", "c.toml: [ocp] soft_wheel_speed = 1: expected true or false"),
        ("[ocp]\nQ = [1.0, 2.0]\n", "c.toml: [ocp]: Q has shape (2,), expected (6, 6)"),
        ("[ocp]\nR = [1.0, 1.0, -1.0, 1.0]\n", "c.toml: [ocp]: R=[[1.0, 0.0, 0.0, 0.0]"),
        ("[ocp]\nQf = [[1.0, 2.0, 0, 0, 0, 0], [2.0, 1.0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], "
         "[0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1]]\n", "must be positive semidefinite"),
        ("[ocp]\ndt = -0.1\n", "c.toml: [ocp]: dt=-0.1 must be positive"),
        ("[solver]\nname = \"ipop\"\n", "c.toml: [solver] name: solver='ipop' is not one of: ipopt, sqp, fatrop, rti"),
        ("[solver]\nqp_solver = 3\n", "c.toml: [solver] qp_solver = 3: expected one of: osqp, hpipm, daqp or a string"),
        ("[solver]\nosqp_settings = 1e-6\n", "c.toml: [solver] osqp_settings = 1e-06: expected a table"),
        ("[solver.bogus_options]\nx = 1\n", "c.toml: [solver] unknown key 'bogus_options'"),
        ("[observer]\ngain = 1.5\n", "c.toml: [observer] gain = 1.5: expected a number in (0, 1]"),
        ("[observer]\nrate = 0.5\n", "c.toml: [observer] unknown key 'rate' (expected: gain)"),
        ("[pi]\nanti_windup = \"clamp\"\n", "c.toml: [pi] anti_windup: anti_windup='clamp' is not one of"),
        ("[pi.gains]\nposition_kp = -1.0\n", "c.toml: [pi.gains]: position_kp=-1.0 must be positive"),
        ("[pi.gains]\nkp = 1.0\n", "c.toml: [pi.gains] unknown key 'kp'"),
        ("ocp = 3\n", "c.toml: ocp must be a table [ocp]"),
        ("[ocp\n", "config file"),
    ],
)
def test_bad_files_are_refused_naming_file_section_and_key(tmp_path, text, message):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        config.load(path)
    assert message in str(info.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="config file '.*nope.toml' does not exist"):
        config.load(tmp_path / "nope.toml")


def test_an_option_the_solver_refuses_names_the_file_and_section(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[solver]\nname = "ipopt"\n[solver.osqp_settings]\neps_abs = 1e-8\n')
    cfg = config.load(path)  # the mismatch is the solver's to find
    with pytest.raises(ValueError, match=r"c.toml: \[solver\]: osqp_settings apply to solver='rti'"):
        config.checked_controller(Case(controller="mpc", **cfg.case_fields()), cfg)


def test_the_default_file_is_valid_toml_with_the_five_sections():
    data = tomllib.loads(config.default_toml())
    assert set(data) == {"ocp", "solver", "observer", "pi", "codegen"}


def test_the_codegen_section(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[codegen]\nroute = "hpipm"\npreview = 1.0\n[codegen.budget]\niterations = 50\n'
                    '[codegen.qp_options]\niter_max = 30\n')
    cfg = config.load(path)
    assert cfg.codegen == {"route": "hpipm", "preview": 1.0, "budget": {"iterations": 50},
                           "qp_options": {"iter_max": 30}}
    for text, message in (('[codegen]\nroute = "osqp"\n', r"\[codegen\] route = 'osqp': expected one of: daqp"),
                          ("[codegen.budget]\nsteps = 3\n", r"\[codegen.budget\]: budget key 'steps'"),
                          ("[codegen]\npreview = -1.0\n", r"\[codegen\] preview = -1.0")):
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            config.load(path)
