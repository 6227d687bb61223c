"""The generated EKF as an :class:`~mecanum_mpc.estimation.Estimator`: the ctypes binding of ``mmpc_est.h``,
:class:`CompiledEKF` and :func:`load_estimator`.

``update(t, readings)`` feeds each reading to the C filter's queue (its kind, time stamp and values, as many as it
has: the C filter checks them, as the Python EKF does) and calls ``mmpc_est_predict``; the buffers are allocated
once.
"""

from __future__ import annotations

import ctypes
import math
import os
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..estimation import REJECTION_REASONS, Estimate
from ..estimation.base import initial_state
from ..sensing.readings import AppliedTorques, EncoderReading, GyroReading, PoseReading
from .layout import LIBRARY_NAME, read_manifest
from .qplib import elf_machine, machine_name, native_machine

__all__ = ["CompiledEKF", "load_estimator"]

_KINDS: tuple[tuple[type, int, str], ...] = (
    (AppliedTorques, 0, "u"), (EncoderReading, 1, "counts"), (GyroReading, 2, "rate"), (PoseReading, 3, "pose"))
_UNKNOWN = 4


class _EstInfo(ctypes.Structure):
    """ctypes mirror of ``mmpc_est_info`` (checked against ``mmpc_est_info_size()`` at load)."""

    _fields_ = [
        ("rejected", ctypes.c_int * len(REJECTION_REASONS)),
        ("fused", ctypes.c_int * 3),
        ("slip_checks", ctypes.c_int),
        ("slip_residual", ctypes.c_double),
        ("gated_in_row", ctypes.c_int),
        ("history", ctypes.c_int),
        ("overflow", ctypes.c_int),
        ("dropped", ctypes.c_int),
        ("t", ctypes.c_double),
    ]


def _bind(lib: ctypes.CDLL, prefix: str) -> None:
    vp, i, d, sz = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_size_t
    signatures: dict[str, tuple[Any, list[Any]]] = {
        "create": (vp, []),
        "free": (None, [vp]),
        "reset": (i, [vp, vp, d, vp]),
        "feed": (i, [vp, i, d, vp, i]),
        "predict": (i, [vp, d, vp, vp]),
        "get_info": (None, [vp, vp]),
        "reason_string": (ctypes.c_char_p, [i]),
        "nz": (i, []),
        "info_size": (sz, []),
        "memory_bytes": (sz, [vp]),
    }
    for name, (restype, argtypes) in signatures.items():
        fn = getattr(lib, f"{prefix}_est_{name}")
        fn.restype = restype
        fn.argtypes = argtypes
        setattr(lib, f"est_{name}", fn)


def _values(reading: Any, attribute: str, n: int) -> tuple[np.ndarray, int]:
    """The reading's values as doubles (n of them), and how many it has (-1: not numbers, as the Python
    filter's "malformed")."""
    value = getattr(reading, attribute, None)
    try:
        arr = np.asarray([value] if attribute == "rate" else value, dtype=float).ravel()
    except (TypeError, ValueError):
        return np.zeros(n), -1
    if arr.size > 4:
        return np.zeros(n), -1
    out = np.zeros(4)
    out[: arr.size] = arr
    return out, int(arr.size)


def _stamp(reading: Any) -> float:
    try:
        return float(getattr(reading, "t", math.nan))
    except (TypeError, ValueError):
        return math.nan


