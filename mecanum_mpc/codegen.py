"""C code of the NMPC's real-time iteration: generate it, build it offline, load it back as a controller.

:func:`generate` writes a self-contained C99 solver for one :class:`~mecanum_mpc.control.nmpc.TrackingOCP`
into a directory; :func:`build` compiles it (a shared library and a closed-loop example) with the system C
compiler; :func:`load` returns a :class:`CompiledNMPC`, a :class:`~mecanum_mpc.control.base.Controller`
backed by the library through ctypes, usable anywhere an ``NMPC`` is.

What the C step does: one real-time iteration of the QP of the Python ``"rti"`` backend
(``mecanum_mpc/control/nmpc.py``), with the same conventions. It shifts the previous primal solution by one
stage (right after ``reset(x0)``: x0 repeated with zero torques, no feed-forward, as the Python backend),
moves the guess by whole turns when the measured heading jumped by them, linearizes the RK4 discretization at
every stage (CasADi-generated C: ``x_next``, ``A = dF/dx``, ``B = dF/du``), unwraps the reference window's
heading and re-anchors it to the measured heading, solves the Gauss-Newton QP once (``x_0 = x_hat``),
applies the first input clamped to the torque limits and times itself with ``CLOCK_MONOTONIC``. A failed QP
or a non-finite measurement gives the last successful plan's next input (zero when there is none, or past
its end), ``success=False, fallback=True``, exactly as the Python backend. The step allocates no memory.

Files written (nothing outside ``out_dir``)::

    mmpc_solver.h     the C API (extern "C"): mmpc_create/free, reset, set_params, step, get_prediction, ...
    mmpc_solver.c     the step: shift, linearization, QP, fallback, clamp, timing (both QP routes)
    mmpc_config.h     horizon, dt, weights, limits, QP settings of this problem
    mmpc_model.c/.h   CasADi-generated: mmpc_lin (x_next, A, B), mmpc_wheel_jac (J(p)), mmpc_plant (example)
    example_main.c    closed loop on the reference lemniscate against an RK4 plant (10 substeps)
    Makefile, CMakeLists.txt, manifest.json, README.md

The QP route, and why (``qp_solver``; numbers from ``benchmarks/results/codegen.md``, this 2-vCPU machine):

- ``"daqp"`` (default): a Riccati recursion of the QP without inequalities gives its unconstrained optimum
  and, by completion of squares, the parametrization ``u_k = u*_k + K_k dz_k + L_k^-T y_k`` of every
  dynamically feasible trajectory with cost ``J* + |y|^2 / 2``: the QP becomes a least-distance problem
  (LDP) in y, which DAQP (the casadi wheel's dual active-set solver, ``H = NULL`` LDP mode) solves exactly.
  Only the rows that matter enter it: those active at the previous step (shifted, also DAQP's warm start)
  and those the iterate violates, each computed by one adjoint sweep; rows are added until the solution
  violates none (exact: a convex QP's optimum over a subset of its constraints that satisfies the rest is
  the optimum). Wheel-speed rows enter hard; when every wheel-row multiplier is at most ``slack_l1`` that
  is the soft problem's solution (exact penalty, slacks 0); else the LDP is solved again with one slack per
  wheel row, ``rho1 s + rho2 s^2 = sigma^2 / 2 + const`` with ``sigma = sqrt(2 rho2) (s + rho1 / (2 rho2))
  >= rho1 / sqrt(2 rho2)``, so the problem stays an LDP and exact. Cost: one Riccati factorization (linear
  in N; no condensed Hessian is ever formed, unlike full condensing whose cost grows with N^3) and DAQP's
  work on the few active rows. Measured at N = 20: C-level median 13 us, cold first step 0.5 ms, through
  Python about 1/70 of IPOPT; 9 / 13 / 25 / 50 us at N = 10 / 20 / 40 / 80. The p99 (about 4-5 x the
  median) comes from the start-up transient, where some 40 torque rows are active and DAQP's warm start
  re-factorizes them. Links DAQP statically: the library needs only libc and libm.
- ``"hpipm"``: HPIPM's sparse OCP QP interior-point solver through its own C API (``d_ocp_qp_dim``, ...,
  ``d_ocp_qp_ipm_ws``, created once in ``mmpc_create``; CasADi's generated ``conic('hpipm')`` is not used,
  it leaves solver arguments uninitialized), x_0 eliminated, wheel rows as HPIPM soft constraints
  (``idxs_rev``, ``Zl/Zu/zl/zu``). Linear in N as well, but 5-6 interior-point iterations per step with the
  casadi wheel's generic BLASFEO: about 20 x slower than "daqp" here (260 us at N = 20), and exact only to
  its tolerances (inputs within about 1e-6 of "daqp"). HPIPM and BLASFEO are shared libraries: linked with
  an rpath to the casadi wheel's folder.

Routes measured by others on this machine kind (``issues show 5``): full condensing + DAQP 43.5 us (hard
limits only: with the L1 + L2 slacks as variables the dense QP doubles to 160 variables), HPIPM 91 us (hard
limits, warm start), OSQP embedded 173 us (approximate at its default tolerances), acados 135 us.

Another target (an ARM robot computer, say) needs the QP library built for it (DAQP for "daqp"; BLASFEO with
the target's ``TARGET`` and HPIPM for "hpipm"), then ``make CASADI_DIR=...`` or CMake with ``-DQP_DIR=...``;
the generated C itself needs only a C99 compiler, libc and libm. The manifest records this, the versions
and the build flags.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import logging
import math
import os
import shlex
import shutil
import subprocess
import time
import weakref
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import casadi as ca
import numpy as np

from . import kinematics
from ._version import __version__
from .control.base import ControlOutput, StepInfo, check_state
from .model import MecanumModel
from .params import NUMERIC_FIELDS, RobotParams

if TYPE_CHECKING:
    from .control.nmpc import TrackingOCP
    from .trajectory import Trajectory

__all__ = [
    "QP_SOLVERS",
    "HPIPM_MODES",
    "DEFAULT_QP_OPTIONS",
    "STATUS_TEXT",
    "BuildResult",
    "CompiledNMPC",
    "generate",
    "build",
    "load",
    "casadi_paths",
]

logger = logging.getLogger(__name__)

NX, NU, NP = MecanumModel.nx, MecanumModel.nu, MecanumModel.n_params

#: QP routes of the generated code (see the module docstring).
QP_SOLVERS: tuple[str, ...] = ("daqp", "hpipm")
#: HPIPM's modes, by name, with their enum value in ``hpipm_common.h``.
HPIPM_MODES: dict[str, int] = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: Default QP settings (``qp_options`` of :func:`generate`): HPIPM's (the "hpipm" route) and DAQP's (the
#: "daqp" route: ``daqp_primal_tol``, the constraint violation it accepts, ``daqp_iter_limit``).
DEFAULT_QP_OPTIONS: dict[str, Any] = {
    "mode": "speed",
    "iter_max": 50,
    "mu0": 10.0,
    "tol_stat": 1e-8,
    "tol_eq": 1e-8,
    "tol_ineq": 1e-8,
    "tol_comp": 1e-8,
    "daqp_primal_tol": 1e-9,
    "daqp_iter_limit": 1000,
}
#: Control steps of the plant's RK4 integrator per control interval in ``example_main.c``.
PLANT_SUBSTEPS = 10
#: Status codes of ``mmpc_step`` (``enum mmpc_status`` in ``mmpc_solver.h``) and their text.
STATUS_TEXT: dict[int, str] = {
    0: "success",
    1: "qp_max_iter",
    2: "qp_min_step",
    3: "qp_nan",
    4: "qp_inconsistent",
    5: "bad_measurement",
    6: "bad_reference",
    7: "bad_argument",
    8: "qp_failed",
    9: "qp_infeasible",
}

LIBRARY_NAME = "libmmpc.so"
EXAMPLE_NAME = "example_main"
MANIFEST_NAME = "manifest.json"
_TEMPLATES = ("mmpc_solver.h", "mmpc_solver.c", "example_main.c")
_GENERATED = (
    "mmpc_config.h",
    "mmpc_model.c",
    "mmpc_model.h",
    *_TEMPLATES,
    "Makefile",
    "CMakeLists.txt",
    "README.md",
    MANIFEST_NAME,
)
_BUILD_OUTPUTS = (LIBRARY_NAME, EXAMPLE_NAME, "mmpc_solver.o", "mmpc_model.o", "example_main.o")
CFLAGS: tuple[str, ...] = ("-std=c99", "-O3", "-Wall", "-fPIC")


# -- paths of the casadi wheel's QP libraries -----------------------------------------------------------
def casadi_paths(qp_solver: str | None = None) -> dict[str, Path]:
    """Where the casadi wheel keeps the QP solvers' headers and libraries (from ``casadi.__file__``).

    Parameters
    ----------
    qp_solver : {"daqp", "hpipm"}, optional
        Check that this route's headers and library are there (default: check nothing).

    Returns
    -------
    dict
        ``{"root": folder of the casadi package (libdaqpstat.a, libhpipm.so, libblasfeo.so),
        "include": its include/}``.

    Raises
    ------
    ValueError
        If the route's headers or library are missing from the wheel.
    """
    root = Path(ca.__file__).resolve().parent
    include = root / "include"
    needed = {
        "daqp": (include / "daqp" / "api.h", root / "libdaqpstat.a"),
        "hpipm": (include / "hpipm_d_ocp_qp_ipm.h", include / "blasfeo_common.h", root / "libhpipm.so",
                  root / "libblasfeo.so"),
    }.get(qp_solver or "", ())
    for path in needed:
        if not path.exists():
            raise ValueError(f"the casadi installation at {str(root)!r} has no {path.name}, which the "
                             f"{qp_solver!r} QP route needs")
    return {"root": root, "include": include}


# -- generate -----------------------------------------------------------------------------------------
def _c_double(value: float) -> str:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"cannot write the non-finite value {v!r} into C code")
    text = repr(v)
    return text if any(c in text for c in ".eE") else text + ".0"


def _c_array(values: Any) -> str:
    flat = np.asarray(values, dtype=float).ravel(order="F")  # column-major, like CasADi and HPIPM
    return "{" + ", ".join(_c_double(v) for v in flat) + "}"


def _ocp_data(ocp: "TrackingOCP") -> dict[str, Any]:
    """The numbers of the problem, validated, as plain Python values."""
    for name in ("model", "horizon", "dt", "Q", "R", "Qf", "soft_wheel_speed", "slack_l1", "slack_l2"):
        if not hasattr(ocp, name):
            raise ValueError(f"ocp={ocp!r} is not a TrackingOCP (it has no {name!r})")
    model = ocp.model
    if not isinstance(model, MecanumModel):
        raise ValueError(f"ocp.model={model!r} must be a MecanumModel")
    S = getattr(ocp, "torque_rate_weight", None)
    data: dict[str, Any] = {
        "horizon": int(ocp.horizon),
        "dt": float(ocp.dt),
        "substeps": int(getattr(ocp, "substeps", 1)),
        "Q": np.asarray(ocp.Q, dtype=float),
        "R": np.asarray(ocp.R, dtype=float),
        "Qf": np.asarray(ocp.Qf, dtype=float),
        "S": np.zeros((NU, NU)) if S is None else np.asarray(S, dtype=float),
        "torque_rate": S is not None,
        "soft_wheel_speed": bool(ocp.soft_wheel_speed),
        "slack_l1": float(ocp.slack_l1),
        "slack_l2": float(ocp.slack_l2),
    }
    for name, shape in (("Q", (NX, NX)), ("R", (NU, NU)), ("Qf", (NX, NX)), ("S", (NU, NU))):
        if data[name].shape != shape or not np.all(np.isfinite(data[name])):
            raise ValueError(f"ocp.{name} must be a finite {shape} matrix, got {data[name]!r}")
    if data["horizon"] < 1 or not (math.isfinite(data["dt"]) and data["dt"] > 0) or data["substeps"] < 1:
        raise ValueError(f"ocp has horizon={data['horizon']}, dt={data['dt']}, substeps={data['substeps']}: "
                         "need horizon >= 1, dt > 0, substeps >= 1")
    return data


def _qp_options(qp_options: Mapping[str, Any] | None) -> dict[str, Any]:
    opts = dict(DEFAULT_QP_OPTIONS)
    for key, value in (qp_options or {}).items():
        if key not in DEFAULT_QP_OPTIONS:
            raise ValueError(f"qp_options key {key!r} is not one of: {', '.join(DEFAULT_QP_OPTIONS)}")
        opts[key] = value
    if opts["mode"] not in HPIPM_MODES:
        raise ValueError(f"qp_options mode={opts['mode']!r} is not one of: {', '.join(HPIPM_MODES)}")
    for key in ("iter_max", "daqp_iter_limit"):
        v = opts[key]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"qp_options {key}={v!r} must be an integer >= 1")
        opts[key] = int(v)
    for key in ("mu0", "tol_stat", "tol_eq", "tol_ineq", "tol_comp", "daqp_primal_tol"):
        v = opts[key]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"qp_options {key}={v!r} must be a positive number")
        opts[key] = float(v)
    return opts


def _prepare_out_dir(out_dir: str | os.PathLike[str], overwrite: bool) -> Path:
    out = Path(out_dir)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"out_dir {str(out)!r} exists and is not a directory")
        if not overwrite:
            raise ValueError(f"out_dir {str(out)!r} already exists: pass overwrite=True (--overwrite) to replace its files")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"out_dir {str(out)!r} is not writable")
        for name in (*_GENERATED, *_BUILD_OUTPUTS):  # only what generate/build write: nothing else is touched
            (out / name).unlink(missing_ok=True)
        return out
    parent = out.parent if str(out.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"out_dir {str(out)!r} cannot be created: its parent {str(parent)!r} is not a directory")
    if not parent.is_dir():
        raise ValueError(f"out_dir {str(out)!r}: its parent directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"out_dir {str(out)!r}: its parent directory {str(parent)!r} is not writable")
    try:
        out.mkdir()
    except OSError as exc:
        raise ValueError(f"out_dir {str(out)!r} cannot be created: {exc}") from None
    return out


def _casadi_functions(ocp: "TrackingOCP", data: dict[str, Any]) -> list[ca.Function]:
    model: MecanumModel = ocp.model
    F = model.discretize(data["dt"], steps=data["substeps"], parametric=True)
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP)
    xn = F(x, u, p)
    lin = ca.Function(
        "mmpc_lin",
        [x, u, p],
        [xn, ca.densify(ca.jacobian(xn, x)), ca.densify(ca.jacobian(xn, u))],
        ["x", "u", "p"],
        ["x_next", "A", "B"],
    )
    J = ca.densify(kinematics.inverse_kinematics_matrix(model.symbolic_params(p)))
    wheel = ca.Function("mmpc_wheel_jac", [p], [J], ["p"], ["J"])
    plant_F = model.discretize(data["dt"], steps=PLANT_SUBSTEPS, parametric=True)
    plant = ca.Function("mmpc_plant", [x, u, p], [plant_F(x, u, p)], ["x", "u", "p"], ["x_next"])
    return [lin, wheel, plant]


def _config_header(data: dict[str, Any], p: np.ndarray, opts: dict[str, Any], qp_solver: str) -> str:
    nz = NX + NU if data["torque_rate"] else NX
    lines = [
        "/* mmpc_config.h - the numbers of this generated solver (written by mecanum_mpc.codegen; regenerate,",
        " * do not edit). Matrices are column-major. */",
        "#ifndef MMPC_CONFIG_H",
        "#define MMPC_CONFIG_H",
        "",
        f"#define MMPC_N {data['horizon']}            /* horizon, intervals */",
        f"#define MMPC_DT {_c_double(data['dt'])}          /* interval and control period, s */",
        f"#define MMPC_SUBSTEPS {data['substeps']}     /* RK4 steps per interval in the prediction model */",
        "#define MMPC_NX 6",
        "#define MMPC_NU 4",
        "#define MMPC_NP 8",
        f"#define MMPC_NZ {nz}           /* QP state size (6, or 10 with the torque-rate weight) */",
        f"#define MMPC_SOFT {int(data['soft_wheel_speed'])}         /* soft wheel-speed limits (slacks) */",
        f"#define MMPC_TORQUE_RATE {int(data['torque_rate'])}  /* torque-rate weight S present */",
        f"#define MMPC_SLACK_L1 {_c_double(data['slack_l1'])}",
        f"#define MMPC_SLACK_L2 {_c_double(data['slack_l2'])}",
        f"#define MMPC_Q_INIT {_c_array(data['Q'])}",
        f"#define MMPC_R_INIT {_c_array(data['R'])}",
        f"#define MMPC_QF_INIT {_c_array(data['Qf'])}",
        f"#define MMPC_S_INIT {_c_array(data['S'])}",
        "/* default parameters: mass, inertia, wheel_radius, half_length, viscous_friction,",
        " * rotational_friction, torque_max, wheel_speed_max */",
        f"#define MMPC_P_INIT {_c_array(p)}",
        f"#define MMPC_PLANT_SUBSTEPS {PLANT_SUBSTEPS}  /* example_main.c's plant */",
        "",
        f'#define MMPC_QP_SOLVER_NAME "{qp_solver}"',
        f"#define MMPC_QP_DAQP {int(qp_solver == 'daqp')}  /* 1: Riccati LDP + DAQP; 0: HPIPM */",
        f"#define MMPC_DAQP_PRIMAL_TOL {_c_double(opts['daqp_primal_tol'])}",
        f"#define MMPC_DAQP_ITER_LIMIT {opts['daqp_iter_limit']}",
        f"#define MMPC_HPIPM_MODE {HPIPM_MODES[opts['mode']]}  /* {opts['mode']} */",
        f"#define MMPC_HPIPM_ITER_MAX {opts['iter_max']}",
        f"#define MMPC_HPIPM_MU0 {_c_double(opts['mu0'])}",
        f"#define MMPC_HPIPM_TOL_STAT {_c_double(opts['tol_stat'])}",
        f"#define MMPC_HPIPM_TOL_EQ {_c_double(opts['tol_eq'])}",
        f"#define MMPC_HPIPM_TOL_INEQ {_c_double(opts['tol_ineq'])}",
        f"#define MMPC_HPIPM_TOL_COMP {_c_double(opts['tol_comp'])}",
        "",
        "#endif /* MMPC_CONFIG_H */",
        "",
    ]
    return "\n".join(lines)


def _makefile(ca_root: Path, qp_solver: str) -> str:
    if qp_solver == "daqp":
        libs_note = "DAQP, linked statically (libdaqpstat.a)"
        ldlibs = "$(QP_LIB)/libdaqpstat.a -lm"
        ldflags = "-Wl,-z,now"
        target_note = "libdaqpstat.a (DAQP, double precision)"
    else:
        libs_note = "HPIPM and BLASFEO, linked as shared libraries with an rpath"
        ldlibs = "-L$(QP_LIB) -lhpipm -lblasfeo -lm"
        ldflags = "-Wl,-rpath,$(QP_LIB) -Wl,-z,now"
        target_note = "libhpipm.so and libblasfeo.so"
    return f"""# Makefile of a generated mecanum_mpc solver. `make` builds {LIBRARY_NAME} and {EXAMPLE_NAME}.
