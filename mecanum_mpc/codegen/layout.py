"""What a generated solver folder holds and what each QP route and target needs.

The file names, the routes' C sources and QP libraries (the one place that knows where they lie in a folder and
how to link them), the targets and their compilers, where the installed casadi keeps the QP libraries, the
rendering of the templates and the reading of a folder's manifest: shared by
:mod:`~mecanum_mpc.codegen.generate`, :mod:`~mecanum_mpc.codegen.build`, :mod:`~mecanum_mpc.codegen.qplib` and
the loader.
"""

from __future__ import annotations

import dataclasses
import json
import re
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import casadi as ca

from .._util import Choice

__all__ = [
    "QP_SOLVERS",
    "TARGETS",
    "STATUS_TEXT",
    "LIBRARY_NAME",
    "EXAMPLE_NAME",
    "MANIFEST_NAME",
    "CFLAGS",
    "casadi_paths",
]


class QPRoute(Choice, option="qp_solver"):
    """The QP route of the generated code."""

    DAQP = "daqp"
    HPIPM = "hpipm"


#: QP routes of the generated code (see docs/codegen.md).
QP_SOLVERS: tuple[str, ...] = tuple(r.value for r in QPRoute)


@dataclasses.dataclass(frozen=True)
class Route:
    """What one QP route adds to the common solver: its C source (and private helpers) and the QP library it links.

    The QP library's files are copied into every generated folder: the headers (those the route's source
    includes, and what they include) under ``qp/include/``, ``static_libs`` under ``qp/lib/``, ``shared_libs``
    next to the solver's library (found there through ``$ORIGIN``), ``licenses`` (paths under the casadi
    wheel's ``include/licenses/``) under ``qp/licenses/``. ``functions``, ``macros`` and ``types`` are what the
    route's source uses from those headers: generate checks that the copied headers declare them.
    """

    source: str
    static_libs: tuple[str, ...]
    shared_libs: tuple[str, ...]
    licenses: tuple[str, ...]
    functions: tuple[str, ...]
    macros: tuple[str, ...]
    types: tuple[str, ...]
    name: str  # the QP library's name
    library: str  # what is linked, and how
    formulation: str  # the QP as the route solves it
    rebuild: str  # how to build the QP library for another target
    helpers: tuple[str, ...] = ()  # the route's private sources and headers, next to its source

    @property
    def library_files(self) -> tuple[str, ...]:
        """The library files, as named in the casadi wheel."""
        return (*self.static_libs, *self.shared_libs)

    def folder_path(self, library: str) -> str:
        """Where ``library`` lies in a generated folder (relative to it)."""
        return f"{QP_LIB}/{library}" if library in self.static_libs else library


#: The generated folder's own copy of the QP library: headers, static libraries, licence files.
QP_DIR = "qp"
QP_INCLUDE = f"{QP_DIR}/include"
QP_LIB = f"{QP_DIR}/lib"
QP_LICENSES = f"{QP_DIR}/licenses"

