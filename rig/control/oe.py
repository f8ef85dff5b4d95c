"""Prediction-error (output-error) refinement of a MIMO model with a common denominator, by variable projection.

Model (discrete, 2 inputs, 2 outputs, order n)::

    y_i[k] = sum_j (b_ij(z^-1) / a(z^-1)) u_j[k] + (free response of 1/a) + offset_i,  b_ij strictly proper

Given the denominator ``a`` every other parameter enters linearly (numerators, initial-condition terms,
offsets), so only the n coefficients of ``a`` are optimised (scipy ``least_squares``), the rest is solved by
linear least squares at every step. A 2-DOF mechanical system has exactly this structure: G = adj(Z)/det(Z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from rig.control.linalg import lstsq_tall


@dataclass(frozen=True)
class OeModel:
    a: np.ndarray  # (n+1,) monic denominator in z^-1
    b: np.ndarray  # (l, m, n+1) numerators in z^-1, b[..., 0] = 0
    ts_s: float
    theta_free: np.ndarray  # (l, n) initial-condition weights
    offset: np.ndarray  # (l,)

    @property
    def order(self) -> int:
        return self.a.size - 1

    def simulate(self, u: np.ndarray) -> np.ndarray:
        return _regress(self.a, u, self.b.shape[0])[0] @ self._theta_stack()

    def _theta_stack(self) -> np.ndarray:
        l = self.b.shape[0]
        cols = []
        for i in range(l):
            cols.append(np.concatenate([self.b[i, :, 1:].reshape(-1), self.theta_free[i], [self.offset[i]]]))
        return np.array(cols).T

    def column_state_space(self, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of input j -> both outputs, n states (observer-free controllable canonical form)."""
        n = self.order
        A = np.zeros((n, n))
        A[0, :] = -self.a[1:]
        A[1:, :-1] = np.eye(n - 1)
        B = np.zeros((n, 1))
        B[0, 0] = 1.0
        C = self.b[:, j, 1:]
        return A, B, C

    def poles_z(self) -> np.ndarray:
        return np.roots(self.a)


def _regress(a: np.ndarray, u: np.ndarray, l: int):
    """Regressor matrix shared by every output: [u_j filtered by z^-k/a for k=1..n, j], [impulse of 1/a
    shifted 0..n-1], [1]."""
    N, m = u.shape
    n = a.size - 1
    cols = []
    for j in range(m):
        f = lfilter([1.0], a, u[:, j])
        for k in range(1, n + 1):
            cols.append(np.concatenate([np.zeros(k), f[:-k]]))
    imp = np.zeros(N)
    imp[0] = 1.0
    h = lfilter([1.0], a, imp)
    for k in range(n):
        cols.append(np.concatenate([np.zeros(k), h[:N - k]]))
    cols.append(np.ones(N))
    return np.column_stack(cols), m, n


def _solve(a: np.ndarray, u: np.ndarray, y: np.ndarray):
    Phi, m, n = _regress(a, u, y.shape[1])
    theta = lstsq_tall(Phi, y)
    return Phi, theta


def refine_oe(u: np.ndarray, y: np.ndarray, ts_s: float, a0: np.ndarray, max_nfev: int = 150) -> OeModel:
    """Minimise the output error over the denominator starting from ``a0`` (monic, stable)."""
    scale = y.std(axis=0)
    scale[scale == 0] = 1.0

    def resid(p):
        a = np.concatenate([[1.0], p])
        if np.max(np.abs(np.roots(a))) >= 1.0:  # keep the search among stable models
            return np.full(y.size, 1e3)
        Phi, theta = _solve(a, u, y)
        return ((y - Phi @ theta) / scale).ravel()

    sol = least_squares(resid, np.asarray(a0, float)[1:], method="lm", max_nfev=max_nfev, x_scale="jac",
                        ftol=1e-9, xtol=1e-9)
    a = np.concatenate([[1.0], sol.x])
    _, theta = _solve(a, u, y)
    l, m, n = y.shape[1], u.shape[1], a.size - 1
    b = np.zeros((l, m, n + 1))
    free = np.zeros((l, n))
    off = np.zeros(l)
    for i in range(l):
        t = theta[:, i]
        b[i, :, 1:] = t[:m * n].reshape(m, n)
        free[i] = t[m * n:m * n + n]
        off[i] = t[-1]
    return OeModel(a, b, float(ts_s), free, off)


def oe_cost(u: np.ndarray, y: np.ndarray, a: np.ndarray) -> float:
    """Sum of squared output errors with the linear parameters solved for denominator ``a``."""
    Phi, theta = _solve(np.asarray(a, float), u, y)
    return float(np.sum((y - Phi @ theta) ** 2))
