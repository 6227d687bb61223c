"""The real-time set-up a preview gives a generated solver: the default non-uniform grid and the step budget.

``mecanum-mpc codegen --dt DT --preview S`` and the scenario matrix's fast row both build it from here, so that
what the command line generates and what the benchmarks measure is the same solver.
"""

from __future__ import annotations

from typing import Any

from ..control.base import StepBudget
from ..control.nmpc import preview_grid

__all__ = ["DEADLINE_FRACTION", "PREVIEW_ITERATIONS", "preview_problem", "preview_budget"]

#: The step deadline of a preview solver, as a fraction of its control period (the rest of the period is left to
#: the estimator, the plant interface and the scheduler's jitter).
DEADLINE_FRACTION = 0.4

#: The QP iterations a step of a preview solver may take: one held-row solve (or one DAQP iteration), so that
#: each step does one iteration of the held-row active-set method and the next goes on from it. The work of every
#: step is then known ahead, whatever the transient; the deadline stays as a guard.
PREVIEW_ITERATIONS = 1


def preview_problem(dt: float, preview: float) -> dict[str, Any]:
    """The :class:`~mecanum_mpc.control.nmpc.TrackingOCP` keywords of a ``preview``-second look-ahead at the
    control period ``dt`` (s) on the default grid (:func:`~mecanum_mpc.control.nmpc.preview_grid`):
    ``horizon`` (the number of intervals), ``dt`` and ``intervals`` (their lengths, s)."""
    grid = preview_grid(dt, preview)
    return {"horizon": len(grid), "dt": float(dt), "intervals": grid}


def preview_budget(dt: float, **given: Any) -> StepBudget:
    """The step budget of a preview solver at the control period ``dt`` (s): ``given`` (``iterations``,
    ``deadline``; None: none of that kind), with :data:`PREVIEW_ITERATIONS` QP iterations and a deadline of
    :data:`DEADLINE_FRACTION` ``* dt`` where not given."""
    unknown = set(given) - {"iterations", "deadline"}
    if unknown:
        raise ValueError(f"budget keys {sorted(unknown)} are not among: iterations, deadline")
    fields = {"iterations": PREVIEW_ITERATIONS, "deadline": DEADLINE_FRACTION * float(dt), **given}
    return StepBudget(iterations=fields["iterations"], deadline=fields["deadline"])
