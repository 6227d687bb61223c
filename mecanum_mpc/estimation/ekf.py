"""An extended Kalman filter on the symbolic model, for wheel encoders, a gyro and a late, sometimes wrong pose."""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .._util import nonnegative, positive, real
from ..model import MecanumModel
from ..sensing.config import Sensors
from ..sensing.readings import AppliedTorques, EncoderReading, GyroReading, PoseReading
from .base import REJECTION_REASONS, Estimate, initial_state
from .models import StateLayout, encoder_model, gyro_model, pose_model, process_step, slip_direction

__all__ = ["EKF"]

logger = logging.getLogger(__name__)

_TOL = 1e-9


def _matrix(h: Any, z: Any) -> np.ndarray:
    """The matrix H of a measurement function h(z) linear in z (ValueError if it is not)."""
    H = ca.jacobian(h, z)
    if ca.depends_on(H, z):
        raise ValueError("a measurement function is not linear in the state")
    return np.asarray(ca.Function("H", [z], [H])(np.zeros(z.shape[0])), dtype=float)


def _kalman(z: np.ndarray, P: np.ndarray, r: np.ndarray, H: np.ndarray, R: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, float]:
    """The Kalman update for the innovation r with the measurement matrix H and noise R: (z+, P+ (Joseph form),
    the normalized innovation squared)."""
    PHt = P @ H.T
    S = H @ PHt + R
    K = np.linalg.solve(S, PHt.T).T
    IKH = np.eye(z.size) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return z + K @ r, (P_new + P_new.T) / 2, float(r @ np.linalg.solve(S, r))


