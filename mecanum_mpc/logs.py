"""Run logs: what a robot (or the simulator) records, in and out, as CSV or NPZ.

A log has one row per control step: the time ``t`` (s), the *measured* state at t
``x, y, theta, vx, vy, omega`` (m, m, rad, robot-frame m/s, m/s, rad/s) and the torques ``T1..T4`` (N m) applied
from t until the next row's time. The CSV form has a header row naming these columns (any order, case-insensitive);
t is strictly increasing, uniform or not. Optional columns ``x_ref, y_ref, theta_ref, vx_ref, vy_ref, omega_ref``
hold the reference state at t; other columns are ignored. The NPZ form holds the same names as arrays, plus the
per-step solver record (``status``, ``success``, ``iterations``, ``solve_time_s``, ``fallback``, ``clamped``,
``u_commanded``, and ``x_pred`` when predictions were kept) and ``meta``, a JSON text describing the run. A CSV
carries the same ``meta`` in comment lines before its header, ``# meta: {...}`` (one JSON object a line, merged);
other lines starting with ``#`` are comments.

Note that ``vx, vy, omega`` here are the state's robot-frame velocities; a trajectory CSV's are global-frame. A log
without all three (a robot that logs its poses only) is read with them differentiated from the poses, and its
``meta["velocities"]`` says so.

A *sensor log* (NPZ) holds what a robot records instead of its state: the torques ``T1..T4`` applied from each
time ``t`` on, and the raw sensor streams at their own times (``encoders_t``, ``encoders_counts`` (k, 4) cumulative
counts; ``gyro_t``, ``gyro_rate``; ``pose_t`` (the time each pose was taken), ``pose`` (k, 3), ``pose_arrival``),
with the sensors' settings in ``meta["sensors"]`` (what :meth:`mecanum_mpc.sensing.Sensors.to_toml` holds). A run
with sensors written as NPZ holds both its states and its streams. :func:`load_log` reads either kind.

A log can also be a ROS 2 bag (``.mcap``, ``.db3``, or a bag folder to read) on standard topics and types, with the
optional ``rosbags`` package (:mod:`mecanum_mpc.bags`, docs/logs.md).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import bags
from ._util import atomic_write
from .sensing import stream_arrays

if TYPE_CHECKING:
    from .params import RobotParams
    from .sim import SimResult

__all__ = ["LOG_COLUMNS", "REFERENCE_COLUMNS", "STREAM_KEYS", "RunLog", "SensorLog", "from_result", "write_log",
           "read_log", "read_sensor_log", "load_log"]

#: The required columns, in the order they are written.
STATE_COLUMNS: tuple[str, ...] = ("x", "y", "theta", "vx", "vy", "omega")
TORQUE_COLUMNS: tuple[str, ...] = ("T1", "T2", "T3", "T4")
LOG_COLUMNS: tuple[str, ...] = ("t", *STATE_COLUMNS, *TORQUE_COLUMNS)
#: The velocity columns a log of poses lacks: :func:`read_log` then differentiates the poses and says so in the
#: meta (``meta[VELOCITIES_KEY] == DIFFERENTIATED``), so that a fit can weigh the poses alone.
VELOCITY_COLUMNS: tuple[str, ...] = ("vx", "vy", "omega")
VELOCITIES_KEY = "velocities"
DIFFERENTIATED = "differentiated from the poses"
#: The optional reference columns.
REFERENCE_COLUMNS: tuple[str, ...] = tuple(f"{c}_ref" for c in STATE_COLUMNS)
#: The solver record's arrays in the NPZ form.
RECORD_FIELDS: tuple[str, ...] = (
    "status", "success", "iterations", "solve_time_s", "fallback", "clamped", "u_commanded", "x_pred",
)
SUFFIXES = (".csv", ".npz")
#: The raw sensor streams' arrays (NPZ), by sensor: times first.
STREAMS: dict[str, tuple[str, ...]] = {"encoders": ("encoders_t", "encoders_counts"), "gyro": ("gyro_t", "gyro_rate"),
                                        "pose": ("pose_t", "pose", "pose_arrival")}
STREAM_KEYS: tuple[str, ...] = tuple(k for keys in STREAMS.values() for k in keys)
_STREAM_WIDTH = {"encoders_counts": 4, "pose": 3}
#: A CSV line that starts so holds (part of) the log's ``meta`` as a JSON object.
META_PREFIX = "# meta: "


@dataclasses.dataclass(frozen=True, eq=False)
class RunLog:
    """A run log (see the module docstring).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times, s, strictly increasing.
    x : ndarray, shape (n, 6)
        The measured state at each time.
    u : ndarray, shape (n, 4)
        The torques applied from ``t[k]`` until ``t[k + 1]``, N m.
    reference : ndarray, shape (n, 6), or None
        The reference state at each time.
    record : dict of ndarray
        The per-step solver record (NPZ logs written from a run; empty otherwise).
    meta : dict
        What the run was (controller, solver, settings); empty when unknown.
    source : str
        Where the log came from (a file name, or "simulation").
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    reference: np.ndarray | None = None
    record: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        _check_arrays(self.t, self.x, self.u, self.reference, self.source or "log")

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class SensorLog:
    """A sensor log (see the module docstring): the applied torques and the raw sensor streams, no state.

    Attributes
    ----------
    t : ndarray, shape (n,)
        The control times, s, strictly increasing.
    u : ndarray, shape (n, 4)
        The torques applied from ``t[k]`` until ``t[k + 1]``, N m.
    streams : dict of ndarray
        The streams present (:data:`STREAM_KEYS`): each sensor's times strictly increasing, its values finite;
        encoder counts integers.
    meta : dict
        What the run was; ``meta["sensors"]`` the sensors' settings (the encoders' ``counts_per_rev``).
    source : str
    """

    t: np.ndarray
    u: np.ndarray
    streams: dict[str, np.ndarray]
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        source = self.source or "sensor log"
        n = self.t.shape[0] if self.t.ndim == 1 else -1
        if n < 2 or self.u.shape != (n, 4):
            raise ValueError(f"{source}: t (n,) and u (n, 4) with n >= 2 expected, got {self.t.shape}, {self.u.shape}")
        if not (np.all(np.isfinite(self.t)) and np.all(np.isfinite(self.u))):
            raise ValueError(f"{source}: a time or torque entry is not finite")
        if np.any(np.diff(self.t) <= 0):
            k = int(np.argmax(np.diff(self.t) <= 0)) + 1
            raise ValueError(f"{source}: t = {float(self.t[k])!r} (data row {k + 1}) does not increase")
        _check_streams(self.streams, source)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def has(self, sensor: str) -> bool:
        """Whether the log holds the stream of ``sensor`` ("encoders", "gyro", "pose")."""
        return all(k in self.streams for k in STREAMS[sensor][:2])


