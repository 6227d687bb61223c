"""Small shared helpers: string-valued option enums with clear errors, the CPU model for reports, the umask."""

from __future__ import annotations

import enum
import os
import platform
from pathlib import Path
from typing import Any, ClassVar, TypeVar

__all__ = ["Choice", "cpu_model", "current_umask"]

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


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo, else the platform module)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def current_umask() -> int:
    """The process's file-creation mask (files written via a temporary name get ``0o666 & ~umask``)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
