"""Trajectories from and to CSV files (header ``t, x, y, theta[, vx, vy, omega]``), with errors naming row and column."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from .base import Trajectory, _times
from .shapes import _spline_heading, _spline_path

__all__ = ["from_csv", "to_csv", "read_path_csv"]

# CSV contract
_CSV_REQUIRED = ("t", "x", "y", "theta")
_CSV_VELOCITY = ("vx", "vy", "omega")
_CSV_LIMITS = {  # column: (largest magnitude, unit)
    "t": (1e9, "s"),
    "x": (1e6, "m"),
    "y": (1e6, "m"),
    "theta": (1e6, "rad"),
    "vx": (1e3, "m/s"),
    "vy": (1e3, "m/s"),
    "omega": (1e3, "rad/s"),
}


def from_csv(path: str | Path) -> Trajectory:
    """A trajectory from a CSV file.

    The file is UTF-8 text with a header row naming the columns (any order, case-insensitive): ``t, x, y, theta``
    required (s, m, m, rad; t strictly increasing), ``vx, vy, omega`` optional (all three or none; global frame,
    m/s, rad/s). Rows are numbered as the file's lines (the header is row 1). At least 4 data rows.
    ``theta`` is unwrapped (``np.unwrap``) first, so it may be given wrapped provided consecutive rows differ by
    less than pi.

    With velocity columns, each channel is a cubic Hermite spline through the values and velocities (the
    accelerations are their derivatives, piecewise linear). Without, each channel is a not-a-knot cubic spline
    and the velocities and accelerations are its derivatives.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    Trajectory
        Named after the file's stem; finite: it holds its first pose before the first t and its last pose at rest
        beyond the last t.

    Raises
    ------
    ValueError
        Naming the file and the problem: missing file, a directory, undecodable bytes, empty file, missing or
        unknown or duplicated column, a row with the wrong number of cells, a non-numeric or non-finite cell (row,
        column), a value out of range (|t| > 1e9 s, |x|, |y| > 1e6 m, |theta| > 1e6 rad, |vx|, |vy|, |omega| > 1e3),
        fewer than 4 data rows, a non-increasing or duplicated t (row).
    """
    p = Path(path)
    columns, rows = _read_csv(p)
    data = {name: np.array([row[i] for _, row in rows]) for i, name in enumerate(columns)}
    t = data["t"]
    theta = np.unwrap(data["theta"])
    xy = np.column_stack([data["x"], data["y"]])
    if "vx" in data:
        position = CubicHermiteSpline(t, xy, np.column_stack([data["vx"], data["vy"]]), axis=0)
        heading = CubicHermiteSpline(t, theta, data["omega"])
    else:
        position = CubicSpline(t, xy, bc_type="not-a-knot", axis=0)
        heading = CubicSpline(t, theta, bc_type="not-a-knot")
    return Trajectory(
        p.stem or "csv", _spline_path(position), _spline_heading(heading), t_start=float(t[0]), t_end=float(t[-1])
    )


def _read_csv(p: Path) -> tuple[list[str], list[tuple[int, list[float]]]]:
    """Validated header (column names) and data rows (row number, values) of a CSV trajectory file."""
    header_line, columns, records = _read_records(p, _CSV_REQUIRED, _CSV_VELOCITY)
    _check_header(p, header_line, columns, _CSV_REQUIRED, _CSV_VELOCITY)
    velocity = [c for c in _CSV_VELOCITY if c in columns]
    if velocity and len(velocity) < len(_CSV_VELOCITY):
        absent = [c for c in _CSV_VELOCITY if c not in columns]
        raise ValueError(
            f"{p}: velocity columns come together: has {', '.join(map(repr, velocity))} but not "
            f"{', '.join(map(repr, absent))}"
        )
    rows = _parse_rows(p, columns, records, min_rows=4)
    it = columns.index("t")
    for (prev_line, prev), (line, row) in zip(rows, rows[1:]):
        if row[it] == prev[it]:
            raise ValueError(
                f"{p}: row {line}: duplicated t = {row[it]!r} (as in row {prev_line}); t must be strictly increasing"
            )
        if row[it] < prev[it]:
            raise ValueError(
                f"{p}: row {line}: t = {row[it]!r} is less than t = {prev[it]!r} in row {prev_line}; "
                "t must be strictly increasing"
            )
    return columns, rows


def read_path_csv(path: str | Path) -> np.ndarray:
    """The points of an untimed path from a CSV file: columns ``x, y`` (m) and optionally ``theta`` (rad).

    The file follows the trajectory CSV's rules (UTF-8, a header row, any column order, case-insensitive,
    finite numbers in range, errors naming row and column) but has no ``t`` column (a file with one is already
    timed: read it with :func:`from_csv`) and needs only 2 data rows.

    Returns
    -------
    ndarray, shape (n, 2) or (n, 3)
        ``[x, y]`` or ``[x, y, theta]`` in the file's row order.
    """
    p = Path(path)
    header_line, columns, records = _read_records(p, ("x", "y"), ("theta",))
    if "t" in columns:
        raise ValueError(
            f"{p}: has a 't' column: it is a timed trajectory, not a path (a path has columns x, y[, theta]; "
            "to retime a trajectory, load it with trajectory.from_csv and pass the Trajectory)"
        )
    _check_header(p, header_line, columns, ("x", "y"), ("theta",))
    rows = _parse_rows(p, columns, records, min_rows=2)
    order = ["x", "y"] + (["theta"] if "theta" in columns else [])
    index = [columns.index(name) for name in order]
    return np.array([[row[i] for i in index] for _, row in rows], dtype=float)


def _read_records(
    p: Path, required: tuple[str, ...], optional: tuple[str, ...]
) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """The header's line number, its (lower-case) column names and the data records of a CSV file."""
    expected = ",".join(required) + (f"[,{','.join(optional)}]" if optional else "")
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a CSV file")
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ValueError(f"{p}: cannot be read ({err.strerror or err})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(
            f"{p}: is not UTF-8 text (cannot decode byte 0x{raw[err.start]:02x} at offset {err.start})"
        ) from None
    if not text.strip():
        raise ValueError(f"{p}: empty file (expected a header row {expected} and data rows)")
    records: list[tuple[int, list[str]]] = []
    reader = csv.reader(io.StringIO(text))
    try:
        for cells in reader:
            if any(c.strip() for c in cells):  # blank lines are skipped
                records.append((reader.line_num, [c.strip() for c in cells]))
    except csv.Error as err:
        raise ValueError(f"{p}: row {reader.line_num}: not valid CSV ({err})") from None
    if not records:
        raise ValueError(f"{p}: no header row (expected {expected} and data rows)")
    header_line, header = records[0]
    if all(_is_number(c) for c in header):
        raise ValueError(
            f"{p}: missing column(s) {', '.join(map(repr, required))}: the first row must be a header "
            f"naming the columns (required: {', '.join(required)}; optional: {', '.join(optional)})"
        )
    return header_line, [c.lower() for c in header], records[1:]


