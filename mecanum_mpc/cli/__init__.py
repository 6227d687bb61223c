"""The `mecanum-mpc` command line (see :mod:`.main`); ``python -m mecanum_mpc.cli`` runs it too."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
