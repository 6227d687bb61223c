"""Robot parameters from a run log: :func:`identify` (multiple shooting on the CasADi model, with standard errors
and identifiability checks), its :class:`IdentificationResult`, and an excitation to log (docs/identification.md)."""

from .checks import FITTABLE
from .excitation import OpenLoop, excitation
from .fit import identify
from .result import IdentificationResult

__all__ = ["identify", "IdentificationResult", "FITTABLE", "excitation", "OpenLoop"]
