"""The generated solver as a controller: the ctypes binding of its library, :class:`CompiledNMPC` and :func:`load`.

The library's API is ``mmpc_solver.h`` (templates/); this module mirrors its ``mmpc_info`` record and calls it
through ctypes with persistent buffers: a control step passes addresses into preallocated blocks (the reference
sampled for many control times at once, the returned inputs and plans) and builds only its step record.
"""

from __future__ import annotations

import ctypes
import math
import os
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from ..control.base import ControlOutput, StepBudget, StepInfo, check_plausible
from ..model import MecanumModel
from ..params import RobotParams
from ..trajectory import Trajectory
from .layout import LIBRARY_NAME, STATUS_TEXT, read_manifest
from .qplib import elf_machine, machine_name, native_machine

if TYPE_CHECKING:
    from ..control.nmpc import TrackingOCP

__all__ = ["CompiledNMPC", "load"]

NX, NU, NP = MecanumModel.nx, MecanumModel.nu, MecanumModel.n_params
#: Times within this distance (s) of a control-grid time k dt use the cached reference sample at k dt.
_GRID_TOLERANCE = 1e-9
#: Control steps per block: of reference samples (one vectorized call of the trajectory), inputs and plans.
_BLOCK = 128
_DOUBLE = ctypes.sizeof(ctypes.c_double)
_BUDGET_CODE = next(code for code, text in STATUS_TEXT.items() if text == "budget_exhausted")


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
        ("budget_used", ctypes.c_double),
        ("qp_rounds", ctypes.c_int),
        ("cpu_time_s", ctypes.c_double),
    ]


def _bind(lib: ctypes.CDLL, prefix: str = "mmpc") -> None:
    """Declare the C API's signatures; under another symbol prefix, each function is also bound to its
    ``mmpc_`` name, which the rest of this module uses."""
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
        "mmpc_get_disturbance": (None, [vp, vp]),
        "mmpc_set_budget": (i, [vp, i, d]),
        "mmpc_warm_start": (i, [vp, vp, vp]),
        "mmpc_get_stage_times": (None, [vp]),
    }
    for name, (restype, argtypes) in signatures.items():
        fn = getattr(lib, prefix + name[len("mmpc"):])
        fn.restype = restype
        fn.argtypes = argtypes
        setattr(lib, name, fn)


