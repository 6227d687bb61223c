"""Controller configuration files (TOML): the NMPC's problem and solver, its disturbance observer, the PI.

Four sections, each optional; a key left out keeps its default (``mecanum-mpc config --default`` prints them all)::

    [ocp]        every TrackingOCP field but the model: horizon, dt, Q, R, Qf, torque_rate_weight, ...
    [solver]     name (the NMPC backend) and NMPC's keyword arguments: qp_solver, rti_iterations, ...;
                 option mappings as tables: [solver.ipopt_options], [solver.osqp_settings], ...
    [observer]   gain: the disturbance observer's gain in (0, 1] (none by default)
    [pi]         CascadedPI's keyword arguments: dt, anti_windup, pose_integral, feedforward, ...;
                 [pi.gains]: PIGains fields that replace those of the default gains
    [codegen]    the generated solver (``mecanum-mpc codegen --config``): route ("daqp" or "hpipm"), preview (s: the
                 default non-uniform grid of that preview), [codegen.budget] iterations and deadline,
                 [codegen.qp_options] the route's options

The accepted keys are read from ``dataclasses.fields(TrackingOCP)``, ``inspect.signature(NMPC.__init__)`` and
``inspect.signature(CascadedPI.__init__)``, so a keyword those classes gain is a key here without a change to this
module. A configuration becomes :class:`~mecanum_mpc.sweep.Case` fields (:meth:`ControllerConfig.case_fields`),
so it runs through the sweep machinery like any other case.
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
import math
import re
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._util import read_toml
from .control.base import Controller
from .control.nmpc import NMPC, TrackingOCP
from .control.pi import CascadedPI, PIGains, default_gains
from .model import MecanumModel
from .sweep import Case, Options, build_controller

__all__ = [
    "ControllerConfig",
    "load",
    "parse",
    "default_toml",
    "OCP_KEYS",
    "SOLVER_KEYS",
    "PI_KEYS",
    "GAIN_KEYS",
    "checked_controller",
    "run_settings",
]

SECTIONS = ("ocp", "solver", "observer", "pi", "codegen")
#: [ocp]: the TrackingOCP fields a file may set.
OCP_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TrackingOCP) if f.init and f.name != "model")
_NMPC_PARAMETERS = {
    name: p for name, p in inspect.signature(NMPC.__init__).parameters.items()
    if name not in ("self", "ocp", "disturbance_observer") and p.kind is not p.VAR_KEYWORD
}
#: [solver]: "name" (NMPC's ``solver``) and NMPC's other keyword arguments.
SOLVER_KEYS: tuple[str, ...] = tuple("name" if n == "solver" else n for n in _NMPC_PARAMETERS)
_PI_PARAMETERS = {
    name: p for name, p in inspect.signature(CascadedPI.__init__).parameters.items()
    if name not in ("self", "model") and p.kind is not p.VAR_KEYWORD
}
#: [pi]: CascadedPI's keyword arguments ("gains" is the [pi.gains] table).
PI_KEYS: tuple[str, ...] = tuple(_PI_PARAMETERS)
#: [pi.gains]: the PIGains fields.
GAIN_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(PIGains))
OBSERVER_KEYS: tuple[str, ...] = ("gain",)
#: [codegen]: the generated solver's QP route, its options, its step budget and the preview of its grid.
CODEGEN_KEYS: tuple[str, ...] = ("route", "qp_options", "budget", "preview")
_CODEGEN_HINTS: dict[str, Any] = {"route": str, "qp_options": Mapping, "budget": Mapping, "preview": float}


# -- type hints of the accepted keys ------------------------------------------------------------------------------
def _resolve(annotation: Any, namespace: dict[str, Any]) -> Any:
    """An annotation (a string under postponed evaluation) as a type; Any when it cannot be resolved here."""
    if annotation is inspect.Parameter.empty:
        return Any
    if isinstance(annotation, str):
        try:
            return eval(annotation, namespace)  # the defining module's own names
        except Exception:
            return Any
    return annotation


def _module_namespace(obj: Any) -> dict[str, Any]:
    return dict(vars(sys.modules[obj.__module__]))


_OCP_HINTS = {f.name: _resolve(f.type, _module_namespace(TrackingOCP)) for f in dataclasses.fields(TrackingOCP)}
_SOLVER_HINTS = {("name" if n == "solver" else n): _resolve(p.annotation, _module_namespace(NMPC))
                 for n, p in _NMPC_PARAMETERS.items()}
_PI_HINTS = {n: _resolve(p.annotation, _module_namespace(CascadedPI)) for n, p in _PI_PARAMETERS.items()}


def _members(hint: Any) -> tuple[Any, ...]:
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return typing.get_args(hint)
    return (hint,)


def _accepts(hint: Any, value: Any) -> bool:
    """Whether a TOML value can stand for an argument of type ``hint`` (the class validates it further)."""
    for member in _members(hint):
        origin = typing.get_origin(member) or member
        if member is Any:
            return True
        if member is bool:
            ok = isinstance(value, bool)
        elif member is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif member is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        elif isinstance(origin, type) and issubclass(origin, (str, enum.Enum)):
            ok = isinstance(value, str)
        elif origin in (Mapping, dict) or (isinstance(origin, type) and issubclass(origin, Mapping)):
            ok = isinstance(value, dict)
        elif origin in (list, tuple) or origin is typing.Sequence:
            ok = isinstance(value, list)
        else:
            ok = isinstance(origin, type) and isinstance(value, origin)
        if ok:
            return True
    return False


def _expected(hint: Any) -> str:
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    parts = []
    for member in _members(hint):
        origin = typing.get_origin(member) or member
        if member is type(None):
            continue
        if member in names:
            parts.append(names[member])
        elif isinstance(origin, type) and issubclass(origin, enum.Enum):
            parts.append("one of: " + ", ".join(str(m.value) for m in origin))
        elif origin in (Mapping, dict) or (isinstance(origin, type) and issubclass(origin, Mapping)):
            parts.append("a table")
        else:
            parts.append(getattr(origin, "__name__", str(origin)))
    return " or ".join(dict.fromkeys(parts))


# -- the configuration --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """A controller configuration: the keys a file gave, per section (defaults are left to the classes).

    Attributes
    ----------
    ocp : dict
        TrackingOCP keywords.
    solver : dict
        NMPC keywords, ``"name"`` standing for ``solver``.
    observer : dict
        ``{"gain": g}`` or empty.
    pi : dict
        CascadedPI keywords; ``"gains"`` a dict of PIGains fields.
    source : str
        The file it came from.
    codegen : dict
        The generated solver's settings: ``route``, ``qp_options``, ``budget``, ``preview``.
    """

    ocp: dict[str, Any] = dataclasses.field(default_factory=dict)
    solver: dict[str, Any] = dataclasses.field(default_factory=dict)
    observer: dict[str, Any] = dataclasses.field(default_factory=dict)
    pi: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = "<defaults>"
    codegen: dict[str, Any] = dataclasses.field(default_factory=dict)

    def case_fields(self) -> dict[str, Any]:
        """The :class:`~mecanum_mpc.sweep.Case` fields this configuration sets."""
        fields: dict[str, Any] = {}
        ocp, solver, pi = dict(self.ocp), dict(self.solver), dict(self.pi)
        if "horizon" in ocp:
            fields["horizon"] = ocp.pop("horizon")
        if "dt" in ocp:
            fields["mpc_dt"] = float(ocp.pop("dt"))
        if "name" in solver:
            fields["solver"] = solver.pop("name")
        if "dt" in pi:
            fields["pi_dt"] = float(pi.pop("dt"))
        if "gain" in self.observer:
            fields["disturbance_observer"] = float(self.observer["gain"])
        if "estimator" in solver:
            fields["estimator"] = solver.pop("estimator")
        fields.update(ocp_options=Options.of(ocp), mpc_options=Options.of(solver), pi_options=Options.of(pi))
        return fields

    def generated_conflicts(self, generated: TrackingOCP, observer: float | None = None,
                            **overrides: Any) -> list[str]:
        """What this configuration asks of the MPC that a generated solver of the problem ``generated`` (with the
        observer gain ``observer``) cannot give: the [ocp] keys (with ``overrides``) whose values differ from the
        generated problem's, [solver] options away from their defaults (but the estimator), another observer. Empty when the
        generated solver runs this configuration."""
        conflicts = []
        wanted = self.tracking_ocp(generated.model, **overrides)
        for key in OCP_KEYS:
            a, b = _plain(getattr(wanted, key)), _plain(getattr(generated, key))
            same = a == b if a is None or b is None or isinstance(a, (bool, str)) else bool(
                np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-12, atol=0.0))
            if not same:
                conflicts.append(f"[ocp] {key} = {a!r} (the generated solver has {b!r})")
        for key, value in self.solver.items():
            default = _NMPC_PARAMETERS["solver" if key == "name" else key].default
            # the estimator wraps any controller that takes parameters at run time, a generated solver too
            if key not in ("name", "estimator") and _plain(value) != _plain(default):
                conflicts.append(f"[solver] {key} = {value!r}")
        if self.observer and self.observer["gain"] != observer:
            conflicts.append(f"[observer] gain = {self.observer['gain']!r} (the generated solver has {observer!r})")
        return conflicts

    def tracking_ocp(self, model: MecanumModel, **overrides: Any) -> TrackingOCP:
        """The [ocp] section as a TrackingOCP of ``model`` (``overrides``: keywords that take precedence);
        ValueError naming the file and section."""
        try:
            return TrackingOCP(model, **{**self.ocp, **overrides})
        except ValueError as exc:
            raise ValueError(f"{self.source}: [ocp]: {exc}") from None


def load(path: str | Path) -> ControllerConfig:
    """Read and check a controller configuration file (see the module docstring).

    Raises
    ------
    ValueError
        Naming the file, the section and the key: a missing or unreadable file, invalid TOML, an unknown section
        or key, a value of the wrong type, an invalid problem (wrong weight shapes, indefinite weights: the
        TrackingOCP's own message), an unknown choice, invalid PI gains.
    """
    return parse(read_toml(path, "config file"), str(path))


def parse(data: Mapping[str, Any], source: str = "<config>") -> ControllerConfig:
    """Check the tables of a configuration (as ``tomllib`` reads them) and return the configuration."""
    unknown = [k for k in data if k not in SECTIONS]
    if unknown:
        raise ValueError(f"{source}: unknown section [{unknown[0]}] (expected: {', '.join(SECTIONS)})")
    tables: dict[str, dict[str, Any]] = {}
    for section in SECTIONS:
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ValueError(f"{source}: {section} must be a table [{section}], got {table!r}")
        tables[section] = dict(table)
    _check_keys(tables["ocp"], _OCP_HINTS, OCP_KEYS, source, "ocp")
    _check_keys(tables["solver"], _SOLVER_HINTS, SOLVER_KEYS, source, "solver")
    _check_keys(tables["observer"], {"gain": float}, OBSERVER_KEYS, source, "observer")
    _check_keys(tables["codegen"], _CODEGEN_HINTS, CODEGEN_KEYS, source, "codegen")
    gains = tables["pi"].pop("gains", None)
    _check_keys(tables["pi"], _PI_HINTS, PI_KEYS, source, "pi")
    if gains is not None:
        if not isinstance(gains, dict):
            raise ValueError(f"{source}: [pi] gains must be a table [pi.gains] of PIGains fields, got {gains!r}")
        hints = {k: Any for k in GAIN_KEYS}
        _check_keys(gains, hints, GAIN_KEYS, source, "pi.gains")
        if gains:
            tables["pi"]["gains"] = gains
    config = ControllerConfig(tables["ocp"], tables["solver"], tables["observer"], tables["pi"], source,
                              tables["codegen"])
    _check_values(config)
    return config


def _check_keys(table: dict[str, Any], hints: Mapping[str, Any], keys: tuple[str, ...], source: str,
                section: str) -> None:
    for key, value in table.items():
        if key not in keys:
            raise ValueError(f"{source}: [{section}] unknown key {key!r} (expected: {', '.join(keys)})")
        hint = hints.get(key, Any)
        if not _accepts(hint, value):
            raise ValueError(f"{source}: [{section}] {key} = {value!r}: expected {_expected(hint)}")
        for member in _members(hint):
            if isinstance(member, type) and issubclass(member, enum.Enum) and isinstance(value, str):
                parse_choice = getattr(member, "parse", member)
                try:
                    parse_choice(value)
                except ValueError as exc:
                    raise ValueError(f"{source}: [{section}] {key}: {exc}") from None
                break


def _check_values(config: ControllerConfig) -> None:
    """The checks the classes make at construction that need no solver: the problem, the observer, the gains."""
    model = MecanumModel()
    config.tracking_ocp(model)
    gain = config.observer.get("gain")
    if gain is not None and not (0.0 < gain <= 1.0 and math.isfinite(gain)):
        raise ValueError(f"{config.source}: [observer] gain = {gain!r}: expected a number in (0, 1]")
    _check_codegen(config)
    if "gains" in config.pi:
        dt = config.pi.get("dt", _PI_PARAMETERS["dt"].default)
        try:
            default_gains(model, dt).replace(**config.pi["gains"])
        except ValueError as exc:
            raise ValueError(f"{config.source}: [pi.gains]: {exc}") from None


def _check_codegen(config: ControllerConfig) -> None:
    """The [codegen] section's values: a known route, a valid budget, a positive preview."""
    from .control.base import StepBudget

    table = config.codegen
    route = table.get("route")
    if route is not None and route not in ("daqp", "hpipm"):
        raise ValueError(f"{config.source}: [codegen] route = {route!r}: expected one of: daqp, hpipm")
    try:
        StepBudget.parse(table.get("budget"))
    except ValueError as exc:
        raise ValueError(f"{config.source}: [codegen.budget]: {exc}") from None
    preview = table.get("preview")
    if preview is not None and not (math.isfinite(preview) and preview > 0):
        raise ValueError(f"{config.source}: [codegen] preview = {preview!r}: expected a positive number of seconds")


def checked_controller(case: Case, config: ControllerConfig | None = None) -> Controller:
    """The case's controller (:func:`~mecanum_mpc.sweep.build_controller`, cached), an error in building it
    naming the configuration file and the section it came from."""
    try:
        return build_controller(case)
    except ValueError as exc:
        if config is None:
            raise
        section = "[pi]" if case.controller == "pi" else "[solver]"
        raise ValueError(f"{config.source}: {section}: {exc}") from None


# -- what a run used, as plain values -----------------------------------------------------------------------------
def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Options):
        return {k: _plain(v) for k, v in value.to_dict().items()}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def ocp_settings(ocp: TrackingOCP) -> dict[str, Any]:
    """Every field of a TrackingOCP but the model, as plain values (the weights as matrices)."""
    return {name: _plain(getattr(ocp, name)) for name in OCP_KEYS}


