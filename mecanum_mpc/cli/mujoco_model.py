"""`mecanum-mpc mujoco-model`: the MJCF of the robot with its rollers, a file MuJoCo's viewer opens."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import UsageError, check_output, count, load_params

__all__ = ["add_parser", "run", "require_mujoco"]


def add_parser(sub: Any) -> None:
    """The ``mujoco-model`` subcommand."""
    p = sub.add_parser("mujoco-model", help="write the MuJoCo model (MJCF) of the robot with its rollers")
    p.add_argument("--params", type=Path, default=None, help="robot parameters, TOML")
    p.add_argument("--rollers", type=count("rollers"), default=None, help="passive rollers per wheel (default 8)")
    p.add_argument("--out", type=Path, required=True, help="the MJCF file to write, ROBOT.xml")
    p.set_defaults(handler=run)


def require_mujoco() -> Any:
    """The ``mecanum_mpc.mujoco`` room; a one-line UsageError when MuJoCo is not installed."""
    try:
        from .. import mujoco
    except ModuleNotFoundError as exc:
        if exc.name != "mujoco":
            raise
        raise UsageError("MuJoCo is not installed: pip install 'mecanum_mpc[mujoco]'") from None
    return mujoco


def run(args: argparse.Namespace) -> int:
    """Write the MJCF (checked by compiling it in MuJoCo first); print where it went."""
    check_output(args.out, "out")
    params = load_params(args.params)
    room = require_mujoco()
    options = room.MujocoOptions() if args.rollers is None else room.MujocoOptions(rollers=args.rollers)
    room.MujocoPlant(params, options)  # compiles the model: a file MuJoCo would refuse is never written
    path = room.write_mjcf(args.out, params, options)
    print(f"wrote {path} ({options.rollers} rollers a wheel, timestep {options.timestep:g} s)")
    return 0
