"""The tracking NMPC: the optimal control problem (:mod:`.ocp`), its layout and expressions (:mod:`.problem`), the
NLP backends (:mod:`.nlp`), the real-time iteration and its QP routes (:mod:`.rti`, :mod:`.qp`), the disturbance
observer (:mod:`.observer`), the parameter estimator (:mod:`.estimator`) and the controller (:mod:`.controller`).
docs/nmpc.md explains how they fit."""

from .controller import NMPC, Plan, QPSolverName, SolverName
from .estimator import Adaptive, ParameterEstimator
from .observer import DEFAULT_OBSERVER_GAIN
from .ocp import DEFAULT_Q, DEFAULT_R, InputReference, TrackingOCP, anchor_reference, preview_grid

__all__ = [
    "TrackingOCP",
    "InputReference",
    "DEFAULT_OBSERVER_GAIN",
    "NMPC",
    "SolverName",
    "QPSolverName",
    "Plan",
    "anchor_reference",
    "preview_grid",
    "DEFAULT_Q",
    "DEFAULT_R",
    "ParameterEstimator",
    "Adaptive",
]
