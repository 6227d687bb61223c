"""What every command of the command line shares: one-line usage errors, argument types, safe output files."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from .._util import atomic_write

__all__ = [
    "UsageError",
    "Parser",
    "positive_float",
    "horizon",
    "check_output",
    "write_json",
    "load_params",
    "progress_bar",
]


class UsageError(Exception):
    """Bad input: reported in one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit status 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


# -- argument types -------------------------------------------------------------------------------
def positive_float(name: str) -> Any:
    """An argparse type: a positive, finite number of seconds, the error naming the option."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be a positive number of seconds")
        return value

    return parse


def horizon(text: str) -> int:
    """An argparse type: the MPC horizon, an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"horizon {text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"horizon {text!r} must be an integer >= 1")
    return value


# -- output files ---------------------------------------------------------------------------------
def check_output(path: Path | None, what: str) -> None:
    """Refuse an output path that cannot be written, before any work is done (``what``: the option's name)."""
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UsageError(f"--{what} {str(path)!r} is a directory, expected a file path")
    if not parent.is_dir():
        raise UsageError(f"--{what} {str(path)!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--{what} {str(path)!r}: directory {str(parent)!r} is not writable")


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON through a temporary file in the same folder: never a half-written file."""
    def dump(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, default=str)
            fh.write("\n")

    atomic_write(path, dump)


def load_params(path: Path | None) -> Any:
    """The robot parameters of ``--params`` (default: the reference robot)."""
    from ..params import RobotParams

    return RobotParams() if path is None else RobotParams.from_toml(path)


def progress_bar(args: argparse.Namespace, desc: str, unit: str = "step") -> Any:
    """A progress bar on stderr for work that takes more than 2 s (none with ``--quiet``, or off a terminal)."""
    from .._util import ProgressBar

    return ProgressBar(desc, unit=unit, disable=bool(getattr(args, "quiet", False)))
