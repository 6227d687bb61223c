"""The `mecanum-mpc` command line: one module a command (track and compare, codegen, bench, identify, config, plan, ...).

Bad input prints one line on stderr and exits with status 2; no output file is written then. Each command
lives in its own module with ``add_parser(subparsers)`` and a handler; this module only dispatches.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Sequence

from .._version import __version__
from . import bench, codegen, config, identify, mujoco_model, plan, track
from ._interrupt import finish, handled, interrupted
from ._common import EXIT_BROKEN_PIPE, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE, Parser, RunFailed, UsageError

__all__ = ["build_parser", "main"]

QUIET_HELP = "no progress bars (they appear on stderr, when it is a terminal, for work longer than 2 s)"


def build_parser() -> Parser:
    """The parser of every command."""
    parser = Parser(
        prog="mecanum-mpc",
        description="Model predictive control of mecanum-drive robots: run, compare, generate C, plan, configure.",
    )
    parser.add_argument("--version", action="version", version=f"mecanum-mpc {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    parser.add_argument("-q", "--quiet", action="store_true", help=QUIET_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    track.add_parsers(sub)
    codegen.add_parser(sub)
    bench.add_parser(sub)
    identify.add_parser(sub)
    config.add_parser(sub)
    plan.add_parser(sub)
    mujoco_model.add_parser(sub)
    for command in sub.choices.values():
        # also after the command (`track ... --quiet`); SUPPRESS keeps a --quiet given before it
        command.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help=QUIET_HELP)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status: 0; 2 for bad input (one line on stderr, nothing written);
    3 when a controller failed every control step (nothing written unless ``--keep-going``); 130 when interrupted
    (Ctrl-C, at any point, inside a solver too: one line, nothing half-written); 1, silently, when the reader of
    stdout closed it early (the files are written before the table is printed)."""
    with handled():
        try:
            status = _run(argv)
        except BaseException:  # a solver's own report of the interrupt (e.g. a SystemError) is the interrupt
            if not interrupted():
                raise
            status = EXIT_INTERRUPTED
        if interrupted():
            finish()
            sys.stderr.write("mecanum-mpc: interrupted\n")
            return EXIT_INTERRUPTED
        return status


def _run(argv: Sequence[str] | None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.verbose:
            logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
        if args.command is None:
            parser.print_usage(sys.stderr)
            sys.stderr.write("mecanum-mpc: error: a command is required (mecanum-mpc --help lists them)\n")
            return EXIT_USAGE
        return int(args.handler(args))
    except BrokenPipeError:  # the reader of stdout stopped early (| head): not an error of the run
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that Python's own flush at exit fails no more
        return EXIT_BROKEN_PIPE
    except (UsageError, ValueError, OSError, ImportError, RunFailed) as exc:
        if interrupted():
            raise KeyboardInterrupt from None
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        sys.stderr.write(f"mecanum-mpc: error: {first_line}\n")
        return EXIT_FAILED if isinstance(exc, RunFailed) else EXIT_USAGE