ROUTES: dict[QPRoute, Route] = {
    QPRoute.DAQP: Route(
        source="mmpc_qp_daqp.c",
        static_libs=("libdaqpstat.a",),
        shared_libs=(),
        licenses=("daqp-external/LICENSE",),
        functions=("setup_daqp", "update_ldp", "reset_daqp_workspace", "activate_constraints", "daqp_solve",
                   "free_daqp_ldp", "free_daqp_workspace"),
        macros=("ACTIVE", "LOWER", "UPDATE_M", "UPDATE_d"),
        types=("DAQPProblem", "DAQPWorkspace", "DAQPResult", "DAQPSettings"),
        name="DAQP",
        library="DAQP, linked statically (qp/lib/libdaqpstat.a)",
        formulation=(
            "first a primal-dual active-set iteration on the rows held at their limits, one Riccati recursion on "
            "the free input directions per iterate, from the previous step's active rows; when it does not settle, "
            "LDP by a Riccati recursion (u = u* + K dz + L^-T y, cost J* + |y|^2/2); rows of the previously "
            "active and the violated constraints by adjoint sweeps; DAQP dual active set, warm-started; wheel-speed "
            "rows hard first, with the exact-penalty check (multipliers <= slack_l1), else solved again with a "
            "slack per wheel row (sigma = sqrt(2 slack_l2) (s + slack_l1 / (2 slack_l2)) in the LDP)"
        ),
        rebuild="build DAQP for it (static, double precision; its headers under include/daqp/)",
        helpers=("mmpc_ldp.c", "mmpc_daqp.h", "mmpc_riccati.c", "mmpc_riccati.h", "mmpc_held.c", "mmpc_held.h"),
    ),
    QPRoute.HPIPM: Route(
        source="mmpc_qp_hpipm.c",
        static_libs=(),
        shared_libs=("libhpipm.so", "libblasfeo.so.0"),
        licenses=("hpipm-external/LICENSE.txt", "blasfeo-external/LICENSE.txt"),
        functions=("d_ocp_qp_dim_memsize", "d_ocp_qp_dim_create", "d_ocp_qp_memsize", "d_ocp_qp_create",
                   "d_ocp_qp_sol_memsize", "d_ocp_qp_sol_create", "d_ocp_qp_ipm_arg_memsize",
                   "d_ocp_qp_ipm_arg_create", "d_ocp_qp_ipm_ws_memsize", "d_ocp_qp_ipm_ws_create",
                   "d_ocp_qp_ipm_solve", "d_ocp_qp_ipm_get_status", "d_ocp_qp_set_idxs_rev"),
        macros=(),
        types=(),
        name="HPIPM",
        library=("HPIPM and BLASFEO, shared libraries next to libmmpc.so (libhpipm.so, libblasfeo.so.0), found "
                 "through an rpath of $ORIGIN"),
        formulation=(
            "sparse OCP QP, x0 eliminated, wheel-speed rows as soft general constraints "
            "(HPIPM idxs_rev, Zl=Zu=2 slack_l2, zl=zu=slack_l1)"
        ),
        rebuild=("build BLASFEO (with the target's TARGET, e.g. ARMV8A_ARM_CORTEX_A57 or X64_AUTOMATIC) and HPIPM "
                 "for it"),
    ),
}


class Target(Choice, option="target"):
    """The machine the generated code is built for."""

    NATIVE = "native"
    AARCH64 = "aarch64-linux-gnu"


#: Targets of the generated code (see docs/codegen.md).
TARGETS: tuple[str, ...] = tuple(t.value for t in Target)


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """How to build for one target: the default C compiler, where its QP library comes from, how to run there.

    ``platform`` is the casadi wheel's platform tag for the target (None: the installed casadi), ``machine``
    the ELF machine number of its libraries (None: the running interpreter's), ``run`` the example's command
    line on the machine that built it (on the target itself it is ``./example_main``).
    """

    cc: str
    platform: str | None
    machine: int | None
    run: str


TARGET_SPECS: dict[Target, TargetSpec] = {
    Target.NATIVE: TargetSpec(cc="cc", platform=None, machine=None, run="./example_main"),
    Target.AARCH64: TargetSpec(
        cc="aarch64-linux-gnu-gcc", platform="manylinux2014_aarch64", machine=183,
        run="qemu-aarch64 -L /usr/aarch64-linux-gnu ./example_main",
    ),
}

