"""`mecanum-mpc config`: the controller configuration file (``--default`` prints one with every default)."""

from __future__ import annotations

import argparse
from typing import Any

from ._common import UsageError

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``config`` subcommand."""
    cfg = sub.add_parser("config", help="the controller configuration file (TOML) of --config")
    cfg.add_argument("--default", action="store_true",
                     help="print a commented configuration holding every key at its default")
    cfg.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Print the default configuration."""
    from ..config import default_toml

    if not args.default:
        raise UsageError("config: nothing to do; mecanum-mpc config --default > controller.toml writes a default file")
    print(default_toml(), end="")
    return 0
