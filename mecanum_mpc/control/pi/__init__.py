"""The cascaded PI+Sat baseline: wheel-speed PIs with anti-windup, robot- and global-frame speed control, pose loop.

:mod:`.loops` holds the document's three layers (wheel PIs, robot-frame and global-frame speed control),
:mod:`.cascade` the pose loop around them (:class:`CascadedPI`), :mod:`.gains` the gains derived from the model.
Closed-loop tuning, which runs the simulator, lives above it in :mod:`mecanum_mpc.tuning`.
"""

from .cascade import CascadedPI
from .gains import (
    ACCEL_FRACTION,
    CASCADE_SEPARATION,
    WHEEL_BANDWIDTH_FRACTION,
    PIGains,
    WheelModes,
    default_gains,
    design_wheel_gains,
    wheel_modes,
)
from .loops import AntiWindup, GlobalSpeedController, RobotSpeedController, WheelPI

__all__ = [
    "AntiWindup",
    "WheelModes",
    "wheel_modes",
    "PIGains",
    "design_wheel_gains",
    "default_gains",
    "WHEEL_BANDWIDTH_FRACTION",
    "CASCADE_SEPARATION",
    "ACCEL_FRACTION",
    "WheelPI",
    "RobotSpeedController",
    "GlobalSpeedController",
    "CascadedPI",
]
