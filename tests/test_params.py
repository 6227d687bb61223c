"""RobotParams: defaults, validation, TOML round trip."""

import math

import numpy as np
import pytest

from mecanum_mpc import RobotParams
from mecanum_mpc.params import NUMERIC_FIELDS


def test_defaults_are_the_reference_robot():
    p = RobotParams()
    assert (p.mass, p.inertia, p.wheel_radius, p.half_length) == (10.0, 0.4, 0.05, 0.2)
    assert (p.viscous_friction, p.rotational_friction, p.torque_max, p.wheel_speed_max) == (1.0, 0.2, 0.5, 40.0)
    assert p.torque_mapping.value == "seed"
    np.testing.assert_array_equal(p.to_vector(), [10.0, 0.4, 0.05, 0.2, 1.0, 0.2, 0.5, 40.0])
    assert RobotParams.from_vector(p.to_vector()) == p


@pytest.mark.parametrize("field", NUMERIC_FIELDS)
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_non_positive_nan_or_infinite_values_are_rejected(field, value):
    with pytest.raises(ValueError, match=rf"{field}={value!r} must be positive and finite"):
        RobotParams(**{field: value})


def test_wrong_types_and_unknown_mapping_are_rejected():
    with pytest.raises(ValueError, match="mass='10' must be a real number"):
        RobotParams(mass="10")
    with pytest.raises(ValueError, match="torque_mapping='sqrt2' is not one of: seed, power_consistent"):
        RobotParams(torque_mapping="sqrt2")


def test_toml_round_trip(tmp_path):
    p = RobotParams(mass=12.5, inertia=0.35, torque_mapping="power_consistent")
    path = tmp_path / "robot.toml"
    p.to_toml(path)
    assert RobotParams.from_toml(path) == p
    (tmp_path / "table.toml").write_text("[robot]\nmass = 11\n")
    assert RobotParams.from_toml(tmp_path / "table.toml").mass == 11.0


@pytest.mark.parametrize(
    "text, match",
    [
        ("mas = 10.0\n", "unknown key 'mas'"),
        ('mass = "heavy"\n', "mass='heavy' must be a real number"),
        ("torque_mapping = 3\n", "torque_mapping=3 must be a string"),
        ("mass = -2.0\n", "mass=-2.0 must be positive"),
        ("mass = \n", "is not valid TOML"),
        ("wheel_radius = true\n", "wheel_radius=True must be a real number"),
    ],
)
def test_bad_toml_is_rejected(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        RobotParams.from_toml(path)


def test_missing_toml_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        RobotParams.from_toml(tmp_path / "nope.toml")