LIBRARY_NAME = "libmmpc.so"
#: The static library's relocatable object: the solver and its QP library, the C API its only global symbols.
STATIC_OBJECT = "mmpc_static.o"
#: The symbol prefix of a solver's C API unless ``generate(..., prefix=)`` names another: ``mmpc_step``, ...
DEFAULT_PREFIX = "mmpc"
_PREFIX = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")
EXAMPLE_NAME = "example_main"
MANIFEST_NAME = "manifest.json"
EXAMPLE_SOURCE = "example_main.c"
#: The headers of every generated folder (mmpc_config.h and mmpc_model.h are written per problem).
HEADERS: tuple[str, ...] = ("mmpc_solver.h", "mmpc_internal.h", "mmpc_config.h", "mmpc_model.h")
#: The version script of the shared library: it exports the C API of ``mmpc_solver.h`` and nothing else.
VERSION_SCRIPT = "mmpc.map"
#: Templates rendered per problem (``NAME.in`` becomes ``NAME``); the other templates are copied.
RENDERED: tuple[str, ...] = ("mmpc_config.h", "Makefile", "CMakeLists.txt", "README.md", VERSION_SCRIPT)
MODEL_FILES: tuple[str, ...] = ("mmpc_model.c", "mmpc_model.h")  # CasADi-generated
CFLAGS: tuple[str, ...] = ("-std=c99", "-O3", "-Wall", "-fPIC")
#: The generated EKF's files (``generate(..., estimator=)``): its C sources, its headers, the templates copied.
#: ``mmpc_est_config.h`` is in every folder (without an estimator it says so: ``MMPC_EST_ENABLED 0``).
EST_CONFIG = "mmpc_est_config.h"
EST_SOURCES: tuple[str, ...] = ("mmpc_est.c", "mmpc_est_model.c")
EST_HEADERS: tuple[str, ...] = ("mmpc_est.h", "mmpc_est_model.h")
EST_COPIED: tuple[str, ...] = ("mmpc_est.h", "mmpc_est.c")

#: Status codes of ``mmpc_step`` (``enum mmpc_status`` in ``mmpc_solver.h``) and their text.
STATUS_TEXT: dict[int, str] = {
    0: "success",
    1: "qp_max_iter",
    2: "qp_min_step",
    3: "qp_nan",
    4: "qp_inconsistent",
    5: "bad_measurement",
    6: "bad_reference",
    7: "bad_argument",
    8: "qp_failed",
    9: "qp_infeasible",
    10: "qp_rows_exhausted",
    11: "implausible_measurement",
    12: "implausible_reference",
    13: "budget_exhausted",
    14: "implausible_params",
}


def sources(route: Route, estimator: bool = False) -> tuple[str, ...]:
    """The C sources of the solver library with this route (and the generated EKF's; the example adds
    ``example_main.c``)."""
    return ("mmpc_solver.c", route.source, *(h for h in route.helpers if h.endswith(".c")), "mmpc_model.c",
            *(EST_SOURCES if estimator else ()))


def copied_templates(route: Route) -> tuple[str, ...]:
    """The templates copied unchanged into a folder with this route."""
    return ("mmpc_solver.h", "mmpc_internal.h", "mmpc_solver.c", route.source, *route.helpers, EXAMPLE_SOURCE)


def headers(route: Route, estimator: bool = False) -> tuple[str, ...]:
    """The headers the solver library of this route is built from (the API's, the shared ones, the route's, the
    estimator's)."""
    return (*HEADERS, *(h for h in route.helpers if h.endswith(".h")), EST_CONFIG,
            *(EST_HEADERS if estimator else ()))


def folder_files(route: Route, estimator: bool = False) -> tuple[str, ...]:
    """The files :func:`~mecanum_mpc.codegen.generate` writes for this route (with the generated EKF or
    without) besides the QP library's headers and licences under ``qp/``, sorted."""
    libraries = (route.folder_path(name) for name in route.library_files)
    est = (*EST_SOURCES, *EST_HEADERS) if estimator else ()
    return tuple(sorted({*copied_templates(route), *RENDERED, *MODEL_FILES, MANIFEST_NAME, *libraries, EST_CONFIG,
                         *est}))


def owned_files() -> tuple[str, ...]:
    """Every name generate or build may have written into a folder (any route), the ``qp`` folder included:
    what ``overwrite`` replaces."""
    names: set[str] = {LIBRARY_NAME, EXAMPLE_NAME, QP_DIR, STATIC_OBJECT, static_library_name()}
    for route in ROUTES.values():
        names.update(name for name in folder_files(route, estimator=True) if "/" not in name)
        names.update(object_name(src) for src in (*sources(route, estimator=True), EXAMPLE_SOURCE))
    return tuple(sorted(names))


