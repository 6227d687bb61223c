"""The `mecanum-mpc` program's entry point: takes Ctrl-C (:mod:`._interrupt`) before anything heavy is imported.

numpy, CasADi and OSQP load only inside :func:`main`, after SIGINT is blocked, so that their threads inherit
the blocked signal and an interrupt while they load ends the command like any other (status 130, one line).
An interrupted command ends the process at once, when every output has been put in place or removed: the
interpreter's own tidying of CasADi, matplotlib and the rest can take longer than the user should wait.
"""

from __future__ import annotations

import os
import sys
from typing import Sequence

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line (see :func:`mecanum_mpc.cli.main.main`); returns the exit status."""
    from ._interrupt import finish, handled, interrupted

    with handled():
        try:
            from .main import main as run

            status = run(argv)
        except KeyboardInterrupt:  # while importing, or a second Ctrl-C while the first was reported
            finish()
            sys.stderr.write("mecanum-mpc: interrupted\n")
            status = 130
        if status == 130 and interrupted():
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            os._exit(130)
        return status