def run_settings(case: Case, controller: Controller) -> dict[str, Any]:
    """What a case's controller ran with: for the MPC its solver and options, the problem, the observer and the
    online estimator; for the PI its period, options and gains. Plain values (JSON)."""
    if case.controller == "pi":
        settings = {name: _plain(getattr(controller, name, None)) for name in PI_KEYS}
        gains = getattr(controller, "gains", None)
        settings["gains"] = gains.as_dict() if isinstance(gains, PIGains) else _plain(gains)
        return {"controller": "pi", "pi": _plain(settings)}
    given = case.mpc_options.to_dict()
    solver: dict[str, Any] = {"name": case.solver}
    if case.solver.startswith("codegen:"):
        manifest = getattr(controller, "manifest", {})
        solver.update(generated=True, qp_solver=manifest.get("qp_solver"))
    else:
        for name, parameter in _NMPC_PARAMETERS.items():
            if name not in ("solver", "estimator"):
                solver[name] = given.get(name, getattr(controller, name, parameter.default))
    ocp = getattr(controller, "ocp", None)
    return {
        "controller": "mpc",
        "solver": _plain(solver),
        "ocp": ocp_settings(ocp) if isinstance(ocp, TrackingOCP) else None,
        "observer": {"gain": case.disturbance_observer},
        "estimator": _plain(case.estimator if case.estimator is not None else given.get("estimator")),
    }