# QP library: {libs_note}, from the casadi wheel found at generation time. For another target, build it for
# that target and point CASADI_DIR (or QP_INC, QP_LIB) at a folder holding include/ and {target_note}.
CASADI_DIR ?= {ca_root}
QP_INC ?= $(CASADI_DIR)/include
QP_LIB ?= $(CASADI_DIR)
CC ?= cc
CFLAGS ?= {' '.join(CFLAGS)}
CPPFLAGS += -I. -I$(QP_INC)
LDLIBS += {ldlibs}
LDFLAGS += {ldflags}

SOURCES = mmpc_solver.c mmpc_model.c
HEADERS = mmpc_solver.h mmpc_config.h mmpc_model.h

all: {LIBRARY_NAME} {EXAMPLE_NAME}

{LIBRARY_NAME}: $(SOURCES) $(HEADERS)
\t$(CC) $(CPPFLAGS) $(CFLAGS) -shared -o $@ $(SOURCES) $(LDFLAGS) $(LDLIBS)

{EXAMPLE_NAME}: example_main.c $(SOURCES) $(HEADERS)
\t$(CC) $(CPPFLAGS) $(CFLAGS) -o $@ example_main.c $(SOURCES) $(LDFLAGS) $(LDLIBS)

run: {EXAMPLE_NAME}
\t./{EXAMPLE_NAME} -q