def _check_streams(streams: dict[str, np.ndarray], source: str) -> None:
    """Each sensor's arrays complete, of matching lengths, finite, its times strictly increasing."""
    present = [name for name, keys in STREAMS.items() if any(k in streams for k in keys[:2])]
    if not present:
        raise ValueError(f"{source}: no sensor streams (expected {', '.join(STREAM_KEYS[:-1])})")
    for name in present:
        times, values = STREAMS[name][:2]
        if times not in streams or values not in streams:
            missing = times if times not in streams else values
            raise ValueError(f"{source}: the {name} stream lacks its {missing!r} array")
        t, v = np.asarray(streams[times]), np.asarray(streams[values])
        width = _STREAM_WIDTH.get(values)
        shape = (t.shape[0],) if width is None else (t.shape[0], width)
        if t.ndim != 1 or v.shape != shape or t.shape[0] < 2:
            raise ValueError(f"{source}: {times} (k,) and {values} {shape} with k >= 2 expected, got {t.shape}, "
                             f"{v.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError(f"{source}: a {name} entry is not finite")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0)) + 1
            raise ValueError(f"{source}: {times}[{k}] = {float(t[k])!r} does not increase")
        if name == "encoders" and not np.issubdtype(v.dtype, np.integer) and not np.all(v == np.round(v)):
            raise ValueError(f"{source}: encoders_counts must be whole counts")


def sensor_log(log: "RunLog | SimResult", meta: dict[str, Any] | None = None) -> SensorLog:
    """The sensor log within a run log (or a run): its torques and the streams its record holds; ValueError
    when it holds none."""
    if not isinstance(log, RunLog):
        log = from_result(log, meta)
    streams = {k: v for k, v in log.record.items() if k in STREAM_KEYS}
    if not streams:
        raise ValueError(f"{log.source or 'the log'}: no sensor streams (a run with sensors records them)")
    return SensorLog(log.t.copy(), log.u.copy(), streams, dict(log.meta), log.source)


def from_result(result: "SimResult", meta: dict[str, Any] | None = None) -> RunLog:
    """The log of a simulated run: the measured states, the applied torques, the reference, the solver record."""
    if result.x_measured is None:
        raise ValueError("this SimResult has no measured states (it was not made by mecanum_mpc.simulate)")
    info = result.info
    record: dict[str, np.ndarray] = {
        "status": np.array(info.status, dtype=str),
        "success": info.success.copy(),
        "iterations": info.iterations.copy(),
        "solve_time_s": info.solve_time_s.copy(),
        "fallback": info.fallback.copy(),
        "clamped": info.clamped.copy(),
        "u_commanded": result.u.copy(),
    }
    if info.x_pred is not None:
        record["x_pred"] = info.x_pred.copy()
    if result.sensor_log is not None:  # the raw sensor streams, and the truth next to the estimate
        record.update(stream_arrays(result.sensor_log))
    if result.x_true_u is not None:
        record["x_true"] = result.x_true_u.copy()
    described = {"controller": result.controller, "trajectory": result.trajectory, "plant": result.plant_variant,
                 "control_dt": result.control_dt}
    described.update(meta or {})
    return RunLog(result.t_u.copy(), result.x_measured.copy(), result.u_applied.copy(),
                  None if result.reference_u is None else result.reference_u.copy(), record, described, "simulation")


def write_log(
    log: "RunLog | SensorLog | SimResult",
    path: str | Path,
    *,
    params: "RobotParams | None" = None,
    topics: bags.BagTopics | None = None,
) -> Path:
    """Write a log (or a run's log) as CSV, NPZ or a ROS 2 bag (MCAP or SQLite; no suffix: a bag folder), by the
    suffix of ``path``; the file appears whole or not at all.

    Every float of the CSV is written with ``repr``, so that reading it back gives the same numbers. A bag
    (:func:`mecanum_mpc.bags.write_bag`) takes the wheels' geometry from ``params`` (default: the robot the log's
    metadata records) and its names from ``topics``; it keeps no solver record.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if isinstance(log, SensorLog):
        if suffix != ".npz":
            raise ValueError(f"log file {str(path)!r}: a sensor log is written as .npz (its streams have rates "
                             "of their own)")
        sensed = log
        return atomic_write(path, lambda tmp: _write_sensor_npz(sensed, tmp))
    if not isinstance(log, RunLog):
        log = from_result(log)
    if suffix in bags.BAG_SUFFIXES or suffix == "":
        streams = {k: v for k, v in log.record.items() if k in STREAM_KEYS}
        return bags.write_bag(path, log.t, log.x, log.u, log.reference, log.meta, params=params, topics=topics,
                              streams=streams or None)
    if suffix not in SUFFIXES:
        raise ValueError(f"log file {str(path)!r} must end in .csv or .npz, or {' or '.join(bags.BAG_SUFFIXES)} "
                         "for a ROS 2 bag (no suffix: a bag folder)")
    if suffix == ".csv":
        return atomic_write(path, lambda tmp: _write_csv(log, tmp))
    return atomic_write(path, lambda tmp: _write_npz(log, tmp))


def _write_csv(log: RunLog, tmp: str) -> None:
    header = list(LOG_COLUMNS) + (list(REFERENCE_COLUMNS) if log.reference is not None else [])
    parts = [log.t[:, None], log.x, log.u] + ([log.reference] if log.reference is not None else [])
    table = np.hstack(parts)
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        if log.meta:
            fh.write(META_PREFIX + json.dumps(log.meta, default=str) + "\n")
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows([[repr(float(v)) for v in row] for row in table])


def _write_npz(log: RunLog, tmp: str) -> None:
    arrays: dict[str, np.ndarray] = {"t": log.t}
    arrays.update({name: log.x[:, i] for i, name in enumerate(STATE_COLUMNS)})
    arrays.update({name: log.u[:, i] for i, name in enumerate(TORQUE_COLUMNS)})
    if log.reference is not None:
        arrays.update({name: log.reference[:, i] for i, name in enumerate(REFERENCE_COLUMNS)})
    arrays.update(log.record)
    arrays["meta"] = np.array(json.dumps(log.meta, default=str))
    with open(tmp, "wb") as fh:  # an open file: np.savez would otherwise append ".npz" to the name
        np.savez_compressed(fh, allow_pickle=False, **arrays)


def _write_sensor_npz(log: SensorLog, tmp: str) -> None:
    arrays: dict[str, np.ndarray] = {"t": log.t}
    arrays.update({name: log.u[:, i] for i, name in enumerate(TORQUE_COLUMNS)})
    arrays.update(log.streams)
    arrays["meta"] = np.array(json.dumps(log.meta, default=str))
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, allow_pickle=False, **arrays)


def load_log(
    path: str | Path, *, topics: bags.BagTopics | None = None, params: "RobotParams | None" = None
) -> "RunLog | SensorLog":
    """A log of either kind: a :class:`SensorLog` when the file holds sensor streams (an NPZ, or a bag with the
    streams' topics; its states, when it has them too, are then not read), else :func:`read_log`'s run log.

    Raises
    ------
    ValueError
        Those of :func:`read_log` and :func:`read_sensor_log`; an NPZ with neither the state columns nor sensor
        streams names both.
    """
    path = Path(path)
    if bags.is_bag_path(path):
        run = bags.read_bag(path, topics, params)
        streams = bags.read_sensor_streams(path, run.start_ns, run.meta, topics)
        if streams:
            return SensorLog(run.t, run.u, streams, run.meta, str(path))
        return RunLog(run.t, run.x, run.u, None, {}, run.meta, str(path))
    if path.suffix.lower() == ".npz" and path.is_file():
        keys = _npz_keys(path)
        if any(k in keys for k in STREAM_KEYS):
            return read_sensor_log(path)
        if not any(c in keys for c in STATE_COLUMNS[:3]):
            raise ValueError(f"log {str(path)!r} holds neither the state columns (x, y, theta; vx, vy, omega "
                             f"optional) nor sensor streams ({', '.join(STREAM_KEYS[:-1])}): nothing to fit")
    return read_log(path, topics=topics, params=params)


def _npz_keys(path: Path) -> list[str]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return list(data.files)
    except (OSError, ValueError) as exc:
        raise ValueError(f"log {str(path)!r} is not a readable NPZ file: {exc}") from None


def _npz_meta(arrays: Any, path: Any) -> dict[str, Any]:
    """An NPZ log's ``meta`` entry (the run's record, JSON), {} when it has none; ValueError naming the file if
    it is not JSON."""
    if "meta" not in arrays:
        return {}
    try:
        return dict(json.loads(str(arrays["meta"])))
    except (json.JSONDecodeError, TypeError, ValueError):
        raise ValueError(f"log {str(path)!r}: its 'meta' entry is not JSON") from None


def read_sensor_log(path: str | Path) -> SensorLog:
    """Read a sensor log (NPZ): ``t``, ``T1..T4``, the streams present and ``meta``.

    Raises
    ------
    ValueError
        Naming the file: not an NPZ, no torques, no streams, a stream that is incomplete, not finite or not
        increasing in time.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"log {str(path)!r}: no such file")
    if path.suffix.lower() != ".npz":
        raise ValueError(f"log {str(path)!r}: a sensor log is an .npz file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"log {str(path)!r} is not a readable NPZ file: {exc}") from None
    missing = [c for c in ("t", *TORQUE_COLUMNS) if c not in arrays]
    if missing:
        raise ValueError(f"log {str(path)!r}: missing array(s) {', '.join(map(repr, missing))} (a sensor log needs "
                         f"t and {', '.join(TORQUE_COLUMNS)} next to its streams)")
    meta = _npz_meta(arrays, path)
    try:
        t = np.asarray(arrays["t"], dtype=float)
        u = np.column_stack([np.asarray(arrays[c], dtype=float) for c in TORQUE_COLUMNS])
        streams = {k: np.asarray(arrays[k]) for k in STREAM_KEYS if k in arrays}
    except ValueError as exc:
        raise ValueError(f"log {str(path)!r}: the arrays do not form a table: {exc}") from None
    return SensorLog(t, u, streams, meta if isinstance(meta, dict) else {}, str(path))


def read_log(
    path: str | Path, *, topics: bags.BagTopics | None = None, params: "RobotParams | None" = None
) -> RunLog:
    """Read a log written by :func:`write_log`, a robot's own CSV in the same format, or a robot's ROS 2 bag.

    A bag (a ``.mcap`` or ``.db3`` file, or a bag folder) is read by :func:`mecanum_mpc.bags.read_bag` with the
    names of ``topics`` and the wheels' geometry of ``params`` (for the wheels' check), onto its odometry's
    stamps; it has no reference.

    Raises
    ------
    ValueError
        Naming the file and the problem: no such file, an unknown suffix, no header, a missing column (with the
        unknown columns that may be it misnamed), a cell that is not a finite number (row and column), fewer
        than 2 rows, a time that does not increase (row); for a bag, those of :func:`~mecanum_mpc.bags.read_bag`.
    """
    path = Path(path)
    if bags.is_bag_path(path):
        run = bags.read_bag(path, topics, params)
        return RunLog(run.t, run.x, run.u, None, {}, run.meta, str(path))
    if not path.is_file():
        raise ValueError(f"log {str(path)!r}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix == ".npz":
        return _read_npz(path)
    raise ValueError(f"log {str(path)!r} must end in .csv or .npz, or be a ROS 2 bag "
                     f"({' or '.join(bags.BAG_SUFFIXES)}, or a bag folder)")


def _missing_message(path: Path, columns: list[str], missing: list[str]) -> str:
    unknown = [c for c in columns if c.lower() not in {k.lower() for k in (*LOG_COLUMNS, *REFERENCE_COLUMNS)}]
    hint = f"; unknown column(s) {', '.join(map(repr, unknown))}" if unknown else ""
    return (f"log {str(path)!r}: missing column(s) {', '.join(map(repr, missing))} "
            f"(required: {', '.join(LOG_COLUMNS)}){hint}")


def _read_csv(path: Path) -> RunLog:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"log {str(path)!r} cannot be read as UTF-8 text: {exc}") from None
    meta: dict[str, Any] = {}
    lines = text.splitlines()
    for i, comment in enumerate(lines):
        if comment.lstrip().startswith("#"):
            if comment.lstrip().startswith(META_PREFIX.strip()):
                meta.update(_meta_line(path, i + 1, comment.lstrip()[len(META_PREFIX.strip()):]))
            lines[i] = ""  # a comment: kept as an empty line, so that the rows keep their line numbers
    reader = csv.reader(io.StringIO("\n".join(lines)))
    rows = [(reader.line_num, [c.strip() for c in cells]) for cells in reader if any(c.strip() for c in cells)]
    if not rows:
        raise ValueError(f"log {str(path)!r} is empty (expected a header {','.join(LOG_COLUMNS)} and rows)")
    header = rows[0][1]
    index = {name.lower(): i for i, name in enumerate(header)}
    missing = [c for c in LOG_COLUMNS if c.lower() not in index]
    poses_only = sorted(missing) == sorted(VELOCITY_COLUMNS)
    if missing and not poses_only:
        raise ValueError(_missing_message(path, header, missing))
    wanted = list(LOG_COLUMNS) + [c for c in REFERENCE_COLUMNS if c in index]
    has_reference = len(wanted) == len(LOG_COLUMNS) + len(REFERENCE_COLUMNS)
    values = np.empty((len(rows) - 1, len(wanted)))
    for r, (line, cells) in enumerate(rows[1:]):
        if len(cells) != len(header):
            raise ValueError(f"log {str(path)!r}: row {line} has {len(cells)} cells, the header has {len(header)}")
        for c, name in enumerate(wanted):
            if name.lower() not in index:  # a velocity of a log of poses: differentiated below
                values[r, c] = 0.0
                continue
            cell = cells[index[name.lower()]]
            try:
                v = float(cell)
            except ValueError:
                raise ValueError(f"log {str(path)!r}: row {line}, column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"log {str(path)!r}: row {line}, column {name!r}: {cell!r} is not finite")
            values[r, c] = v
    ref = values[:, len(LOG_COLUMNS):] if has_reference else None
    _check_arrays(values[:, 0], values[:, 1:7], values[:, 7:11], ref, f"log {str(path)!r}", [r[0] for r in rows[1:]])
    if poses_only:
        values[:, 4:7] = body_velocities(values[:, 0], values[:, 1:4])
        meta[VELOCITIES_KEY] = DIFFERENTIATED
    return RunLog(values[:, 0], values[:, 1:7], values[:, 7:11], ref, meta=meta, source=str(path))


def body_velocities(t: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Robot-frame velocities (n, 3) of poses (n, 3) at times t (n,): second-order differences of the pose (the
    heading unwrapped) rotated into the robot frame, ``[vx, vy] = Rot(theta)^T [X', Y']``, ``omega = theta'``."""
    theta = np.unwrap(pose[:, 2])
    dX, dY, dtheta = (np.gradient(c, t) for c in (pose[:, 0], pose[:, 1], theta))
    c, s = np.cos(theta), np.sin(theta)
    return np.column_stack([c * dX + s * dY, -s * dX + c * dY, dtheta])


def _meta_line(path: Path, line: int, text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, dict):
        raise ValueError(f"log {str(path)!r}: line {line}: a '{META_PREFIX.strip()}' comment must hold a JSON "
                         f"object, got {text.strip()[:40]!r}")
    return value


def _read_npz(path: Path) -> RunLog:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"log {str(path)!r} is not a readable NPZ file: {exc}") from None
    missing = [c for c in LOG_COLUMNS if c not in arrays]
    poses_only = sorted(missing) == sorted(VELOCITY_COLUMNS)
    if missing and not poses_only:
        raise ValueError(_missing_message(path, list(arrays), missing))
    try:
        t = np.asarray(arrays["t"], dtype=float)
        x = np.column_stack([np.asarray(arrays[c] if c in arrays else np.zeros_like(arrays["t"]), dtype=float)
                             for c in STATE_COLUMNS])
        u = np.column_stack([np.asarray(arrays[c], dtype=float) for c in TORQUE_COLUMNS])
        ref = None
        if all(c in arrays for c in REFERENCE_COLUMNS):
            ref = np.column_stack([np.asarray(arrays[c], dtype=float) for c in REFERENCE_COLUMNS])
    except ValueError as exc:
        raise ValueError(f"log {str(path)!r}: the columns do not form a table: {exc}") from None
    meta = _npz_meta(arrays, path)
    record = {k: arrays[k] for k in RECORD_FIELDS if k in arrays}
    if poses_only:
        _check_arrays(t, x, u, ref, f"log {str(path)!r}")
        x[:, 3:6] = body_velocities(t, x[:, 0:3])
        meta[VELOCITIES_KEY] = DIFFERENTIATED
    return RunLog(t, x, u, ref, record, meta, str(path))


def _check_arrays(
    t: np.ndarray, x: np.ndarray, u: np.ndarray, ref: np.ndarray | None, source: str, lines: list[int] | None = None
) -> None:
    """Shapes, finiteness and increasing times, each error naming the source and the first bad row (the file's
    line numbers when given, else "data row k", counted from 1)."""

    def row(k: int) -> str:
        return f"row {lines[k]}" if lines is not None else f"data row {k + 1}"

    n = t.shape[0] if t.ndim == 1 else -1
    if n < 0 or x.shape != (n, 6) or u.shape != (n, 4) or (ref is not None and ref.shape != (n, 6)):
        raise ValueError(f"{source}: t (n,), x (n, 6), u (n, 4) expected, got {t.shape}, {x.shape}, {u.shape}")
    if n < 2:
        raise ValueError(f"{source}: {n} row(s), at least 2 are needed")
    for name, arr in (("t", t), ("state", x), ("torque", u)) + ((("reference", ref),) if ref is not None else ()):
        finite = np.isfinite(arr.reshape(n, -1)).all(axis=1)
        if not finite.all():
            raise ValueError(f"{source}: {row(int(np.argmin(finite)))}: a {name} entry is not finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"{source}: {row(k)}: t = {float(t[k])!r} does not increase (previous {float(t[k - 1])!r})")
