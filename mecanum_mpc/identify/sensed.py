"""A sensor log prepared for the fit: each measurement placed in the control interval it falls in (with its time
offset), the intervals where the wheels slip found from the encoders and cut out, the rest cut into segments
(docs/identification.md, "From sensor logs")."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..estimation.models import slip_direction
from ..kinematics import direct_kinematics_matrix
from ..logs import SensorLog
from ..model import MecanumModel
from ..params import RobotParams

__all__ = ["SensedData", "prepare_sensed", "dilate", "counts_per_rev", "slip_intervals", "sensed_states", "CHANNELS"]

#: The residual channels, in the order of the weights: wheel angles (rad), gyro rate (rad/s), pose X, Y (m), theta.
CHANNELS: tuple[str, ...] = ("encoders", "gyro", "pose_x", "pose_y", "pose_theta")
#: Encoder speeds for the slip check are differences of the counts over this window, s.
SLIP_WINDOW = 0.02
#: A window whose slip residual exceeds this many standard deviations of its quantization noise is slip.
SLIP_SIGMAS = 4.0
#: Intervals within this of a slipping window are cut too (the torques that made it slip act before the residual
#: grows, and the rollers regrip after), s.
SLIP_MARGIN = 0.1
#: Shortest stretch between slips worth a segment, s.
MIN_STRETCH = 0.3


@dataclasses.dataclass(frozen=True, eq=False)
class SensedData:
    """The fit's arrays, segment by segment, each padded to ``length`` intervals (padding carries no weight).

    Attributes
    ----------
    t, u : ndarray, shapes (n,), (n, 4)
        The control times and the torques held from each.
    starts, lengths : ndarray of int, shape (S,)
        Each segment's first control index and its number of intervals.
    length : int
        Intervals per padded segment.
    slots : dict of str to int
        Measurement slots per interval: "encoders", "gyro", "pose".
    arrays : dict of str to ndarray
        ``U`` (4, S L), ``H`` (1, S L), and per sensor ``D_*`` (slots, S L) the offset of each measurement from its
        interval's start (s), ``Y_*`` (values, slots x width rows) and ``M_*`` (slots, S L) 1 for a measurement,
        0 for an empty slot; column ``j L + i`` is interval i of segment j.
    quantum : float
        One encoder count, rad.
    slipping : ndarray of bool, shape (n - 1,)
        The intervals cut out as slip.
    sensors : tuple of str
        The sensors the log holds.
    initial : ndarray, shape (S, 10)
        Each segment's starting state [X, Y, theta, vx, vy, omega, phi1..phi4] from the sensors.
    """

    t: np.ndarray
    u: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    length: int
    slots: dict[str, int]
    arrays: dict[str, np.ndarray]
    quantum: float
    slipping: np.ndarray
    sensors: tuple[str, ...]
    initial: np.ndarray

    @property
    def segments(self) -> int:
        return int(self.starts.shape[0])

    @property
    def used(self) -> np.ndarray:
        """The control indices at which the segments predict a state (each segment's start to its end)."""
        return np.concatenate([np.arange(a, a + n + 1) for a, n in zip(self.starts, self.lengths)])


def counts_per_rev(log: SensorLog, given: int | None) -> int:
    """The encoders' counts per revolution: ``given``, else the log's ``meta["sensors"]["encoders"]``."""
    if given is not None:
        return int(given)
    entry: Any = (log.meta.get("sensors") or {}).get("encoders") if isinstance(log.meta, dict) else None
    value = entry.get("counts_per_rev") if isinstance(entry, dict) else None
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 1 and float(value).is_integer():
        return int(value)
    raise ValueError(f"{log.source or 'the sensor log'} holds encoder counts but does not record the encoders' "
                     "counts_per_rev (meta sensors.encoders.counts_per_rev): give counts_per_rev=")


def _angles(log: SensorLog, quantum: float) -> tuple[np.ndarray, np.ndarray]:
    """Encoder times and wheel angles (k, 4) rad: each count's interval centre (the counts are floor(angle/q))."""
    counts = np.asarray(log.streams["encoders_counts"], dtype=float)
    return np.asarray(log.streams["encoders_t"], dtype=float), (counts + 0.5) * quantum


def slip_intervals(log: SensorLog, model: MecanumModel, quantum: float) -> tuple[np.ndarray, np.ndarray]:
    """(slipping (n - 1,) bool per control interval, slip residual per encoder window in standard deviations).

    The slip residual is ``n' omega_enc`` with n the direction of wheel speeds that no body motion makes
    (:func:`~mecanum_mpc.estimation.models.slip_direction`, the EKF's): rolling wheels keep it at zero whatever
    the parameters, so it needs none of the values being fitted. Its noise is the counts' quantization.
    """
    te, angles = _angles(log, quantum)
    rate = (te.shape[0] - 1) / (te[-1] - te[0])
    m = max(1, int(round(SLIP_WINDOW * rate)))
    dt = te[m:] - te[:-m]
    speeds = (angles[m:] - angles[:-m]) / dt[:, None]
    sigma = quantum / math.sqrt(6.0) / dt
    residual = (speeds @ slip_direction(model)) / sigma
    flagged = np.abs(residual) > SLIP_SIGMAS
    t = log.t
    slipping = np.zeros(t.shape[0] - 1, dtype=bool)
    for a, b in zip(te[:-m][flagged], te[m:][flagged]):
        lo = int(np.searchsorted(t, a - SLIP_MARGIN, side="right")) - 1
        hi = int(np.searchsorted(t, b + SLIP_MARGIN, side="left"))
        slipping[max(lo, 0):max(hi, 0)] = True
    return slipping, residual


def _stretches(slipping: np.ndarray, t: np.ndarray, segment: float) -> list[tuple[int, int]]:
    """(first interval, intervals) of segments of at most ``segment`` s within the stretches free of slip that
    last :data:`MIN_STRETCH` or more."""
    h = float(np.median(np.diff(t)))
    longest = max(2, int(round(segment / h)))
    shortest = max(2, int(math.ceil(MIN_STRETCH / h - 1e-9)))
    out = []
    k, n = 0, slipping.shape[0]
    while k < n:
        if slipping[k]:
            k += 1
            continue
        end = k
        while end < n and not slipping[end]:
            end += 1
        run = end - k
        if run >= shortest:
            pieces = -(-run // longest)
            size = -(-run // pieces)
            for a in range(k, end, size):
                if end - a >= shortest or a == k:
                    out.append((a, min(size, end - a)))
                elif out:  # a short tail joins the piece before it
                    a0, n0 = out[-1]
                    out[-1] = (a0, n0 + end - a)
        k = end
    return out


def _slot(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The control interval each time falls in (t[k] <= time < t[k + 1]); -1 outside."""
    k = np.searchsorted(t, times, side="right") - 1
    return np.where((k >= 0) & (k < t.shape[0] - 1), k, -1)


def _place(times: np.ndarray, values: np.ndarray, interval: np.ndarray, segs: list[tuple[int, int]], t: np.ndarray,
           L: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(slots, D, Y, M) of one sensor: its measurements in the segments' intervals, slot by slot."""
    S = len(segs)
    where = {}  # control interval -> column
    for j, (a, n) in enumerate(segs):
        for i in range(n):
            where[a + i] = j * L + i
    cols = np.array([where.get(int(k), -1) if k >= 0 else -1 for k in interval])
    keep = np.flatnonzero(cols >= 0)
    width = values.shape[1]
    if keep.size == 0:
        return 1, np.zeros((1, S * L)), np.zeros((width, S * L)), np.zeros((1, S * L))
    _, counts = np.unique(cols[keep], return_counts=True)
    slots = int(np.max(counts))
    D, M = np.zeros((slots, S * L)), np.zeros((slots, S * L))
    Y = np.zeros((slots * width, S * L))
    fill = np.zeros(S * L, dtype=int)
    for m in keep:
        c = int(cols[m])
        e = int(fill[c])
        fill[c] += 1
        D[e, c] = times[m] - t[interval[m]]
        Y[e * width:(e + 1) * width, c] = values[m]
        M[e, c] = 1.0
    return slots, D, Y, M


def sensed_states(log: SensorLog, times: np.ndarray, quantum: float, params: RobotParams) -> np.ndarray:
    """States (k, 10) [X, Y, theta, vx, vy, omega, phi1..phi4] at ``times`` as the sensors show them: the pose
    interpolated between readings (zero without a pose), the body velocities from the encoders' speeds over
    :data:`SLIP_WINDOW` through the direct kinematics (what encoder odometry says; wrong where the wheels slip),
    the wheel angles. The segments' starting states, and the "measured" states of the result's figure."""
    te, phi = _angles(log, quantum)
    D = direct_kinematics_matrix(params)
    out = np.zeros((times.shape[0], 10))
    if log.has("pose"):
        tp, pose = np.asarray(log.streams["pose_t"], float), np.asarray(log.streams["pose"], float).copy()
        pose[:, 2] = np.unwrap(pose[:, 2])
        out[:, 0:3] = np.column_stack([np.interp(times, tp, pose[:, i]) for i in range(3)])
    half = SLIP_WINDOW / 2
    speeds = np.column_stack([(np.interp(times + half, te, phi[:, i]) - np.interp(times - half, te, phi[:, i]))
                              / (2 * half) for i in range(4)])
    out[:, 3:6] = speeds @ D.T
    out[:, 6:10] = np.column_stack([np.interp(times, te, phi[:, i]) for i in range(4)])
    return out


def dilate(flags: np.ndarray, t: np.ndarray, margin: float) -> np.ndarray:
    """Interval flags (n - 1,) widened by ``margin`` s on both sides."""
    out = flags.copy()
    for k in np.flatnonzero(flags):
        lo = int(np.searchsorted(t, t[k] - margin, side="right")) - 1
        hi = int(np.searchsorted(t, t[k + 1] + margin, side="left"))
        out[max(lo, 0):max(hi, 0)] = True
    return out


def prepare_sensed(log: SensorLog, model: MecanumModel, segment: float, quantum: float,
                   also: np.ndarray | None = None, pose_keep: np.ndarray | None = None) -> SensedData:
    """The log's measurements placed for the fit: slip cut out (and the intervals ``also`` flags, (n - 1,)
    bool), the rest in segments of about ``segment`` s; only the poses ``pose_keep`` (k,) bool marks, if given.

    Raises
    ------
    ValueError
        A log without encoder counts, or no stretch free of slip long enough for a segment.
    """
    source = log.source or "the sensor log"
    if not log.has("encoders"):
        raise ValueError(f"{source}: the sensor fit needs the encoder counts (the wheels' motion, and the slip "
                         "check); this log has only " + ", ".join(s for s in ("gyro", "pose") if log.has(s)))
    t = log.t
    slipping, _ = slip_intervals(log, model, quantum)
    if also is not None:
        slipping = slipping | also
    segs = _stretches(slipping, t, segment)
    if not segs:
        raise ValueError(f"{source}: the wheels slip in {slipping.mean():.0%} of the log and no stretch of "
                         f"{MIN_STRETCH:g} s or more is free of slip: nothing to fit (excite with smaller torques)")
    L = max(n for _, n in segs)
    S = len(segs)
    U, H = np.zeros((4, S * L)), np.zeros((1, S * L))
    for j, (a, n) in enumerate(segs):
        U[:, j * L:j * L + n] = log.u[a:a + n].T
        H[0, j * L:j * L + n] = np.diff(t[a:a + n + 1])
    arrays = {"U": U, "H": H}
    slots = {}
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = {"encoders": _angles(log, quantum)}
    if log.has("gyro"):
        streams["gyro"] = (np.asarray(log.streams["gyro_t"], float),
                           np.asarray(log.streams["gyro_rate"], float)[:, None])
    if log.has("pose"):
        keep = slice(None) if pose_keep is None else np.asarray(pose_keep, dtype=bool)
        streams["pose"] = (np.asarray(log.streams["pose_t"], float)[keep],
                           np.asarray(log.streams["pose"], float)[keep])
    for name, (times, values) in streams.items():
        slots[name], arrays[f"D_{name}"], arrays[f"Y_{name}"], arrays[f"M_{name}"] = _place(
            times, values, _slot(times, t), segs, t, L)
    starts = np.array([a for a, _ in segs])
    lengths = np.array([n for _, n in segs])
    return SensedData(t.copy(), log.u.copy(), starts, lengths, L, slots, arrays, quantum, slipping,
                      tuple(streams), sensed_states(log, t[starts], quantum, model.params))
