"""What every command of the command line shares: one-line usage errors, argument types, safe output files."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NoReturn

from .._util import ProgressBar, atomic_write

__all__ = [
    "UsageError",
    "RunFailed",
    "EXIT_USAGE",
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "Parser",
    "positive_float",
    "horizon",
    "nonnegative_float",
    "real_number",
    "nonnegative_count",
    "count",
    "generated_solver",
    "check_output",
    "check_size",
    "check_horizon",
    "check_grid",
    "generated_bytes",
    "Outputs",
    "write_json",
    "load_params",
    "progress_bar",
    "Progress",
]

#: Exit statuses: bad input; a controller that failed every control step (nothing written); interrupted (Ctrl-C).
EXIT_USAGE, EXIT_FAILED, EXIT_INTERRUPTED = 2, 3, 130
#: stdout closed by its reader (``| head``): everything else was written; the status Python's documentation suggests
EXIT_BROKEN_PIPE = 1

logger = logging.getLogger("mecanum_mpc.cli")


class UsageError(Exception):
    """Bad input: reported in one line, exit status 2."""


class RunFailed(Exception):
    """The work ran but produced nothing worth writing (a controller failed every step): one line, exit status 3."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit status 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


# -- argument types -------------------------------------------------------------------------------
def real_number(name: str, *, positive: bool, what: str) -> Any:
    """An argparse type: a finite number, > 0 (``positive``) or >= 0, the error naming the option and ``what`` it
    must be ("a positive number of seconds", ...)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be {what}")
        return value

    return parse


def positive_float(name: str) -> Any:
    """An argparse type: a positive, finite number of seconds, the error naming the option."""
    return real_number(name, positive=True, what="a positive number of seconds")


def count(name: str, minimum: int = 1, what: str = "an integer >= 1") -> Any:
    """An argparse type: an integer >= ``minimum``, the error naming the option and ``what`` it must be."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be {what}")
        return value

    return parse


#: An argparse type: the MPC horizon, an integer >= 1.
horizon = count("horizon")


def nonnegative_float(name: str) -> Any:
    """An argparse type: a finite number of seconds >= 0 (0: none), the error naming the option."""
    return real_number(name, positive=False, what="a number of seconds >= 0 (0: none)")


def nonnegative_count(name: str) -> Any:
    """An argparse type: an integer >= 0 (0: none), the error naming the option."""
    return count(name, 0, "an integer >= 0 (0: none)")


def generated_solver(path: Path, horizon: int | None = None, dt: float | None = None,
                     option: str = "--solver") -> dict[str, Any]:
    """The manifest of the generated and built solver in ``path`` (given as ``option`` codegen:PATH). UsageError
    saying which command makes one when there is none, and naming both values when ``horizon`` or ``dt`` (s)
    differ from the compiled ones."""
    from ..codegen import LIBRARY_NAME, MANIFEST_NAME
    from ..codegen.layout import read_manifest

    solver = f"{option} codegen:{str(path)}"
    make = f"mecanum-mpc codegen --out {str(path)} --build"
    if not path.is_dir():
        raise UsageError(f"{solver}: {str(path)!r} is not a directory ({make} makes one)")
    if not (path / MANIFEST_NAME).is_file():
        raise UsageError(f"{solver}: {str(path)!r} holds no generated solver ({make} makes one)")
    if not (path / LIBRARY_NAME).is_file():
        raise UsageError(f"{solver}: the solver in {str(path)!r} is not built ({make} --overwrite builds it)")
    manifest = read_manifest(path)
    compiled = {"horizon": int(manifest["horizon"]), "dt": float(manifest["dt"])}
    for name, value in (("horizon", horizon), ("dt", dt)):
        if value is not None and not math.isclose(value, compiled[name], rel_tol=1e-12, abs_tol=0.0):
            raise UsageError(f"--{name} {value:g}: {solver} was generated with {name} {compiled[name]:g} and runs "
                             f"only that (mecanum-mpc codegen --out DIR --{name} {value:g} --build makes another)")
    return manifest


