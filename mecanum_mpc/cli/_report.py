"""What the run commands report: the metrics table, and what each run was (its metadata and the printed header)."""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import platform
from pathlib import Path
from typing import Any

import numpy as np

from .._util import cpu_model, package_versions

__all__ = ["file_record", "run_metadata", "format_header", "format_table"]


def file_record(path: Path | None) -> dict[str, str | None]:
    """A file's name as given and the SHA-256 of its bytes (both None without a file)."""
    if path is None:
        return {"file": None, "sha256": None}
    return {"file": str(path), "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}


def run_metadata(case: Any, controller: Any, params_file: Path | None, config_file: Path | None) -> dict[str, Any]:
    """What a run was: its controller's settings (see :func:`mecanum_mpc.config.run_settings`), the scenario, the
    robot (its file and hash, and the values), the configuration file, the package versions and the CPU."""
    from ..config import run_settings

    meta = run_settings(case, controller)
    meta.update(
        trajectory=case.trajectory,
        duration=case.duration,
        plant=case.plant_variant,
        x0=None if case.x0 is None else list(case.x0),
        record_dt=case.record_dt,
        params={**file_record(params_file), "values": {
            k: v.value if isinstance(v, enum.Enum) else v for k, v in dataclasses.asdict(case.params).items()}},
        config=file_record(config_file),
        versions=package_versions(),
        python=platform.python_version(),
        cpu=cpu_model(),
    )
    if case.plant_variant == "mujoco":  # the physics engine's version is part of what the run was
        meta["versions"] = {**meta["versions"], **package_versions(("mujoco",))}
    return meta


def _compact(value: Any) -> str:
    """A setting in a few characters: a diagonal matrix as diag(...), numbers with %g."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_compact(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        m = np.asarray(value, dtype=float) if all(isinstance(v, (int, float, list)) for v in value) else None
        if m is not None and m.ndim == 2 and m.shape[0] == m.shape[1] and np.array_equal(m, np.diag(np.diag(m))):
            return "diag(" + ", ".join(f"{v:g}" for v in np.diag(m)) + ")"
        return "[" + ", ".join(_compact(v) for v in value) + "]"
    return str(value)


def _pairs(settings: dict[str, Any]) -> str:
    return ", ".join(f"{k} {_compact(v)}" for k, v in settings.items())


def _settings_lines(meta: dict[str, Any]) -> list[str]:
    """A controller's settings in two lines (options left at none are left out)."""
    if meta["controller"] == "pi":
        pi = dict(meta["pi"])
        gains = pi.pop("gains", {})
        return [f"pi: {_pairs(pi)}", f"pi gains: {_pairs(gains)}"]
    solver = {k: v for k, v in meta["solver"].items() if v is not None}
    name = solver.pop("name")
    lines = [f"mpc: solver {name} ({_pairs(solver)}), observer gain {_compact(meta['observer']['gain'])}"]
    if meta.get("ocp"):
        lines.append(f"mpc problem: {_pairs(meta['ocp'])}")
    return lines


def format_header(result: Any, metas: dict[str, dict[str, Any]]) -> str:
    """The lines printed above the table: scenario, robot, configuration, each controller's settings, versions."""
    first = next(iter(metas.values()))
    params, config = first["params"], first["config"]
    lines = [f"{result.trajectory}, {result.t[-1]:g} s, plant {result.plant_variant}"]
    solver = first.get("solver") or {}
    if params["file"]:
        robot = f"{params['file']} (sha256 {params['sha256'][:16]}...)"
    elif solver.get("generated"):
        robot = f"the one {solver['name']} was generated for (no --params)"
    else:
        robot = "the reference robot (no --params)"
    lines.append("robot: " + robot)
    if config["file"]:
        lines.append(f"config: {config['file']} (sha256 {config['sha256'][:16]}...)")
    lines += [line for m in metas.values() for line in _settings_lines(m)]
    versions = ", ".join(f"{k} {v}" for k, v in first["versions"].items())
    lines.append(f"{versions}, Python {first['python']}; CPU: {first['cpu']}")
    return "\n".join(lines)


_ROWS = (
    ("rmse_position", "position RMSE [m]", "{:.4g}"),
    ("rmse_position_settled", "settled position RMSE (t>=5 s) [m]", "{:.3g}"),
    ("max_position_error", "max position error [m]", "{:.4g}"),
    ("rmse_heading", "heading RMSE [rad]", "{:.4g}"),
    ("max_abs_torque", "max |torque| [N m]", "{:.4g}"),
    ("saturation_fraction", "steps at a torque limit", "{:.1%}"),
    ("max_abs_wheel_speed", "max |wheel speed| [rad/s]", "{:.4g}"),
    ("wheel_speed_violation", "wheel-speed violation [rad/s]", "{:.3g}"),
    ("effort", "effort sum T^2 dt [N^2 m^2 s]", "{:.4g}"),
    ("energy", "energy sum |T w| dt [J]", "{:.4g}"),
    ("failures", "failed steps", "{:d}"),
    ("steps", "control steps", "{:d}"),
)
#: The two clocks of a step: the controller's own account, and the simulator's wall time through Python.
_TIMES = (
    ("solve_time_ms", "solve time {} [ms] (controller's clock)"),
    ("step_time_ms", "step time {} [ms] (wall, through Python)"),
)


def _format(value: Any, fmt: str) -> str:
    if value is None:
        return "n/a"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def format_table(summaries: dict[str, dict[str, Any]]) -> str:
    """A plain-text table: one row per metric, one column per run."""
    names = list(summaries)
    rows = [("metric", *names)]
    for key, label, fmt in _ROWS:
        rows.append((label, *(_format(summaries[n].get(key), fmt) for n in names)))
    for key, label in _TIMES:
        for stat in ("median", "p95", "max"):
            rows.append((label.format(stat),
                         *(_format((summaries[n].get(key) or {}).get(stat), "{:.3g}") for n in names)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for j, r in enumerate(rows):
        lines.append("  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r)))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
