"""mecanum_mpc: model predictive control of mecanum-drive robots, built on CasADi.

One symbolic model of the robot (the lecture "Locomotion of a Mobile Robot in a 2D Space —
Mecanum Drive") drives the NMPC, the cascaded PI+Sat baseline, the simulator and the generated
C solver.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import _registry
from ._version import __version__

if TYPE_CHECKING:
    from . import kinematics, metrics
    from .control.base import Controller, ControlOutput, DelayCompensation, Feedforward, StepInfo
    from .model import MecanumModel
    from .params import RobotParams
    from .sim import SimResult, simulate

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

# Everything loads on first use: `import mecanum_mpc` imports neither numpy nor CasADi, so that the command line
# takes Ctrl-C before they load (see cli/entry.py) and `mecanum-mpc --help` stays fast.
_LAZY = {
    "kinematics": ("mecanum_mpc.kinematics", None),
    "metrics": ("mecanum_mpc.metrics", None),
    "Controller": ("mecanum_mpc.control.base", "Controller"),
    "ControlOutput": ("mecanum_mpc.control.base", "ControlOutput"),
    "DelayCompensation": ("mecanum_mpc.control.base", "DelayCompensation"),
    "Feedforward": ("mecanum_mpc.control.base", "Feedforward"),
    "StepInfo": ("mecanum_mpc.control.base", "StepInfo"),
    "MecanumModel": ("mecanum_mpc.model", "MecanumModel"),
    "RobotParams": ("mecanum_mpc.params", "RobotParams"),
    "SimResult": ("mecanum_mpc.sim", "SimResult"),
    "simulate": ("mecanum_mpc.sim", "simulate"),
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
    "register_plant": ("mecanum_mpc._registry", "register_plant"),
}


def _mujoco_plant(params: Any) -> Any:
    """``simulate(..., plant="mujoco")``: the MuJoCo room (the ``mujoco`` extra), imported only when asked for."""
    try:
        from .mujoco import MujocoPlant
    except ModuleNotFoundError as exc:
        if exc.name != "mujoco":
            raise
        raise ImportError("plant 'mujoco' needs MuJoCo: pip install 'mecanum_mpc[mujoco]'") from None
    return MujocoPlant(params)


# The root wires the rooms together: the sim knows plants only by the names registered with it (a registry of no
# imports: registering loads nothing).
_registry.register_plant("mujoco", _mujoco_plant)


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
