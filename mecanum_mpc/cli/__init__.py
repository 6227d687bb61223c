"""The `mecanum-mpc` command line (see :mod:`.main`); ``python -m mecanum_mpc.cli`` runs it too.

Importing this package loads nothing heavy (the program starts in :mod:`.entry`); ``build_parser`` and
``main`` are :mod:`.main`'s, loaded on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["build_parser", "main"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        module = importlib.import_module(".main", __name__)
        for public in __all__:  # over the submodule's own name, as ``from .main import main`` would
            globals()[public] = getattr(module, public)
        return globals()[name]
    raise AttributeError(f"module 'mecanum_mpc.cli' has no attribute {name!r}")