class CompiledEKF:
    """The generated EKF, through its compiled library: an Estimator (``reset``, ``update``, ``rejected``).

    Made by :func:`load_estimator`. It is the Python :class:`~mecanum_mpc.estimation.EKF` it was generated from,
    computed in C: the same estimates (to rounding) and the same rejection counts for the same readings.

    Attributes
    ----------
    name : str
        ``"ekf-codegen"``.
    names : tuple of str
        What each entry of the filter's state is.
    manifest : dict
        The folder's manifest (its ``estimator`` record: sizes, settings, sensors).
    """

    name = "ekf-codegen"

    def __init__(self, out_dir: Path, manifest: dict[str, Any], library: Path) -> None:
        self.out_dir, self.manifest, self.library_path = out_dir, manifest, library
        record = manifest["estimator"]
        try:
            lib = ctypes.CDLL(str(library))
        except OSError as exc:
            raise ValueError(f"cannot load {str(library)!r}: {exc}") from None
        _bind(lib, str(manifest.get("prefix", "mmpc")))
        self._lib = lib
        self.nz = int(lib.est_nz())
        if self.nz != int(record["nz"]) or lib.est_info_size() != ctypes.sizeof(_EstInfo):
            raise ValueError(f"{str(library)!r} does not match its manifest (state size or info record): build it "
                             "again")
        self.names: tuple[str, ...] = tuple(record["names"])
        handle = lib.est_create()
        if not handle:
            raise MemoryError("mmpc_est_create failed")
        self._handle = handle
        self._finalizer = weakref.finalize(self, lib.est_free, handle)
        self._z = np.zeros(self.nz)
        self._P = np.zeros((self.nz, self.nz))
        self._v = np.zeros(4)
        self._info = _EstInfo()
        self._malformed = 0  # update calls whose measurements were not a sequence
        self._zp, self._Pp = self._z.ctypes.data, self._P.ctypes.data
        self._vp = self._v.ctypes.data
        self.reset(np.zeros(6))

    @property
    def memory_bytes(self) -> int:
        """Bytes the C filter allocated at create."""
        return int(self._lib.est_memory_bytes(self._handle))

    def info(self) -> dict[str, Any]:
        """The C filter's counts: ``fused`` (encoders, gyro, pose), ``slip_checks``, ``slip_residual``,
        ``gated_in_row``, ``history`` (entries now), ``overflow``, ``dropped``, ``t``."""
        self._lib.est_get_info(self._handle, ctypes.byref(self._info))
        i = self._info
        return {"fused": dict(zip(("encoders", "gyro", "pose"), list(i.fused))), "slip_checks": i.slip_checks,
                "slip_residual": i.slip_residual, "gated_in_row": i.gated_in_row, "history": i.history,
                "overflow": i.overflow, "dropped": i.dropped, "t": i.t}

    @property
    def rejected(self) -> dict[str, int]:
        self._lib.est_get_info(self._handle, ctypes.byref(self._info))
        out = dict(zip(REJECTION_REASONS, (int(v) for v in self._info.rejected)))
        out["malformed"] += self._malformed
        return out

    @property
    def rejected_total(self) -> int:
        return int(sum(self.rejected.values()))

    def reset(self, x0: Any, t0: float = 0.0) -> None:
        """Start at the state x0 (6,) (a pose (3,): at rest) at time t0 (s), with the generation's covariance."""
        x = initial_state(x0)
        t0 = float(t0)
        if not math.isfinite(t0):
            raise ValueError(f"t0={t0!r} must be a finite time, s")
        x = np.ascontiguousarray(x)
        self._lib.est_reset(self._handle, x.ctypes.data, t0, None)
        self._malformed = 0
        self._lib.est_predict(self._handle, t0, self._zp, self._Pp)
        self._estimate = self._make_estimate(t0)

    def update(self, t: float, measurements: Sequence[Any]) -> Estimate:
        """Feed the readings that arrived by ``t`` (s) and return the estimate at t. Never raises on bad data."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        try:
            items, not_a_sequence = list(measurements), False
        except TypeError:
            items, not_a_sequence = [], True
        lib, h = self._lib, self._handle
        for m in items:
            kind, n = _UNKNOWN, 0
            for cls, code, attribute in _KINDS:
                if isinstance(m, cls):
                    kind = code
                    values, n = _values(m, attribute, 4)
                    self._v[:] = values
                    break
            lib.est_feed(h, kind, _stamp(m), self._vp, n)
        status = lib.est_predict(h, t, self._zp, self._Pp)
        if status != 1:  # MMPC_EST_TIME_REJECTED keeps the previous estimate (and looks at no reading)
            self._malformed += not_a_sequence
            self._estimate = self._make_estimate(t)
        return self._estimate

    def _make_estimate(self, t: float) -> Estimate:
        z, P = self._z.copy(), self._P.copy()
        dist = z[11:14].copy() if self.nz == 14 else None
        return Estimate(t=t, x=z[0:6].copy(), covariance=P[0:6, 0:6].copy(), z=z, P=P, names=self.names,
                        gyro_bias=float(z[6]), disturbance=dist, rejected=self.rejected_total)


def load_estimator(out_dir: str | os.PathLike[str]) -> CompiledEKF:
    """The generated EKF of a built folder (``generate(..., estimator=...)`` then ``build``), as an Estimator.

    Raises
    ------
    ValueError
        No generated solver, no estimator in it, the library not built (or built for another machine).
    """
    out = Path(out_dir)
    manifest = read_manifest(out)
    if manifest.get("estimator") is None:
        raise ValueError(f"{str(out)!r} has no generated estimator: generate it with estimator=EKF(...)")
    library = out / LIBRARY_NAME
    if not library.is_file():
        raise ValueError(f"{str(library)!r} does not exist: build the folder first (codegen.build)")
    with open(library, "rb") as f:
        machine = elf_machine(f.read(64))
    if machine is not None and machine != native_machine():
        raise ValueError(f"{str(library)!r} is built for {machine_name(machine)}, not this machine")
    return CompiledEKF(out, manifest, library)
