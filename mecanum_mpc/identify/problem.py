"""The multiple-shooting least-squares problem of a log: segments, weighted residuals and their Jacobians, built
from the model's own discretization (docs/identification.md gives the formulation)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..logs import RunLog
from ..model import MecanumModel
from ..params import NUMERIC_FIELDS

NX = MecanumModel.nx
#: Longest integrator step inside one logged interval, s (an interval of 20 ms takes 2 RK4 steps), up to
#: ``MAX_STEPS`` steps (a log sampled more slowly than 5 Hz gets longer steps).
MAX_STEP = 0.01
MAX_STEPS = 20


@dataclasses.dataclass(frozen=True, eq=False)
class Data:
    """A log prepared for the fit: the heading unwrapped, the rows cut into segments of ``length`` samples.

    Attributes
    ----------
    t : ndarray, shape (n,)
    y : ndarray, shape (n, 6)
        The measured states (heading unwrapped).
    u : ndarray, shape (n, 4)
        The torques held from each row to the next (the last row's are unused).
    h : ndarray, shape (n - 1,)
        The intervals, s.
    length : int
        Samples per segment; the last segment is padded (padded samples carry no weight).
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    h: np.ndarray
    length: int

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def segments(self) -> int:
        return -(-self.n // self.length)

    @property
    def starts(self) -> np.ndarray:
        """The index of each segment's first sample."""
        return np.arange(self.segments) * self.length

    def padded(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Y (6, S L), U (4, S L), H (1, S L), mask (1, S L)), column-major by segment: sample i of segment j
        is column ``j L + i``; a padded sample repeats the last row, with a zero interval and zero mask."""
        total = self.segments * self.length
        Y = np.repeat(self.y[-1:], total, axis=0)
        Y[: self.n] = self.y
        U = np.zeros((total, 4))
        U[: self.n] = self.u
        H = np.zeros(total)
        H[: self.n - 1] = self.h
        # the interval after a segment's last sample belongs to no prediction
        H[self.length - 1 :: self.length] = 0.0
        mask = np.zeros(total)
        mask[: self.n] = 1.0
        return Y.T.copy(), U.T.copy(), H[None, :], mask[None, :]


def prepare(log: RunLog, segment: float) -> Data:
    """The log's arrays for the fit, with segments of about ``segment`` seconds (at least 2 samples)."""
    h = np.diff(log.t)
    y = log.x.copy()
    y[:, 2] = np.unwrap(y[:, 2])  # a wrapped heading is the same heading; the predictions do not wrap
    length = max(2, int(round(segment / float(np.median(h)))))
    return Data(log.t.copy(), y, log.u.copy(), h, min(length, log.t.shape[0]))


class Problem:
    """Weighted residuals ``r = mask W (x_hat - y)`` of every segment and their Jacobians.

    Each segment j starts from a free state ``s_j`` (6) at its first sample, and the model predicts the rest of
    the segment from it with the logged torques: ``x_hat_{k+1} = F(x_hat_k, u_k, p, h_k)``. The fitted
    parameters enter as logarithms, ``p_i = p_ref_i exp(q_i)``, so they stay positive.

    Parameters
    ----------
    model : MecanumModel
        The variant (and torque mapping) to fit.
    data : Data
    fit : sequence of str
        The fitted fields of ``RobotParams``.
    p_ref : ndarray, shape (8,)
        The parameter vector at q = 0 (the fields not fitted keep these values).
    """

    def __init__(self, model: MecanumModel, data: Data, fit: Sequence[str], p_ref: np.ndarray) -> None:
        self.data = data
        self.fit = tuple(fit)
        self.index = [NUMERIC_FIELDS.index(name) for name in self.fit]
        self.p_ref = np.asarray(p_ref, dtype=float).copy()
        L, nq = data.length, len(self.fit)
        steps = min(MAX_STEPS, max(1, math.ceil(float(np.max(data.h)) / MAX_STEP - 1e-9)))
        F = model.discretize(None, steps=steps, parametric=True)
        s, q = ca.SX.sym("s", NX), ca.SX.sym("q", nq)
        Y, U, H, mask, w = (ca.SX.sym(n, *shape) for n, shape in
                            (("Y", (NX, L)), ("U", (4, L)), ("H", (1, L)), ("mask", (1, L)), ("w", (NX, 1))))
        p = ca.SX(ca.DM(self.p_ref))
        for i, j in enumerate(self.index):
            p[j] = self.p_ref[j] * ca.exp(q[i])
        xk, states = s, [s]
        for k in range(L - 1):
            xk = F(xk, U[:, k], p, H[0, k])
            states.append(xk)
        X = ca.horzcat(*states)
        r = ca.vec((X - Y) * ca.repmat(w, 1, L) * ca.repmat(mask, NX, 1))
        segment = ca.Function("segment", [s, q, Y, U, H, mask, w],
                              [r, ca.densify(ca.jacobian(r, s)), ca.densify(ca.jacobian(r, q)), X])
        S = data.segments
        self._map = segment.map(S)
        self._Y, self._U, self._H, self._mask = data.padded()
        self.n_residuals = NX * L * S
        self.n_variables = NX * S + nq
        one_step = ca.Function("one_step", [s, U[:, 0], q, H[0, 0]], [F(s, U[:, 0], p, H[0, 0])])
        self._one_step = one_step.map(max(data.n - 1, 1))

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(segment states (6, S), log-parameters q (nq,)) of a variable vector."""
        S = self.data.segments
        return z[: NX * S].reshape(S, NX).T, z[NX * S :]

    def initial(self) -> np.ndarray:
        """Segment states at the measurements of their first samples, q = 0."""
        y0 = self.data.y[self.data.starts]
        return np.concatenate([y0.ravel(), np.zeros(len(self.fit))])

    def evaluate(self, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(r (m,), dr/ds per segment (S, 6 L, 6), dr/dq per segment (S, 6 L, nq), predictions (S L, 6)) for
        the per-state weights w (6,)."""
        states, q = self.split(z)
        S, L, nq = self.data.segments, self.data.length, len(self.fit)
        r, Js, Jq, X = self._map(states, q, self._Y, self._U, self._H, self._mask, w)
        # the map puts segment j's block in columns j*6 .. j*6 + 5 (and j*nq .. for q)
        Js = np.asarray(Js).reshape(NX * L, NX, S, order="F").transpose(2, 0, 1)
        Jq = np.asarray(Jq).reshape(NX * L, nq, S, order="F").transpose(2, 0, 1)
        return np.asarray(r).ravel(order="F"), Js, Jq, np.asarray(X).T

    def jacobian(self, Js: np.ndarray, Jq: np.ndarray) -> sp.csr_matrix:
        """The full Jacobian (m, 6 S + nq), sparse: block diagonal in the segment states, dense in q."""
        S, rows = Js.shape[0], Js.shape[1]
        return sp.hstack([sp.block_diag(list(Js), format="csr"), sp.csr_matrix(Jq.reshape(S * rows, -1))],
                         format="csr")

    def params(self, q: np.ndarray) -> np.ndarray:
        """The full parameter vector (8,) at log-parameters q."""
        p = self.p_ref.copy()
        p[self.index] = self.p_ref[self.index] * np.exp(q)
        return p

    def one_step(self, q: np.ndarray) -> np.ndarray:
        """One-step predictions (n - 1, 6) of every next measured state from the current one."""
        d = self.data
        return np.asarray(self._one_step(d.y[:-1].T, d.u[:-1].T, q, d.h[None, :])).T


def reduced_sensitivity(Js: np.ndarray, Jq: np.ndarray) -> np.ndarray:
    """The weighted sensitivity of the residuals to q with the segment states eliminated (m, nq).

    Each segment's block of dr/dq is projected onto the orthogonal complement of that segment's dr/ds: what a
    change of q does to the predictions that no change of the segment's initial state can imitate. Its Gram
    matrix is the Schur complement of the Gauss-Newton matrix, ``Jq'Jq - Jq'Js (Js'Js)^-1 Js'Jq``.
    """
    out = np.empty((Js.shape[0] * Js.shape[1], Jq.shape[2]))
    rows = Js.shape[1]
    for j in range(Js.shape[0]):
        Q, _ = np.linalg.qr(Js[j])
        out[j * rows : (j + 1) * rows] = Jq[j] - Q @ (Q.T @ Jq[j])
    return out