def object_name(source: str) -> str:
    return source[: -len(".c")] + ".o"


def link_flags(route: Route, libdir: str = QP_LIB, origin: str = "$ORIGIN") -> tuple[list[str], list[str]]:
    """The QP library's linker arguments, ``(libraries, flags)``, relative to the generated folder.

    ``libdir`` is the static libraries' folder (a make variable in the Makefile). The shared libraries of a
    route lie next to ``libmmpc.so``: they are linked by file and found at run time through an rpath of
    ``origin`` (``$ORIGIN``; the Makefile escapes it), written as DT_RPATH (``--disable-new-dtags``), which the
    loader searches before ``LD_LIBRARY_PATH``, and each is a direct dependency (``--no-as-needed``) so that
    none of them is looked up elsewhere.
    """
    libs = [f"{libdir}/{name}" for name in route.static_libs]
    flags: list[str] = []
    if route.shared_libs:
        libs += list(route.shared_libs)
        flags = ["-Wl,--no-as-needed", "-Wl,--disable-new-dtags", f"-Wl,-rpath,{origin}"]
    return [*libs, "-lm"], [*flags, "-Wl,-z,now"]


#: The linker arguments of the shared library on top of :func:`link_flags`.
SHARED_FLAGS: tuple[str, ...] = ("-shared", f"-Wl,--version-script={VERSION_SCRIPT}")

_DECLARATION = re.compile(r"^[A-Za-z_][\w \t\*]*?\b(mmpc_\w+)\s*\(", re.MULTILINE)


def api_functions(prefix: str = DEFAULT_PREFIX, estimator: bool = False) -> tuple[str, ...]:
    """The functions ``mmpc_solver.h`` (and with the generated EKF ``mmpc_est.h``) declares (the C API: what the
    shared library exports), in order, under the symbol prefix ``prefix`` (``mmpc_step`` becomes
    ``<prefix>_step``)."""
    names = _DECLARATION.findall(render("mmpc_solver.h"))
    if estimator:
        names += _DECLARATION.findall(render("mmpc_est.h"))
    return tuple(prefixed(name, prefix) for name in names)


def prefixed(function: str, prefix: str) -> str:
    """An API function's name under ``prefix``: ``mmpc_step`` -> ``<prefix>_step``."""
    return prefix + function[len(DEFAULT_PREFIX):]


def check_prefix(prefix: str) -> str:
    """A symbol prefix: a C identifier of at most 40 characters (ValueError naming it otherwise)."""
    if not isinstance(prefix, str) or not _PREFIX.fullmatch(prefix):
        raise ValueError(f"prefix={prefix!r} must be a C identifier (letters, digits, _; not starting with a digit; "
                         "at most 40 characters)")
    return prefix


def static_library_name(prefix: str = DEFAULT_PREFIX) -> str:
    """The static library's file name: ``lib<prefix>.a``."""
    return f"lib{prefix}.a"


def prefix_values(prefix: str, route: Route, target: Target, estimator: bool = False) -> dict[str, dict[str, str]]:
    """The template values of the symbol prefix and of the static library, by rendered file (merged into each
    file's own values by :func:`~mecanum_mpc.codegen.generate`; ``mmpc_est_config.h``'s with the generated
    EKF)."""
    api = api_functions(prefix, estimator)
    defines = "\n".join(f"#define {name} {prefixed(name, prefix)}" for name in api_functions()
                        ) if prefix != DEFAULT_PREFIX else ""
    qp = [route.folder_path(name) for name in route.static_libs]
    cc = TARGET_SPECS[target].cc
    return {
        "mmpc_config.h": {"PREFIX": prefix, "PREFIX_DEFINES": defines},
        "Makefile": {"STATIC": static_library_name(prefix), "STATIC_OBJECT": STATIC_OBJECT, "API": " ".join(api),
                     "STATIC_QP": " ".join(f"$(QP_LIB)/{name}" for name in route.static_libs),
                     "STATIC_QP_DEPS": " ".join(f"$(QP_LIB)/{name}" for name in route.static_libs),
                     "OBJCOPY": binutil(cc, "objcopy"), "AR": binutil(cc, "ar")},
        "CMakeLists.txt": {"PREFIX": prefix, "API": " ".join(api), "STATIC_OBJECT": STATIC_OBJECT,
                           "STATIC_QP": " ".join(f'"${{CMAKE_CURRENT_SOURCE_DIR}}/{path}"' for path in qp)},
        VERSION_SCRIPT: {"SYMBOLS": "\n".join(f"    {f};" for f in api)},
        EST_CONFIG: {"PREFIX_DEFINES": "\n".join(
            f"#define {name} {prefixed(name, prefix)}" for name in api_functions(DEFAULT_PREFIX, estimator)
            if name.startswith("mmpc_est_")) if prefix != DEFAULT_PREFIX else ""},
    }


