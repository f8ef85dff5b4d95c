"""Non-parametric MIMO frequency response: H1 estimator from Welch cross-spectra, with coherence.

``H(f) = S_yu(f) S_uu(f)^-1`` per frequency (``S_yu[i, j]`` = cross-spectrum of output i with input j); the
inputs must not be fully coherent with each other (use different signals per motor). Multiple coherence of
output i: ``gamma_i^2 = S_yu,i S_uu^-1 S_uy,i / S_yy,i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import csd


@dataclass(frozen=True)
class Frf:
    f_hz: np.ndarray
    H: np.ndarray  # (nf, l, m)
    coherence: np.ndarray  # (nf, l) multiple coherence per output

    @property
    def w_rad_s(self) -> np.ndarray:
        return 2 * np.pi * self.f_hz


def h1_frf(u: np.ndarray, y: np.ndarray, fs_hz: float, nperseg: int | None = None) -> Frf:
    """H1 estimate and multiple coherence; Hann windows, 50 % overlap, ``nperseg`` default n/8 (>= 64)."""
    n, m = u.shape
    l = y.shape[1]
    if nperseg is None:
        nperseg = max(64, min(n, 2 ** int(np.floor(np.log2(max(n // 8, 2))))))
    kw = dict(fs=fs_hz, nperseg=int(nperseg), detrend="constant")
    f, _ = csd(u[:, 0], u[:, 0], **kw)
    Suu = np.empty((f.size, m, m), dtype=complex)
    Syu = np.empty((f.size, l, m), dtype=complex)
    Syy = np.empty((f.size, l))
    # scipy csd(x, y) = E[conj(X) Y]: S_ab with a conjugated
    for a in range(m):
        for b in range(m):
            Suu[:, a, b] = csd(u[:, b], u[:, a], **kw)[1]  # E[U_a conj(U_b)]
        for i in range(l):
            Syu[:, i, a] = csd(u[:, a], y[:, i], **kw)[1]  # E[Y_i conj(U_a)]
    for i in range(l):
        Syy[:, i] = np.real(csd(y[:, i], y[:, i], **kw)[1])
    keep = f > 0
    f, Suu, Syu, Syy = f[keep], Suu[keep], Syu[keep], Syy[keep]
    Suu_inv = np.linalg.pinv(Suu)
    H = Syu @ Suu_inv
    coh = np.empty((f.size, l))
    for i in range(l):
        s = Syu[:, i, :]
        num = np.real(np.einsum("fa,fab,fb->f", s, Suu_inv, np.conj(s)))
        coh[:, i] = np.clip(num / np.maximum(Syy[:, i], 1e-300), 0.0, 1.0)
    return Frf(f, H, coh)
