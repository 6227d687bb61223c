"""Small shared helpers: one validation rule for numbers and one for string choices (each with an error naming
the value and what was expected), the CPU model and package versions for reports, files written whole or not at
all, a progress bar for long work."""

from __future__ import annotations

import enum
import math
import numbers
import os
import platform
import sys
import tempfile
import tomllib
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar, TypeVar, cast

import numpy as np

if TYPE_CHECKING:
    from typing_extensions import Buffer

__all__ = [
    "Choice",
    "real",
    "positive",
    "nonnegative",
    "integer",
    "atomic_write",
    "cpu_model",
    "package_versions",
    "current_umask",
    "read_toml",
    "ProgressBar",
    "bind",
    "all_finite",
    "all_within",
]

_C = TypeVar("_C", bound="Choice")


class Choice(str, enum.Enum):
    """A string option. ``class Mode(Choice, option="mode")``; ``Mode.parse("x")`` accepts a member or its
    value and otherwise raises ``ValueError("mode='x' is not one of: ...")``."""

    _option: ClassVar[str]  # the option's name in error messages, set by __init_subclass__

    def __init_subclass__(cls, option: str = "value", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._option = option

    @classmethod
    def parse(cls: type[_C], value: Any) -> _C:
        try:
            return cls(value)
        except ValueError:
            valid = ", ".join(m.value for m in cls)
            raise ValueError(f"{cls._option}={value!r} is not one of: {valid}") from None


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def real(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    allow_inf: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a float, checked: a real number (not a bool), finite unless ``allow_inf``, within the bounds.

    ``low``/``high`` bound the value (``low_open``/``high_open``: strictly). The ValueError names the
    value and what was expected, e.g. ``"dt=-1.0 must be positive and finite (s)"``.
    """
    suffix = f" ({unit})" if unit else ""
    if not _is_real(value):
        raise ValueError(f"{name}={value!r} must be a real number{suffix}")
    v = float(value)
    ok = not math.isnan(v) and (allow_inf or math.isfinite(v))
    if low is not None:
        ok = ok and (v > low if low_open else v >= low)
    if high is not None:
        ok = ok and (v < high if high_open else v <= high)
    if not ok:
        raise ValueError(f"{name}={value!r} must be {_describe(low, high, low_open, high_open, allow_inf)}{suffix}")
    return v


def _describe(low: float | None, high: float | None, low_open: bool, high_open: bool, allow_inf: bool) -> str:
    finite = "" if allow_inf else " and finite"
    if high is None:
        if low is None:
            return "finite" if not allow_inf else "a number"
        if low == 0:
            return ("positive" if low_open else "non-negative") + finite
        return f"{'>' if low_open else '>='} {low:g}{finite}"
    if low is None:
        return f"{'<' if high_open else '<='} {high:g}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def positive(value: Any, name: str, unit: str = "") -> float:
    """A positive, finite real number (see :func:`real`)."""
    return real(value, name, low=0.0, low_open=True, unit=unit)


def nonnegative(value: Any, name: str, unit: str = "") -> float:
    """A non-negative, finite real number (see :func:`real`)."""
    return real(value, name, low=0.0, unit=unit)


def integer(value: Any, name: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (an integral number, not a bool), within ``[minimum, maximum]``."""
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}={value!r} must be an integer" + (f" >= {minimum}" if minimum is not None else ""))
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        bounds = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name}={value!r} must be an integer {bounds}")
    return v


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo, else the platform module)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: The packages whose versions a run's record carries.
REPORTED_PACKAGES: tuple[str, ...] = ("mecanum_mpc", "casadi", "numpy", "osqp")


def package_versions(names: tuple[str, ...] = REPORTED_PACKAGES) -> dict[str, str | None]:
    """The installed version of each package (None when it is not installed)."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


class ProgressBar:
    """A progress callback ``(done, total)`` that draws a tqdm bar on stderr.

    The bar appears only once the work has taken ``delay`` s, and never when ``disable`` is true or stderr is
    not a terminal; it closes itself when ``done`` reaches ``total`` (or at the end of a ``with`` block). Library
    functions take such a callback (``progress=``) and never draw one themselves.
    """

    def __init__(self, desc: str = "", unit: str = "step", delay: float = 2.0, disable: bool = False) -> None:
        from tqdm import tqdm

        # disable=None: tqdm turns itself off when its file is not a terminal
        self._bar = tqdm(desc=desc or None, unit=unit, delay=delay, disable=True if disable else None,
                         file=sys.stderr, dynamic_ncols=True)

    @property
    def shown(self) -> bool:
        """Whether the bar draws at all (stderr is a terminal and it is not disabled)."""
        return not self._bar.disable

    def __call__(self, done: int, total: int) -> None:
        if self._bar.total != total:
            self._bar.total = total
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        """End the bar (idempotent)."""
        self._bar.close()

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None]) -> Path:
    """Create ``path`` whole or not at all: ``write(tmp)`` fills a temporary file in the same folder, which then
    replaces ``path`` (with the permissions a plain ``open`` would give). Returns ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp's 0600 is for the temporary name only
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_toml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The tables of a TOML file; ValueError naming ``what`` and the file when it is missing, unreadable or not
    valid TOML."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{what} {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {str(path)!r} cannot be read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {str(path)!r} is not valid TOML: {exc}") from None


def current_umask() -> int:
    """The process's file-creation mask (files written via a temporary name get ``0o666 & ~umask``)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def bind(function: Any, args: list[np.ndarray], results: list[np.ndarray]) -> Any:
    """A zero-copy evaluator of ``function`` reading ``args`` and writing ``results``.

    Returns ``(buffer, evaluate)``; ``evaluate()`` runs the function on the arrays' current contents. The
    arrays must stay alive (and keep their memory) as long as the evaluator is used.
    """
    buf, evaluate = function.buffer()
    for i, a in enumerate(args):
        if a.size != function.nnz_in(i) or a.dtype != np.float64 or not a.flags.c_contiguous:
            raise RuntimeError(f"argument {i} of {function.name()} does not match its {function.nnz_in(i)} nonzeros")
        # numpy's stub declares ndarray.__buffer__ only for Python >= 3.12
        buf.set_arg(i, memoryview(cast("Buffer", a)))
    for i, r in enumerate(results):
        if r.size != function.nnz_out(i) or r.dtype != np.float64 or not r.flags.c_contiguous:
            raise RuntimeError(f"result {i} of {function.name()} does not match its {function.nnz_out(i)} nonzeros")
        buf.set_res(i, memoryview(cast("Buffer", r)))
    return buf, evaluate


def all_finite(a: np.ndarray) -> bool:
    """Whether every entry of the small 1-D float array ``a`` is finite: ``np.isfinite(a).all()`` on Python floats
    (a numpy reduction's call costs several times a control step's own arithmetic on a few entries)."""
    return all(map(math.isfinite, a.tolist()))


def all_within(a: np.ndarray, bound: float) -> bool:
    """Whether every entry of the small 1-D float array ``a`` lies in [-bound, bound] (a NaN does not):
    ``a.max() <= bound and a.min() >= -bound`` on Python floats."""
    v = a.tolist()
    # max and min may pass over a NaN; the sum does not
    return max(v) <= bound and min(v) >= -bound and not math.isnan(sum(v))