def _check_header(
    p: Path, header_line: int, columns: list[str], required: tuple[str, ...], optional: tuple[str, ...]
) -> None:
    """Every column named, once, known, and every required one present."""
    for i, name in enumerate(columns):
        if not name:
            raise ValueError(f"{p}: row {header_line} (header): column {i + 1} has no name")
    duplicated = sorted({c for c in columns if columns.count(c) > 1})
    if duplicated:
        raise ValueError(f"{p}: duplicated column(s) {', '.join(map(repr, duplicated))}")
    known = required + optional
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise ValueError(
            f"{p}: unknown column(s) {', '.join(map(repr, unknown))} (known: {', '.join(known)})"
        )
    missing = [c for c in required if c not in columns]
    if missing:
        raise ValueError(
            f"{p}: missing column(s) {', '.join(map(repr, missing))} (required: {', '.join(required)}; "
            f"optional: {', '.join(optional)})"
        )


def _parse_rows(
    p: Path, columns: list[str], records: list[tuple[int, list[str]]], min_rows: int
) -> list[tuple[int, list[float]]]:
    """The data records as numbers: each cell a finite number within its column's range."""
    rows: list[tuple[int, list[float]]] = []
    for line, cells in records:
        if len(cells) != len(columns):
            raise ValueError(f"{p}: row {line} has {len(cells)} cells, the header has {len(columns)}")
        values = []
        for name, cell in zip(columns, cells):
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(f"{p}: row {line}, column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise ValueError(f"{p}: row {line}, column {name!r}: {cell!r} is not finite (NaN or inf)")
            limit, unit = _CSV_LIMITS[name]
            if abs(value) > limit:
                raise ValueError(
                    f"{p}: row {line}, column {name!r}: {value!r} is out of range (|{name}| <= {limit:g} {unit})"
                )
            values.append(value)
        rows.append((line, values))
    if len(rows) < min_rows:
        raise ValueError(f"{p}: {len(rows)} data row(s), at least {min_rows} are needed")
    return rows


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def to_csv(trajectory: Trajectory, path: str | Path, times: npt.ArrayLike) -> Path:
    """Write a trajectory sampled at ``times`` as a CSV file that :func:`from_csv` reads back.

    Columns ``t, x, y, theta, vx, vy, omega`` (s, m, m, rad, global-frame m/s, m/s, rad/s), each float written
    with ``repr`` (exact round trip of the sampled values).

    Parameters
    ----------
    trajectory : Trajectory
    path : str or Path
        The file to write (overwritten if it exists).
    times : array_like, shape (n,)
        s, finite, strictly increasing.

    Returns
    -------
    Path
        The file written.
    """
    if not isinstance(trajectory, Trajectory):
        raise ValueError(f"trajectory={trajectory!r} is not a Trajectory")
    t, scalar = _times(times)
    if scalar or t.shape[0] < 1:
        raise ValueError(f"times must be a non-empty 1-D array, got {times!r}")
    if np.any(np.diff(t) <= 0.0):
        i = int(np.argmax(np.diff(t) <= 0.0)) + 1
        raise ValueError(f"times must be strictly increasing: times[{i}]={t[i]!r} follows {t[i - 1]!r}")
    s = trajectory.sample(t)
    table = np.column_stack([t, s.pose, s.velocity_global])
    out = Path(path)
    with out.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t", "x", "y", "theta", "vx", "vy", "omega"])
        writer.writerows([[repr(float(v)) for v in row] for row in table])
    return out
