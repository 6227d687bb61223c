"""Writing a generated solver folder: the problem's numbers (validated), the CasADi model functions, the
configuration header and build files rendered from the templates, and the manifest.

The C solver itself is fixed (templates/); what changes from one problem to the next is ``mmpc_config.h`` and
the CasADi-generated ``mmpc_model.c``, and which QP route's source the folder gets.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import casadi as ca
import numpy as np

from .. import kinematics
from .._util import integer, nonnegative, positive, real
from .._version import __version__
from ..control.base import StepBudget, interval_inverse_dynamics
from ..control.nmpc.controller import shift_map
from ..control.nmpc.observer import observer_correction
from ..model import MecanumModel
from ..params import NUMERIC_FIELDS
from .estimator import DISABLED_CONFIG, estimator_code
from .layout import (
    CFLAGS,
    EST_CONFIG,
    EST_COPIED,
    EXAMPLE_NAME,
    LIBRARY_NAME,
    MANIFEST_NAME,
    QP_DIR,
    QP_INCLUDE,
    QP_LIB,
    RENDERED,
    ROUTES,
    SHARED_FLAGS,
    STATUS_TEXT,
    TARGET_SPECS,
    VERSION_SCRIPT,
    QPRoute,
    Route,
    Target,
    api_functions,
    check_prefix,
    copied_templates,
    folder_files,
    headers,
    link_flags,
    owned_files,
    prefix_values,
    prefixed,
    render,
    sources,
)
from .qplib import QPLibrary, qp_library

if TYPE_CHECKING:
    from ..control.nmpc import TrackingOCP

__all__ = ["HPIPM_MODES", "DEFAULT_QP_OPTIONS", "PLANT_SUBSTEPS", "generate"]

logger = logging.getLogger(__name__)

NX, NU, NP = MecanumModel.nx, MecanumModel.nu, MecanumModel.n_params

#: HPIPM's modes, by name, with their enum value in ``hpipm_common.h``.
HPIPM_MODES: dict[str, int] = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: Default QP settings (``qp_options`` of :func:`generate`): HPIPM's (the "hpipm" route) and DAQP's (the
#: "daqp" route: ``daqp_primal_tol``, the constraint violation it accepts, ``daqp_iter_limit``, and the sizes of
#: its least-distance problem, ``daqp_max_rows`` candidate rows of which ``daqp_max_soft_rows`` slacked wheel
#: rows; None: :func:`ldp_rows`).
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
    "daqp_max_rows": None,
    "daqp_max_soft_rows": None,
}
_INTEGER_OPTIONS = ("iter_max", "daqp_iter_limit")
_SIZE_OPTIONS = ("daqp_max_rows", "daqp_max_soft_rows")
_POSITIVE_OPTIONS = ("mu0", "tol_stat", "tol_eq", "tol_ineq", "tol_comp", "daqp_primal_tol")
#: Control steps of the plant's RK4 integrator per control interval in ``example_main.c``.
PLANT_SUBSTEPS = 10
#: The C API (``mmpc_solver.h``), as the manifest lists it.
_API = (
    "mmpc_create", "mmpc_free", "mmpc_reset", "mmpc_set_params", "mmpc_get_params", "mmpc_step",
    "mmpc_get_prediction", "mmpc_get_inputs", "mmpc_get_reference", "mmpc_get_info",
    "mmpc_last_status", "mmpc_last_iterations", "mmpc_last_solve_time", "mmpc_status_string",
    "mmpc_horizon", "mmpc_dt", "mmpc_info_size", "mmpc_memory_bytes", "mmpc_get_disturbance",
    "mmpc_set_budget", "mmpc_get_stage_times", "mmpc_warm_start",
)
#: The generated EKF's C API (``mmpc_est.h``), as the manifest lists it.
_EST_API = (
    "mmpc_est_create", "mmpc_est_free", "mmpc_est_reset", "mmpc_est_torques", "mmpc_est_encoders", "mmpc_est_gyro",
    "mmpc_est_pose", "mmpc_est_feed", "mmpc_est_predict", "mmpc_est_get_info", "mmpc_est_reason_string",
    "mmpc_est_nz", "mmpc_est_info_size", "mmpc_est_memory_bytes",
)
_CODEGEN_OPTIONS: dict[str, Any] = {"with_header": True, "casadi_real": "double", "casadi_int": "int", "main": False,
                                    "mex": False, "with_mem": False, "verbose": False}


def generate(
    ocp: "TrackingOCP",
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    qp_solver: str = "daqp",
    qp_options: Mapping[str, Any] | None = None,
    disturbance_observer: float | None = None,
    target: str = "native",
    qp_lib: str | os.PathLike[str] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    budget: StepBudget | Mapping[str, Any] | None = None,
    prefix: str = "mmpc",
    estimator: Any = None,
) -> Path:
    """Write the C solver of the real-time iteration of ``ocp`` into ``out_dir``.

    Parameters
    ----------
    ocp : TrackingOCP
        The problem: model (its parameters are the solver's default parameters, changeable at run time with
        ``mmpc_set_params``), horizon, dt, weights, soft or hard wheel-speed limits, substeps.
    out_dir : str or path-like
        The output directory. It is created (its parent must exist and be writable); an existing one is
        refused unless ``overwrite``, and then only the files this package writes are replaced.
    overwrite : bool, default False
    qp_solver : {"daqp", "hpipm"}
        The QP route (docs/codegen.md): "daqp" (default) the Riccati-based LDP solved exactly by DAQP, linked
        statically; "hpipm" HPIPM's sparse interior-point solver, linked as a shared library.
    qp_options : mapping, optional
        Keys of :data:`DEFAULT_QP_OPTIONS`: for "hpipm" ``mode`` ("speed_abs", "speed", "balance",
        "robust"), ``iter_max``, ``mu0``, ``tol_stat``, ``tol_eq``, ``tol_ineq``, ``tol_comp``; for "daqp"
        ``daqp_primal_tol``, ``daqp_iter_limit``, ``daqp_max_rows``, ``daqp_max_soft_rows`` (:func:`ldp_rows`).
    disturbance_observer : float in (0, 1], optional
        The gain of the disturbance observer (offset-free MPC, as ``NMPC(..., disturbance_observer=g)``): the
        C step estimates a constant wrench from each measurement and predicts with it. None (default): none.
    target : {"native", "aarch64-linux-gnu"}
        The machine the folder is built for: its QP library (copied into the folder) and its default compiler.
    qp_lib : str or path-like, optional
        Where the QP library comes from: a casadi wheel (``.whl``) or a casadi package folder (``include/`` and
        the library files). Default: the installed casadi for "native", else the casadi wheel of the installed
        version for the target's platform, downloaded with pip into ``cache_dir`` once.
    cache_dir : str or path-like, optional
        Where downloaded wheels are kept (default ``$XDG_CACHE_HOME/mecanum_mpc``, else
        ``~/.cache/mecanum_mpc``).
    budget : StepBudget or mapping, optional
        The step's budget compiled in (``mmpc_set_budget`` changes it at run time): at most ``iterations`` QP
        iterations over the whole step and a ``deadline`` (s) on the step's clock. None: unbounded.
    prefix : str, default "mmpc"
        The C API's symbol prefix (a C identifier): ``mmpc_step`` becomes ``<prefix>_step`` in the libraries
        and the version script, and the static library (``make static``) is ``lib<prefix>.a``, whose only
        global symbols are these; so two solvers under two prefixes link into one program (docs/codegen.md).
    estimator : EKF or mapping, optional
        Add the generated EKF (``mmpc_est.h``, docs/codegen.md): a :class:`~mecanum_mpc.estimation.EKF`, or a
        mapping of its arguments (``sensors`` and its options) for an EKF on ``ocp.model``. Its history's ring
        buffer and reading queue are sized for the EKF's ``history``, the sensors' rates and the control period
        ``ocp.dt``. None (default): none.

    Returns
    -------
    pathlib.Path
        ``out_dir``.

    Raises
    ------
    ValueError
        An existing ``out_dir`` without ``overwrite`` (naming it), a parent that does not exist or is not
        writable, an unknown ``qp_solver``, ``target`` or option, an invalid problem, or a QP library that is
        missing, built for another machine, or whose headers do not declare what the solver uses.
    """
    name = QPRoute.parse(qp_solver)
    tgt = Target.parse(target)
    prefix = check_prefix(prefix)
    route = ROUTES[name]
    data = _ocp_data(ocp)
    data["observer_gain"] = None if disturbance_observer is None else real(
        disturbance_observer, "disturbance_observer", low=0.0, high=1.0, low_open=True)
    opts = _qp_options(qp_options, data["horizon"])
    data["budget"] = StepBudget.parse(budget)
    est = estimator_code(estimator, ocp.model, data["dt"]) if estimator is not None else None
    has_est = est is not None
    # everything is built and read before touching the disk: a failure leaves nothing behind
    qp = qp_library(name, tgt, qp_lib, cache_dir)
    functions = _casadi_functions(ocp, data)
    manifest = _manifest(ocp.model, data, opts, name, tgt, qp)
    values = {
        "mmpc_config.h": _config_values(data, ocp.model.p_nominal, opts, name),
        "Makefile": _makefile_values(route, tgt, has_est),
        "CMakeLists.txt": _cmake_values(route, has_est),
        "README.md": {"VERSION": __version__, "N": data["horizon"], "DT": data["dt"], "QP_SOLVER": name.value,
                      "LIBRARY": LIBRARY_NAME, "EXAMPLE": EXAMPLE_NAME, "TARGET": tgt.value,
                      "CC": TARGET_SPECS[tgt].cc, "RUN": TARGET_SPECS[tgt].run, "QP_LIBRARY": route.library,
                      "REBUILD": manifest["rebuild_for_another_target"]},
        VERSION_SCRIPT: {},
    }
    if est is not None:
        values[EST_CONFIG] = est.config
    for file, extra in prefix_values(prefix, route, tgt, has_est).items():
        if file in values:
            values[file] = {**values[file], **extra}
    manifest.update(prefix=prefix, api=[prefixed(f, prefix) for f in (*_API, *(_EST_API if has_est else ()))])
    manifest["build"]["exported"] = list(api_functions(prefix, has_est))
    manifest["build"]["sources"] = list(sources(route, has_est))
    manifest["files"] = sorted({*folder_files(route, has_est), *qp.files})
    manifest["estimator"] = est.manifest if est is not None else None
    texts = {file: render(file) for file in (*copied_templates(route), *(EST_COPIED if has_est else ()))}
    texts.update({file: render(file + ".in", values[file]) for file in RENDERED})
    texts[EST_CONFIG] = render(EST_CONFIG + ".in", values[EST_CONFIG]) if est is not None else DISABLED_CONFIG
    texts[MANIFEST_NAME] = json.dumps(manifest, indent=2) + "\n"

    out = _check_out_dir(out_dir, overwrite)
    # written into a scratch folder next to out_dir, then moved in: an interruption (Ctrl-C, a full disk) leaves
    # out_dir as it was, never half-written
    scratch = _scratch_dir(out)
    try:
        cg = ca.CodeGenerator("mmpc_model.c", _CODEGEN_OPTIONS)
        for f in functions:
            cg.add(f)
        cg.generate(str(scratch) + os.sep)
        if est is not None:  # the EKF's process step, in a file of its own
            cg_est = ca.CodeGenerator("mmpc_est_model.c", _CODEGEN_OPTIONS)
            cg_est.add(est.function)
            cg_est.generate(str(scratch) + os.sep)
        for file, text in texts.items():
            (scratch / file).write_text(text, encoding="utf-8")
        for file, content in qp.files.items():
            (scratch / file).parent.mkdir(parents=True, exist_ok=True)
            (scratch / file).write_bytes(content)
        _move_in(scratch, out)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    logger.info("generated the C solver (N=%d, dt=%g s) in %s", data["horizon"], data["dt"], out)
    return out


# -- the problem's numbers ----------------------------------------------------------------------------------
def _ocp_data(ocp: "TrackingOCP") -> dict[str, Any]:
    """The numbers of the problem, validated, as plain Python values."""
    for name in ("model", "horizon", "dt", "Q", "R", "Qf", "soft_wheel_speed", "slack_l1", "slack_l2"):
        if not hasattr(ocp, name):
            raise ValueError(f"ocp={ocp!r} is not a TrackingOCP (it has no {name!r})")
    if not isinstance(ocp.model, MecanumModel):
        raise ValueError(f"ocp.model={ocp.model!r} must be a MecanumModel")
    S = getattr(ocp, "torque_rate_weight", None)
    data: dict[str, Any] = {
        "horizon": integer(ocp.horizon, "ocp.horizon", minimum=1),
        "dt": positive(ocp.dt, "ocp.dt", unit="s"),
        "substeps": integer(getattr(ocp, "substeps", 1), "ocp.substeps", minimum=1),
        "Q": np.asarray(ocp.Q, dtype=float),
        "R": np.asarray(ocp.R, dtype=float),
        "Qf": np.asarray(ocp.Qf, dtype=float),
        "S": np.zeros((NU, NU)) if S is None else np.asarray(S, dtype=float),
        "torque_rate": S is not None,
        "soft_wheel_speed": bool(ocp.soft_wheel_speed),
        "slack_l1": nonnegative(ocp.slack_l1, "ocp.slack_l1"),
        "slack_l2": positive(ocp.slack_l2, "ocp.slack_l2"),
        "input_reference": bool(getattr(ocp, "has_input_reference", False)),
    }
    data["corrected"] = [int(k) for k in getattr(ocp, "corrected_stages", ())]
    data["grid_correction"] = bool(getattr(ocp, "grid_correction", True))
    data["uniform"] = bool(getattr(ocp, "uniform", True))
    data["stage_times"] = np.asarray(ocp.stage_times, dtype=float)
    data["intervals"] = np.asarray(ocp.stage_dt, dtype=float)  # k dt exactly, as the Python backends use
    for name, shape in (("Q", (NX, NX)), ("R", (NU, NU)), ("Qf", (NX, NX)), ("S", (NU, NU))):
        if data[name].shape != shape or not np.all(np.isfinite(data[name])):
            raise ValueError(f"ocp.{name} must be a finite {shape} matrix, got {data[name]!r}")
    return data


def ldp_rows(horizon: int) -> tuple[int, int]:
    """The default sizes of the "daqp" route's least-distance problem for a horizon N: ``(rows, soft_rows)``.

    The LDP may hold every one of the 8 N inequality rows (4 N torque, 4 N wheel-speed) as a candidate, and at
    most ``soft_rows`` slacked wheel rows: half of the 4 N, at least 80 (all of them up to N = 40). The route's
    memory grows with both times 4 N; bounding the slacked rows takes it from 99 to 62 MiB at N = 200. Fewer
    candidate rows (``daqp_max_rows``) save more: the start-up transient of the reference problem needs 46 % of
    the rows at N = 20, 100 and 200, a start at 2.4 m/s (above the wheel-speed limit) between 50 % and 75 % at
    N = 100; beyond the bound the route drops the inactive candidates, and a step whose active rows do not fit
    fails (status ``qp_rows_exhausted``, fallback).
    """
    return 8 * horizon, min(4 * horizon, max(80, 2 * horizon))


def _qp_options(qp_options: Mapping[str, Any] | None, horizon: int) -> dict[str, Any]:
    opts = dict(DEFAULT_QP_OPTIONS)
    for key, value in (qp_options or {}).items():
        if key not in DEFAULT_QP_OPTIONS:
            raise ValueError(f"qp_options key {key!r} is not one of: {', '.join(DEFAULT_QP_OPTIONS)}")
        opts[key] = value
    if opts["mode"] not in HPIPM_MODES:
        raise ValueError(f"qp_options mode={opts['mode']!r} is not one of: {', '.join(HPIPM_MODES)}")
    for key in _INTEGER_OPTIONS:
        opts[key] = integer(opts[key], f"qp_options {key}", minimum=1)
    for key in _POSITIVE_OPTIONS:
        opts[key] = positive(opts[key], f"qp_options {key}")
    defaults = ldp_rows(horizon)
    for key, default in zip(_SIZE_OPTIONS, defaults):
        opts[key] = default if opts[key] is None else integer(opts[key], f"qp_options {key}", minimum=1)
    return opts


def _casadi_functions(ocp: "TrackingOCP", data: dict[str, Any]) -> list[ca.Function]:
    """The model functions of the C step (mmpc_model.c).

    mmpc_lin: x_next, A = dF/dx, B = dF/du of the RK4 step over an interval h, its last input (and E = dF/dd with
    an observer, the step then taking the wrench d before h); mmpc_wheel_jac: J(p); mmpc_plant: the example's plant; with the input reference mmpc_uff,
    (r_k, v(r_{k+1}), p[, d]) -> u_ff,k, the stage function the Python backends map over the window (the C step
    loops over the stages: the code stays the size of one stage); with an observer mmpc_observer, the Python
    observer's correction ``(x', u', p, d, v) -> delta``.
    """
    model: MecanumModel = ocp.model
    observer = data["observer_gain"] is not None
    F = model.discretize(data["dt"], steps=data["substeps"], parametric=True, disturbance=observer)
    F_h = model.discretize(None, steps=data["substeps"], parametric=True, disturbance=observer)
    x, u, p, d = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", NP), ca.SX.sym("d", 3)
    h = ca.SX.sym("h")
    ins, names = ([x, u, p, d], ["x", "u", "p", "d"]) if observer else ([x, u, p], ["x", "u", "p"])
    ins, names = ins + [h], names + ["h"]  # the interval, s: each stage passes its own
    xn = F_h(*ins)
    outs = [xn, ca.densify(ca.jacobian(xn, x)), ca.densify(ca.jacobian(xn, u))]
    if observer:
        outs.append(ca.densify(ca.jacobian(xn, d)))
    lin = ca.Function("mmpc_lin", ins, outs, names, ["x_next", "A", "B", "E"][: len(outs)])
    J = ca.densify(kinematics.inverse_kinematics_matrix(model.symbolic_params(p)))
    wheel = ca.Function("mmpc_wheel_jac", [p], [J], ["p"], ["J"])
    plant_F = model.discretize(data["dt"], steps=PLANT_SUBSTEPS, parametric=True)
    plant = ca.Function("mmpc_plant", [x, u, p], [plant_F(x, u, p)], ["x", "u", "p"], ["x_next"])
    functions = [lin, wheel, plant]
    if data["input_reference"]:
        stage, _ = interval_inverse_dynamics(model, None, data["substeps"], observer)
        functions.append(_renamed(stage, "mmpc_uff"))
    if data["corrected"]:  # the grid correction's model gaps: the prediction alone, without its Jacobians
        functions.append(ca.Function("mmpc_pred", ins, [xn], names, ["x_next"]))
    if observer:
        functions.append(_renamed(observer_correction(F), "mmpc_observer"))
    return functions


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """The SX function f under another name (its expressions, not a call of it)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(ins)  # a list, one expression an output
    return ca.Function(name, ins, outs, f.name_in(), f.name_out())


