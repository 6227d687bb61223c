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
        s, g = ca.SX.sym("s", len(self.free)), ca.SX.sym("g", self.ng)
        w = ca.SX.sym("w", len(CHANNELS))
        U, H = ca.SX.sym("U", 4, L), ca.SX.sym("H", 1, L)
        inputs: dict[str, Any] = {}
        for name, width in (("encoders", 4), ("gyro", 1), ("pose", 3)):
            if name in data.sensors:
                k = slots[name]
                inputs[name] = (ca.SX.sym(f"D_{name}", k, L), ca.SX.sym(f"Y_{name}", k * width, L),
                                ca.SX.sym(f"M_{name}", k, L))
        p = ca.SX(ca.DM(self.p_ref))
        for i, j in enumerate(self.index):
            p[j] = self.p_ref[j] * ca.exp(g[i])
        bias = g[nq] if self.has_gyro else 0
        J = ca.DM(inverse_kinematics_matrix(model.params))
        uk, hk = ca.SX.sym("u", 4), ca.SX.sym("h")
        zk = ca.SX.sym("z", NZ)

        def f(z: Any) -> Any:
            return ca.vertcat(model.symbolic_dynamics(z[0:6], uk, p), ca.mtimes(J, z[3:6]))

        k1 = f(zk)
        k2 = f(zk + hk / 2 * k1)
        k3 = f(zk + hk / 2 * k2)
        k4 = f(zk + hk * k3)
        rk4 = ca.Function("rk4", [zk, uk, hk, g], [zk + hk / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        z0 = ca.SX.zeros(NZ)
        for i, k in enumerate(self.free):
            z0[k] = s[i]
        z, states, residuals, channel = z0, [z0], [], []
        for k in range(L):
            u, h = U[:, k], H[0, k]
            if "encoders" in inputs:
                D, Y, M = inputs["encoders"]
                for e in range(slots["encoders"]):
                    pred = encoder_model(_augment(rk4(z, u, D[e, k], g)))
                    residuals.append((pred - Y[4 * e:4 * e + 4, k]) * w[0] * M[e, k])
                    channel += [0] * 4
            if "gyro" in inputs:
                D, Y, M = inputs["gyro"]
                for e in range(slots["gyro"]):
                    pred = gyro_model(_augment(rk4(z, u, D[e, k], g))) + bias
                    residuals.append((pred - Y[e, k]) * w[1] * M[e, k])
                    channel.append(1)
            if "pose" in inputs:
                D, Y, M = inputs["pose"]
                for e in range(slots["pose"]):
                    pred = pose_model(_augment(rk4(z, u, D[e, k], g)))
                    d = pred - Y[3 * e:3 * e + 3, k]
                    d[2] = ca.atan2(ca.sin(d[2]), ca.cos(d[2]))  # a heading error, wrapped
                    residuals.append(d * w[2:5] * M[e, k])
                    channel += [2, 3, 4]
            z = rk4(z, u, h, g)
            states.append(z)
        r = ca.vertcat(*residuals)
        X = ca.horzcat(*states)
        args = [s, g, w, U, H] + [a for name in ("encoders", "gyro", "pose") if name in inputs for a in inputs[name]]
        segment = ca.Function("segment", args, [r, ca.densify(ca.jacobian(r, s)), ca.densify(ca.jacobian(r, g)), X])
        self._map = segment.map(data.segments)
        self._inputs = [data.arrays["U"], data.arrays["H"]] + [
            data.arrays[f"{kind}_{name}"] for name in ("encoders", "gyro", "pose") if name in inputs
            for kind in ("D", "Y", "M")]
        self.channel = np.array(channel, dtype=int)
        self.rows = int(self.channel.shape[0])
        self.n_residuals = self.rows * data.segments
        self.n_variables = len(self.free) * data.segments + self.ng
        self.valid = self._valid(data, inputs)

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
        """(r (m,), dr/ds (S, rows, free), dr/dg (S, rows, ng), states (S, L + 1, 10)) for the weights w (5,)."""
        states, g = self.split(z)
        S, nf = self.data.segments, len(self.free)
        r, Js, Jg, X = self._map(states, g, w, *self._inputs)
        Js = np.asarray(Js).reshape(self.rows, nf, S, order="F").transpose(2, 0, 1)
        Jg = np.asarray(Jg).reshape(self.rows, self.ng, S, order="F").transpose(2, 0, 1)
        X = np.asarray(X).reshape(NZ, self.data.length + 1, S, order="F").transpose(2, 1, 0)
        return np.asarray(r).ravel(order="F"), Js, Jg, X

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
