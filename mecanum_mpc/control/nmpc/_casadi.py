"""CasADi glue shared by the NMPC's parts: a zero-copy evaluator, the telling line of an error, constants, JIT
options."""

from __future__ import annotations

import shutil
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..._util import bind

__all__ = ["bind", "last_line", "constant", "sparse_constant", "jit_options"]


def last_line(exc: BaseException) -> str:
    """The telling line of a CasADi exception (its messages carry a trail of C++ source locations)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    lines = [line.split(": ", 1)[1] if ".cpp:" in line.split(": ", 1)[0] and ": " in line else line for line in lines]
    for line in lines:
        if "option" in line.lower() and not line.startswith("Use print_options"):
            return line
    return lines[-1] if lines else type(exc).__name__


def constant(expr: Any) -> np.ndarray:
    """The numeric value of a constant SX expression, dense."""
    return np.array(ca.evalf(expr), dtype=float)


def sparse_constant(expr: Any) -> sp.csc_matrix:
    """The numeric value of a constant SX matrix as a scipy CSC matrix, without densifying it (the QP's
    matrices grow with the horizon squared)."""
    value = ca.evalf(expr)
    spy = value.sparsity()
    data = np.array(value.nonzeros(), dtype=float)
    out = sp.csc_matrix((data, np.array(spy.row()), np.array(spy.colind())), shape=value.shape)
    out.eliminate_zeros()
    return out


def jit_options(directory: str) -> dict[str, Any]:
    """CasADi options that compile the functions with the system C compiler into ``directory``.

    ValueError when there is no C compiler (gcc, cc or clang) on the PATH.
    """
    compiler = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if compiler is None:
        raise ValueError("jit=True needs a C compiler (gcc, cc or clang) on the PATH")
    return {
        "jit": True,
        "compiler": "shell",
        "jit_temp_suffix": True,
        "jit_cleanup": False,  # the directory is removed right after the build (the libraries stay loaded)
        "jit_options": {
            "compiler": compiler,
            "flags": ["-O2"],
            "directory": directory + "/",
            "verbose": False,
            "cleanup": False,
        },
    }
