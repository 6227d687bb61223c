"""Reference trajectories for tracking: pose, velocity and acceleration at any time t (line, circle, lemniscate,
square, waypoint splines, CSV files), and the time-optimal timing of a geometric path (:func:`time_optimal`).

A :class:`Trajectory` composes a *path* (X(t), Y(t) in the global frame, with analytic derivatives up to the
jerk) with a *heading* (theta(t)): a fixed angle, the path's tangent, or a given function with its derivatives.
:meth:`Trajectory.sample` returns a :class:`ReferenceSample` whose :attr:`~ReferenceSample.state` is the MPC's
reference state ``[X, Y, theta, vx, vy, omega]`` (velocities in the reference's own heading frame).

Every trajectory is defined for all t. ``line``, ``circle`` and ``lemniscate`` have no last time (the circle and
the lemniscate repeat with their period). Finite trajectories (``square``, ``waypoints``, ``s_curve``, CSV files,
``time_optimal``'s timed paths) hold their first pose at rest before their first time and their last pose at rest
beyond their last time.

Headings are continuous (unwrapped) wherever this module can make them so: analytically for the circle, the
square and given headings, and for tangent headings of finite or periodic paths by tracking the branch of
``atan2`` on a fine grid. Only a tangent heading of an infinite, non-periodic path (none of the builders here)
is wrapped into (-pi, pi]. Consumers should still compare headings through a wrapped difference.
"""

from .base import HeadingFunction, PathFunction, ReferenceSample, Trajectory
from .csvfile import from_csv, read_path_csv, to_csv
from .paths import PathGeometry, path_geometry, rounded_polyline
from .shapes import TRAJECTORY_NAMES, circle, get, lemniscate, line, s_curve, square, waypoints
from .timing import Limit, TimedPath, TimingProfile, time_optimal

__all__ = [
    "ReferenceSample",
    "Trajectory",
    "PathFunction",
    "HeadingFunction",
    "TRAJECTORY_NAMES",
    "line",
    "circle",
    "lemniscate",
    "square",
    "waypoints",
    "s_curve",
    "from_csv",
    "to_csv",
    "read_path_csv",
    "get",
    "time_optimal",
    "TimedPath",
    "TimingProfile",
    "Limit",
    "PathGeometry",
    "path_geometry",
    "rounded_polyline",
]
