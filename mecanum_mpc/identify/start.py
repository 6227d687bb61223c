"""The fit's starting point: a batch least-squares regression of the velocity dynamics, which cannot fail (any
value it cannot give is the known one)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..model import MecanumModel, ModelVariant
from ..params import NUMERIC_FIELDS, RobotParams

__all__ = ["starting_point"]

#: Consecutive periods summed into one regression row: the rows' noise telescopes to that of the window's ends.
WINDOW = 10
#: The start stays within these factors of the known values.
BOX = (0.1, 10.0)
#: The linear parameters the velocity dynamics are affine in.
_LINEAR = ("1/M", "b/M", "1/I", "beta/I")


def _regressors(model: MecanumModel) -> ca.Function:
    """(x (6), u (4)) -> (f0 (3), Phi (3, 4)): the velocity dynamics ``v' = f0 + Phi theta`` with
    ``theta = [1/M, b/M, 1/I, beta/I]``, from the model's own equations (affine in theta)."""
    x, u, th = ca.SX.sym("x", 6), ca.SX.sym("u", 4), ca.SX.sym("theta", 4)
    fields = dict(zip(NUMERIC_FIELDS, [ca.SX(v) for v in model.params.to_vector()]))
    fields.update(mass=1 / th[0], viscous_friction=th[1] / th[0], inertia=1 / th[2], rotational_friction=th[3] / th[2])
    vdot = model.symbolic_dynamics(x, u, ca.vertcat(*[fields[n] for n in NUMERIC_FIELDS]))[3:6]
    phi = ca.jacobian(vdot, th)
    nominal = ca.DM(_theta(model.params))
    f0 = ca.substitute(vdot - ca.mtimes(phi, th), th, nominal)
    return ca.Function("regressors", [x, u], [f0, ca.densify(ca.substitute(phi, th, nominal))])


def _rows(out: list) -> tuple[np.ndarray, np.ndarray]:
    """f0 (n, 3) and Phi (n, 3, 4) of a mapped evaluation."""
    f0, phi = (np.asarray(a) for a in out)
    return f0.T, phi.reshape(3, 4, -1, order="F").transpose(2, 0, 1)


def _theta(p: RobotParams) -> np.ndarray:
    return np.array([1 / p.mass, p.viscous_friction / p.mass, 1 / p.inertia, p.rotational_friction / p.inertia])


def starting_point(
    y: np.ndarray, u: np.ndarray, h: np.ndarray, known: RobotParams, variant: ModelVariant, fit: tuple[str, ...],
    sigma: np.ndarray,
) -> RobotParams:
    """``known`` with the fitted fields from a batch regression of the measured velocities on the trapezoidal
    rule, rows summed over :data:`WINDOW` periods and scaled by their noise: near the solution, biased a little
    by the noise it treats as exact. A value the regression cannot give (too little excitation, a sign that is
    not physical) is the known one; every value is kept within :data:`BOX` of the known one.

    Parameters
    ----------
    y : ndarray, shape (n, 6)
        Measured states.
    u : ndarray, shape (n, 4)
        Torques held from each row to the next, N m.
    h : ndarray, shape (n - 1,)
        Intervals, s.
    sigma : ndarray, shape (6,)
        Noise of each state column.
    """
    model = MecanumModel(known, variant)
    regressors = _regressors(model).map(y.shape[0] - 1)
    # trapezoid over each interval, the torques of its first row held at both ends
    (f0a, phia), (f0b, phib) = (_rows(regressors(ends.T, u[:-1].T)) for ends in (y[:-1], y[1:]))
    half = h[:, None] / 2.0
    rows_y = y[1:, 3:6] - y[:-1, 3:6] - half * (f0a + f0b)
    rows_phi = half[:, :, None] * (phia + phib)
    m = rows_y.shape[0] // WINDOW
    if m < 1:
        return known
    rows_y = rows_y[: m * WINDOW].reshape(m, WINDOW, 3).sum(axis=1)
    rows_phi = rows_phi[: m * WINDOW].reshape(m, WINDOW, 3, 4).sum(axis=1)
    scale = np.sqrt(2.0) * np.maximum(sigma[3:6], 1e-9 * np.maximum(np.max(np.abs(y[:, 3:6]), axis=0), 1.0))
    theta0 = _theta(known)
    A = (rows_phi * theta0[None, None, :] / scale[None, :, None]).reshape(-1, 4)
    b = (rows_y / scale[None, :]).reshape(-1)
    columns = np.linalg.norm(A, axis=0)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))) or np.any(columns <= 0):
        return known
    rho, *_ = np.linalg.lstsq(A / columns, b, rcond=1e-10)
    theta = theta0 * rho / columns
    values = {"mass": 1 / theta[0], "viscous_friction": theta[1] / theta[0], "inertia": 1 / theta[2],
              "rotational_friction": theta[3] / theta[2]}
    lo, hi = BOX
    start = {}
    for name in fit:
        nominal = float(getattr(known, name))
        value = float(values[name])
        ok = np.isfinite(value) and value > 0 and theta[0 if name in ("mass", "viscous_friction") else 2] > 0
        start[name] = min(max(value, lo * nominal), hi * nominal) if ok else nominal
    return known.replace(**start)
