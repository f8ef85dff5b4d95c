"""The tracing loop shared by the one-axis and the run tracer.

``y`` is the measured channel (stacked if several channels share parameters), ``y_fixed`` the part of the
nominal prediction that is not refitted, ``nominal`` candidates that are always in the model and refitted
(e.g. the axis inertia), ``candidates`` the library. Steps:

1. rank: every candidate alone on top of the nominal model, by held-out (blocked cross-validation) MSE;
2. grouped forward selection: add the best remaining candidate while it lowers the held-out MSE by more than
   ``min_cv_gain`` (relative) *and* the BIC on the effective sample size *and* its contribution is at least
   ``min_effect_pct`` of the channel's RMS (smaller terms are below what the derivative filter resolves); bounds make implausible signs
   worthless, one member per group (look-alike variants);
3. refit the nominal and chosen terms together (bounds, CIs) and report the error before and after.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.analysis.trace.decide import bic, effective_n, fit_metrics, whiteness_p
from rig.analysis.trace.library import Candidate
from rig.analysis.trace.refit import Refit, refit
from rig.analysis.trace.select import blocked_cv_mse, bounded_lstsq


@dataclass
class TraceResult:
    nominal: dict[str, float]
    nominal_ci95: dict[str, float]
    chosen: list[Candidate]
    effects: list[dict]                # {"name", "target", "parameters", "ci95"}
    ranking: list[dict]                # {"name", "cv_gain_pct"} for every candidate alone
    before_pred: np.ndarray            # prediction of y, all samples
    after_pred: np.ndarray
    refit_after: Refit
    diagnostics: dict = field(default_factory=dict)


def _stack(cands: list[Candidate], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not cands:
        return np.zeros((n, 0)), np.zeros(0), np.zeros(0)
    X = np.concatenate([c.columns for c in cands], axis=1)
    lo = np.concatenate([np.asarray(c.lower, float) for c in cands])
    hi = np.concatenate([np.asarray(c.upper, float) for c in cands])
    return X, lo, hi


def trace_residual(y: np.ndarray, y_fixed: np.ndarray | None, nominal: list[Candidate],
                   candidates: list[Candidate], fit_mask: np.ndarray, folds: np.ndarray, *,
                   min_cv_gain: float = 0.02, max_effects: int = 4, cv_gap: int = 0,
                   tie: float = 0.01, min_effect_pct: float = 2.0) -> TraceResult:
    """Trace the residual ``y - y_fixed`` over ``candidates`` (see the module docstring)."""
    y = np.asarray(y, float)
    n = y.size
    y0 = np.zeros(n) if y_fixed is None else np.asarray(y_fixed, float)
    r = y - y0
    m = np.asarray(fit_mask, bool)
    rm, fm = r[m], folds[m]

    def cv(cs: list[Candidate]) -> float:
        X, lo, hi = _stack(cs, n)
        return blocked_cv_mse(X[m], rm, lo, hi, fm, gap=cv_gap)

    def rss(cs: list[Candidate]) -> float:
        X, lo, hi = _stack(cs, n)
        c = bounded_lstsq(X[m], rm, lo, hi)
        e = rm - X[m] @ c
        return float(e @ e)

    y_rms = float(np.sqrt(np.mean(y[m] ** 2))) or 1.0
    active = list(nominal)
    cv_cur = cv(active)
    ref0 = refit(active, r, m)
    n_eff = effective_n(ref0.residual)
    k_cur = sum(c.k for c in active)
    bic_cur = bic(rss(active), rm.size, n_eff, k_cur)

    ranking = []
    for c in candidates:
        g = cv(active + [c])
        ranking.append({"name": c.label, "target": c.target, "cv_gain_pct": 100.0 * (1.0 - g / cv_cur)})
    ranking.sort(key=lambda d: -d["cv_gain_pct"])

    chosen: list[Candidate] = []
    used_groups: set[str] = set()
    steps = []
    while len(chosen) < max_effects:
        scored = [(cv(active + [c]), c) for c in candidates if c not in chosen and c.group not in used_groups]
        if not scored:
            break
        top = min(g for g, _ in scored)
        # parsimony: among candidates within `tie` of the best held-out error, the one with fewest coefficients
        # (the band is empty, not negative, when every candidate makes the held-out error worse: the best one is
        # then taken and refused by the gain rule below)
        near = [(c.k, g, i) for i, (g, c) in enumerate(scored) if g <= top + tie * max(cv_cur - top, 0.0)]
        _, best_cv, ib = min(near)
        best = scored[ib][1]
        gain = 1.0 - best_cv / cv_cur
        k_new = k_cur + best.k
        bic_new = bic(rss(active + [best]), rm.size, n_eff, k_new)
        steps.append({"name": best.label, "cv_gain_pct": 100.0 * gain, "bic_drop": bic_cur - bic_new})
        Xb, lob, hib = _stack(active + [best], n)
        cb = bounded_lstsq(Xb[m], rm, lob, hib)
        size_pct = 100.0 * float(np.sqrt(np.mean((best.columns[m] @ cb[-best.k:]) ** 2))) / y_rms
        steps[-1]["size_pct_of_channel_rms"] = size_pct
        if gain < min_cv_gain or bic_new >= bic_cur or size_pct < min_effect_pct:
            break
        active.append(best)
        chosen.append(best)
        used_groups.add(best.group)
        cv_cur, bic_cur, k_cur = best_cv, bic_new, k_new

    ref = refit(active, r, m)
    Xa, _, _ = _stack(active, n)
    after = y0 + Xa @ np.concatenate(ref.coef) if Xa.shape[1] else y0.copy()
    Xn, _, _ = _stack(list(nominal), n)
    before = y0 + (Xn @ np.concatenate(ref0.coef) if Xn.shape[1] else 0.0)

    nom_phys: dict[str, float] = {}
    nom_ci: dict[str, float] = {}
    for i, c in enumerate(nominal):
        nom_phys.update(ref.physical[i])
        nom_ci.update(ref.ci95[i])
    effects = []
    for j, c in enumerate(chosen):
        i = len(nominal) + j
        effects.append({"name": c.name, "target": c.target,
                        "parameters": {**ref.physical[i], **c.fixed}, "ci95": ref.ci95[i]})
    diag = {
        "selection_steps": steps,
        "n_samples_fit": int(m.sum()),
        "n_eff_before": n_eff,
        "n_eff_after": ref.n_eff,
        "whiteness_p_before": whiteness_p(ref0.residual),
        "whiteness_p_after": whiteness_p(ref.residual),
        "fit_samples": {"before": fit_metrics(y[m], before[m]), "after": fit_metrics(y[m], after[m])},
    }
    return TraceResult(nom_phys, nom_ci, chosen, effects, ranking, before, after, ref, diag)
