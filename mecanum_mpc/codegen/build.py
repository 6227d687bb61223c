"""Offline build of a generated solver: find the C compiler (the target's), compile the route's sources side by
side, link the shared library and the example, from the folder's own files alone (its ``qp/`` copy of the QP
library). The compiler and linker arguments come from :mod:`.layout`, which the generated Makefile and
CMakeLists.txt are written from as well."""

from __future__ import annotations

import dataclasses
import logging
import os
import shlex
import shutil
import subprocess
import time
from pathlib import Path
from typing import Sequence

from .layout import (
    CFLAGS,
    EXAMPLE_NAME,
    EXAMPLE_SOURCE,
    LIBRARY_NAME,
    QP_INCLUDE,
    ROUTES,
    SHARED_FLAGS,
    TARGET_SPECS,
    QPRoute,
    Target,
    link_flags,
    object_name,
    read_manifest,
    sources,
)

__all__ = ["BuildResult", "build"]

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class BuildResult:
    """What :func:`build` produced.

    Attributes
    ----------
    out_dir : Path
    library : Path
        The shared library (``libmmpc.so``).
    example : Path
        The closed-loop example executable.
    build_time_s : float
        Wall time of the compilation, s.
    commands : tuple of str
        The compiler command lines.
    warnings : str
        The compiler's diagnostics (empty for a clean build).
    """

    out_dir: Path
    library: Path
    example: Path
    build_time_s: float
    commands: tuple[str, ...]
    warnings: str = ""

    def __str__(self) -> str:
        return f"{self.library} and {self.example} in {self.build_time_s:.1f} s"


def _compiler(cc: str | None, target: Target) -> str:
    if cc:
        candidates = [cc]
    elif target is Target.NATIVE:
        candidates = [os.environ.get("CC") or "", "cc", "gcc", "clang"]
    else:  # a cross build: $CC is most likely the machine's own compiler
        candidates = [TARGET_SPECS[target].cc]
    for name in candidates:
        if name:
            found = shutil.which(name)
            if found:
                return found
    hint = "install gcc" if target is Target.NATIVE else f"install the cross compiler for {target.value}"
    raise ValueError(f"no C compiler found for target={target.value!r} (tried {', '.join(c for c in candidates if c)}"
                     f"): {hint} or pass cc=")


def build(
    out_dir: str | os.PathLike[str],
    *,
    cc: str | None = None,
    extra_cflags: Sequence[str] = (),
    timeout_s: float = 600.0,
) -> BuildResult:
    """Compile a generated solver: the shared library and the example, offline, into ``out_dir``.

    Parameters
    ----------
    out_dir : str or path-like
        A directory written by :func:`generate`.
    cc : str, optional
        The C compiler (default: the folder's target's, ``aarch64-linux-gnu-gcc`` for "aarch64-linux-gnu"; for
        "native" ``$CC``, then cc, gcc, clang).
    extra_cflags : sequence of str
        Added after the default flags ``-std=c99 -O3 -Wall -fPIC`` (e.g. ``("-Werror",)`` or
        ``("-march=native",)``).
    timeout_s : float
        Per compiler call, s.

    Returns
    -------
    BuildResult

    Raises
    ------
    ValueError
        No generated solver in ``out_dir``, no compiler, or a failed compilation (with the tail of the
        compiler's output).
    """
    out = Path(out_dir)
    manifest = read_manifest(out)
    try:
        qp_solver = QPRoute.parse(manifest.get("qp_solver"))
    except ValueError as exc:
        raise ValueError(f"{str(out)!r}: manifest {exc}") from None
    route = ROUTES[qp_solver]
    try:
        target = Target.parse(manifest.get("target", Target.NATIVE.value))
    except ValueError as exc:
        raise ValueError(f"{str(out)!r}: manifest {exc}") from None
    if not (out / QP_INCLUDE).is_dir():
        raise ValueError(f"{str(out)!r} has no {QP_INCLUDE}/ (the folder's copy of the QP library): it was written "
                         "by an older mecanum_mpc, generate it again")
    compiler = _compiler(cc, target)
    estimator = manifest.get("estimator") is not None
    cflags = [*CFLAGS, *extra_cflags, "-pipe", "-I.", f"-I{QP_INCLUDE}"]
    libs, flags = link_flags(route)
    ldflags = [*flags, *libs]
    library_objects = [object_name(src) for src in sources(route, estimator)]
    example_object = object_name(EXAMPLE_SOURCE)
    start = time.perf_counter()
    compile_cmds = [[compiler, *cflags, "-c", src, "-o", object_name(src)]
                    for src in (*sources(route, estimator), EXAMPLE_SOURCE)]
    # linked under a temporary name and renamed when complete: an interrupted link never leaves a truncated file
    staged = {LIBRARY_NAME: f".{LIBRARY_NAME}.linking", EXAMPLE_NAME: f".{EXAMPLE_NAME}.linking"}
    link_cmds = [
        [compiler, *cflags, *SHARED_FLAGS, "-o", staged[LIBRARY_NAME], *library_objects, *ldflags],
        [compiler, *cflags, "-o", staged[EXAMPLE_NAME], example_object, *library_objects, *ldflags],
    ]
    diagnostics: list[str] = []
    env = {**os.environ, "LC_ALL": "C"}

    def run_all(cmds: list[list[str]]) -> None:
        procs = []
        for cmd in cmds:  # the compilations are independent: run them side by side
            procs.append((cmd, subprocess.Popen(cmd, cwd=out, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                text=True, env=env)))
        failed = None
        for cmd, proc in procs:
            try:
                output, _ = proc.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                output, _ = proc.communicate()
                output += f"\n(timed out after {timeout_s} s)"
                proc.returncode = proc.returncode or -1
            if output.strip():
                diagnostics.append(output.strip())
            if proc.returncode != 0 and failed is None:
                failed = (cmd, output, proc.returncode)
        if failed is not None:
            cmd, output, status = failed
            lines = output.strip().splitlines()
            # the first line says what went wrong (the command line prints only that one): the compiler's first error
            first = next((line.strip() for line in lines if "error" in line.lower()), lines[-1].strip() if lines else
                         f"{cmd[0]} exited with status {status}")
            tail = "\n".join(lines[-25:])
            raise ValueError(f"compiling the generated solver in {str(out)!r} failed: {first}\n$ {shlex.join(cmd)}\n"
                             f"{tail}")

    try:
        run_all(compile_cmds)
        run_all(link_cmds)
        for final, temporary in staged.items():
            os.replace(out / temporary, out / final)
    except OSError as exc:
        raise ValueError(f"cannot run the C compiler {compiler!r}: {exc}") from None
    finally:
        for name in (*library_objects, example_object, *staged.values()):
            (out / name).unlink(missing_ok=True)
    elapsed = time.perf_counter() - start
    warnings = "\n".join(diagnostics)
    if warnings:
        logger.warning("the C compiler reported:\n%s", warnings)
    logger.info("built %s in %.2f s", out / LIBRARY_NAME, elapsed)
    return BuildResult(
        out_dir=out,
        library=out / LIBRARY_NAME,
        example=out / EXAMPLE_NAME,
        build_time_s=elapsed,
        commands=tuple(shlex.join(c) for c in (*compile_cmds, *link_cmds)),
        warnings=warnings,
    )


