"""How big a run is before it runs: its samples, control steps and the memory its record takes, checked against
the step cap and the memory available, so that a run too large for the machine is refused before anything is
allocated."""

from __future__ import annotations

import dataclasses
import math
import os
import resource

from ._util import integer, positive

__all__ = ["RunSize", "run_size", "memory_limit", "check_run_size", "MAX_STEPS", "MEMORY_SHARE",
           "DEFAULT_MEMORY_LIMIT"]

#: The most control steps one run may have: 10 million, 14 h of the PI at 200 Hz or 139 h of the MPC at 20 Hz.
MAX_STEPS = 10_000_000
#: The share of the available memory a run's record may take (the rest is for the work done with it: metrics,
#: logs, figures).
MEMORY_SHARE = 0.5
#: The memory limit where the available memory cannot be read (no /proc/meminfo): 4 GiB.
DEFAULT_MEMORY_LIMIT = 4 * 2**30
# Bytes per recorded sample (t, x, reference, wheel speeds; the reference's samples while they are made) and per
# control step (t, u, applied u, wheel speeds, measured x, step time, reference, its samples; the step record).
_SAMPLE_BYTES = 8 * (1 + 6 + 6 + 4 + 18)
_STEP_BYTES = 8 * (1 + 4 + 4 + 4 + 6 + 1 + 6 + 18) + (1 + 8 + 8 + 1 + 1 + 4)


def _multiple(value: float, base: float, what: str) -> int:
    ratio = value / base
    k = int(round(ratio))
    if k < 0 or abs(ratio - k) > 1e-6 * max(1.0, ratio):
        raise ValueError(f"{what}={value!r} s must be an integer multiple of the control period {base!r} s")
    return k


@dataclasses.dataclass(frozen=True)
class RunSize:
    """What a run's record holds: ``samples`` recorded states (n + 1), ``steps`` control steps (m), ``nbytes``; the
    run's ``duration`` and ``control_dt`` (s)."""

    samples: int
    steps: int
    nbytes: int
    duration: float
    control_dt: float


def run_size(duration: float, dt: float, control_dt: float, horizon: int = 0, keep_predictions: bool = False) -> RunSize:
    """The size of the record :func:`simulate` allocates for a run, computed without allocating it.

    ``duration``, ``dt`` (recording) and ``control_dt`` in s, checked as :func:`simulate` checks them;
    ``horizon``: the prediction's intervals N when ``keep_predictions`` keeps an (N + 1, 6) plan a step.
    """
    duration = positive(duration, "duration", "s")
    dt = positive(dt, "dt", "s")
    control_dt = positive(control_dt, "controller.dt", "s")
    ratio = _multiple(dt, control_dt, "dt")
    if ratio < 1:
        raise ValueError(f"dt={dt!r} s must be at least the control period {control_dt!r} s")
    n = int(math.floor(duration / dt + 1e-9))
    m = n * ratio
    per_step = _STEP_BYTES + (8 * 6 * (horizon + 1) if keep_predictions and horizon else 0)
    return RunSize(n + 1, m, (n + 1) * _SAMPLE_BYTES + m * per_step, duration, control_dt)


def memory_limit() -> int:
    """The bytes a run's record may take: :data:`MEMORY_SHARE` of the memory available now (``MemAvailable`` of
    /proc/meminfo, and no more than the process's address-space limit leaves), else :data:`DEFAULT_MEMORY_LIMIT`."""
    available = _proc_bytes("/proc/meminfo", "MemAvailable")
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        left = soft - (_proc_bytes("/proc/self/status", "VmSize") or 0)
        available = left if available is None else min(available, left)
    return DEFAULT_MEMORY_LIMIT if available is None else max(0, int(MEMORY_SHARE * available))


def _proc_bytes(path: str, field: str) -> int | None:
    """A "field: N kB" line of a /proc file, in bytes; None when it cannot be read."""
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _gib(nbytes: float) -> str:
    return f"{nbytes / 2**30:.3g} GiB"


def check_run_size(*sizes: RunSize, max_steps: int = MAX_STEPS, max_memory: int | None = None) -> None:
    """Refuse runs that cannot be done: ValueError naming the size and the limit when a run has more than
    ``max_steps`` control steps, or the runs' records together need more than ``max_memory`` bytes (default:
    :func:`memory_limit`). Nothing is allocated."""
    max_steps = integer(max_steps, "max_steps", 1)
    for size in sizes:
        if size.steps > max_steps:
            raise ValueError(f"a run of {size.duration:g} s at a control period of {size.control_dt:g} s has "
                             f"{size.steps:.3g} control steps, more than the cap of {max_steps:.3g}: shorten it or "
                             "lengthen the control period")
    limit = memory_limit() if max_memory is None else max_memory
    total = sum(size.nbytes for size in sizes)
    if total > limit:
        what = "the run's record needs" if len(sizes) == 1 else "the runs' records need"
        source = "the given limit" if max_memory is not None else f"{MEMORY_SHARE:.0%} of the memory available to this process"
        raise ValueError(f"{what} {_gib(total)} ({sum(s.steps for s in sizes):.3g} control steps), more than "
                         f"{_gib(limit)} ({source}): shorten the run or lengthen the control period")
