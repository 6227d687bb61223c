"""A mecanum robot with passive rollers in MuJoCo, as a plant of the closed loop (the optional extra
``mecanum_mpc[mujoco]``): the MJCF written from RobotParams, the plant stepped under the controller's
zero-order hold. The only room of the package that imports ``mujoco``; see docs/mujoco.md."""

from __future__ import annotations

from .mjcf import WHEEL_GAMMA, MujocoOptions, mjcf, roller_geometry, wheel_positions, write_mjcf
from .plant import MujocoPlant

__all__ = ["MujocoOptions", "MujocoPlant", "mjcf", "write_mjcf", "roller_geometry", "wheel_positions", "WHEEL_GAMMA"]
