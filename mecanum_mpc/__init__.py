"""mecanum_mpc: model predictive control of mecanum-drive robots, built on CasADi.

One symbolic model of the robot (the lecture "Locomotion of a Mobile Robot in a 2D Space —
Mecanum Drive") drives the NMPC, the cascaded PI+Sat baseline, the simulator and the generated
C solver.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import kinematics, metrics
from ._version import __version__
from .control.base import Controller, ControlOutput, DelayCompensation, Feedforward, StepInfo
from .model import MecanumModel
from .params import RobotParams
from .sim import SimResult, register_plant, simulate

__all__ = [
    "__version__",
    "RobotParams",
    "MecanumModel",
    "TrackingOCP",
    "NMPC",
    "CascadedPI",
    "WheelPI",
    "Feedforward",
    "DelayCompensation",
    "Controller",
    "ControlOutput",
    "StepInfo",
    "simulate",
    "SimResult",
    "codegen",
    "trajectory",
    "metrics",
    "kinematics",
    "sweep",
    "logs",
    "tuning",
    "plotting",
    "animation",
    "config",
    "identify",
    "ParameterEstimator",
]

# Heavier parts load on first use, so that `import mecanum_mpc` and `mecanum-mpc --help` stay fast.
_LAZY = {
    "TrackingOCP": ("mecanum_mpc.control.nmpc", "TrackingOCP"),
    "NMPC": ("mecanum_mpc.control.nmpc", "NMPC"),
    "CascadedPI": ("mecanum_mpc.control.pi", "CascadedPI"),
    "WheelPI": ("mecanum_mpc.control.pi", "WheelPI"),
    "codegen": ("mecanum_mpc.codegen", None),
    "sweep": ("mecanum_mpc.sweep", None),
    "trajectory": ("mecanum_mpc.trajectory", None),
    "plotting": ("mecanum_mpc.plotting", None),
    "logs": ("mecanum_mpc.logs", None),
    "tuning": ("mecanum_mpc.tuning", None),
    "animation": ("mecanum_mpc.animation", None),
    "config": ("mecanum_mpc.config", None),
    "identify": ("mecanum_mpc.identify", None),
    "ParameterEstimator": ("mecanum_mpc.control.nmpc", "ParameterEstimator"),
}




def _mujoco_plant(params: RobotParams) -> Any:
    """``simulate(..., plant="mujoco")``: the MuJoCo room (the ``mujoco`` extra), imported only when asked for."""
    try:
        from .mujoco import MujocoPlant
    except ModuleNotFoundError as exc:
        if exc.name != "mujoco":
            raise
        raise ImportError("plant 'mujoco' needs MuJoCo: pip install 'mecanum_mpc[mujoco]'") from None
    return MujocoPlant(params)


# The root wires the rooms together: the sim knows plants only by the names registered with it.
register_plant("mujoco", _mujoco_plant)


def __getattr__(name: str) -> Any:
    try:
        module_name, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'mecanum_mpc' has no attribute {name!r}") from None
    module = importlib.import_module(module_name)
    value = module if attr is None else getattr(module, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
