"""What a generated solver folder holds and what each QP route needs.

The file names, the routes' C sources and QP libraries (the one place that knows how to link them), where the
casadi wheel keeps those libraries, the rendering of the templates and the reading of a folder's manifest:
shared by :mod:`~mecanum_mpc.codegen.generate`, :mod:`~mecanum_mpc.codegen.build` and the loader.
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
    """What one QP route adds to the common solver: its C source and the QP library it links.

    ``libraries`` are link names (``libNAME.a`` when ``static``, else ``libNAME.so``); ``headers`` lie under the
    library's include folder. The texts go into the Makefile, CMakeLists.txt and the manifest.
    """

    source: str
    headers: tuple[str, ...]
    libraries: tuple[str, ...]
    static: bool
    library: str  # what is linked, and how
    formulation: str  # the QP as the route solves it
    rebuild: str  # how to build the QP library for another target

    @property
    def library_files(self) -> tuple[str, ...]:
        suffix = ".a" if self.static else ".so"
        return tuple(f"lib{name}{suffix}" for name in self.libraries)


ROUTES: dict[QPRoute, Route] = {
    QPRoute.DAQP: Route(
        source="mmpc_qp_daqp.c",
        headers=("daqp/api.h",),
        libraries=("daqpstat",),
        static=True,
        library="DAQP, linked statically (libdaqpstat.a)",
        formulation=(
            "LDP by a Riccati recursion (u = u* + K dz + L^-T y, cost J* + |y|^2/2); rows of the previously "
            "active and the violated constraints by adjoint sweeps; DAQP dual active set, warm-started; wheel-speed "
            "rows hard first, with the exact-penalty check (multipliers <= slack_l1), else solved again with a "
            "slack per wheel row (sigma = sqrt(2 slack_l2) (s + slack_l1 / (2 slack_l2)) in the LDP)"
        ),
        rebuild="build DAQP for it (static, double precision; its headers under include/daqp/)",
    ),
    QPRoute.HPIPM: Route(
        source="mmpc_qp_hpipm.c",
        headers=("hpipm_d_ocp_qp_ipm.h", "blasfeo_common.h"),
        libraries=("hpipm", "blasfeo"),
        static=False,
        library="HPIPM and BLASFEO, linked as shared libraries with an rpath (libhpipm.so, libblasfeo.so)",
        formulation=(
            "sparse OCP QP, x0 eliminated, wheel-speed rows as soft general constraints "
            "(HPIPM idxs_rev, Zl=Zu=2 slack_l2, zl=zu=slack_l1)"
        ),
        rebuild=("build BLASFEO (with the target's TARGET, e.g. ARMV8A_ARM_CORTEX_A57 or X64_AUTOMATIC) and HPIPM "
                 "for it"),
    ),
}

LIBRARY_NAME = "libmmpc.so"
EXAMPLE_NAME = "example_main"
MANIFEST_NAME = "manifest.json"
EXAMPLE_SOURCE = "example_main.c"
#: The headers of every generated folder (mmpc_config.h and mmpc_model.h are written per problem).
HEADERS: tuple[str, ...] = ("mmpc_solver.h", "mmpc_internal.h", "mmpc_config.h", "mmpc_model.h")
#: Templates rendered per problem (``NAME.in`` becomes ``NAME``); the other templates are copied.
RENDERED: tuple[str, ...] = ("mmpc_config.h", "Makefile", "CMakeLists.txt", "README.md")
MODEL_FILES: tuple[str, ...] = ("mmpc_model.c", "mmpc_model.h")  # CasADi-generated
CFLAGS: tuple[str, ...] = ("-std=c99", "-O3", "-Wall", "-fPIC")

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
}


def sources(route: Route) -> tuple[str, ...]:
    """The C sources of the solver library with this route (the example adds ``example_main.c``)."""
    return ("mmpc_solver.c", route.source, "mmpc_model.c")


def copied_templates(route: Route) -> tuple[str, ...]:
    """The templates copied unchanged into a folder with this route."""
    return ("mmpc_solver.h", "mmpc_internal.h", "mmpc_solver.c", route.source, EXAMPLE_SOURCE)


def folder_files(route: Route) -> tuple[str, ...]:
    """Every file :func:`~mecanum_mpc.codegen.generate` writes for this route, sorted."""
    return tuple(sorted({*copied_templates(route), *RENDERED, *MODEL_FILES, MANIFEST_NAME}))


def owned_files() -> tuple[str, ...]:
    """Every name generate or build may have written into a folder (any route): what ``overwrite`` replaces."""
    names: set[str] = {LIBRARY_NAME, EXAMPLE_NAME}
    for route in ROUTES.values():
        names.update(folder_files(route))
        names.update(object_name(src) for src in (*sources(route), EXAMPLE_SOURCE))
    return tuple(sorted(names))


def object_name(source: str) -> str:
    return source[: -len(".c")] + ".o"


def link_flags(route: Route, libdir: str) -> tuple[list[str], list[str]]:
    """The QP library's linker arguments, ``(libraries, flags)``, for a library folder ``libdir``.

    ``libdir`` is a path (:func:`~mecanum_mpc.codegen.build`, the manifest) or a make variable (the Makefile).
    A static library is linked by its file; shared ones by name, with an rpath to their folder.
    """
    if route.static:
        libs = [f"{libdir}/{name}" for name in route.library_files]
        flags = []
    else:
        libs = [f"-L{libdir}", *(f"-l{name}" for name in route.libraries)]
        flags = [f"-Wl,-rpath,{libdir}"]
    return [*libs, "-lm"], [*flags, "-Wl,-z,now"]


def casadi_paths(qp_solver: str | None = None) -> dict[str, Path]:
    """Where the casadi wheel keeps the QP solvers' headers and libraries (from ``casadi.__file__``).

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
        for path in (*(include / h for h in route.headers), *(root / f for f in route.library_files)):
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