# -- the default file ---------------------------------------------------------------------------------------------
def _parameter_docs(obj: Any) -> dict[str, str]:
    """name -> "(type): first sentence of the description", from the numpydoc ``Parameters`` section of ``obj``."""
    lines = inspect.cleandoc(obj.__doc__ or "").splitlines() + [""]

    def is_header(i: int) -> bool:
        return bool(lines[i].strip()) and i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}

    start = next((i + 2 for i in range(len(lines)) if lines[i].strip() == "Parameters" and is_header(i)), None)
    docs: dict[str, str] = {}
    if start is None:
        return docs
    names: list[str] = []
    kind = ""
    text: list[str] = []
    for i in range(start, len(lines)):
        entry = re.match(r"^(\w+(?:, \w+)*)\s*:\s*(.*)$", lines[i])
        if entry or is_header(i) or i == len(lines) - 1:
            sentence = re.split(r"(?<=\.)\s+(?=[A-Z(])", " ".join(text), maxsplit=1)[0]
            for name in names:
                docs[name] = f"({kind}): {sentence}".replace("``", "").rstrip(": ")
            if not entry:
                break
            names, kind, text = entry.group(1).split(", "), entry.group(2), []
        elif lines[i].strip():
            text.append(lines[i].strip())
    return docs


def _toml_value(value: Any) -> str:
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, np.ndarray):
        m = np.asarray(value, dtype=float)
        value = np.diag(m).tolist() if m.ndim == 2 and np.array_equal(m, np.diag(np.diag(m))) else m.tolist()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _entry(lines: list[str], key: str, doc: str, value: Any) -> None:
    """A comment line, then ``key = value`` (commented out when the default is none or derived)."""
    lines.append(f"# {key} {doc}" if doc else f"# {key}")
    if value is None:
        lines.append(f"# {key} =    (default: none)")
    else:
        lines.append(f"{key} = {_toml_value(value)}")


