"""The tracing loop shared by the one-axis and the rig tracer.

All arrays are *fit rows*: the measured channel(s) after the processing path (filtered, decimated, edges and
unusable samples dropped, stacked over channels and runs). ``y`` is the measurement, ``y_fixed`` the part of
the nominal prediction that is not refitted, ``nominal`` candidates that are always in the model and refitted
(the axis inertia), ``candidates`` the library.

Each step, every candidate is scored on top of the *current* model (the nominal terms and the effects accepted
so far, all refitted together; a candidate that acts on the model's output -- a gain, a delay, cross-talk --
is built from the current prediction, see :attr:`Candidate.build`):

1. the held-out (blocked cross-validation) mean squared error of the current model plus the candidate, or
   with the candidate in place of an accepted variant of its group (symmetric -> asymmetric friction);
   a candidate whose columns are linearly dependent on the current model's is not scored but reported as an
   equivalent parametrisation (:func:`equivalence_reason`);
2. the option with the lowest held-out error is taken, unless an option with fewer coefficients is within
   ``margin`` of it (the richer one must lower the held-out error by more than ``margin``, relative; no other
   parsimony rule applies);
3. it is accepted when its held-out gain is at least ``min_cv_gain`` (``margin`` for a variant upgrade), more
   than half the held-out blocks gain, the gain is above its noise floor (what ``k`` columns of pure noise reach
   in-sample at ``z_gain`` standard deviations, from the channels' noise floors: :meth:`_Tracer.gain_floor`),  its contribution is at least
   ``min_effect_pct`` of the RMS of some channel, a look-alike of an accepted effect (estimates correlated by
   ``collinear``) gains at least ``collinear_gain``, every new parameter is off its bounds with a 95 % interval that
   excludes zero, and no channel gets worse by more than ``worse_tolerance`` of its RMS (or noise floor);
   otherwise the next option is tried, and the step ends when none passes;
4. after each acceptance every accepted effect is refitted with the rest and dropped if it no longer passes
   the bound and interval tests.

Parameters' standard deviations come from ``sigma^2 (W^T W)^-1`` with ``sigma^2`` from the residual, on the fit
rows; while selecting, times ``sigma_inflation`` (the noise's own correlation, from the caller); as reported,
on the final residual's effective sample size (times ``n / n_eff``, if that is more); the condition number of ``W`` is
reported as is and with unit-RMS columns.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from rig.analysis.trace.decide import bic, effective_n, fit_metrics
from rig.analysis.trace.gram import Folds, Grams, cv_mse, dependent_columns, solve_normal
from rig.analysis.trace.library import Candidate

Z95 = 1.959963984540054


@dataclass
class Settings:
    min_cv_gain: float = 0.02
    margin: float = 0.01
    max_effects: int = 8
    min_effect_pct: float = 0.0
    z_gain: float = 2.0
    worse_tolerance: float = 0.02
    #: a candidate whose estimate correlates with an accepted effect's by at least ``collinear`` is a look-alike
    #: of it: it needs a held-out gain of ``collinear_gain`` (the two share the blame for whatever the library
    #: lacks)
    collinear: float = 0.9
    collinear_gain: float = 0.10
    refit_iterations: int = 6
    #: variance inflation for correlated noise (``n / n_eff`` of the noise, not of the residual: a model that
    #: lacks an effect has a correlated residual, and that must not widen the intervals of what it has)
    sigma_inflation: float = 1.0


@dataclass
class Fit:
    """A joint fit of a set of candidates on the fit rows."""

    cands: list[Candidate]
    coef: list[np.ndarray]             # per candidate
    X: np.ndarray                      # the columns used (dependent ones built on the final prediction)
    cov: np.ndarray                    # of all coefficients
    pred: np.ndarray                   # y_fixed + X c
    residual: np.ndarray
    n_eff: float
    sigma_inflation: float

    def sigma(self, i: int) -> np.ndarray:
        j = sum(c.k for c in self.cands[:i])
        return np.sqrt(np.clip(np.diag(self.cov)[j:j + self.cands[i].k], 0.0, None))

    def cov_of(self, i: int) -> np.ndarray:
        j = sum(c.k for c in self.cands[:i])
        k = self.cands[i].k
        return self.cov[j:j + k, j:j + k]


@dataclass
class TraceResult:
    nominal: dict[str, float]
    nominal_sigma: dict[str, float]
    chosen: list[Candidate]
    effects: list[dict]                # {"name", "target", "parameters", "sigma", "relative_sigma_pct", "ci95"}
    ranking: list[dict]                # every candidate alone on the nominal model: {"name", "cv_gain_pct"}
    before_pred: np.ndarray            # fit rows
    after_pred: np.ndarray
    fit_before: Fit
    fit_after: Fit
    diagnostics: dict = field(default_factory=dict)


def _bounds(cands: list[Candidate]) -> tuple[np.ndarray, np.ndarray]:
    if not cands:
        return np.zeros(0), np.zeros(0)
    return (np.concatenate([np.asarray(c.lower, float) for c in cands]),
            np.concatenate([np.asarray(c.upper, float) for c in cands]))


class _Tracer:
    def __init__(self, y, y_fixed, folds: Folds, channels: dict[str, np.ndarray], noise_floor, settings: Settings):
        self.y = np.asarray(y, float)
        self.y0 = np.zeros_like(self.y) if y_fixed is None else np.asarray(y_fixed, float)
        self.r = self.y - self.y0
        self.folds = folds
        self.channels = channels
        self.noise_floor = noise_floor or {}
        self.s = settings
        self.n_nominal = 0

    # ------------------------------------------------------------------------------------------- fitting
    def columns(self, cands: list[Candidate], coef: list[np.ndarray] | None = None) -> np.ndarray:
        return columns_of(self.y0, cands, coef)

    def fit(self, cands: list[Candidate]) -> Fit:
        lo, hi = _bounds(cands)
        coef: list[np.ndarray] | None = None
        dependent = any(c.build is not None for c in cands)
        for _ in range(self.s.refit_iterations if dependent else 1):
            X = self.columns(cands, coef)
            c_all = solve_normal(X.T @ X, X.T @ self.r, lo, hi)
            new = _split(c_all, cands)
            done = coef is not None and all(np.allclose(a, b, rtol=1e-7, atol=1e-12) for a, b in zip(new, coef))
            coef = new
            if done:
                break
        X = self.columns(cands, coef)
        c_all = np.concatenate(coef) if cands else np.zeros(0)
        e = self.r - X @ c_all
        n, k = e.size, X.shape[1]
        n_eff = effective_n(e)
        infl = max(1.0, float(self.s.sigma_inflation))
        s2 = float(e @ e) / max(n - k, 1)
        if k:
            d = np.sqrt(np.clip(np.sum(X * X, axis=0), 1e-300, None))
            A = (X / d).T @ (X / d)
            cov = np.linalg.pinv(A) / np.outer(d, d) * s2 * infl
        else:
            cov = np.zeros((0, 0))
        return Fit(list(cands), coef or [], X, cov, self.y0 + X @ c_all, e, n_eff, infl)

    # ------------------------------------------------------------------------------------------- checks
    def implausible(self, f: Fit, i: int) -> str | None:
        """Why candidate ``i`` of fit ``f`` is implausible (at a bound, interval including zero), or None."""
        c = f.cands[i]
        coef, sig = f.coef[i], f.sigma(i)
        for j, nm in enumerate(c.coef_names):
            for b, word in ((c.lower[j], "lower"), (c.upper[j], "upper")):
                if math.isfinite(b) and b != 0.0 and abs(coef[j] - b) <= 1e-6 * max(abs(b), 1e-300):
                    return f"{nm} = {coef[j]:.4g} sits at its {word} bound {b:g}"
        if c.joint_test:
            C = f.cov_of(i)
            try:
                w = float(coef @ np.linalg.solve(C, coef))
            except np.linalg.LinAlgError:
                w = 0.0
            from scipy.stats import chi2

            if w < chi2.ppf(0.95, c.k):
                return f"not significant as a whole (Wald {w:.3g} < {chi2.ppf(0.95, c.k):.3g}, 95 %)"
            return None
        for j, nm in enumerate(c.coef_names):
            if abs(coef[j]) <= Z95 * sig[j]:
                at0 = any(b == 0.0 for b in (c.lower[j], c.upper[j])) and coef[j] == 0.0
                return (f"{nm} = {coef[j]:.4g} sits at its bound 0" if at0 else
                        f"{nm} = {coef[j]:.4g} ± {Z95 * sig[j]:.2g} (95 %): the interval includes zero")
        return None

    def cv(self, cands: list[Candidate], f: Fit) -> float:
        X = self.columns(cands, f.coef)
        lo, hi = _bounds(cands)
        return cv_mse(Grams.of(np.concatenate([X, self.r[:, None]], axis=1), self.folds), self.folds, lo, hi)[0]

    def margin(self, simple: dict, rich: dict, cv_cur: float) -> float:
        """How much (relative) a richer option must lower the held-out error below a simpler one to be taken:
        ``margin``, or more when that is within the noise of ``k_rich - k_simple`` extra columns."""
        dk = max(rich["k"] - simple["k"], 1)
        return max(self.s.margin, self.gain_floor(dk, cv_cur))

    def gain_floor(self, k: int, cv_cur: float) -> float:
        """The relative held-out gain ``k`` columns of pure noise reach in-sample at ``z_gain`` standard deviations:
        ``noise variance x (k + z sqrt 2k) / n / cv``, the noise variance from the channels' noise floors (or, without
        them, the current held-out error)."""
        if self.noise_floor:
            var = sum(self.noise_floor.get(nm, 0.0) ** 2 * float(m.sum()) for nm, m in self.channels.items())
            var /= max(self.y.size, 1)
        else:
            var = cv_cur
        return var * (k + self.s.z_gain * math.sqrt(2.0 * k)) / max(self.y.size, 1) / max(cv_cur, 1e-300)

    def channel_rms(self, e: np.ndarray) -> dict[str, float]:
        return {nm: float(np.sqrt(np.mean(e[m] ** 2))) if m.any() else 0.0 for nm, m in self.channels.items()}

    def worse_channel(self, cur: Fit, new: Fit) -> str | None:
        a, b = self.channel_rms(cur.residual), self.channel_rms(new.residual)
        for nm in self.channels:
            tol = self.s.worse_tolerance * max(a[nm], self.noise_floor.get(nm, 0.0))
            if b[nm] > a[nm] + tol:
                return f"makes {nm} worse (residual RMS {a[nm]:.4g} -> {b[nm]:.4g})"
        return None


def columns_of(y_fixed: np.ndarray, cands: list[Candidate], coef: list[np.ndarray] | None = None) -> np.ndarray:
    """The columns of ``cands`` on the fit rows; the dependent ones (``build``) built on the prediction of
    ``y_fixed`` plus the static ones (and those built on their own estimate, ``on_input``) with ``coef`` but the
    additive ones (at their first estimate when ``coef`` is None)."""
    n = np.asarray(y_fixed).size
    static = [c.columns if c.build is None else
              (c.build(None, None if coef is None else coef[i]) if c.on_input else None) for i, c in enumerate(cands)]
    if all(s is not None for s in static):
        return np.concatenate(static, axis=1) if cands else np.zeros((n, 0))
    base = np.array(y_fixed, float)
    if coef is not None:
        for s, cand, c in zip(static, cands, coef):
            if s is not None and not cand.additive:
                base += s @ c
    cols = [s if s is not None else c.build(base, None if coef is None else coef[i])
            for i, (s, c) in enumerate(zip(static, cands))]
    return np.concatenate(cols, axis=1)


def predict(y_fixed: np.ndarray, cands: list[Candidate], coef: list[np.ndarray]) -> np.ndarray:
    """``y_fixed + columns @ coef``: a traced model on (other) fit rows, not refitted."""
    y0 = np.asarray(y_fixed, float)
    if not cands:
        return y0.copy()
    return y0 + columns_of(y0, cands, coef) @ np.concatenate(coef)


def _offsets(cands: list[Candidate]):
    """(index, first column, candidate) of each candidate in a stacked column matrix."""
    j = 0
    for i, c in enumerate(cands):
        yield i, j, c
        j += c.k


def _split(c_all: np.ndarray, cands: list[Candidate]) -> list[np.ndarray]:
    out, j = [], 0
    for c in cands:
        out.append(np.asarray(c_all[j:j + c.k], float))
        j += c.k
    return out


KNOWN_EQUIVALENCES = [
    ({"offset", "asymmetric_friction"},
     "an offset and unequal Coulomb levels act alike while the axis moves (F0 + Fc sign v has the levels "
     "F0 + Fc and F0 - Fc); only samples at standstill tell them apart"),
    ({"offset", "coulomb_friction", "asymmetric_friction"},
     "an offset plus symmetric Coulomb friction is asymmetric Coulomb friction while the axis moves; only "
     "samples at standstill tell them apart"),
    ({"offset", "asymmetric_viscous", "viscous_friction"},
     "symmetric and asymmetric viscous friction coincide when the axis moves one way only"),
    ({"backlash", "crank_zero_offset"},
     "the crank torque never reverses, so play acts as a constant crank-angle offset"),
]


def equivalence_reason(names: set[str]) -> str:
    for s, why in KNOWN_EQUIVALENCES:
        if names <= s and len(names) > 1:
            return why
    return "their columns are linearly dependent on these samples (the data cannot tell them apart)"


def trace_residual(y: np.ndarray, y_fixed: np.ndarray | None, nominal: list[Candidate],
                   candidates: list[Candidate], folds: np.ndarray, *, gap: int = 0,
                   channels: dict[str, np.ndarray] | None = None, noise_floor: dict[str, float] | None = None,
                   settings: Settings | None = None, **overrides) -> TraceResult:
    """Trace the residual ``y - y_fixed`` over ``candidates`` (see the module docstring). ``channels``: name ->
    boolean mask of the rows of each channel (default: one channel ``y``); ``noise_floor``: name -> RMS."""
    s = settings or Settings()
    for k, v in overrides.items():
        setattr(s, k, v)
    F = Folds(folds, gap)
    chans = channels if channels is not None else {"y": np.ones(np.asarray(y).size, bool)}
    T = _Tracer(y, y_fixed, F, chans, noise_floor, s)
    T.n_nominal = len(nominal)
    y = T.y
    active = list(nominal)
    cur = T.fit(active)
    before = cur
    n_nominal = len(nominal)
    rss_of = lambda f: float(f.residual @ f.residual)

    steps: list[dict] = []
    rejected: list[dict] = []
    dropped: list[dict] = []
    equivalences: dict[tuple[str, ...], dict] = {}
    ranking: list[dict] = []
    pool = list(candidates)
    for step in range(3 * s.max_effects + 1):
        full = len(active) - n_nominal >= s.max_effects
        X_a = T.columns(active, cur.coef)
        Z = np.concatenate([X_a, T.r[:, None]], axis=1)
        G = Grams.of(Z, F)
        lo_a, hi_a = _bounds(active)
        cv_cur, per_cur = cv_mse(G, F, lo_a, hi_a)
        n_eff = effective_n(cur.residual)
        base = cur.pred - sum((cur.X[:, j:j + a.k] @ cur.coef[i] for i, j, a in _offsets(active) if a.additive),
                              np.zeros_like(cur.pred))
        options = []
        for c in pool:
            if c in active:
                continue
            C = c.columns if c.build is None else c.build(base, None)
            member = next((i for i, a in enumerate(active) if i >= n_nominal and a.group == c.group), None)
            if full and member is None:
                continue
            Ge = G.extended(Z, C, F)
            ka = X_a.shape[1]
            if member is None:
                keep = np.arange(ka + c.k)
                opt = active + [c]
            else:
                j0 = sum(a.k for a in active[:member])
                keep = np.array([i for i in range(ka + c.k) if not (j0 <= i < j0 + active[member].k)])
                opt = active[:member] + active[member + 1:] + [c]
                # the order of the kept columns is active-without-member then c: matches `opt`
            g = Ge.select(keep)
            dep = dependent_columns(g.all[:-1, :-1])
            if dep is not None:
                names = []
                j = 0
                for a in opt:
                    if np.any(np.abs(dep[j:j + a.k]) > 1e-3):
                        names.append(a.name)
                    j += a.k
                key = tuple(sorted(set(names)))
                if key not in equivalences and len(key) > 1:
                    equivalences[key] = {"candidates": list(key), "reason": equivalence_reason(set(key)),
                                         "found_with": c.label}
                continue
            lo, hi = _bounds(opt)
            cv_o, per_o = cv_mse(g, F, lo, hi)
            options.append({"cand": c, "member": member, "opt": opt, "cv": cv_o, "per": per_o,
                            "k": sum(a.k for a in opt)})
        if step == 0:
            ranking = _ranking(options, cv_cur, lambda a, b: T.margin(a, b, cv_cur))
        if not options or step == 3 * s.max_effects:
            break
        options.sort(key=lambda o: o["cv"])
        best = options[0]
        near = [o for o in options if o["cv"] * (1.0 - T.margin(o, best, cv_cur)) <= best["cv"]]
        prefer = min(near, key=lambda o: (o["k"], o["cv"]))
        order = [prefer] + [o for o in options if o is not prefer]
        accepted = None
        step_rej = []
        for o in order[:12]:
            why, new = _check(T, o, cur, cv_cur, per_cur, s)
            rec = {"name": o["cand"].label, "cv_gain_pct": 100.0 * (1.0 - o["cv"] / cv_cur)}
            if o["member"] is not None:
                rec["replaces"] = active[o["member"]].label
            if why is None:
                n_fit = T.y.size
                rec["bic_drop"] = (bic(rss_of(cur), n_fit, n_eff, sum(a.k for a in active))
                                   - bic(rss_of(new), n_fit, n_eff, o["k"]))
                accepted = (o, new, rec)
                break
            rec["reason"] = why
            step_rej.append(rec)
            if o is prefer and prefer is not best and why.startswith("held-out gain"):
                continue
        rejected.extend(r for r in step_rej if r["name"] not in {x["name"] for x in rejected})
        if accepted is None:
            steps.append({"accepted": None, "n_eff": n_eff, "cv_mse": cv_cur,
                          "tried": step_rej[:5]})
            break
        o, new, rec = accepted
        rival = _tied_look_alike(T, o, options, cv_cur)
        if rival is not None:
            rec["look_alike"] = rival
        if prefer is not best and o is prefer:
            rec["preferred_over"] = {"name": best["cand"].label,
                                     "cv_gain_pct": 100.0 * (1.0 - best["cv"] / cv_cur),
                                     "why": f"within the {100 * s.margin:g} % margin with fewer coefficients"}
        steps.append({"accepted": rec, "n_eff": n_eff, "cv_mse": cv_cur, "tried": step_rej[:5]})
        active, cur = o["opt"], new
        # refit everything accepted: an effect that no longer holds up is dropped, and a richer variant that no
        # longer beats its simpler one by the margin gives way to it
        while True:
            bad = next(((i, w) for i in range(n_nominal, len(active)) if (w := T.implausible(cur, i))), None)
            if bad is not None:
                dropped.append({"name": active[bad[0]].label, "after": rec["name"], "reason": bad[1]})
                active = active[:bad[0]] + active[bad[0] + 1:]
                cur = T.fit(active)
                continue
            simp = _simpler_variant(T, active, cur, pool, n_nominal)
            if simp is None:
                break
            i, c, why = simp
            dropped.append({"name": active[i].label, "after": rec["name"], "reason": why, "replaced_by": c.label})
            active = active[:i] + active[i + 1:] + [c]
            cur = T.fit(active)

    after = _final_sigma(cur)
    chosen = active[n_nominal:]
    nom, nom_sig = {}, {}
    for i, c in enumerate(nominal):
        ph = c.physical(after.coef[i])
        sg = _sigma_physical(c, after.coef[i], after.cov_of(i), ph)
        nom.update(ph)
        nom_sig.update(sg)
    look_alike = {st["accepted"]["name"]: st["accepted"].get("look_alike") for st in steps if st["accepted"]}
    effects = []
    for j, c in enumerate(chosen):
        i = n_nominal + j
        ph = c.physical(after.coef[i])
        sg = _sigma_physical(c, after.coef[i], after.cov_of(i), ph)
        effects.append({"name": c.name, "target": c.target, "parameters": {**ph, **c.fixed},
                        "sigma": sg, "relative_sigma_pct": {k: _rel(sg[k], ph[k]) for k in sg},
                        "ci95": {k: Z95 * v for k, v in sg.items()},
                        "bounds": {nm: [float(lo), float(hi)] for nm, lo, hi in zip(c.coef_names, c.lower, c.upper)
                                   if c.to_physical is None}})
        if look_alike.get(c.label):
            effects[-1]["look_alike"] = look_alike[c.label]
    diag = {
        "selection_steps": steps,
        "rejected": rejected,
        "dropped": dropped,
        "equivalent": list(equivalences.values()),
        "n_fit_rows": int(y.size),
        "n_eff_before": before.n_eff,
        "n_eff_after": after.n_eff,
        "sigma_inflation": after.sigma_inflation,
        "cond_W": _cond(after.X),
        "cond_W_unit_columns": _cond(after.X / np.sqrt(np.clip(np.mean(after.X ** 2, axis=0), 1e-300, None)))
        if after.X.shape[1] else None,
        "fit_rows": {"before": fit_metrics(y, before.pred), "after": fit_metrics(y, after.pred)},
    }
    return TraceResult(nom, nom_sig, chosen, effects, ranking, before.pred, after.pred, before, after, diag)


def _tied_look_alike(T: _Tracer, o: dict, options: list[dict], cv_cur: float) -> dict | None:
    """The best other option of another group that the held-out data cannot tell from ``o`` -- its held-out
    error within the margin of ``o``'s and, fitted together with it, estimates correlated by ``collinear`` or
    more -- as ``{"name", "cv_gain_pct", "correlation", "separable"}``; ``separable``: ``o`` stays off its bounds
    with an interval that excludes zero when fitted beside it. None when there is no such rival."""
    if o["member"] is not None:
        return None
    for r in sorted(options, key=lambda q: q["cv"]):
        c = r["cand"]
        if r is o or r["member"] is not None or c.group == o["cand"].group:
            continue
        if r["cv"] * (1.0 - T.margin(o, r, cv_cur)) > o["cv"]:
            break                                           # sorted: no later one is within the margin either
        f = T.fit(o["opt"] + [c])
        i = len(o["opt"]) - 1
        rho = _pair_correlation(f, i, i + 1)
        if rho < T.s.collinear:
            continue
        return {"name": c.label, "cv_gain_pct": 100.0 * (1.0 - r["cv"] / cv_cur), "correlation": rho,
                "separable": T.implausible(f, i) is None}
    return None


def _pair_correlation(f: Fit, i: int, k: int) -> float:
    """Largest |correlation| between the coefficients of candidates ``i`` and ``k`` of the fit."""
    d = np.sqrt(np.clip(np.diag(f.cov), 1e-300, None))
    offs = list(_offsets(f.cands))
    (_, ji, ci), (_, jk, ck) = offs[i], offs[k]
    return float(np.max(np.abs(f.cov[ji:ji + ci.k, jk:jk + ck.k] / np.outer(d[ji:ji + ci.k], d[jk:jk + ck.k]))))


def _max_correlation(f: Fit, i: int, n_skip: int) -> tuple[float, str]:
    """Largest |correlation| between candidate ``i``'s coefficients and those of the other effects (not the first
    ``n_skip``, the nominal terms), and that effect's label."""
    d = np.sqrt(np.clip(np.diag(f.cov), 1e-300, None))
    R = f.cov / np.outer(d, d)
    offs = list(_offsets(f.cands))
    _, ji, ci = offs[i]
    best, who = 0.0, ""
    for k, jk, ck in offs:
        if k == i or k < n_skip:
            continue
        r = float(np.max(np.abs(R[ji:ji + ci.k, jk:jk + ck.k])))
        if r > best:
            best, who = r, ck.label
    return best, who