# -- the output folder --------------------------------------------------------------------------------------
def _check_out_dir(out_dir: str | os.PathLike[str], overwrite: bool) -> Path:
    """``out_dir`` as a Path, once it is known that it can be written (ValueError naming why not)."""
    out = Path(out_dir)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"out_dir {str(out)!r} exists and is not a directory")
        if not overwrite:
            raise ValueError(f"out_dir {str(out)!r} already exists: pass overwrite=True (--overwrite) to replace "
                             "its files")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"out_dir {str(out)!r} is not writable")
        return out
    parent = out.parent if str(out.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"out_dir {str(out)!r} cannot be created: its parent {str(parent)!r} is not a directory")
    if not parent.is_dir():
        raise ValueError(f"out_dir {str(out)!r}: its parent directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"out_dir {str(out)!r}: its parent directory {str(parent)!r} is not writable")
    return out


def _scratch_dir(out: Path) -> Path:
    """A new hidden folder to write into: inside ``out`` when it exists (overwrite), else next to it. Made with
    the process's umask, as ``out`` itself would be."""
    where = out if out.exists() else (out.parent if str(out.parent) else Path("."))
    for _ in range(100):
        scratch = where / f".{out.name}.generating-{uuid.uuid4().hex[:8]}"
        try:
            scratch.mkdir()
            return scratch
        except FileExistsError:
            continue
    raise ValueError(f"cannot make a scratch folder in {str(where)!r}")


def _move_in(scratch: Path, out: Path) -> None:
    """Make the finished folder ``scratch`` ``out``: renamed into place when ``out`` is new; else the files this
    package owns in ``out`` are replaced by the new ones (nothing else in ``out`` is touched)."""
    if not out.exists():
        try:
            os.rename(scratch, out)
        except OSError as exc:
            raise ValueError(f"out_dir {str(out)!r} cannot be created: {exc}") from None
        return
    for name in owned_files():  # only what generate/build write
        if (out / name).is_dir() and not (out / name).is_symlink():
            shutil.rmtree(out / name)  # qp/: the QP library's copy
        else:
            (out / name).unlink(missing_ok=True)
    for item in scratch.iterdir():
        os.replace(item, out / item.name)


# -- template values ----------------------------------------------------------------------------------------
def _c_double(value: float) -> str:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"cannot write the non-finite value {v!r} into C code")
    text = repr(v)
    return text if any(c in text for c in ".eE") else text + ".0"