class CompiledNMPC:
    """The generated real-time-iteration NMPC, through its compiled library: a Controller.

    Made by :func:`load`. ``step`` passes the reference window (``Trajectory.window(t, dt, N + 1).state``) with
    the measurement to ``mmpc_step`` and returns
    the same :class:`~mecanum_mpc.control.base.StepInfo` as the Python ``NMPC``: ``solve_time_s`` is the C
    step's own ``CLOCK_MONOTONIC`` time, ``x_pred`` the C solver's plan, ``status`` the text of
    :data:`STATUS_TEXT`. A failed QP or a non-finite or implausible measurement gives the shifted previous plan's
    next input (the braking input once it is used up, or when there is none) with ``success=False, fallback=True``
    and ``x_pred=None``, as the Python backend;
    ``step`` never raises on them. :meth:`info_record` has every field of the C step's record.

    A :class:`~mecanum_mpc.trajectory.Trajectory` is sampled for a block of control times at once, and its
    windows are read from that block while t stays on the control grid (within 1e-9 s of some ``k dt``, which
    then stands for t); any other t, or another kind of reference, is sampled on its own. The returned ``u`` and
    ``x_pred`` are rows of preallocated blocks (each step its own rows).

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
    disturbance_observer : float or None
        The gain of the generated disturbance observer (None: none).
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
            _bind(lib, str(manifest.get("prefix", "mmpc")))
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
        self.disturbance_observer: float | None = manifest.get("disturbance_observer")
        handle = lib.mmpc_create()
        if not handle:
            raise MemoryError("mmpc_create failed: out of memory")
        self._handle = ctypes.c_void_p(handle)
        self._finalizer = weakref.finalize(self, lib.mmpc_free, self._handle)
        # persistent buffers: their addresses are passed on every step
        self._x = np.zeros(NX)
        self._ref = np.zeros((N + 1, NX))
        self._info = _Info()
        self._px = self._x.ctypes.data
        self._pref = self._ref.ctypes.data
        self._pinfo = ctypes.addressof(self._info)
        tau = np.empty(N + 1)
        lib.mmpc_get_stage_times(tau.ctypes.data)
        self.stage_times = tau
        # the window's rows in periods from t: a block sampled on the control grid holds every stage's time
        self._stage_rows = np.round(tau / self.dt).astype(int)
        self._uniform = bool(np.array_equal(self._stage_rows, np.arange(N + 1)))
        self._span = int(self._stage_rows[-1])
        self._offsets = tau.copy()
        budget = manifest.get("budget") or {}
        self.budget = StepBudget(budget.get("iterations"), budget.get("deadline"))
        self._cache: tuple[Trajectory, int, np.ndarray, int] | None = None  # reference, k0, block, its address
        self._slot = _BLOCK
        self._us = self._xs = np.empty(0)
        self._pus = self._pxs = 0
        self._step = lib.mmpc_step
        self._get_prediction = lib.mmpc_get_prediction

    # -- Controller protocol ----------------------------------------------------------------------
    def reset(self, x0: np.ndarray) -> None:
        """Start a new run from x0 (6,) (or a pose (3,), at rest); ValueError if it is not finite or far outside
        anything physical (:func:`~mecanum_mpc.control.base.state_limits`)."""
        x0 = check_plausible(x0, self.params, "x0")
        self._x[:] = x0
        self._lib.mmpc_reset(self._check(), self._px)
        self._cache = None

    def warm_start(self, x0: np.ndarray, reference: Trajectory, t: float = 0.0) -> str:
        """Start a new run from x0 with its plan already solved for time t (s) on ``reference``, before the loop:
        ``mmpc_warm_start`` (a reset, then one step with no budget whose plan the first step continues from
        unshifted). Returns the status text ("success", or what failed: the solver is then as after reset)."""
        x0 = check_plausible(x0, self.params, "x0")
        self._x[:] = x0
        self._cache = None
        pref = self._window(float(t), reference)
        status = int(self._lib.mmpc_warm_start(self._check(), self._px, pref))
        self._cache = None
        return STATUS_TEXT.get(status) or f"status_{status}"

    def step(self, t: float, x: np.ndarray, reference: Trajectory) -> ControlOutput:
        """One real-time iteration at time t (s) from the measured state x (6,) along ``reference``."""
        x = np.asarray(x, dtype=float)
        if x.size != NX:
            raise ValueError(f"x has {x.size} entries, expected 6 [X, Y, theta, vx, vy, omega]")
        self._x[:] = x.reshape(NX)
        pref = self._window(t, reference)
        j = self._slot
        if j == _BLOCK:
            self._new_block()
            j = 0
        self._slot = j + 1
        status = self._step(self._check(), self._px, pref, self._pus + j * (NU * _DOUBLE), self._pinfo)
        info = self._info
        x_pred = None
        if status == 0 or status == _BUDGET_CODE:  # solved, or the budget's best: the plan it continues from
            self._get_prediction(self._handle, self._pxs + j * ((self.horizon + 1) * NX * _DOUBLE))
            x_pred = self._xs[j]
        step_info = StepInfo(
            success=status == 0,
            status=STATUS_TEXT.get(status) or f"status_{status}",
            iterations=info.iterations,
            solve_time_s=info.solve_time_s,
            x_pred=x_pred,
            fallback=bool(info.fallback),
            clamped=bool(info.clamped),
            budget_used=info.budget_used,
        )
        return ControlOutput(self._us[j], step_info)

    def _window(self, t: float, reference: Trajectory) -> int:
        """The address of the reference window at t: a row of the cached block while t is on the grid."""
        t = float(t)
        if isinstance(reference, Trajectory) and math.isfinite(t):
            k = round(t / self.dt)
            if abs(t - k * self.dt) <= _GRID_TOLERANCE:
                c = self._cache
                if c is None or c[0] is not reference or not 0 <= k - c[1] <= _BLOCK:
                    times = self.dt * np.arange(k, k + _BLOCK + self._span + 1, dtype=float)
                    block = np.ascontiguousarray(reference.sample(times).state, dtype=float)
                    c = self._cache = (reference, k, block, block.ctypes.data)
                if not self._uniform:  # the stages' rows of the block, gathered
                    np.take(c[2], (k - c[1]) + self._stage_rows, axis=0, out=self._ref)
                    return self._pref
                return c[3] + (k - c[1]) * (NX * _DOUBLE)
            self._ref[:] = reference.sample(t + self._offsets).state
        elif self._uniform:  # any object with a window(t0, dt, n) whose .state is (n, 6)
            self._ref[:] = reference.window(t, self.dt, self.horizon + 1).state
        else:
            self._ref[:] = reference.sample(t + self._offsets).state
        return self._pref

    def _new_block(self) -> None:
        """Fresh blocks of returned inputs and plans (the previous ones stay with the steps that returned them)."""
        self._us = np.zeros((_BLOCK, NU))
        self._xs = np.empty((_BLOCK, self.horizon + 1, NX))
        self._pus = self._us.ctypes.data
        self._pxs = self._xs.ctypes.data
        self._slot = 0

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
        status = self._lib.mmpc_set_params(self._check(), buf.ctypes.data)
        if status != 0:
            raise ValueError(f"parameters {p.tolist()} were refused by the solver "
                             f"({STATUS_TEXT.get(status, status)}: each must lie in [1e-09, 1e+09])")

    @property
    def params(self) -> RobotParams:
        """The robot parameters the solver currently uses (see :meth:`set_params`)."""
        p = np.empty(NP)
        self._lib.mmpc_get_params(self._check(), p.ctypes.data)
        return RobotParams.from_vector(p, self.manifest["torque_mapping"])

    @property
    def ocp(self) -> "TrackingOCP":
        """The problem this solver was generated for, rebuilt from the manifest."""
        from ..control.nmpc import TrackingOCP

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
            input_reference=self.manifest.get("input_reference", "zero"),
            intervals=self.manifest.get("intervals"),
            grid_correction=self.manifest.get("grid_correction", True),
        )

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The observer's wrench estimate, shape (3,), [Fx N, Fy N, T N m] in the global frame (zeros without an
        observer)."""
        d = np.zeros(3)
        self._lib.mmpc_get_disturbance(self._check(), d.ctypes.data)
        return d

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
            "budget_used": float(i.budget_used),
            "qp_rounds": int(i.qp_rounds),
            "cpu_time_s": float(i.cpu_time_s),
        }

    def set_budget(self, budget: StepBudget | Mapping[str, Any] | None) -> None:
        """The step's budget from the next step on (None: unbounded); see :class:`StepBudget`."""
        b = StepBudget.parse(budget)
        if self._lib.mmpc_set_budget(self._check(), b.iterations or 0, float(b.deadline or 0.0)) != 0:
            raise ValueError(f"budget {b!r} was refused by the solver")
        self.budget = b

    @property
    def memory_bytes(self) -> int:
        """Bytes allocated by ``mmpc_create``."""
        return int(self._lib.mmpc_memory_bytes(self._check()))

    def close(self) -> None:
        """Free the C solver now (also done when the object is garbage-collected); later calls raise."""
        self._finalizer()

    def __repr__(self) -> str:
        observer = "" if self.disturbance_observer is None else f", disturbance_observer={self.disturbance_observer!r}"
        return f"CompiledNMPC({str(self.out_dir)!r}, horizon={self.horizon}, dt={self.dt}{observer})"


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
    manifest = read_manifest(out)
    library = out / LIBRARY_NAME
    if not library.is_file():
        raise ValueError(f"{str(out)!r} has no {LIBRARY_NAME}: run build({str(out)!r}) first")
    with open(library, "rb") as f:
        machine, here = elf_machine(f.read(64)), native_machine()
    if here is not None and machine != here:
        raise ValueError(f"{str(library)!r} is built for {machine_name(machine)} (target "
                         f"{manifest.get('target', 'native')!r}), not for this machine "
                         f"({machine_name(here)}): run it there (example_main, or link it into a program)")
    return CompiledNMPC(out.resolve(), manifest, library.resolve())