def default_toml() -> str:
    """A commented configuration file holding every key with its default: read back, it reproduces the defaults.

    Keys whose default is none (no torque-rate weight, no observer, no option mappings) or derived from the
    robot (the PI gains) are shown commented out, with the reference robot's values for the gains.
    """
    model = MecanumModel()
    ocp = TrackingOCP(model)
    lines = ["# mecanum_mpc controller configuration: mecanum-mpc track|compare|codegen --config FILE.toml",
             "# Every key is optional; command-line flags (--horizon, --dt, --solver, --pi-dt) override this file.",
             "", "[ocp]"]
    docs = _parameter_docs(TrackingOCP)
    for key in OCP_KEYS:
        _entry(lines, key, docs.get(key, ""), getattr(ocp, key))
    lines += ["", "[solver]"]
    docs = _parameter_docs(NMPC)
    tables: list[str] = []
    described: dict[str, list[str]] = {}  # a description -> the option tables it describes (numpydoc groups them)
    for name, parameter in _NMPC_PARAMETERS.items():
        key = "name" if name == "solver" else name
        doc = docs.get(name, "")
        default = _plain(parameter.default)
        if default is None and _accepts(_SOLVER_HINTS[key], {}):
            described.setdefault(doc, []).append(key)
            continue
        if key == "name":
            doc = f"{doc}: the NMPC backend" if doc.endswith(")") else doc
        _entry(lines, key, doc, default)
    for doc, keys in described.items():  # one description for a group of tables, then the tables
        names = ", ".join(keys)
        tables.append(f"# {names} {doc.rstrip('.')}; default: none" if doc else f"# {names}")
        tables += [f"# [solver.{key}]" for key in keys]
    lines += tables
    lines += ["", "[observer]",
              "# gain (float in (0, 1]): the disturbance observer's gain (offset-free MPC; a generated solver's is the",
              "# one it was generated with, codegen --config takes it from here).",
              "# gain =    (default: none)", "", "[pi]"]
    codegen_lines = ["", "[codegen]",
                     "# route (str): the generated solver's QP route, \"daqp\" (default) or \"hpipm\".",
                     "route = \"daqp\"",
                     "# preview (float): look this far ahead, s, on the default non-uniform grid of the period [ocp] dt",
                     "# (codegen --preview); default: none, the uniform grid of [ocp] horizon.",
                     "# preview =    (default: none)",
                     "# budget: the step's bound, a table [codegen.budget] of iterations (QP iterations over the step)",
                     "# and deadline (s on the step's clock); default: none (with a preview, 1 and 0.4 dt).",
                     "# [codegen.budget]",
                     "# qp_options: the route's options, a table [codegen.qp_options]; default: none",
                     "# [codegen.qp_options]"]
    docs = _parameter_docs(CascadedPI)
    for name, parameter in _PI_PARAMETERS.items():
        if name != "gains":
            _entry(lines, name, docs.get(name, ""), _plain(parameter.default))
    dt = _PI_PARAMETERS["dt"].default
    lines += ["", "[pi.gains]", "# default: derived from the robot and the PI's dt (control.pi.default_gains); "
              f"the values shown are the reference robot's at dt = {dt!r} s"]
    docs = _parameter_docs(PIGains)
    reference = default_gains(model, dt)
    for key in GAIN_KEYS:
        lines.append(f"# {key} {docs.get(key, '')}")
        lines.append(f"# {key} = {_toml_value(_plain(getattr(reference, key)))}")
    lines += codegen_lines
    return "\n".join(lines) + "\n"