def _c_array(values: Any) -> str:
    flat = np.asarray(values, dtype=float).ravel(order="F")  # column-major, like CasADi and HPIPM
    return "{" + ", ".join(_c_double(v) for v in flat) + "}"


def _config_values(data: dict[str, Any], p: np.ndarray, opts: dict[str, Any], qp_solver: QPRoute) -> dict[str, Any]:
    """The placeholders of ``mmpc_config.h.in``, as C literals."""
    return {
        "N": data["horizon"],
        "DT": _c_double(data["dt"]),
        **_grid_values(data),
        "SUBSTEPS": data["substeps"],
        "NX": NX,
        "NU": NU,
        "NP": NP,
        "NZ": NX + NU if data["torque_rate"] else NX,
        "SOFT": int(data["soft_wheel_speed"]),
        "INPUT_REFERENCE": int(data["input_reference"]),
        "OBSERVER": int(data["observer_gain"] is not None),
        "OBSERVER_GAIN": _c_double(data["observer_gain"] or 0.0),
        "TORQUE_RATE": int(data["torque_rate"]),
        "SLACK_L1": _c_double(data["slack_l1"]),
        "SLACK_L2": _c_double(data["slack_l2"]),
        "Q": _c_array(data["Q"]),
        "R": _c_array(data["R"]),
        "QF": _c_array(data["Qf"]),
        "S": _c_array(data["S"]),
        "P": _c_array(p),
        "PLANT_SUBSTEPS": PLANT_SUBSTEPS,
        "QP_SOLVER": qp_solver.value,
        "DAQP_PRIMAL_TOL": _c_double(opts["daqp_primal_tol"]),
        "DAQP_ITER_LIMIT": opts["daqp_iter_limit"],
        "DAQP_MAX_ROWS": opts["daqp_max_rows"],
        "DAQP_MAX_SOFT_ROWS": opts["daqp_max_soft_rows"],
        "HPIPM_MODE": HPIPM_MODES[opts["mode"]],
        "HPIPM_MODE_NAME": opts["mode"],
        "HPIPM_ITER_MAX": opts["iter_max"],
        "HPIPM_MU0": _c_double(opts["mu0"]),
        "HPIPM_TOL_STAT": _c_double(opts["tol_stat"]),
        "HPIPM_TOL_EQ": _c_double(opts["tol_eq"]),
        "HPIPM_TOL_INEQ": _c_double(opts["tol_ineq"]),
        "HPIPM_TOL_COMP": _c_double(opts["tol_comp"]),
    }


