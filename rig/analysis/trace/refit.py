"""Physical refit of the chosen terms together, with bounds, and 95 % intervals from the Jacobian.

The contribution of every candidate is linear in its coefficients, so the Jacobian of the residual is the
column matrix; ``scipy.optimize.least_squares`` (trust-region reflective) handles the bounds. The covariance
``s^2 (J^T J)^-1`` is inflated by ``n / n_eff`` because the residual samples are correlated; intervals of
derived physical parameters (amplitude/phase, rest point) come by the delta method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from rig.analysis.trace.decide import effective_n
from rig.analysis.trace.library import Candidate
from rig.analysis.trace.select import bounded_lstsq, column_scales


@dataclass
class Refit:
    coef: list[np.ndarray]                 # per candidate
    cov: np.ndarray                        # all coefficients
    physical: list[dict[str, float]]
    ci95: list[dict[str, float]]
    residual: np.ndarray                   # on the fit samples
    n_eff: float


def refit(cands: list[Candidate], y: np.ndarray, mask: np.ndarray) -> Refit:
    """Fit all ``cands`` together to ``y`` on the samples ``mask``; coefficients, covariance, physical values."""
    X = np.concatenate([c.columns for c in cands], axis=1) if cands else np.zeros((y.size, 0))
    lo = np.concatenate([np.asarray(c.lower, float) for c in cands]) if cands else np.zeros(0)
    hi = np.concatenate([np.asarray(c.upper, float) for c in cands]) if cands else np.zeros(0)
    Xm, ym = X[mask], y[mask]
    if X.shape[1] == 0:
        return Refit([], np.zeros((0, 0)), [], [], ym.copy(), effective_n(ym))
    s = column_scales(Xm)
    Xs = Xm / s
    c0 = bounded_lstsq(Xm, ym, lo, hi) * s
    lo_s, hi_s = lo * s, hi * s
    c0 = np.clip(c0, lo_s, hi_s)
    sol = least_squares(lambda c: Xs @ c - ym, c0, jac=lambda c: Xs, bounds=(lo_s, hi_s), method="trf",
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    cs = sol.x
    e = ym - Xs @ cs
    n = ym.size
    n_eff = effective_n(e)
    dof = max(n_eff - X.shape[1], 1.0)
    s2 = float(e @ e) / n * n_eff / dof          # residual variance, small-sample corrected on n_eff
    JtJ = Xs.T @ Xs
    cov_s = np.linalg.pinv(JtJ) * s2 * (n / n_eff)
    cov = cov_s / np.outer(s, s)
    coef_all = cs / s
    coefs, phys, cis = [], [], []
    i = 0
    for cand in cands:
        c = coef_all[i:i + cand.k]
        C = cov[i:i + cand.k, i:i + cand.k]
        i += cand.k
        coefs.append(c)
        p = cand.physical(c)
        phys.append(p)
        cis.append(_delta_ci(cand, c, C, p))
    return Refit(coefs, cov, phys, cis, e, n_eff)


def _delta_ci(cand: Candidate, c: np.ndarray, C: np.ndarray, p: dict[str, float]) -> dict[str, float]:
    """95 % half-widths of the physical parameters (delta method with a numerical Jacobian)."""
    names = list(p)
    G = np.zeros((len(names), cand.k))
    for j in range(cand.k):
        h = 1e-6 * max(abs(c[j]), 1e-12)
        cp, cm = c.copy(), c.copy()
        cp[j] += h
        cm[j] -= h
        pp, pm = cand.physical(cp), cand.physical(cm)
        for i, nm in enumerate(names):
            G[i, j] = (pp[nm] - pm[nm]) / (2 * h)
    V = G @ C @ G.T
    return {nm: float(1.96 * np.sqrt(max(V[i, i], 0.0))) for i, nm in enumerate(names)}