def _final_sigma(f: Fit) -> Fit:
    """The reported fit: covariance ``sigma^2 (W^T W)^-1`` with ``sigma^2`` the residual variance on its effective
    sample size, i.e. inflated by ``max(sigma_inflation, n / n_eff)`` of the final residual (the model is complete
    now, so what correlation its residual has is the noise's)."""
    n = f.residual.size
    want = max(f.sigma_inflation, n / max(f.n_eff, 1.0))
    if want <= f.sigma_inflation:
        return f
    g = copy.copy(f)
    g.cov = f.cov * (want / f.sigma_inflation)
    g.sigma_inflation = want
    return g


def _ranking(options: list[dict], cv_cur: float, margin) -> list[dict]:
    """Every candidate alone on the nominal model, best held-out gain first; a richer variant that does not beat
    a simpler one of its group by the margin ranks right after it (the order the selection would take)."""
    score = {}
    for o in options:
        c = o["cand"]
        sc = o["cv"]
        for q in options:
            v = q["cand"]
            if v.group == c.group and v.k < c.k and q["cv"] * (1.0 - margin(q, o)) <= o["cv"]:
                sc = max(sc, q["cv"] * (1.0 + 1e-9))
        score[id(o)] = sc
    return [{"name": o["cand"].label, "target": o["cand"].target, "cv_gain_pct": 100.0 * (1.0 - o["cv"] / cv_cur)}
            for o in sorted(options, key=lambda o: score[id(o)])]