clean:
\trm -f {LIBRARY_NAME} {EXAMPLE_NAME} *.o

.PHONY: all run clean
"""


def _cmakelists(ca_root: Path, qp_solver: str) -> str:
    if qp_solver == "daqp":
        find = 'find_library(DAQP_LIBRARY NAMES libdaqpstat.a daqpstat PATHS "${QP_DIR}" NO_DEFAULT_PATH REQUIRED)'
        link = '"${DAQP_LIBRARY}" m'
        rpath = ""
        note = "libdaqpstat.a (DAQP, static)"
    else:
        find = ('find_library(HPIPM_LIBRARY hpipm PATHS "${QP_DIR}" NO_DEFAULT_PATH REQUIRED)\n'
                'find_library(BLASFEO_LIBRARY blasfeo PATHS "${QP_DIR}" NO_DEFAULT_PATH REQUIRED)')
        link = '"${HPIPM_LIBRARY}" "${BLASFEO_LIBRARY}" m'
        rpath = 'set_target_properties(mmpc PROPERTIES BUILD_RPATH "${QP_DIR}" INSTALL_RPATH "${QP_DIR}")\n'
        note = "libhpipm.so and libblasfeo.so (HPIPM, BLASFEO, shared)"
    return f"""# CMake build of a generated mecanum_mpc solver: the shared library mmpc and example_main.