class EKF:
    """An extended Kalman filter on the model: its RK4 discretization and Jacobians, every sensor's measurement
    function derived from it.

    State: pose, body velocity, gyro bias and (``disturbance=True``) a global-frame wrench, the augmented-state
    form of offset-free estimation (see :mod:`.models`). Between readings the filter propagates the model with
    the torques of the latest :class:`~mecanum_mpc.sensing.AppliedTorques`, in steps of at most ``max_step``.
    The encoders count the wheel angles, which the state carries (they integrate the model's wheel speeds; the
    counts' noise is the quantization, uniform in a count), one reading every ``fusion_period``; the gyro reads
    the yaw rate plus the bias (the mean of a window's samples); the pose its three coordinates. A pose that arrives late is fused at the time it was taken: the filter goes back to the state it
    had then (it keeps its states and every reading of the last ``history`` seconds), fuses the pose and runs
    forward again through the later readings (``latency_aware=False`` fuses a pose when it arrives, as if taken
    then). A pose whose normalized innovation squared exceeds the ``gate`` quantile of chi-squared(3) is
    rejected as an outlier, unless ``max_gated`` poses in a row were (then the filter may have lost track and
    takes it). An encoder innovation along the one direction no rolling motion has
    (:func:`.models.slip_direction`) beyond ``slip_gate`` standard deviations is slip: the reading is not fused,
    the wheel angles start again from it, and :attr:`slip_log` records it.

    Parameters
    ----------
    model : MecanumModel
        The model the filter assumes.
    sensors : Sensors
        The sensors it fuses (their specifications set its noise models).
    disturbance : bool
        Estimate a wrench too (N, N, N m, a random walk of ``disturbance_noise`` per sqrt(s)).
    accel_noise, yaw_accel_noise : float
        Process noise: the model's acceleration error, m/s^2/sqrt(Hz) and rad/s^2/sqrt(Hz).
    pose_noise : float
        Process noise on the pose, m/sqrt(s) and rad/sqrt(s).
    wheel_noise : float
        Process noise on the wheel angles (the rollers' small slip), rad/sqrt(s).
    initial_std : 6 floats
        Standard deviations of the start state (the bias starts with the gyro's ``bias`` spec, at least 1e-3).
    gate : float
        The pose gate's chi-squared quantile in (0, 1); 1.0 (or more) turns gating off.
    latency_aware : bool
        Fuse a late pose at the time it was taken (default) or when it arrives.
    history : float
        Seconds of states and readings kept for late poses.
    max_step : float
        Longest propagation step, s.
    fusion_period : float
        The encoder and gyro readings are fused once per this period (s): an encoder reading, the mean of the
        gyro's samples (0: every reading).
    gyro_gap : float
        A gyro window ends at a gap between samples longer than this, s.
    slip_gate : float
        Standard deviations of the slip residual beyond which an encoder reading is slip; ``inf``: never.
    slip_accel_noise, slip_hold : float
        Within ``slip_hold`` s of a flagged slip the torques did not all reach the floor: the process noise on the
        accelerations is ``slip_accel_noise`` m/s^2/sqrt(Hz) (and that over the half length L on the yaw).
    max_gated : int
        Poses gated in a row after which the next one is taken.
    slip_states : bool
        Carry each wheel's slip speed (rad/s) as a state: the wheel turns at its rolling speed plus its slip, so
        the encoders count both and the gyro and the pose tell them apart. The slip decays with ``regrip_time``
        s and wanders with ``slip_noise`` rad/s/sqrt(s), ``slip_noise_slipping`` within ``slip_hold`` of a
        flagged slip (where the reading is then fused, not restarted from). Python only: the generated C filter
        has no slip states.
    """

    name = "ekf"

    def __init__(
        self,
        model: MecanumModel,
        sensors: Sensors,
        *,
        disturbance: bool = False,
        accel_noise: float = 0.02,
        yaw_accel_noise: float = 0.05,
        disturbance_noise: float = 2.0,
        pose_noise: float = 1e-4,
        wheel_noise: float = 1e-3,
        initial_std: Sequence[float] = (0.02, 0.02, 0.02, 0.02, 0.02, 0.02),
        gate: float = 0.999,
        latency_aware: bool = True,
        history: float = 0.5,
        max_step: float = 0.01,
        fusion_period: float = 0.01,
        gyro_gap: float = 0.1,
        slip_gate: float = 5.0,
        slip_accel_noise: float = 2.0,
        slip_hold: float = 0.1,
        max_gated: int = 10,
        slip_states: bool = False,
        slip_noise: float = 0.5,
        slip_noise_slipping: float = 20.0,
        regrip_time: float = 0.1,
    ) -> None:
        if not isinstance(model, MecanumModel):
            raise ValueError(f"model={model!r} must be a MecanumModel")
        if not isinstance(sensors, Sensors):
            raise ValueError(f"sensors={sensors!r} must be a Sensors")
        self.model, self.sensors = model, sensors
        self.layout = StateLayout(disturbance, slip=bool(slip_states))
        self.regrip_time = real(regrip_time, "regrip_time", low=0.0, low_open=True, allow_inf=True)
        self.latency_aware = bool(latency_aware)
        self.history = positive(history, "history", "s")
        self.max_step = positive(max_step, "max_step", "s")
        self.gyro_gap = positive(gyro_gap, "gyro_gap", "s")
        self.fusion_period = nonnegative(fusion_period, "fusion_period", "s")
        self.slip_gate = real(slip_gate, "slip_gate", low=0.0, low_open=True, allow_inf=True)
        self.slip_hold = nonnegative(slip_hold, "slip_hold", "s")
        self.max_gated = int(max_gated)
        gate = real(gate, "gate", low=0.0, low_open=True, allow_inf=True)
        self.gate_probability = float(gate)
        if gate < 1.0:
            from scipy.stats import chi2  # here, not at import: scipy.stats costs every process a second to load

            self.gate = float(chi2.ppf(gate, 3))
        else:
            self.gate = math.inf
        init = np.asarray(initial_std, dtype=float)
        if init.shape != (6,) or not np.all(np.isfinite(init)) or np.any(init <= 0):
            raise ValueError(f"initial_std={initial_std!r} must be 6 positive numbers")
        gyro = sensors.gyro
        bias_std = max(abs(gyro.bias), 1e-3) if gyro is not None else 1e-3
        q_enc = sensors.encoders.quantum if sensors.encoders is not None else 1e-3
        slip_std = [positive(slip_noise, "slip_noise") * math.sqrt(min(self.regrip_time, 1.0) / 2)] * 4
        self._P0 = np.diag(np.concatenate([init, [bias_std], [q_enc] * 4, [5.0, 5.0, 1.0] if disturbance else [],
                                           slip_std if slip_states else []]) ** 2)
        q = [nonnegative(pose_noise, "pose_noise")] * 3 + [positive(accel_noise, "accel_noise")] * 2
        q += [positive(yaw_accel_noise, "yaw_accel_noise"), gyro.bias_walk if gyro is not None else 0.0]
        q += [nonnegative(wheel_noise, "wheel_noise")] * 4
        if disturbance:
            q += [positive(disturbance_noise, "disturbance_noise")] * 3
        if slip_states:
            q += [float(slip_noise)] * 4
        self._Qc = np.diag(np.asarray(q) ** 2)
        slip_q = positive(slip_accel_noise, "slip_accel_noise")
        self._Qc_slip = self._Qc.copy()
        self._Qc_slip[3, 3] = self._Qc_slip[4, 4] = slip_q**2
        self._Qc_slip[5, 5] = (slip_q / self.model.params.half_length) ** 2
        if self.layout.slips is not None:
            sl = self.layout.slips
            self._Qc_slip[sl, sl] = np.eye(4) * positive(slip_noise_slipping, "slip_noise_slipping") ** 2
        self._build()
        self.reset(np.zeros(6))

    # -- the CasADi functions, built once ---------------------------------------------------------------------
    def _build(self) -> None:
        z, u, h, z_next = process_step(self.model, self.layout, self.regrip_time)
        self._predict = ca.Function("ekf_predict", [z, u, h], [z_next, ca.jacobian(z_next, z)],
                                    ["z", "u", "h"], ["z_next", "A"])
        # every measurement function is linear in z: its Jacobian, evaluated once, is its matrix
        self._H = {"encoders": _matrix(encoder_model(z), z), "gyro": _matrix(gyro_model(z), z),
                   "pose": _matrix(pose_model(z), z)}
        s = self.sensors
        self._gyro_var = s.gyro.sample_std ** 2 if s.gyro is not None else 1.0
        self._R_pose = np.diag(np.asarray(s.pose.noise, dtype=float) ** 2 + 1e-12) if s.pose is not None else np.eye(3)
        self._slip_n = slip_direction(self.model)

    def constants(self) -> dict[str, Any]:
        """The filter's numbers, as the generated C filter compiles them in: the noise matrices (``P0``, ``Qc``,
        ``Qc_slip``, ``R_pose`` as arrays), the gate's chi-squared quantile (``gate``, inf: off), the slip
        direction, the gyro's and the encoders' noise, and the time settings (s)."""
        s = self.sensors
        return {
            "nz": self.layout.nz, "disturbance": self.layout.disturbance, "P0": self._P0.copy(),
            "Qc": self._Qc.copy(), "Qc_slip": self._Qc_slip.copy(), "R_pose": self._R_pose.copy(),
            "gate": self.gate, "slip_gate": self.slip_gate, "slip_n": self._slip_n.copy(),
            "gyro_var": self._gyro_var, "quantum": s.encoders.quantum if s.encoders is not None else 1.0,
            "history": self.history, "max_step": self.max_step, "fusion_period": self.fusion_period,
            "gyro_gap": self.gyro_gap, "slip_hold": self.slip_hold, "max_gated": self.max_gated,
            "latency_aware": self.latency_aware, "tolerance": _TOL,
            "has": {name: getattr(s, name) is not None for name in ("encoders", "gyro", "pose")},
            "rates": {name: getattr(s, name).rate for name in ("encoders", "gyro", "pose")
                      if getattr(s, name) is not None},
        }

    # -- protocol ---------------------------------------------------------------------------------------------
    def reset(self, x0: Any, t0: float = 0.0) -> None:
        """Start at the state x0 (6,) (a pose (3,): at rest) at time t0 (s), with the initial covariance."""
        x = initial_state(x0)
        self._t = float(real(t0, "t0"))
        self._z = np.concatenate([x, np.zeros(self.layout.nz - 6)])
        self._P = self._P0.copy()
        self._u = np.zeros(4)
        self._t_out = self._t
        self._events: collections.deque[tuple[float, str, Any]] = collections.deque()
        self._before: collections.deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = collections.deque()
        self._last: dict[str, float] = {}
        self._enc_last = -math.inf
        self._slip_times: collections.deque[float] = collections.deque()
        self._rates: list[tuple[float, float]] = []
        self._gated = 0
        self.rejected: dict[str, int] = dict.fromkeys(REJECTION_REASONS, 0)
        self.nis: dict[str, list[float]] = {"pose": [], "encoders": [], "gyro": []}
        #: (t, slip residual in standard deviations, flagged) of every encoder speed.
        self.slip_log: list[tuple[float, float, bool]] = []
        self._estimate = self._make_estimate(self._t, self._z, self._P)

    @property
    def rejected_total(self) -> int:
        return int(sum(self.rejected.values()))

    def update(self, t: float, measurements: Sequence[Any]) -> Estimate:
        """Fuse the readings that arrived by ``t`` (s); the estimate at t. Never raises on bad data."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t) or t < self._t_out - _TOL:
            self.rejected["non_monotone" if math.isfinite(t) else "non_finite"] += 1
            return self._estimate
        pose_now = []
        for m in sorted(self._intake(t, measurements), key=lambda e: e[0]):
            stamp, kind, payload = m
            if kind == "pose" and not self.latency_aware:
                pose_now.append((t, kind, payload))
                continue
            self._insert(stamp, kind, payload)
        for event in pose_now:
            self._insert(*event)
        self._prune(t)
        z, P = self._propagate(self._z, self._P, self._u, t - self._t, self._t)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(P))):
            self.rejected["numerical"] += 1
            z, P = self._z, self._P
        self._t_out = t
        self._estimate = self._make_estimate(t, z, P)
        return self._estimate

    # -- readings to events -------------------------------------------------------------------------------------
    def _intake(self, t: float, measurements: Sequence[Any]) -> list[tuple[float, str, Any]]:
        """Check each reading and turn it into an event (stamp, kind, payload); count the rejected."""
        out: list[tuple[float, str, Any]] = []
        try:
            items = list(measurements)
        except TypeError:
            self.rejected["malformed"] += 1
            items = []
        for m in sorted(items, key=lambda r: float(getattr(r, "t", 0.0)) if _finite(getattr(r, "t", 0.0)) else 0.0):
            kind = getattr(m, "kind", None)
            stamp = getattr(m, "t", math.nan)
            if not _finite(stamp):
                self.rejected["non_finite"] += 1
                continue
            stamp = float(stamp)
            if stamp > t + _TOL:
                self.rejected["future"] += 1
                continue
            if stamp <= self._last.get(kind or "", -math.inf) + (_TOL if kind != "torques" else -_TOL):
                self.rejected["non_monotone"] += 1
                continue
            if stamp < max(self._oldest(), t - self.history) - _TOL:
                self.rejected["too_old"] += 1
                continue
            before = self.rejected_total
            event = self._event(stamp, m)
            if self.rejected_total == before:
                self._last[str(kind)] = stamp
            if event is not None:
                out.append(event)
        window = self._rates
        if window and t - window[0][0] >= self.fusion_period - _TOL:  # a complete gyro window goes now
            out.append(self._gyro_event())
        return out

    def _event(self, stamp: float, m: Any) -> tuple[float, str, Any] | None:
        if isinstance(m, AppliedTorques):
            u = _vector(m.u, 4)
            return self._checked(stamp, "torques", u)
        if isinstance(m, GyroReading):
            if self.sensors.gyro is None:
                return None
            ev = self._checked(stamp, "rate", _vector([m.rate], 1))
            if ev is None:
                return None
            return self._gyro_window(stamp, float(ev[2][0]))
        if isinstance(m, PoseReading):
            if self.sensors.pose is None:
                return None
            ev = self._checked(stamp, "pose", _vector(m.pose, 3))
            return None if ev is None else (stamp, "pose", [ev[2], None])  # [reading, the gate's decision]
        if isinstance(m, EncoderReading):
            if self.sensors.encoders is None:
                return None
            ev = self._checked(stamp, "counts", _vector(m.counts, 4))
            return None if ev is None else self._encoder_fuse(stamp, ev[2])
        self.rejected["malformed"] += 1
        return None

    def _encoder_fuse(self, stamp: float, counts: np.ndarray) -> tuple[float, str, Any] | None:
        """A wheel-angle event every ``fusion_period``: the counts' angle, mid-quantum (the floor's error is
        uniform in one count: variance q^2 / 12)."""
        if stamp - self._enc_last < self.fusion_period - _TOL:
            return None
        first = not math.isfinite(self._enc_last)
        self._enc_last = stamp
        q = self.sensors.encoders.quantum if self.sensors.encoders is not None else 1.0
        return stamp, "anchor" if first else "encoders", ((counts + 0.5) * q, q * q / 12.0)

    def _gyro_window(self, stamp: float, rate: float) -> tuple[float, str, Any] | None:
        """A yaw-rate event per ``fusion_period``: the mean of the window's samples at their mean time (its
        variance one sample's over their number), given when the window is complete."""
        window = self._rates
        out = None
        if window and (stamp - window[0][0] >= self.fusion_period - _TOL or stamp - window[-1][0] > self.gyro_gap):
            out = self._gyro_event()
        window.append((stamp, rate))
        return out

    def _gyro_event(self) -> tuple[float, str, Any]:
        n, t_sum, v_sum = len(self._rates), 0.0, 0.0
        for stamp, rate in self._rates:  # summed in order (the generated C filter sums the same way)
            t_sum += stamp
            v_sum += rate
        self._rates.clear()
        return t_sum / n, "gyro", (v_sum / n, self._gyro_var / n)

    def _checked(self, stamp: float, kind: str, value: np.ndarray | None) -> tuple[float, str, Any] | None:
        if value is None:
            self.rejected["malformed"] += 1
            return None
        if not np.all(np.isfinite(value)):
            self.rejected["non_finite"] += 1
            return None
        return stamp, kind, value

    # -- the filter over time ----------------------------------------------------------------------------------
    def _oldest(self) -> float:
        """The earliest time a reading can still be fused at."""
        return self._before[0][0] if self._before else self._t

    def _insert(self, stamp: float, kind: str, payload: Any) -> None:
        """Fuse one event at its time: at the end of the record, or by going back and running forward again."""
        if stamp >= self._t - _TOL:
            self._events.append((stamp, kind, payload))
            self._before.append((self._t, self._z, self._P, self._u))
            self._apply(stamp, kind, payload, first=True)
            return
        i = next((k for k, ev in enumerate(self._events) if ev[0] > stamp), len(self._events))
        if i == 0 and (not self._before or self._before[0][0] > stamp + _TOL):
            self.rejected["too_old"] += 1
            return
        later = list(self._events)[i:]
        t0, z0, P0, u0 = self._before[i]
        for _ in range(len(self._events) - i):
            self._events.pop()
            self._before.pop()
        self._t, self._z, self._P, self._u = t0, z0, P0, u0
        self._events.append((stamp, kind, payload))
        self._before.append((self._t, self._z, self._P, self._u))
        self._apply(stamp, kind, payload, first=True)
        for ev in later:
            self._events.append(ev)
            self._before.append((self._t, self._z, self._P, self._u))
            self._apply(*ev, first=False)

    def _prune(self, t: float) -> None:
        while len(self._events) > 1 and self._events[0][0] < t - self.history:
            self._events.popleft()
            self._before.popleft()
        while self._slip_times and self._slip_times[0] < t - self.history - self.slip_hold:
            self._slip_times.popleft()

    def _propagate(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, h: float, t0: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        """z and P propagated over h s from t0 with u held (the slip's process noise within ``slip_hold`` of a
        flagged slip: the torques did not all reach the floor)."""
        if h <= 0:
            return z, P
        slipping = any(t0 - self.slip_hold <= ts <= t0 + h for ts in self._slip_times)
        Qc = self._Qc_slip if slipping else self._Qc
        n = max(1, math.ceil(h / self.max_step - 1e-9))
        for _ in range(n):
            zz, AA = self._predict(z, u, h / n)
            A = AA.full()
            z, P = zz.full().ravel(), A @ P @ A.T + Qc * (h / n)
        return z, P

    def _apply(self, stamp: float, kind: str, payload: Any, first: bool) -> None:
        """Propagate to ``stamp`` and apply the event (``first``: its first time, when its decisions are made and
        logged; a replay repeats them)."""
        z, P = self._propagate(self._z, self._P, self._u, stamp - self._t, self._t)
        self._t = stamp
        if kind == "torques":
            self._z, self._P, self._u = z, P, payload
            return
        if kind == "anchor":  # the first counts: where the wheel angles start
            self._z, self._P = self._anchored(z, P, *payload)
            return
        if kind == "encoders":
            angles, var = payload
            H = self._H["encoders"]
            r, R = angles - H @ z, np.eye(4) * var
            # the part of the innovation along the direction no rolling motion has, in standard deviations
            n = self._slip_n
            Pa = P[self.layout.angles, self.layout.angles]
            residual = float(n @ r) / math.sqrt(float(n @ Pa @ n) + var)
            slipping = abs(residual) > self.slip_gate
            if first:
                self.slip_log.append((stamp, residual, slipping))
                if slipping:
                    self._slip_times.append(stamp)
                    if self.layout.slips is None:
                        self.rejected["slip"] += 1
            if slipping and self.layout.slips is None:  # the wheels turned without the body: start again from the counts
                self._z, self._P = self._anchored(z, P, angles, var)
                return
            if slipping:  # the slip states take it: their spread as after a hold of slipping
                sl = self.layout.slips
                P = P.copy()
                P[sl, sl] += self._Qc_slip[sl, sl] * self.slip_hold
        elif kind == "gyro":
            H = self._H["gyro"]
            mean, var = payload
            r, R = mean - H @ z, np.array([[var]])
        else:
            H = self._H["pose"]
            r, R = payload[0] - H @ z, self._R_pose
            r[2] = math.atan2(math.sin(r[2]), math.cos(r[2]))
        try:
            z_new, P_new, nis = _kalman(z, P, r, H, R)
        except np.linalg.LinAlgError:
            z_new, P_new, nis = z, P, math.nan
        if kind == "pose":
            if payload[1] is None:  # decided once; a replay repeats the decision
                payload[1] = self._gate(nis)
            if not payload[1]:
                self._z, self._P = z, P
                return
        if not (np.all(np.isfinite(z_new)) and np.all(np.isfinite(P_new))):
            if first:
                self.rejected["numerical"] += 1
            self._z, self._P = z, P
            return
        if first:
            self.nis[kind].append(nis)
        self._z, self._P = z_new, P_new

    def _anchored(self, z: np.ndarray, P: np.ndarray, angles: np.ndarray, var: float) -> tuple[np.ndarray, np.ndarray]:
        """z and P with the wheel angles set to the counts' and correlated with nothing."""
        z, P = z.copy(), P.copy()
        a = self.layout.angles
        z[a] = angles
        P[a, :] = 0.0
        P[:, a] = 0.0
        P[a, a] = np.eye(4) * var
        return z, P

    def _gate(self, nis: float) -> bool:
        if nis <= self.gate or self._gated >= self.max_gated:
            self._gated = 0
            return True
        self._gated += 1
        self.rejected["outlier"] += 1
        return False

    def _make_estimate(self, t: float, z: np.ndarray, P: np.ndarray) -> Estimate:
        lay = self.layout
        return Estimate(t=t, x=z[0:6].copy(), covariance=P[0:6, 0:6].copy(), z=z.copy(), P=P.copy(),
                        names=lay.names, gyro_bias=float(z[lay.bias]),
                        disturbance=z[11:14].copy() if lay.disturbance else None, rejected=self.rejected_total)


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _vector(value: Any, n: int) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (n,) else None
