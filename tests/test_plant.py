"""The simulator's plant protocol: the model plant, plant objects, plant names (no MuJoCo needed)."""

import sys

import numpy as np
import pytest

import mecanum_mpc

from mecanum_mpc import MecanumModel, RobotParams, simulate, trajectory
from mecanum_mpc.control.base import ControlOutput, StepInfo
from mecanum_mpc.sim import ModelPlant, Plant, make_plant, plant_names


class _Constant:
    name = "constant"

    def __init__(self, model, u, dt):
        self.model, self.dt, self._u = model, dt, np.asarray(u, float)

    def reset(self, x0):
        pass

    def step(self, t, x, reference):
        return ControlOutput(self._u.copy(), StepInfo(True, "ok", 1, 0.0))


class _Frozen:
    """A plant that never moves and reports fixed wheel speeds: what simulate records is the plant's own."""

    name = "frozen"

    def __init__(self, params):
        self.params = params
        self.calls = []

    def reset(self, x0, dt):
        self.x = np.array(x0, float)
        self.calls.append(("reset", dt))

    def step(self, u, wrench):
        self.calls.append(("step", np.array(u)))
        return self.x

    def wheel_speeds(self):
        return np.array([1.0, 2.0, 3.0, 4.0])


def test_model_plant_by_object_or_name_gives_the_model_plants_run():
    model = MecanumModel(variant="seed")
    ctrl = _Constant(model, [0.1, -0.05, 0.2, 0.0], 0.01)
    ref = trajectory.line()
    x0 = np.zeros(6)
    base = simulate(ctrl, ref, x0, duration=1.0, dt=0.05, plant=MecanumModel(variant="rigid_body"), substeps=2)
    wrapped = simulate(ctrl, ref, x0, duration=1.0, dt=0.05, plant=ModelPlant(MecanumModel(variant="rigid_body"), 2))
    named = simulate(ctrl, ref, x0, duration=1.0, dt=0.05, plant="rigid_body", substeps=2)
    np.testing.assert_array_equal(base.x, named.x)
    np.testing.assert_array_equal(base.x, wrapped.x)
    assert named.plant_variant == "rigid_body"
    # the recorded wheel speeds are the inverse kinematics of the recorded velocities (the model plant's)
    J = np.array([[1, -1, -0.4], [1, 1, 0.4], [1, 1, -0.4], [1, -1, 0.4]]) / 0.05
    np.testing.assert_allclose(base.wheel_speeds, base.x[:, 3:] @ J.T, atol=1e-12)
    # and the run moved: 1 s of torques from rest, the wheel-1 speed is far from 0
    assert abs(base.wheel_speeds[-1, 0]) > 0.1


def test_a_plant_object_is_stepped_once_a_control_period_and_its_wheel_speeds_recorded():
    params = RobotParams()
    plant = _Frozen(params)
    assert isinstance(plant, Plant)
    ctrl = _Constant(MecanumModel(params), [0.1, 0.1, 0.1, 0.1], 0.01)
    res = simulate(ctrl, trajectory.line(), np.zeros(6), duration=0.5, dt=0.05, plant=plant)
    assert plant.calls[0] == ("reset", 0.01)
    assert sum(1 for c in plant.calls if c[0] == "step") == 50
    np.testing.assert_array_equal(res.x, 0.0)
    np.testing.assert_array_equal(res.wheel_speeds, np.tile([1.0, 2.0, 3.0, 4.0], (11, 1)))
    assert res.plant_variant == "frozen"


def test_unknown_plant_names_and_objects_are_refused():
    ctrl = _Constant(MecanumModel(), np.zeros(4), 0.01)
    with pytest.raises(ValueError, match="plant='slipp' is not one of: mujoco, seed, rigid_body, slip"):
        simulate(ctrl, trajectory.line(), np.zeros(6), duration=0.1, plant="slipp")
    with pytest.raises(ValueError, match="must be a MecanumModel, a SlipPlant, a Plant"):
        simulate(ctrl, trajectory.line(), np.zeros(6), duration=0.1, plant=object())
    assert {"seed", "rigid_body", "slip", "mujoco"} <= set(plant_names())


def test_mujoco_plant_name_without_mujoco_is_a_one_line_import_error(monkeypatch):
    for name in [m for m in sys.modules if m == "mujoco" or m.startswith(("mujoco.", "mecanum_mpc.mujoco"))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now fails as if it were not installed
    monkeypatch.delattr(mecanum_mpc, "mujoco", raising=False)
    with pytest.raises(ImportError, match=r"^plant 'mujoco' needs MuJoCo: pip install 'mecanum_mpc\[mujoco\]'$"):
        make_plant("mujoco", RobotParams())


def test_cli_without_mujoco_says_so_in_one_line(monkeypatch, tmp_path, capsys):
    from mecanum_mpc.cli.main import main

    for name in [m for m in sys.modules if m == "mujoco" or m.startswith(("mujoco.", "mecanum_mpc.mujoco"))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mujoco", None)
    monkeypatch.delattr(mecanum_mpc, "mujoco", raising=False)
    out = tmp_path / "robot.xml"
    assert main(["mujoco-model", "--out", str(out)]) == 2
    assert main(["track", "--plant", "mujoco", "--controller", "pi", "--duration", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mecanum-mpc: error: MuJoCo is not installed: pip install 'mecanum_mpc[mujoco]'"] * 2
    assert not out.exists()
