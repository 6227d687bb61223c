"""The output-error multiple-shooting problem of a sensor log: each segment's state (with the wheel angles)
predicted by the model from the logged torques, every measurement predicted at its own time by the sensors'
measurement models, weighted residuals and their Jacobians (docs/identification.md, "From sensor logs")."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..estimation.models import encoder_model, gyro_model, pose_model
from ..kinematics import inverse_kinematics_matrix
from ..model import MecanumModel
from ..params import NUMERIC_FIELDS
from .sensed import CHANNELS, SensedData

__all__ = ["SensedProblem", "NZ"]

#: The segment state: the robot's (6) and the four wheel angles.
NZ = 10
_POSE_STATES = (0, 1, 2)


def _augment(z: Any) -> Any:
    """The segment state as the estimators' layout (the gyro bias slot empty: the bias is a parameter here)."""
    return ca.vertcat(z[0:6], 0, z[6:10])


class SensedProblem:
    """Weighted residuals of every measurement of every segment, and their Jacobians.

    Segment j starts from a free state ``s_j`` (the pose states fixed at zero when the log has no pose: nothing
    then sees them) and the model, RK4 over each control interval with its torque, predicts its states; a
    measurement taken ``d`` s into an interval is predicted by an RK4 step of d from the interval's start. The
    global unknowns ``g`` are the log-parameters of the fitted fields and, with a gyro, its bias (rad/s).

    Parameters
    ----------
    model : MecanumModel
    data : SensedData
    fit : sequence of str
    p_ref : ndarray, shape (8,)
        The parameter vector at q = 0.
    """

    def __init__(self, model: MecanumModel, data: SensedData, fit: Sequence[str], p_ref: np.ndarray) -> None:
        self.data = data
        self.fit = tuple(fit)
        self.index = [NUMERIC_FIELDS.index(name) for name in self.fit]
        self.p_ref = np.asarray(p_ref, dtype=float).copy()
        self.has_gyro = "gyro" in data.sensors
        self.has_pose = "pose" in data.sensors
        self.free = [i for i in range(NZ) if self.has_pose or i not in _POSE_STATES]
        nq = len(self.fit)
        self.ng = nq + (1 if self.has_gyro else 0)
        L, slots = data.length, data.slots
        g, w = ca.SX.sym("g", self.ng), ca.SX.sym("w", len(CHANNELS))
        zk, uk, hk = ca.SX.sym("z", NZ), ca.SX.sym("u", 4), ca.SX.sym("h")
        widths = {"encoders": 4, "gyro": 1, "pose": 3}
        sensors: list[str] = [name for name in ("encoders", "gyro", "pose") if name in data.sensors]
        columns = {name: (ca.SX.sym(f"D_{name}", slots[name]), ca.SX.sym(f"Y_{name}", slots[name] * widths[name]),
                          ca.SX.sym(f"M_{name}", slots[name])) for name in sensors}
        p = ca.SX(ca.DM(self.p_ref))
        for i, j in enumerate(self.index):
            p[j] = self.p_ref[j] * ca.exp(g[i])
        bias = g[nq] if self.has_gyro else 0
        J = ca.DM(inverse_kinematics_matrix(model.params))

        def rk4(z: Any, h: Any) -> Any:
            def f(zz: Any) -> Any:
                return ca.vertcat(model.symbolic_dynamics(zz[0:6], uk, p), ca.mtimes(J, zz[3:6]))

            k1 = f(z)
            k2 = f(z + h / 2 * k1)
            k3 = f(z + h / 2 * k2)
            k4 = f(z + h * k3)
            return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        residuals, channel = [], []
        for name in sensors:
            D, Y, M = columns[name]
            for e in range(slots[name]):
                zm = _augment(rk4(zk, D[e]))
                if name == "encoders":
                    residuals.append((encoder_model(zm) - Y[4 * e:4 * e + 4]) * w[0] * M[e])
                    channel += [0] * 4
                elif name == "gyro":
                    residuals.append((gyro_model(zm) + bias - Y[e]) * w[1] * M[e])
                    channel.append(1)
                else:
                    d = pose_model(zm) - Y[3 * e:3 * e + 3]
                    d[2] = ca.atan2(ca.sin(d[2]), ca.cos(d[2]))  # a heading error, wrapped
                    residuals.append(d * w[2:5] * M[e])
                    channel += [2, 3, 4]
        per_interval = [a for name in sensors for a in columns[name]]
        z_next, r = rk4(zk, hk), ca.vertcat(*residuals)
        # one interval with its sensitivities; the segment chains them (forward sensitivities, in evaluate)
        interval = ca.Function("interval", [zk, g, w, uk, hk] + per_interval,
                               [z_next, r] + [ca.densify(ca.jacobian(out, var))
                                              for out in (z_next, r) for var in (zk, g)])
        self._interval = interval.map(data.segments)
        self._columns = [[a[:, k::L] for a in [data.arrays["U"], data.arrays["H"]]
                          + [data.arrays[f"{kind}_{name}"] for name in sensors for kind in ("D", "Y", "M")]]
                         for k in range(L)]
        self._pick = np.zeros((NZ, len(self.free)))
        self._pick[self.free, np.arange(len(self.free))] = 1.0
        self._rows_interval = len(channel)
        self.channel = np.tile(np.array(channel, dtype=int), L)
        self.rows = int(self.channel.shape[0])
        self.n_residuals = self.rows * data.segments
        self.n_variables = len(self.free) * data.segments + self.ng
        self.valid = self._valid(data, columns)

    @staticmethod
    def _valid(data: SensedData, inputs: dict[str, Any]) -> np.ndarray:
        """Which residual rows (m,) hold a measurement (the others are empty slots or padding), in the order the
        segment function makes them: interval by interval, the encoders' slots (4 rows each), the gyro's, the
        pose's (3 rows each)."""
        L, S = data.length, data.segments
        widths = {"encoders": 4, "gyro": 1, "pose": 3}
        rows = []
        for j in range(S):
            for k in range(L):
                for name in ("encoders", "gyro", "pose"):
                    if name in inputs:
                        m = data.arrays[f"M_{name}"][:, j * L + k]
                        rows.append(np.repeat(m, widths[name]))
        return np.concatenate(rows) > 0

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(segment states (free, S), global unknowns g (ng,))."""
        nf, S = len(self.free), self.data.segments
        return z[: nf * S].reshape(S, nf).T, z[nf * S:]

    def initial(self) -> np.ndarray:
        """Segment states from the sensors (:func:`~.sensed.sensed_states`), q = 0, bias 0."""
        return np.concatenate([self.data.initial[:, self.free].ravel(), np.zeros(self.ng)])

    def evaluate(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(r (m,), dr/ds (S, rows, free), dr/dg (S, rows, ng), states (S, L + 1, 10)) for the weights w (5,).

        Interval by interval, all segments at once: ``z_{k+1} = F(z_k)`` with the forward sensitivities
        ``dz_{k+1} = A_k dz_k (+ B_k for g)`` and ``dr_k = C_k dz_k (+ E_k)``."""
        states, g = self.split(z)
        S, L, nf, ng, ri = self.data.segments, self.data.length, len(self.free), self.ng, self._rows_interval
        zk = self._pick @ states  # (10, S)
        Sz = np.repeat(self._pick[None], S, axis=0)
        Sg = np.zeros((S, NZ, ng))
        G, W = np.repeat(g[:, None], S, axis=1), np.repeat(np.asarray(w, float)[:, None], S, axis=1)
        r = np.empty((S, L, ri))
        Js, Jg = np.empty((S, L, ri, nf)), np.empty((S, L, ri, ng))
        X = np.empty((S, L + 1, NZ))
        X[:, 0] = zk.T
        for k in range(L):
            out = self._interval(zk, G, W, *self._columns[k])
            zn, rk = np.asarray(out[0]), np.asarray(out[1])
            A, B, C, E = (np.asarray(o).reshape(o.size1(), S, -1).transpose(1, 0, 2) for o in out[2:])
            r[:, k] = rk.T
            Js[:, k] = C @ Sz
            Jg[:, k] = C @ Sg + E
            Sz, Sg = A @ Sz, A @ Sg + B
            zk = zn
            X[:, k + 1] = zn.T
        return (r.reshape(S, L * ri).ravel(), Js.reshape(S, L * ri, nf), Jg.reshape(S, L * ri, ng), X)

    def jacobian(self, Js: np.ndarray, Jg: np.ndarray) -> sp.csr_matrix:
        """The full Jacobian (m, free S + ng), sparse: block diagonal in the segment states, dense in g."""
        S, rows = Js.shape[0], Js.shape[1]
        return sp.hstack([sp.block_diag(list(Js), format="csr"), sp.csr_matrix(Jg.reshape(S * rows, -1))],
                         format="csr")

    def params(self, g: np.ndarray) -> np.ndarray:
        """The full parameter vector (8,)."""
        p = self.p_ref.copy()
        p[self.index] = self.p_ref[self.index] * np.exp(g[: len(self.fit)])
        return p