# -- sizes ----------------------------------------------------------------------------------------
#: Memory the Python MPC takes per stage of its horizon once built, bytes: the larger of the measured growths of
#: the process (ipopt 0.52 MB a stage, rti 0.17 MB, N = 100 to 400), rounded up.
MPC_BYTES_PER_STAGE = 600_000
#: Memory ``mmpc_create`` of a generated solver allocates, bytes, as a function of the horizon N: the "daqp"
#: route's least-distance problem grows with N^2 (0.30, 1.1, 2.6 and 10 MB at N = 10, 20, 40, 80), the "hpipm"
#: route's with N (0.14 to 0.99 MB); these bound the measured figures from above.
GENERATED_BYTES = {"daqp": (3000.0, 20_000.0), "hpipm": (0.0, 16_000.0)}  # (per N^2, per N)
_BASE_BYTES = 2**20


def generated_bytes(horizon: int, route: str = "daqp") -> float:
    """The memory a generated solver of horizon ``horizon`` allocates when created (an upper estimate), bytes."""
    square, linear = GENERATED_BYTES.get(route, GENERATED_BYTES["daqp"])
    return square * horizon**2 + linear * horizon + _BASE_BYTES


def check_size(label: str, nbytes: float, fix: str) -> None:
    """Refuse (one line, before anything is built) work whose memory ``nbytes`` exceeds the share of the memory
    available that a run may take (:func:`mecanum_mpc.sim.memory_limit`); ``label`` names what the user gave,
    ``fix`` says what to change."""
    from ..sim import MEMORY_SHARE, memory_limit

    limit = memory_limit()
    if nbytes > limit:
        raise UsageError(f"{label} needs about {nbytes / 2**30:.3g} GiB, more than {limit / 2**30:.3g} GiB "
                         f"({MEMORY_SHARE:.0%} of the memory available to this process): {fix}")


#: The longest Python MPC horizon, stages, whatever the memory: building one takes minutes beyond (20 s at 400).
MAX_HORIZON = 5000


def check_horizon(horizon: int, option: str = "--horizon") -> None:
    """Refuse a Python MPC horizon the machine cannot hold (see :data:`MPC_BYTES_PER_STAGE`) or longer than
    :data:`MAX_HORIZON`."""
    fix = "shorten the horizon (a longer period --dt previews as far with fewer stages)"
    check_size(f"{option} {horizon}: the MPC", horizon * MPC_BYTES_PER_STAGE + _BASE_BYTES, fix)
    if horizon > MAX_HORIZON:
        raise UsageError(f"{option} {horizon}: the MPC has more than the cap of {MAX_HORIZON} stages: {fix}")


#: The most grid points of a path's timing (`plan --grid`): its work grows with the grid (about 10 ms a point,
#: 40 s at 4000).
MAX_GRID = 10_000


def check_grid(grid: int, option: str = "--grid", cap: int = MAX_GRID) -> None:
    """Refuse a grid larger than ``cap`` points before any work (one line naming the value and the cap)."""
    if grid > cap:
        raise UsageError(f"{option} {grid} is more than the cap of {cap} grid points: the timing's work grows with "
                         "the grid (default 200)")


