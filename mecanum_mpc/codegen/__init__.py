"""C code of the NMPC's real-time iteration: generate it, build it offline, load it back as a controller.

:func:`generate` writes a self-contained C99 solver for one :class:`~mecanum_mpc.control.nmpc.TrackingOCP`
into a directory; :func:`build` compiles it (a shared library and a closed-loop example) with the system C
compiler; :func:`load` returns a :class:`CompiledNMPC`, a :class:`~mecanum_mpc.control.base.Controller`
backed by the library through ctypes, usable anywhere an ``NMPC`` is; with ``generate(..., estimator=EKF(...))``
the folder holds the EKF in C as well, and :func:`load_estimator` returns it as a :class:`CompiledEKF`. The C
step is one real-time iteration of the Python ``"rti"`` backend's QP, solved by one of two routes
(:data:`QP_SOLVERS`). docs/codegen.md describes the C API, the files of a generated folder, the QP routes and how to rebuild for another target.
"""

from .build import BuildResult, build
from .generate import DEFAULT_QP_OPTIONS, HPIPM_MODES, PLANT_SUBSTEPS, generate
from .layout import CFLAGS, EXAMPLE_NAME, LIBRARY_NAME, MANIFEST_NAME, QP_SOLVERS, STATUS_TEXT, casadi_paths
from .est_loader import CompiledEKF, load_estimator
from .loader import CompiledNMPC, load
from .preview import DEADLINE_FRACTION, PREVIEW_ITERATIONS, preview_budget, preview_problem

__all__ = [
    "QP_SOLVERS",
    "HPIPM_MODES",
    "DEFAULT_QP_OPTIONS",
    "STATUS_TEXT",
    "BuildResult",
    "CompiledNMPC",
    "CompiledEKF",
    "load_estimator",
    "generate",
    "build",
    "load",
    "casadi_paths",
    "LIBRARY_NAME",
    "EXAMPLE_NAME",
    "MANIFEST_NAME",
    "PLANT_SUBSTEPS",
    "CFLAGS",
    "DEADLINE_FRACTION",
    "PREVIEW_ITERATIONS",
    "preview_problem",
    "preview_budget",
]
