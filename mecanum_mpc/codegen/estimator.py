"""The generated EKF's part of a folder: its numbers (``mmpc_est_config.h``), its CasADi process step
(``mmpc_est_model.c``) and its manifest record, all from a Python :class:`~mecanum_mpc.estimation.EKF`.

The C filter (templates ``mmpc_est.c``, ``mmpc_est.h``) is fixed; what changes is the state size, the sensors
present, the noise matrices, the time settings, the gate's chi-squared quantile (computed here, so the C code
needs no chi-squared) and the sizes of its ring buffer and reading queue, generation-time constants.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from ..estimation import EKF
from ..estimation.models import process_step
from ..model import MecanumModel

__all__ = ["EstimatorCode", "estimator_code", "DISABLED_CONFIG", "history_length", "queue_length"]

#: ``mmpc_est_config.h`` of a folder without an estimator (``example_main.c`` reads MMPC_EST_ENABLED).
DISABLED_CONFIG = ("/* mmpc_est_config.h - this folder has no generated estimator (generate(..., estimator=...) "
                   "adds one). */\n#ifndef MMPC_EST_CONFIG_H\n#define MMPC_EST_CONFIG_H\n#define MMPC_EST_ENABLED 0\n"
                   "#endif\n")
#: Margin on the ring buffer's and the queue's lengths over the events the rates give.
_MARGIN = 1.5
_SPARE = 16


def _event_rates(constants: Mapping[str, Any], dt: float) -> dict[str, float]:
    """Events per second the filter records: the torques once a control period, an encoder and a gyro event
    at most once a fusion period, every pose."""
    rates = dict(constants["rates"])
    fp = float(constants["fusion_period"])
    out = {"torques": 1.0 / dt}
    for name in ("encoders", "gyro"):
        if name in rates:
            out[name] = min(rates[name], 1.0 / fp) if fp > 0 else rates[name]
    if "pose" in rates:
        out["pose"] = rates["pose"]
    return out


def history_length(constants: Mapping[str, Any], dt: float) -> int:
    """Entries of the C filter's history: the events of ``history`` s and two control periods, with a margin."""
    total = sum(_event_rates(constants, dt).values())
    return int(math.ceil((float(constants["history"]) + 2 * dt) * total * _MARGIN)) + _SPARE


def queue_length(constants: Mapping[str, Any], dt: float) -> int:
    """Readings the C filter queues between two updates: two control periods of every sensor's samples."""
    total = sum(constants["rates"].values()) + 1.0 / dt
    return int(math.ceil(2 * dt * total * _MARGIN)) + 2 * _SPARE


def _c_double(value: float) -> str:
    v = float(value)
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    if math.isnan(v):
        raise ValueError("cannot write NaN into the generated estimator")
    text = repr(v)
    return text if any(c in text for c in ".eE") else text + ".0"


def _c_array(values: Any) -> str:
    flat = np.asarray(values, dtype=float).ravel(order="C")  # row-major, as the C filter stores P
    return "{" + ", ".join(_c_double(v) for v in flat) + "}"


class EstimatorCode:
    """What a folder's generated EKF is made of: ``function`` (the CasADi process step ``mmpc_est_step``:
    (z, u, h) -> (z_next, dz_next/dz dense)), ``config`` (the placeholders of ``mmpc_est_config.h.in``) and
    ``manifest`` (its record)."""

    def __init__(self, ekf: EKF, dt: float) -> None:
        c = ekf.constants()
        self.constants = c
        z, u, h, z_next = process_step(ekf.model, ekf.layout)
        self.function = ca.Function("mmpc_est_step", [z, u, h], [z_next, ca.densify(ca.jacobian(z_next, z))],
                                    ["z", "u", "h"], ["z_next", "A"])
        self.history_len = history_length(c, dt)
        self.queue_len = queue_length(c, dt)
        rates = _event_rates(c, dt)
        gate_p = getattr(ekf, "gate_probability", None)
        self.config = {
            "NZ": c["nz"],
            "DISTURBANCE": int(c["disturbance"]),
            "HAS_ENCODERS": int(c["has"]["encoders"]),
            "HAS_GYRO": int(c["has"]["gyro"]),
            "HAS_POSE": int(c["has"]["pose"]),
            "LATENCY_AWARE": int(c["latency_aware"]),
            "HISTORY_LEN": self.history_len,
            "QUEUE_LEN": self.queue_len,
            "RATES": ", ".join(f"{name} {rate:g} Hz" for name, rate in rates.items()),
            "HISTORY": _c_double(c["history"]),
            "MAX_STEP": _c_double(c["max_step"]),
            "FUSION_PERIOD": _c_double(c["fusion_period"]),
            "GYRO_GAP": _c_double(c["gyro_gap"]),
            "SLIP_GATE": _c_double(c["slip_gate"]),
            "SLIP_HOLD": _c_double(c["slip_hold"]),
            "MAX_GATED": int(c["max_gated"]),
            "GATE": _c_double(c["gate"]),
            "GATE_PROBABILITY": "the EKF's gate" if gate_p is None else f"{gate_p:g}",
            "QUANTUM": _c_double(c["quantum"]),
            "GYRO_VAR": _c_double(c["gyro_var"]),
            "TOL": _c_double(c["tolerance"]),
            "P0": _c_array(c["P0"]),
            "QC": _c_array(c["Qc"]),
            "QC_SLIP": _c_array(c["Qc_slip"]),
            "R_POSE": _c_array(c["R_pose"]),
            "SLIP_N": _c_array(c["slip_n"]),
        }
        self.manifest = {
            "kind": "ekf",
            "nz": c["nz"],
            "names": list(ekf.layout.names),
            "sensors": ekf.sensors.to_toml(),
            "sensors_present": dict(c["has"]),
            "history_length": self.history_len,
            "queue_length": self.queue_len,
            "event_rates_hz": rates,
            "gate_chi2": None if math.isinf(c["gate"]) else c["gate"],
            "settings": {key: c[key] for key in ("history", "max_step", "fusion_period", "gyro_gap", "slip_gate",
                                                 "slip_hold", "max_gated", "latency_aware")},
            "model_fingerprint": ekf.model.fingerprint(),
        }
        if math.isinf(self.manifest["settings"]["slip_gate"]):
            self.manifest["settings"]["slip_gate"] = None


def estimator_code(estimator: Any, model: MecanumModel, dt: float) -> EstimatorCode:
    """The generated EKF of ``estimator``: an :class:`~mecanum_mpc.estimation.EKF`, or a mapping of its
    arguments (``sensors`` and the EKF's options) for an EKF on ``model``. ValueError for anything else."""
    if isinstance(estimator, Mapping):
        options = dict(estimator)
        if "sensors" not in options:
            raise ValueError(f"estimator={estimator!r}: a mapping of EKF arguments needs 'sensors'")
        estimator = EKF(options.pop("model", model), options.pop("sensors"), **options)
    if not isinstance(estimator, EKF):
        raise ValueError(f"estimator={estimator!r} must be an EKF (mecanum_mpc.estimation.EKF) or a mapping of its "
                         "arguments")
    if estimator.layout.slip:
        raise ValueError("an EKF with slip_states=True cannot be generated: the C filter has no slip states")
    return EstimatorCode(estimator, dt)
