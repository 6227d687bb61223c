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

__all__ = ["run_warnings", "MAX_FAILED_SHARE", "file_record", "run_metadata", "format_header", "format_table", "format_verdict", "TIE_BELOW", "TIE_WITHIN"]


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
        sensors=None if case.sensors is None else dataclasses.asdict(case.sensors),
        state_estimator=case.state_estimator,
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


#: The NMPC options each backend reads; the header shows no other backend's (JSON keeps them all).
_BACKEND_OPTIONS = {"ipopt": ("ipopt_options",), "sqp": ("sqp_options",), "fatrop": ("fatrop_options",),
                    "rti": ("qp_solver", "osqp_settings", "qp_options", "rti_iterations")}


def _applies(key: str, solver: dict[str, Any]) -> bool:
    """Whether the option ``key`` of the solver record ``solver`` is one its backend reads."""
    name = str(solver.get("name"))
    owner = next((b for b, keys in _BACKEND_OPTIONS.items() if key in keys), None)
    if owner is None or name.startswith("codegen:"):
        return True
    if owner != name:
        return False
    if key == "osqp_settings":
        return solver.get("qp_solver") == "osqp"
    if key == "qp_options":
        return solver.get("qp_solver") != "osqp"
    return True


def _settings_lines(meta: dict[str, Any]) -> list[str]:
    """A controller's settings in two lines (options left at none are left out)."""
    if meta["controller"] == "pi":
        pi = dict(meta["pi"])
        gains = pi.pop("gains", {})
        return [f"pi: {_pairs(pi)}", f"pi gains: {_pairs(gains)}"]
    solver = {k: v for k, v in meta["solver"].items() if v is not None and _applies(k, meta["solver"])}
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
    given = {k: v for k, v in (first.get("conditions") or {}).items() if v is not None}
    if given:
        lines.append("conditions: " + _pairs(given))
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
#: The rows of a run through a state estimator.
_ESTIMATION_ROWS = (
    ("estimation_rmse_position_settled", "settled estimation RMSE (t>=5 s) [m]", "{:.3g}"),
    ("nees_mean", "mean NEES (t>=5 s)", "{:.3g}"),
    ("nees_dim", "NEES dimension", "{:d}"),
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
    if any(summaries[n].get("nees_dim") is not None for n in names):  # a run through a state estimator
        for key, label, fmt in _ESTIMATION_ROWS:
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


#: Two errors are a tie when both are below this (m) ...
TIE_BELOW = 1e-6
#: ... or when they differ by at most this share of the larger.
TIE_WITHIN = 0.10
_VERDICT = (
    ("rmse_position_settled", "settles lower", "settled position RMSE, t >= 5 s"),
    ("rmse_position", "tracks better", "position RMSE over the whole run"),
)


def _judge(values: dict[str, float | None], better: str, label: str) -> str:
    known = {k: v for k, v in values.items() if v is not None}
    if len(known) < 2:
        return f"{label}: n/a (no samples)"
    (a, va), (b, vb) = sorted(known.items(), key=lambda kv: kv[1])[:2]
    shown = f"{a} {va:.3g} m vs {b} {vb:.3g} m"
    if vb < TIE_BELOW:
        return f"{label}: a tie ({shown}, both below {TIE_BELOW * 1e6:g} um)"
    if vb - va <= TIE_WITHIN * vb:
        return f"{label}: a tie ({shown}, within {TIE_WITHIN:.0%})"
    ratio = f" by {vb / va:.3g}x" if va > 0 else ""
    return f"{label}: the {a} {better}{ratio} ({shown})"


def format_verdict(summaries: dict[str, dict[str, Any]]) -> str:
    """The comparison in one line: which controller settles lower and which tracks better over the whole run, by
    how much; a tie when both errors are below :data:`TIE_BELOW` or within :data:`TIE_WITHIN` of each other."""
    parts = [_judge({n: s.get(key) for n, s in summaries.items()}, better, label) for key, better, label in _VERDICT]
    return "verdict: " + "; ".join(parts)


#: A run in which more than this share of the control steps failed is warned about (its metrics describe the
#: fallbacks as much as the controller).
MAX_FAILED_SHARE = 0.05


def run_warnings(result: Any, name: str, params: Any) -> list[str]:
    """What is wrong with a finished run, one line each: too many failed steps (above :data:`MAX_FAILED_SHARE`),
    a reference that needs wheel speeds above the robot's limit (``params``: the plant's robot)."""
    from ..kinematics import inverse_kinematics_matrix

    warnings = []
    steps = int(result.t_u.size)
    if steps and result.failures > MAX_FAILED_SHARE * steps:
        counts = ", ".join(f"{status} {n}" for status, n in result.info.status_counts().items())
        warnings.append(f"the {name} failed {result.failures} of its {steps} control steps "
                        f"({result.failures / steps:.0%}, more than {MAX_FAILED_SHARE:.0%}; {counts}): its metrics "
                        "describe its fallbacks as much as the controller")
    wheels = np.abs(np.asarray(result.reference)[:, 3:6] @ inverse_kinematics_matrix(params).T)
    k = int(np.argmax(wheels.max(axis=1))) if wheels.size else 0
    if wheels.size and wheels[k].max() > params.wheel_speed_max * (1 + 1e-9):
        ref = np.asarray(result.reference)[k]
        top = params.wheel_speed_max * params.wheel_radius
        warnings.append(f"the reference needs wheel speeds up to {wheels[k].max():.3g} rad/s ({np.hypot(*ref[3:5]):.3g} "
                        f"m/s, {abs(ref[5]):.3g} rad/s at t={float(result.t[k]):g} s), above the robot's "
                        f"{params.wheel_speed_max:g} rad/s ({top:.3g} m/s in a straight line): no controller can "
                        "follow it there")
    return warnings
