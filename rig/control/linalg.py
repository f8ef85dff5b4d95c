"""Least squares for tall, thin problems (many samples, a few dozen unknowns) without LAPACK's multithreaded
SVD: on a loaded two-core machine OpenBLAS threads made ``numpy.linalg.lstsq`` of a 6000 x 13 problem cost
~60 ms of CPU instead of ~1 ms. Column-equilibrated normal equations (Cholesky) are used when their condition
allows (< 1e10, i.e. at most ~1e-6 relative error lost), else ``lstsq``; the same answer either way."""

from __future__ import annotations

import numpy as np

MAX_COND = 1e10


def lstsq_tall(Phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """argmin |Phi x - y| (y may be (n,) or (n, k))."""
    s = np.sqrt(np.einsum("ij,ij->j", Phi, Phi))
    s[s == 0] = 1.0
    P = Phi / s
    G = P.T @ P
    try:
        w = np.linalg.eigvalsh(G)
        if w[0] > 0 and w[-1] / w[0] < MAX_COND:
            L = np.linalg.cholesky(G)
            z = np.linalg.solve(L, P.T @ y)
            x = np.linalg.solve(L.T, z)
            return x / (s if x.ndim == 1 else s[:, None])
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(Phi, y, rcond=None)[0]


def lq_lower(W: np.ndarray) -> np.ndarray:
    """Lower-triangular L with W = L Q (Q orthonormal rows), from the Cholesky factor of W W^T when it is well
    conditioned (rows of W scaled to unit norm, < 1e10), else from a QR of W^T."""
    s = np.sqrt(np.einsum("ij,ij->i", W, W))
    s[s == 0] = 1.0
    Ws = W / s[:, None]
    G = Ws @ Ws.T
    try:
        w = np.linalg.eigvalsh(G)
        if w[0] > 0 and w[-1] / w[0] < MAX_COND:
            return np.linalg.cholesky(G) * s[:, None]
    except np.linalg.LinAlgError:
        pass
    R = np.linalg.qr(W.T, mode="r")
    return R.T