def _simpler_variant(T: _Tracer, active: list[Candidate], cur: Fit, pool: list[Candidate],
                     n_nominal: int) -> tuple[int, Candidate, str] | None:
    """An accepted effect whose simpler variant (same group, fewer coefficients) is within the margin of it on
    held-out data and passes the plausibility test: ``(index, variant, reason)``."""
    cv_cur = T.cv(active, cur)
    for i in range(n_nominal, len(active)):
        a = active[i]
        for c in pool:
            if c.group != a.group or c.k >= a.k or c in active:
                continue
            opt = active[:i] + active[i + 1:] + [c]
            new = T.fit(opt)
            cv_o = T.cv(opt, new)
            mg = max(T.s.margin, T.gain_floor(a.k - c.k, cv_cur))
            if cv_o * (1.0 - mg) <= cv_cur and T.implausible(new, len(opt) - 1) is None:
                return i, c, (f"{c.label} does as well on held-out data (error {100 * (cv_o / cv_cur - 1):+.2f} %, "
                              f"margin {100 * mg:.3g} %) with fewer coefficients")
    return None


def _check(T: _Tracer, o: dict, cur: Fit, cv_cur: float, per_cur: np.ndarray,
           s: Settings) -> tuple[str | None, Fit | None]:
    gain = 1.0 - o["cv"] / cv_cur
    need = s.margin if o["member"] is not None else s.min_cv_gain
    if gain < need:
        return f"held-out gain {100 * gain:.2f} % < {100 * need:g} %", None
    d = per_cur - o["per"]
    if np.sum(d > 0) * 2 <= d.size:
        return f"held-out gain {100 * gain:.2f} % comes from {int(np.sum(d > 0))} of {d.size} blocks only", None
    k = o["cand"].k
    floor = T.gain_floor(k, cv_cur)
    if gain <= floor:
        return f"held-out gain {100 * gain:.2f} % is below its noise floor {100 * floor:.2f} % (k = {k})", None
    new = T.fit(o["opt"])
    i = len(o["opt"]) - 1
    why = T.implausible(new, i)
    if why:
        return why, None
    if o["member"] is None and gain < s.collinear_gain:
        rho, other = _max_correlation(new, i, n_skip=T.n_nominal)
        if rho >= s.collinear:
            return (f"a look-alike of {other} (estimates correlated {rho:.2f}): its held-out gain "
                    f"{100 * gain:.2f} % < {100 * s.collinear_gain:g} %"), None
    if o["member"] is None and s.min_effect_pct > 0:
        contrib = new.X[:, -o["cand"].k:] @ new.coef[i]
        size = max(100.0 * float(np.sqrt(np.mean(contrib[m] ** 2) / max(np.mean(T.y[m] ** 2), 1e-300)))
                   for m in T.channels.values() if m.any())
        if size < s.min_effect_pct:
            return f"its contribution is {size:.2f} % of the RMS of every channel (< {s.min_effect_pct:g} %)", None
    why = T.worse_channel(cur, new)
    if why:
        return why, None
    return None, new


def _sigma_physical(c: Candidate, coef: np.ndarray, C: np.ndarray, p: dict[str, float]) -> dict[str, float]:
    """Standard deviations of the physical parameters (delta method with a numerical Jacobian)."""
    if c.to_physical is None:
        return {nm: float(math.sqrt(max(C[j, j], 0.0))) for j, nm in enumerate(c.coef_names)}
    names = list(p)
    J = np.zeros((len(names), c.k))
    for j in range(c.k):
        h = 1e-6 * max(abs(coef[j]), 1e-12)
        cp, cm = coef.copy(), coef.copy()
        cp[j] += h
        cm[j] -= h
        pp, pm = c.physical(cp), c.physical(cm)
        for i, nm in enumerate(names):
            J[i, j] = (pp[nm] - pm[nm]) / (2 * h)
    V = J @ C @ J.T
    return {nm: float(math.sqrt(max(V[i, i], 0.0))) for i, nm in enumerate(names)}


def _rel(sig: float, val: float) -> float | None:
    return 100.0 * sig / abs(val) if val != 0 else None


def _cond(X: np.ndarray) -> float | None:
    if X.shape[1] == 0:
        return None
    sv = np.linalg.svd(X, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