# -- output files ---------------------------------------------------------------------------------
def check_output(path: Path | None, what: str) -> None:
    """Refuse an output path that cannot be written, before any work is done (``what``: the option's name): a
    file is created in its folder and removed again, so that a folder nothing can be written in (``/proc``, a
    read-only mount) is found now, under the user's path, and not after the run under a temporary name."""
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UsageError(f"--{what} {str(path)!r} is a directory, expected a file path")
    if not parent.is_dir():
        raise UsageError(f"--{what} {str(path)!r}: directory {str(parent)!r} does not exist")
    try:
        fd, probe = tempfile.mkstemp(prefix=".tmp-", dir=parent)
    except OSError as exc:
        raise UsageError(f"--{what} {str(path)!r}: cannot write in directory {str(parent)!r} "
                         f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


class Outputs:
    """The files one command writes, declared before its work and put in place together at its end.

    :meth:`add` checks a path at once (writable, not a folder, not the path of another output or of an input)
    and holds a temporary file beside it; the command writes each output to :meth:`staged` (whose name ends with
    the output's own, so its suffix picks the format), and :meth:`commit` renames them all into place in one
    block Ctrl-C does not cut short. Leaving the ``with`` block removes whatever was not committed: a refused,
    failed or interrupted command leaves every folder as it was."""

    def __init__(self) -> None:
        self._given: dict[Path, str] = {}  # resolved path -> how the user named it
        self._staged: dict[Path, Path] = {}  # given path -> its temporary
        self._inputs: dict[Path, str] = {}

    def __enter__(self) -> "Outputs":
        return self

    def __exit__(self, *exc: object) -> None:
        self.discard()

    def inputs(self, **named: Path | str | None) -> None:
        """Files the command reads (``option=path``): no output may replace one."""
        for option, path in named.items():
            if path is not None and Path(path).is_file():
                self._inputs[_key(Path(path))] = f"--{option.replace('_', '-')} {str(path)!r}"

    def add(self, option: str, path: Path | None, what: str | None = None) -> Path | None:
        """Declare the output of ``--option path`` (``what``: how to name it in a message, when the file is not
        the path itself); returns ``path``."""
        if path is None:
            return None
        label = what or f"--{option} {str(path)!r}"
        key = _key(path)
        for taken in (self._given, self._inputs):
            if key in taken:
                raise UsageError(f"{label} and {taken[key]} are the same file: give each its own path")
        check_output(path, option)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=f"-{path.name}", dir=path.parent if str(path.parent) else ".")
        os.close(fd)
        self._given[key] = label
        self._staged[path] = Path(tmp)
        return path

    def staged(self, path: Path) -> Path:
        """Where to write the output declared as ``path``."""
        return self._staged[path]

    def commit(self) -> None:
        """Put every output in place (permissions as a plain ``open`` gives them)."""
        from .._util import current_umask
        from ._interrupt import deferred

        mode = 0o666 & ~current_umask()
        with deferred():
            for path, tmp in list(self._staged.items()):
                os.chmod(tmp, mode)
                os.replace(tmp, path)
                del self._staged[path]

    def discard(self) -> None:
        """Remove every temporary not committed."""
        for tmp in self._staged.values():
            tmp.unlink(missing_ok=True)
        self._staged.clear()


def _key(path: Path) -> Path:
    return Path(os.path.realpath(path))


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON through a temporary file in the same folder: never a half-written file."""
    def dump(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, default=str)
            fh.write("\n")

    atomic_write(path, dump)


def load_params(path: Path | None) -> Any:
    """The robot parameters of ``--params`` (default: the reference robot)."""
    from ..params import RobotParams

    return RobotParams() if path is None else RobotParams.from_toml(path)


class Progress(ProgressBar):
    """A progress callback ``(done, total)``: a bar on stderr for work that takes more than 2 s when stderr is a
    terminal (none with ``--quiet``); where no bar is drawn, a log line (shown with ``--verbose``) every tenth of
    the work and at least every :attr:`LOG_EVERY` s."""

    LOG_EVERY = 10.0

    def __init__(self, args: argparse.Namespace, desc: str, unit: str = "step") -> None:
        super().__init__(desc, unit=unit, disable=bool(getattr(args, "quiet", False)))
        self._desc, self._unit = desc, unit
        self._tenth = 0
        self._logged = time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        super().__call__(done, total)
        if self.shown or not logger.isEnabledFor(logging.INFO):
            return
        tenth = 10 * done // max(total, 1)
        if tenth > self._tenth or time.monotonic() - self._logged >= self.LOG_EVERY:
            self._tenth, self._logged = tenth, time.monotonic()
            logger.info("%s: %d of %d %ss (%.0f%%)", self._desc, done, total, self._unit, 100.0 * done / max(total, 1))


def progress_bar(args: argparse.Namespace, desc: str, unit: str = "step") -> Progress:
    """The progress callback of long work (see :class:`Progress`)."""
    return Progress(args, desc, unit)