# QP library: {note}, the casadi wheel's by default; for another target pass -DQP_DIR=<folder with include/
# and the library built for that target>.
cmake_minimum_required(VERSION 3.10)
project(mmpc C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_C_FLAGS_RELEASE "-O3")
set(QP_DIR "{ca_root}" CACHE PATH "folder with include/ and the QP library")

{find}

add_library(mmpc SHARED mmpc_solver.c mmpc_model.c)
target_include_directories(mmpc PUBLIC "${{CMAKE_CURRENT_SOURCE_DIR}}" "${{QP_DIR}}/include")
target_compile_options(mmpc PRIVATE -Wall)
target_link_libraries(mmpc PUBLIC {link})
{rpath}
add_executable(example_main example_main.c)
target_compile_options(example_main PRIVATE -Wall)
target_link_libraries(example_main PRIVATE mmpc)
"""


def _readme(data: dict[str, Any], manifest: dict[str, Any]) -> str:
    return f"""# Generated NMPC solver (mecanum_mpc {__version__})

Real-time iteration of the tracking NMPC: horizon N = {data['horizon']}, dt = {data['dt']} s,
QP route "{manifest['qp_solver']}". See `mmpc_solver.h` for the API and `manifest.json` for every setting.

    make            # libmmpc.so and example_main (see the Makefile for the QP library)
    ./example_main  # closed loop on the reference lemniscate; -q: summary only; -o traj.csv

Minimal use (no allocation after mmpc_create):

    mmpc_solver *s = mmpc_create();
    mmpc_reset(s, x0);
    /* every dt: */ mmpc_step(s, x_hat, ref, u, &info);   /* ref: (N + 1) x 6 reference states */
    mmpc_free(s);