def _grid_values(data: dict[str, Any]) -> dict[str, Any]:
    """The time grid's and the budget's placeholders: intervals, weights, the shift's tables (see
    ``mmpc_config.h.in``)."""
    tau, dt = data["stage_times"], data["dt"]
    steps = np.round(tau / dt).astype(int)
    j, w, ju = shift_map(tau, dt)
    # the warm start follows the guess: new interval k continues the old interval holding tau_k + dt, new node k
    # the old node nearest to it; nothing past the old plan's end
    target = steps + 1
    warm_u = [int(ju[k]) if target[k] < steps[-1] else -1 for k in range(steps.size - 1)]
    warm_w = [int(np.argmin(np.abs(steps - t))) if t <= steps[-1] else -1 for t in target]
    budget: StepBudget = data["budget"]

    def ints(v: Any) -> str:
        return "{" + ", ".join(str(int(i)) for i in v) + "}"

    return {
        "UNIFORM": int(data["uniform"]),
        "CORRECTION": int(bool(data["corrected"])),
        "CORRECTION_DRIFT": max((k for k, m in enumerate(np.diff(steps)) if m == 1), default=0),
        "PERIODS": int(steps[-1]),
        "STAGE_DT": _c_array(data["intervals"]),
        "STAGE_WEIGHT": _c_array(np.ones(data["horizon"]) if data["uniform"] else np.diff(steps).astype(float)),
        "SHIFT_J": ints(j),
        "SHIFT_W": _c_array(w),
        "SHIFT_JU": ints(ju),
        "WARM_U": ints(warm_u),
        "WARM_W": ints(warm_w),
        "BUDGET_ITER": budget.iterations or 0,
        "BUDGET_TIME": _c_double(budget.deadline or 0.0),
    }


