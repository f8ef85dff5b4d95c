"""Subspace identification (PO-MOESP, the N4SID family) with numpy only, plus the least-squares step for
B, x0 and output offsets, simulation, fit and the discrete -> continuous conversion.

Model (discrete, strictly proper: position does not respond instantly to current)::

    x[k+1] = A x[k] + B u[k],   y[k] = C x[k] + offset

Reference: Verhaegen & Dewilde (1992), PO-MOESP; van Overschee & De Moor (1996), ch. 3–4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import logm

from rig.control.linalg import lq_lower, lstsq_tall


@dataclass(frozen=True)
class DiscreteModel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    offset: np.ndarray
    ts_s: float
    singular_values: np.ndarray

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Output (n, l) for input ``u`` (n, m) from ``x0``."""
        return simulate(self.A, self.B, self.C, u, self.x0) + self.offset

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ac, Bc, C) of the continuous system whose zero-order-hold sampling is this model."""
        Ac = np.real(logm(self.A)) / self.ts_s
        # A_d - I = Ac * int_0^Ts e^{Ac t} dt  =>  Bd = (int ...) Bc = Ac^-1 (A_d - I) Bc
        Bc = Ac @ np.linalg.solve(self.A - np.eye(self.order), self.B)
        return Ac, Bc, self.C


def _hankel(z: np.ndarray, start: int, rows: int, cols: int) -> np.ndarray:
    d = z.shape[1]
    H = np.empty((rows * d, cols))
    for r in range(rows):
        H[r * d:(r + 1) * d, :] = z[start + r:start + r + cols, :].T
    return H


def po_moesp(u: np.ndarray, y: np.ndarray, order: int, block_rows: int = 15) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, C, singular values) from past-output MOESP. ``u`` (n, m), ``y`` (n, l), already centred/scaled."""
    n, m = u.shape
    l = y.shape[1]
    i = int(block_rows)
    j = n - 2 * i + 1
    if j < 10 * (m + l) * i:
        raise ValueError(f"too few samples ({n}) for {i} block rows; need at least {2 * i - 1 + 10 * (m + l) * i}")
    Up, Uf = _hankel(u, 0, i, j), _hankel(u, i, i, j)
    Yp, Yf = _hankel(y, 0, i, j), _hankel(y, i, i, j)
    W = np.vstack([Uf, Up, Yp, Yf]) / np.sqrt(j)
    L = lq_lower(W)
    a, b = m * i, (m + l) * i
    L32 = L[a + b:, a:a + b]
    U, s, _ = np.linalg.svd(L32, full_matrices=False)
    if order > min(l * i, s.size):
        raise ValueError(f"order {order} exceeds the {min(l * i, s.size)} available singular values")
    G = U[:, :order] * np.sqrt(s[:order])
    C = G[:l, :]
    A = np.linalg.lstsq(G[:-l, :], G[l:, :], rcond=None)[0]
    return A, C, s


def simulate(A, B, C, u, x0) -> np.ndarray:
    n = u.shape[0]
    x = np.array(x0, dtype=float)
    X = np.empty((n, A.shape[0]))
    for k in range(n):
        X[k] = x
        x = A @ x + B @ u[k]
    return X @ C.T


def estimate_b_x0(A: np.ndarray, C: np.ndarray, u: np.ndarray, y: np.ndarray):
    """Least squares for B, x0 and a constant output offset given A, C (the output is linear in them)."""
    n, m = u.shape
    l = y.shape[1]
    nx = A.shape[0]
    # regressors: free response per x0 component, forced response per B element, offset per output
    Xb = np.zeros((nx, nx * m))  # state responses to B = E_rc, stacked as columns (r, c) -> r*m + c
    Xf = np.eye(nx)
    Yb = np.empty((n, l, nx * m))
    Yf = np.empty((n, l, nx))
    E = np.zeros((nx, nx * m))
    for k in range(n):
        Yb[k] = C @ Xb
        Yf[k] = C @ Xf
        for c in range(m):
            E[np.arange(nx), np.arange(nx) * m + c] = u[k, c]
        Xb = A @ Xb + E
        Xf = A @ Xf
    Phi = np.concatenate([Yb, Yf, np.broadcast_to(np.eye(l), (n, l, l))], axis=2).reshape(n * l, -1)
    theta = lstsq_tall(Phi, y.reshape(n * l))
    B = theta[:nx * m].reshape(nx, m)
    x0 = theta[nx * m:nx * m + nx]
    off = theta[nx * m + nx:]
    return B, x0, off


def identify_subspace(u: np.ndarray, y: np.ndarray, ts_s: float, order: int = 4, block_rows: int = 15,
                      highpass_pole: float = 0.0) -> DiscreteModel:
    """Fourth-order (by default) MIMO state-space model of ``y`` (n, l) driven by ``u`` (n, m)."""
    # A and C from u and y high-passed by the same filter (1 - z^-1)/(1 - p z^-1) (p = 0: first differences):
    # the same LTI filter on both keeps the dynamics and removes the unknown output offset (rest angle), which
    # would otherwise appear as an extra mode at z = 1.
    from scipy.signal import lfilter

    hp = ([1.0, -1.0], [1.0, -float(highpass_pole)])
    du = lfilter(*hp, u - u[0], axis=0)[1:]
    dy = lfilter(*hp, y - y[0], axis=0)[1:]
    su = du.std(axis=0)
    sy = dy.std(axis=0)
    if np.any(su <= 0) or np.any(sy <= 0):
        raise ValueError("every input and output must vary; a constant channel cannot be identified")
    us = du / su
    ys = dy / sy
    A, Cs, s = po_moesp(us, ys, order, block_rows)
    C = Cs * sy[:, None]
    B, x0, off = estimate_b_x0(A, C, u, y)
    return DiscreteModel(A, B, C, x0, off, float(ts_s), s)


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> list[float]:
    """NRMSE fit per output, 100 (1 - |y - yhat| / |y - mean(y)|) (MATLAB's ``compare``)."""
    return [float(100.0 * (1.0 - np.linalg.norm(y[:, k] - yhat[:, k]) / np.linalg.norm(y[:, k] - y[:, k].mean())))
            for k in range(y.shape[1])]