Another target: {manifest['rebuild_for_another_target']}
"""


def generate(
    ocp: "TrackingOCP",
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    qp_solver: str = "daqp",
    qp_options: Mapping[str, Any] | None = None,
) -> Path:
    """Write the C solver of the real-time iteration of ``ocp`` into ``out_dir``.

    Parameters
    ----------
    ocp : TrackingOCP
        The problem: model (its parameters are the solver's default parameters, changeable at run time with
        ``mmpc_set_params``), horizon, dt, weights, soft or hard wheel-speed limits, substeps.
    out_dir : str or path-like
        The output directory. It is created (its parent must exist and be writable); an existing one is
        refused unless ``overwrite``, and then only the files this module writes are replaced.
    overwrite : bool, default False
    qp_solver : {"daqp", "hpipm"}
        The QP route (see the module docstring): "daqp" (default) the Riccati-based LDP solved by DAQP,
        exact and fastest here, DAQP linked statically; "hpipm" HPIPM's sparse interior-point solver.
    qp_options : mapping, optional
        Keys of :data:`DEFAULT_QP_OPTIONS`: for "hpipm" ``mode`` ("speed_abs", "speed", "balance",
        "robust"), ``iter_max``, ``mu0``, ``tol_stat``, ``tol_eq``, ``tol_ineq``, ``tol_comp``; for "daqp"
        ``daqp_primal_tol``, ``daqp_iter_limit``.

    Returns
    -------
    pathlib.Path
        ``out_dir``.

    Raises
    ------
    ValueError
        An existing ``out_dir`` without ``overwrite`` (naming it), a parent that does not exist or is not
        writable, an unknown ``qp_solver`` or option, or an invalid problem.
    """
    if qp_solver not in QP_SOLVERS:
        raise ValueError(f"qp_solver={qp_solver!r} is not one of: {', '.join(QP_SOLVERS)}")
    data = _ocp_data(ocp)
    opts = _qp_options(qp_options)
    paths = casadi_paths(qp_solver)
    model: MecanumModel = ocp.model
    p = model.p_nominal
    functions = _casadi_functions(ocp, data)  # before touching the disk: a failure leaves nothing behind
    out = _prepare_out_dir(out_dir, overwrite)

    cg = ca.CodeGenerator(
        "mmpc_model.c",
        {"with_header": True, "casadi_real": "double", "casadi_int": "int", "main": False, "mex": False,
         "with_mem": False, "verbose": False},
    )
    for f in functions:
        cg.add(f)
    cg.generate(str(out) + os.sep)

    for name in _TEMPLATES:
        text = resources.files("mecanum_mpc").joinpath("_csrc", name).read_text(encoding="utf-8")
        (out / name).write_text(text, encoding="utf-8")
    (out / "mmpc_config.h").write_text(_config_header(data, p, opts, qp_solver), encoding="utf-8")
    (out / "Makefile").write_text(_makefile(paths["root"], qp_solver), encoding="utf-8")
    (out / "CMakeLists.txt").write_text(_cmakelists(paths["root"], qp_solver), encoding="utf-8")

    manifest = _manifest(ocp, data, opts, paths, qp_solver)
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    (out / "README.md").write_text(_readme(data, manifest), encoding="utf-8")
    logger.info("generated the C solver (N=%d, dt=%g s) in %s", data["horizon"], data["dt"], out)
    return out


def _versions() -> dict[str, str]:
    versions = {
        "mecanum_mpc": __version__,
        "casadi": ca.__version__,  # type: ignore[attr-defined]  # casadi's __init__.pyi omits __version__
        "numpy": np.__version__,
    }
    try:
        import osqp

        versions["osqp"] = str(getattr(osqp, "__version__", "unknown"))
    except ImportError:  # pragma: no cover - osqp is a dependency
        versions["osqp"] = "not installed"
    return versions


def _link_libraries(paths: dict[str, Path], qp_solver: str) -> list[str]:
    """The linker arguments of the QP library: DAQP static, or HPIPM and BLASFEO shared (with an rpath)."""
    root = str(paths["root"])
    if qp_solver == "daqp":
        return [str(paths["root"] / "libdaqpstat.a"), "-lm", "-Wl,-z,now"]
    return [f"-L{root}", "-lhpipm", "-lblasfeo", "-lm", f"-Wl,-rpath,{root}", "-Wl,-z,now"]


def _manifest(
    ocp: "TrackingOCP", data: dict[str, Any], opts: dict[str, Any], paths: dict[str, Path], qp_solver: str
) -> dict[str, Any]:
    model: MecanumModel = ocp.model
    daqp = qp_solver == "daqp"
    if daqp:
        formulation = (
            "LDP by a Riccati recursion (u = u* + K dz + L^-T y, cost J* + |y|^2/2); rows of the previously "
            "active and the violated constraints by adjoint sweeps; DAQP dual active set, warm-started; wheel-speed "
            "rows hard first, with the exact-penalty check (multipliers <= slack_l1), else solved again with a "
            "slack per wheel row (sigma = sqrt(2 slack_l2) (s + slack_l1 / (2 slack_l2)) in the LDP)"
        )
    else:
        formulation = (
            "sparse OCP QP, x0 eliminated, wheel-speed rows as soft general constraints "
            "(HPIPM idxs_rev, Zl=Zu=2 slack_l2, zl=zu=slack_l1)"
        )
    if data["torque_rate"]:
        formulation += "; state augmented with u_{k-1} for the torque-rate weight"
    return {
        "generator": f"mecanum_mpc.codegen {__version__}",
        "horizon": data["horizon"],
        "dt": data["dt"],
        "substeps": data["substeps"],
        "weights": {
            "Q": data["Q"].tolist(),
            "R": data["R"].tolist(),
            "Qf": data["Qf"].tolist(),
            "torque_rate_weight": data["S"].tolist() if data["torque_rate"] else None,
            "slack_l1": data["slack_l1"],
            "slack_l2": data["slack_l2"],
        },
        "soft_wheel_speed": data["soft_wheel_speed"],
        "limits": {"torque_max": model.params.torque_max, "wheel_speed_max": model.params.wheel_speed_max},
        "params": {name: getattr(model.params, name) for name in NUMERIC_FIELDS},
        "param_order": list(NUMERIC_FIELDS),
        "torque_mapping": model.params.torque_mapping.value,
        "model_variant": model.variant.value,
        "model_fingerprint": model.fingerprint(),
        "initial_guess": "after reset(x0): x0 repeated, zero torques (as the Python rti backend)",
        "qp_solver": qp_solver,
        "qp_formulation": formulation,
        "qp_library": "DAQP (casadi wheel, static)" if daqp else "HPIPM + BLASFEO (casadi wheel, shared)",
        "qp_options": opts,
        "versions": _versions(),
        "example_plant": {"integrator": "rk4", "substeps": PLANT_SUBSTEPS, "params": "the default parameters"},
        "build": {
            "cc": "cc (or $CC)",
            "cflags": list(CFLAGS),
            "include_dirs": [".", str(paths["include"])],
            "link": _link_libraries(paths, qp_solver),
            "linking": ("DAQP static (the casadi wheel's libdaqpstat.a) and libm" if daqp else
                        "HPIPM and BLASFEO shared (the casadi wheel's, rpath to its folder) and libm")
                       + "; the generated C is plain C99",
            "outputs": [LIBRARY_NAME, EXAMPLE_NAME],
        },
        "rebuild_for_another_target": (
            ("build DAQP for it (static, double precision; its headers under include/daqp/)" if daqp else
             "build BLASFEO (with the target's TARGET, e.g. ARMV8A_ARM_CORTEX_A57 or X64_AUTOMATIC) and HPIPM "
             "for it")
            + ", then compile mmpc_solver.c and mmpc_model.c (and example_main.c) with any C99 compiler: "
            "make CASADI_DIR=<folder with include/ and the library>, or cmake -DQP_DIR=<...>; "
            "the generated code needs only libc, libm and the QP library"
        ),
        "api": [
            "mmpc_create", "mmpc_free", "mmpc_reset", "mmpc_set_params", "mmpc_get_params", "mmpc_step",
            "mmpc_get_prediction", "mmpc_get_inputs", "mmpc_get_reference", "mmpc_get_info",
            "mmpc_last_status", "mmpc_last_iterations", "mmpc_last_solve_time", "mmpc_status_string",
            "mmpc_horizon", "mmpc_dt", "mmpc_info_size", "mmpc_memory_bytes",
        ],
        "status_codes": {str(k): v for k, v in STATUS_TEXT.items()},
        "files": sorted(_GENERATED),
    }


# -- build --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BuildResult:
    """What :func:`build` produced.

    Attributes
    ----------
    out_dir : Path
    library : Path
        The shared library (``libmmpc.so``).
    example : Path
        The closed-loop example executable.
    build_time_s : float
        Wall time of the compilation, s.
    commands : tuple of str
        The compiler command lines.
    warnings : str
        The compiler's diagnostics (empty for a clean build).
    """

    out_dir: Path
    library: Path
    example: Path
    build_time_s: float
    commands: tuple[str, ...]
    warnings: str = ""

    def __str__(self) -> str:
        return f"{self.library} and {self.example} in {self.build_time_s:.1f} s"


def _compiler(cc: str | None) -> str:
    candidates = [cc] if cc else [os.environ.get("CC") or "", "cc", "gcc", "clang"]
    for name in candidates:
        if name:
            found = shutil.which(name)
            if found:
                return found
    raise ValueError(f"no C compiler found (tried {', '.join(c for c in candidates if c)}): install gcc or pass cc=")


def _read_manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST_NAME
    if not path.is_file():
        raise ValueError(f"{str(out)!r} holds no generated solver ({MANIFEST_NAME} is missing): run generate() first")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(path)!r} cannot be read: {exc}") from None


def build(
    out_dir: str | os.PathLike[str],
    *,
    cc: str | None = None,
    extra_cflags: Sequence[str] = (),
    timeout_s: float = 600.0,
) -> BuildResult:
    """Compile a generated solver: the shared library and the example, offline, into ``out_dir``.

    Parameters
    ----------
    out_dir : str or path-like
        A directory written by :func:`generate`.
    cc : str, optional
        The C compiler (default: ``$CC``, then cc, gcc, clang).
    extra_cflags : sequence of str
        Added after the default flags ``-std=c99 -O3 -Wall -fPIC`` (e.g. ``("-Werror",)`` or
        ``("-march=native",)``).
    timeout_s : float
        Per compiler call, s.

    Returns
    -------
    BuildResult

    Raises
    ------
    ValueError
        No generated solver in ``out_dir``, no compiler, or a failed compilation (with the tail of the
        compiler's output).
    """
    out = Path(out_dir)
    manifest = _read_manifest(out)
    qp_solver = manifest.get("qp_solver", "hpipm")
    if qp_solver not in QP_SOLVERS:
        raise ValueError(f"{str(out)!r}: manifest qp_solver={qp_solver!r} is not one of: {', '.join(QP_SOLVERS)}")
    compiler = _compiler(cc)
    paths = casadi_paths(qp_solver)
    cflags = [*CFLAGS, *extra_cflags, "-pipe", "-I.", f"-I{paths['include']}"]
    ldflags = _link_libraries(paths, qp_solver)
    objects = {"mmpc_solver.c": "mmpc_solver.o", "mmpc_model.c": "mmpc_model.o", "example_main.c": "example_main.o"}
    start = time.perf_counter()
    compile_cmds = [[compiler, *cflags, "-c", src, "-o", obj] for src, obj in objects.items()]
    link_cmds = [
        [compiler, *cflags, "-shared", "-o", LIBRARY_NAME, "mmpc_solver.o", "mmpc_model.o", *ldflags],
        [compiler, *cflags, "-o", EXAMPLE_NAME, "example_main.o", "mmpc_solver.o", "mmpc_model.o", *ldflags],
    ]
    diagnostics: list[str] = []
    env = {**os.environ, "LC_ALL": "C"}

    def run_all(cmds: list[list[str]]) -> None:
        procs = []
        for cmd in cmds:  # the compilations are independent: run them side by side
            procs.append((cmd, subprocess.Popen(cmd, cwd=out, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                text=True, env=env)))
        failed = None
        for cmd, proc in procs:
            try:
                output, _ = proc.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                output, _ = proc.communicate()
                output += f"\n(timed out after {timeout_s} s)"
                proc.returncode = proc.returncode or -1
            if output.strip():
                diagnostics.append(output.strip())
            if proc.returncode != 0 and failed is None:
                failed = (cmd, output)
        if failed is not None:
            cmd, output = failed
            tail = "\n".join(output.strip().splitlines()[-25:])
            raise ValueError(f"compiling the generated solver in {str(out)!r} failed:\n$ {shlex.join(cmd)}\n{tail}")

    try:
        run_all(compile_cmds)
        run_all(link_cmds)
    except OSError as exc:
        raise ValueError(f"cannot run the C compiler {compiler!r}: {exc}") from None
    for obj in objects.values():
        (out / obj).unlink(missing_ok=True)
    elapsed = time.perf_counter() - start
    warnings = "\n".join(diagnostics)
    if warnings:
        logger.warning("the C compiler reported:\n%s", warnings)
    logger.info("built %s in %.2f s", out / LIBRARY_NAME, elapsed)
    return BuildResult(
        out_dir=out,
        library=out / LIBRARY_NAME,
        example=out / EXAMPLE_NAME,
        build_time_s=elapsed,
        commands=tuple(shlex.join(c) for c in (*compile_cmds, *link_cmds)),
        warnings=warnings,
    )


# -- load ---------------------------------------------------------------------------------------------
class _Info(ctypes.Structure):
    """ctypes mirror of ``mmpc_info`` (checked against ``mmpc_info_size()`` at load)."""

    _fields_ = [
        ("status", ctypes.c_int),
        ("qp_status", ctypes.c_int),
        ("iterations", ctypes.c_int),
        ("fallback", ctypes.c_int),
        ("clamped", ctypes.c_int),
        ("first_step", ctypes.c_int),
        ("qp_soft", ctypes.c_int),
        ("solve_time_s", ctypes.c_double),
        ("lin_time_s", ctypes.c_double),
        ("qp_time_s", ctypes.c_double),
        ("max_slack", ctypes.c_double),
        ("qp_res", ctypes.c_double * 4),
    ]


def _bind(lib: ctypes.CDLL) -> None:
    vp, i, d, sz = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_size_t
    signatures: dict[str, tuple[Any, list[Any]]] = {
        "mmpc_create": (vp, []),
        "mmpc_free": (None, [vp]),
        "mmpc_reset": (i, [vp, vp]),
        "mmpc_set_params": (i, [vp, vp]),
        "mmpc_get_params": (None, [vp, vp]),
        "mmpc_step": (i, [vp, vp, vp, vp, vp]),
        "mmpc_get_prediction": (None, [vp, vp]),
        "mmpc_get_inputs": (None, [vp, vp]),
        "mmpc_get_reference": (None, [vp, vp]),
        "mmpc_get_info": (None, [vp, vp]),
        "mmpc_status_string": (ctypes.c_char_p, [i]),
        "mmpc_horizon": (i, []),
        "mmpc_dt": (d, []),
        "mmpc_nx": (i, []),
        "mmpc_nu": (i, []),
        "mmpc_np": (i, []),
        "mmpc_info_size": (sz, []),
        "mmpc_memory_bytes": (sz, [vp]),
    }
    for name, (restype, argtypes) in signatures.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes


class CompiledNMPC:
    """The generated real-time-iteration NMPC, through its compiled library: a Controller.

    Made by :func:`load`. ``step`` samples the reference window in Python
    (``Trajectory.window(t, dt, N + 1).state``), passes it with the measurement to ``mmpc_step`` and returns
    the same :class:`~mecanum_mpc.control.base.StepInfo` as the Python ``NMPC``: ``solve_time_s`` is the C
    step's own ``CLOCK_MONOTONIC`` time, ``x_pred`` the C solver's plan, ``status`` the text of
    :data:`STATUS_TEXT`. A failed QP or a non-finite measurement gives the shifted previous plan's next input
    (zero when there is none) with ``success=False, fallback=True`` and ``x_pred=None``, as the Python backend;
    ``step`` never raises on them. :meth:`info_record` has every field of the C step's record.

    Attributes
    ----------
    name : str
        ``"mpc-codegen"``.
    dt : float
        Control period, s.
    horizon : int
    model : MecanumModel
        Rebuilt from the manifest (parameters, torque mapping, variant).
    params : RobotParams
        The parameters in use (:meth:`set_params` changes them).
    ocp : TrackingOCP
        The problem, rebuilt from the manifest.
    manifest : dict
    library_path : Path
    """

    name = "mpc-codegen"

    def __init__(self, out_dir: Path, manifest: dict[str, Any], library: Path) -> None:
        self.out_dir = out_dir
        self.manifest = manifest
        self.library_path = library
        try:
            lib = ctypes.CDLL(str(library))
        except OSError as exc:
            raise ValueError(f"cannot load {str(library)!r}: {exc}") from None
        try:
            _bind(lib)
        except AttributeError as exc:
            raise ValueError(f"{str(library)!r} is not a mecanum_mpc solver library: {exc}") from None
        self._lib = lib
        N = int(lib.mmpc_horizon())
        if N != int(manifest["horizon"]) or abs(float(lib.mmpc_dt()) - float(manifest["dt"])) > 1e-12:
            raise ValueError(f"{str(library)!r} (N={N}, dt={lib.mmpc_dt()}) does not match its manifest "
                             f"(N={manifest['horizon']}, dt={manifest['dt']}): run build() again")
        if lib.mmpc_info_size() != ctypes.sizeof(_Info):
            raise ValueError(f"{str(library)!r} has another mmpc_info layout: regenerate and rebuild it")
        params = RobotParams(**manifest["params"], torque_mapping=manifest["torque_mapping"])
        self.model = MecanumModel(params, manifest["model_variant"])
        if self.model.fingerprint() != manifest["model_fingerprint"]:
            raise ValueError(f"the model rebuilt from {str(out_dir)!r}'s manifest has another fingerprint")
        self.horizon = N
        self.dt = float(manifest["dt"])
        handle = lib.mmpc_create()
        if not handle:
            raise MemoryError("mmpc_create failed: out of memory")
        self._handle = ctypes.c_void_p(handle)
        self._finalizer = weakref.finalize(self, lib.mmpc_free, self._handle)
        # persistent buffers: their addresses are passed on every step
        self._x = np.zeros(NX)
        self._ref = np.zeros((N + 1, NX))
        self._u = np.zeros(NU)
        self._info = _Info()
        self._px = self._x.ctypes.data
        self._pref = self._ref.ctypes.data
        self._pu = self._u.ctypes.data
        self._pinfo = ctypes.addressof(self._info)
        self._step = lib.mmpc_step
        self._get_prediction = lib.mmpc_get_prediction

    # -- Controller protocol ----------------------------------------------------------------------
    def reset(self, x0: np.ndarray) -> None:
        """Start a new run from x0 (6,) (or a pose (3,), at rest); ValueError if it is not finite."""
        x0 = check_state(x0, "x0")
        self._x[:] = x0
        self._lib.mmpc_reset(self._check(), self._px)

    def step(self, t: float, x: np.ndarray, reference: "Trajectory") -> ControlOutput:
        """One real-time iteration at time t (s) from the measured state x (6,) along ``reference``."""
        x = np.asarray(x, dtype=float)
        if x.size != NX:
            raise ValueError(f"x has {x.size} entries, expected 6 [X, Y, theta, vx, vy, omega]")
        self._x[:] = x.ravel()
        self._ref[:] = reference.window(float(t), self.dt, self.horizon + 1).state
        status = self._step(self._check(), self._px, self._pref, self._pu, self._pinfo)
        info = self._info
        x_pred = None
        if status == 0:
            x_pred = np.empty((self.horizon + 1, NX))
            self._get_prediction(self._handle, x_pred.ctypes.data)
        step_info = StepInfo(
            success=status == 0,
            status=STATUS_TEXT.get(status, f"status_{status}"),
            iterations=info.iterations,
            solve_time_s=info.solve_time_s,
            x_pred=x_pred,
            fallback=bool(info.fallback),
            clamped=bool(info.clamped),
        )
        return ControlOutput(self._u.copy(), step_info)

    # -- extras -------------------------------------------------------------------------------------
    def set_params(self, params: RobotParams | Sequence[float] | np.ndarray) -> None:
        """Use other robot parameters from the next step on (a RobotParams or the 8-vector p).

        The torque mapping and the model variant are fixed at generation time. ValueError if an entry is
        not positive and finite.
        """
        if isinstance(params, RobotParams):
            if params.torque_mapping.value != self.manifest["torque_mapping"]:
                raise ValueError(f"torque_mapping={params.torque_mapping.value!r}: this solver was generated for "
                                 f"{self.manifest['torque_mapping']!r}")
            p = params.to_vector()
        else:
            p = np.asarray(params, dtype=float).ravel()
            if p.shape != (NP,):
                raise ValueError(f"parameter vector has shape {p.shape}, expected ({NP},)")
            RobotParams.from_vector(p, self.manifest["torque_mapping"])  # validates, naming the bad entry
        buf = np.ascontiguousarray(p, dtype=float)
        if self._lib.mmpc_set_params(self._check(), buf.ctypes.data) != 0:
            raise ValueError(f"parameters {p.tolist()} were refused by the solver")

    @property
    def params(self) -> RobotParams:
        """The robot parameters the solver currently uses (see :meth:`set_params`)."""
        p = np.empty(NP)
        self._lib.mmpc_get_params(self._check(), p.ctypes.data)
        return RobotParams.from_vector(p, self.manifest["torque_mapping"])

    @property
    def ocp(self) -> "TrackingOCP":
        """The problem this solver was generated for, rebuilt from the manifest."""
        from .control.nmpc import TrackingOCP

        w = self.manifest["weights"]
        return TrackingOCP(
            self.model,
            horizon=self.horizon,
            dt=self.dt,
            Q=w["Q"],
            R=w["R"],
            Qf=w["Qf"],
            torque_rate_weight=w["torque_rate_weight"],
            soft_wheel_speed=self.manifest["soft_wheel_speed"],
            slack_l1=w["slack_l1"],
            slack_l2=w["slack_l2"],
            substeps=self.manifest["substeps"],
        )

    def _check(self) -> ctypes.c_void_p:
        if not self._finalizer.alive:
            raise RuntimeError(f"{self!r} was closed")
        return self._handle

    def prediction(self) -> tuple[np.ndarray, np.ndarray]:
        """The current plan: states (N + 1, 6) and inputs (N, 4)."""
        x = np.empty((self.horizon + 1, NX))
        u = np.empty((self.horizon, NU))
        self._lib.mmpc_get_prediction(self._check(), x.ctypes.data)
        self._lib.mmpc_get_inputs(self._handle, u.ctypes.data)
        return x, u

    def anchored_reference(self) -> np.ndarray:
        """The last step's reference window after unwrapping and re-anchoring, shape (N + 1, 6)."""
        r = np.empty((self.horizon + 1, NX))
        self._lib.mmpc_get_reference(self._check(), r.ctypes.data)
        return r

    def info_record(self) -> dict[str, Any]:
        """Every field of the last step's ``mmpc_info``."""
        i = self._info
        return {
            "status": STATUS_TEXT.get(i.status, str(i.status)),
            "qp_status": int(i.qp_status),
            "iterations": int(i.iterations),
            "fallback": bool(i.fallback),
            "clamped": bool(i.clamped),
            "first_step": bool(i.first_step),
            "qp_soft": bool(i.qp_soft),
            "solve_time_s": float(i.solve_time_s),
            "lin_time_s": float(i.lin_time_s),
            "qp_time_s": float(i.qp_time_s),
            "max_slack": float(i.max_slack),
            "qp_res": [float(v) for v in i.qp_res],
        }

    @property
    def memory_bytes(self) -> int:
        """Bytes allocated by ``mmpc_create``."""
        return int(self._lib.mmpc_memory_bytes(self._check()))

    def close(self) -> None:
        """Free the C solver now (also done when the object is garbage-collected); later calls raise."""
        self._finalizer()

    def __repr__(self) -> str:
        return f"CompiledNMPC({str(self.out_dir)!r}, horizon={self.horizon}, dt={self.dt})"


def load(out_dir: str | os.PathLike[str]) -> CompiledNMPC:
    """The controller backed by a built solver in ``out_dir`` (see :class:`CompiledNMPC`).

    Raises
    ------
    ValueError
        No generated solver, or it is not built (``build(out_dir)`` first), or library and manifest disagree.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise ValueError(f"{str(out)!r} is not a directory with a generated solver")
    manifest = _read_manifest(out)
    library = out / LIBRARY_NAME
    if not library.is_file():
        raise ValueError(f"{str(out)!r} has no {LIBRARY_NAME}: run build({str(out)!r}) first")
    return CompiledNMPC(out.resolve(), manifest, library.resolve())