def _makefile_values(route: Route, target: Target, estimator: bool = False) -> dict[str, Any]:
    libs, flags = link_flags(route, "$(QP_LIB)", "$$ORIGIN")
    return {
        "LIBRARY": LIBRARY_NAME,
        "EXAMPLE": EXAMPLE_NAME,
        "TARGET": target.value,
        "CC": TARGET_SPECS[target].cc,
        "QP_LIBRARY": route.library,
        "QP_INCLUDE": QP_INCLUDE,
        "QP_LIB": QP_LIB,
        "CFLAGS": " ".join(CFLAGS),
        "LDLIBS": " ".join(libs),
        "LDFLAGS": " ".join(f"'{f}'" if "$" in f else f for f in flags),
        "SHARED_FLAGS": " ".join(SHARED_FLAGS),
        "VERSION_SCRIPT": VERSION_SCRIPT,
        "SOURCES": " ".join(sources(route, estimator)),
        "HEADERS": " ".join(headers(route, estimator)),
    }


def _cmake_values(route: Route, estimator: bool = False) -> dict[str, Any]:
    libs = [f"${{CMAKE_CURRENT_SOURCE_DIR}}/{route.folder_path(name)}" for name in route.static_libs]
    libs += [f"${{CMAKE_CURRENT_BINARY_DIR}}/{name}" for name in route.shared_libs]
    return {
        "VERSION": __version__,
        "QP_LIBRARY": route.library,
        "QP_INCLUDE": QP_INCLUDE,
        "SOURCES": " ".join(sources(route, estimator)),
        "EST_HEADERS": " ".join((EST_CONFIG, "mmpc_est.h") if estimator else (EST_CONFIG,)),
        "QP_LINK": " ".join(f'"{lib}"' for lib in libs) + " m",
        "SHARED_QP_LIBS": " ".join(route.shared_libs),
        "VERSION_SCRIPT": VERSION_SCRIPT,
    }