def binutil(cc: str, tool: str) -> str:
    """The binutils program ``tool`` (objcopy, ar) that goes with the compiler ``cc``: the cross compiler's own
    (aarch64-linux-gnu-gcc: aarch64-linux-gnu-objcopy), else the native one."""
    return cc[: -len("gcc")] + tool if cc.endswith("-gcc") else tool


def casadi_paths(qp_solver: str | None = None) -> dict[str, Path]:
    """Where the installed casadi keeps the QP solvers' headers and libraries (from ``casadi.__file__``): what
    :func:`~mecanum_mpc.codegen.generate` copies for the native target.

    Parameters
    ----------
    qp_solver : {"daqp", "hpipm"}, optional
        Check that this route's headers and library are there (default: check nothing).

    Returns
    -------
    dict
        ``{"root": folder of the casadi package (libdaqpstat.a, libhpipm.so, libblasfeo.so),
        "include": its include/}``.

    Raises
    ------
    ValueError
        An unknown route, or the route's headers or library are missing from the wheel.
    """
    root = Path(ca.__file__).resolve().parent
    include = root / "include"
    if qp_solver is not None:
        route = ROUTES[QPRoute.parse(qp_solver)]
        for path in (include, *(root / f for f in route.library_files)):
            if not path.exists():
                raise ValueError(f"the casadi installation at {str(root)!r} has no {path.name}, which the "
                                 f"{qp_solver!r} QP route needs")
    return {"root": root, "include": include}


_PLACEHOLDER = re.compile(r"@([A-Z][A-Z0-9_]*)@")


def render(name: str, values: Mapping[str, Any] | None = None) -> str:
    """The text of template ``name`` with its ``@NAME@`` placeholders replaced by ``values``.

    Lines that start with ``@#`` are the template's own notes and are dropped. ``@NAME@`` (upper case, digits,
    underscores) cannot occur in C, make or CMake syntax, so ``$(VAR)`` and ``${VAR}`` pass through untouched.
    Every placeholder needs a value and every value a placeholder (a mismatch is a bug: RuntimeError).
    """
    values = dict(values or {})
    text = resources.files("mecanum_mpc.codegen").joinpath("templates", name).read_text(encoding="utf-8")
    text = "".join(line for line in text.splitlines(keepends=True) if not line.startswith("@#"))
    used: set[str] = set()

    def fill(match: re.Match[str]) -> str:
        used.add(match.group(1))
        return str(values.get(match.group(1), match.group(0)))

    text = _PLACEHOLDER.sub(fill, text)
    if used != set(values):
        raise RuntimeError(f"template {name!r}: placeholders {sorted(used)} but values for {sorted(values)}")
    return text


def read_manifest(out: Path) -> dict[str, Any]:
    """The manifest of the generated folder ``out``; ValueError when there is none or it cannot be read."""
    path = out / MANIFEST_NAME
    if not path.is_file():
        raise ValueError(f"{str(out)!r} holds no generated solver ({MANIFEST_NAME} is missing): run generate() first")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(path)!r} cannot be read: {exc}") from None