# -- the manifest -------------------------------------------------------------------------------------------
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


def _manifest(
    model: MecanumModel, data: dict[str, Any], opts: dict[str, Any], qp_solver: QPRoute, target: Target,
    qp: QPLibrary,
) -> dict[str, Any]:
    """Everything a reader (or :func:`~mecanum_mpc.codegen.load`) needs to know about the folder."""
    route = ROUTES[qp_solver]
    formulation = route.formulation
    if data["torque_rate"]:
        formulation += "; state augmented with u_{k-1} for the torque-rate weight"
    if data["input_reference"]:
        formulation += "; torque cost (u_k - u_ff,k)' R (u_k - u_ff,k), u_ff from the window by mmpc_uff"
    if data["corrected"]:
        formulation += "; the grid correction c_k in the prediction of the intervals longer than dt"
    if data["observer_gain"] is not None:
        formulation += ("; disturbance observer: linearized at the previous wrench estimate, affine terms moved by "
                        "E_k (d_new - d_old)")
    libs, flags = link_flags(route)
    return {
        "generator": f"mecanum_mpc.codegen {__version__}",
        "horizon": data["horizon"],
        "dt": data["dt"],
        "intervals": None if data["uniform"] else data["intervals"].tolist(),
        "grid_correction": data["grid_correction"],
        "preview": float(data["stage_times"][-1]),
        "budget": {"iterations": data["budget"].iterations, "deadline": data["budget"].deadline},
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
        "input_reference": "feedforward" if data["input_reference"] else "zero",
        "disturbance_observer": data["observer_gain"],
        "limits": {"torque_max": model.params.torque_max, "wheel_speed_max": model.params.wheel_speed_max},
        "params": {name: getattr(model.params, name) for name in NUMERIC_FIELDS},
        "param_order": list(NUMERIC_FIELDS),
        "torque_mapping": model.params.torque_mapping.value,
        "model_variant": model.variant.value,
        "model_fingerprint": model.fingerprint(),
        "initial_guess": "after reset(x0): x0 repeated, zero torques (as the Python rti backend)",
        "qp_solver": qp_solver.value,
        "qp_formulation": formulation,
        "qp_library": _qp_record(route, qp),
        "qp_options": opts,
        "target": target.value,
        "versions": {**_versions(), route.name.lower(): f"the {route.name} of casadi {qp.casadi_version}"},
        "example_plant": {"integrator": "rk4", "substeps": PLANT_SUBSTEPS, "params": "the default parameters"},
        "build": {
            "target": target.value,
            "cc": f"{TARGET_SPECS[target].cc} (or $CC)",
            "cflags": list(CFLAGS),
            "include_dirs": [".", QP_INCLUDE],
            "sources": list(sources(route)),
            "link": [*libs, *flags],
            "shared_library_flags": list(SHARED_FLAGS),
            "exported": list(api_functions()),
            "run": TARGET_SPECS[target].run,
            "linking": f"{route.library}, and libm; the generated C is plain C99",
            "outputs": [LIBRARY_NAME, EXAMPLE_NAME],
        },
        "rebuild_for_another_target": (
            f"generate again with target=... (the casadi wheel of that platform), or {route.rebuild} and pass "
            f"qp_lib=<folder with include/ and {', '.join(route.library_files)}>; then make (CC=<compiler>) or "
            "cmake: the folder needs only a C99 compiler, libc, libm and its own qp/"
        ),
        "api": list(_API),
        "status_codes": {str(k): v for k, v in STATUS_TEXT.items()},
        "files": sorted({*folder_files(route), *qp.files}),
    }


def _qp_record(route: Route, qp: QPLibrary) -> dict[str, Any]:
    """The manifest's record of the QP library copied into the folder: what, from where, which files."""
    return {
        "name": route.name,
        "linking": route.library,
        "source": qp.origin,
        "casadi_version": qp.casadi_version,
        "version": f"the {route.name} bundled with casadi {qp.casadi_version} (its headers carry no version number)",
        "headers": f"{QP_INCLUDE}/ (sha256 of all: {qp.headers_sha256})",
        "files": {name: f"sha256:{digest}" for name, digest in qp.libraries.items()},
        "licenses": sorted(name for name in qp.files if name.startswith(f"{QP_DIR}/licenses/")),
    }
