"""Candidate effects of the rig tracer, in the simulator's vocabulary (``sim_backends/effects.py``) where it has
the effect, and for the measurement chain where it does not (a calibration-matrix error, mains hum).

Crank-torque candidates (``current_library``) are in motor-current units, stacked crank 1 then crank 2: the
motor needs ``dI = -q / (km i eta)`` for a torque ``q`` acting on the crank. FSM candidates (``wrench_library``)
are in wrench units (N, Nm) at the FSM origin, stacked channel-major. Each list holds full-rate columns (one
row per sample of the runs' grids) for :class:`~rig.analysis.trace.runs` to reduce, weight and demean; the
candidates that act on the model's *output* (a sensor or channel gain, cross-talk, a DAQ delay) are built on
the current model's prediction instead (:class:`Layout`, ``Candidate.build``), so a delay delays the
aerodynamic load already accepted and a gain scales it.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rig.analysis.trace.library import Candidate, amp_phase

WRENCH_NAMES = ("fx", "fy", "fz", "mx", "my", "mz")
#: below this pre-estimated delay the daq_delay candidate is the first-order term -tau dW/dt
MIN_SECANT_DELAY_S = 2.5e-4
#: the delay pre-search covers 0..this
MAX_DELAY_SEARCH_S = 0.1
#: mains frequencies tried as hum
MAINS_HZ = (50.0, 60.0)


def stack2(a: np.ndarray) -> np.ndarray:
    """(n, 2) -> (2n,) crank 1 then crank 2."""
    return np.concatenate([a[:, 0], a[:, 1]])


def tilted(model, angle_deg: float):
    """A shallow copy of the model with gravity rotated about the FSM x axis (as the simulator's mount_tilt)."""
    m = copy.copy(model)
    a = math.radians(angle_deg)
    gx, gy, gz = model.g_vec
    m.g_vec = (gx, math.cos(a) * gy - math.sin(a) * gz, math.sin(a) * gy + math.cos(a) * gz)
    return m


def _flap_terms(model, phi, dphi):
    from rig.model.kinematics import fourbar_state

    g = model.geometry
    st = [fourbar_state(phi[:, k] + g.crank_zero, g) for k in range(2)]
    d = np.stack([st[0].dpsi, st[1].dpsi], axis=1)
    rate = -0.5 * (d[:, 0] * dphi[:, 0] + d[:, 1] * dphi[:, 1])
    return st, d, rate


def angle_sensitivity(f: Callable[[np.ndarray], np.ndarray], phi: np.ndarray, step_rad: float = 1e-4
                      ) -> list[np.ndarray]:
    """``d f / d phi_k`` per degree, k = crank 1, 2, by central differences at fixed rates (``f(phi)`` returns
    (n, m))."""
    out = []
    for k in range(2):
        hp, hm = phi.copy(), phi.copy()
        hp[:, k] += step_rad
        hm[:, k] -= step_rad
        out.append((f(hp) - f(hm)) / (2 * step_rad) * (math.pi / 180.0))
    return out


def zero_offset_candidates(name_target: str, per_crank: list[np.ndarray], stack) -> list[Candidate]:
    """``crank_zero_offset``: the encoders' zero is off the model's rest angle by a constant (the cranks sagged
    before the motors held them: tilt, cogging detents), so the true angle is ``measured + offset_deg``; the
    channel changes by ``d model / d phi_k * offset`` to first order. ``axis`` 1 or 2 (one crank), 0 (both,
    each its own offset)."""
    c1, c2 = (stack(p) for p in per_crank)
    return [
        Candidate("crank_zero_offset", name_target, c1, ("offset_deg",), (-20.0,), (20.0,), fixed={"axis": 1},
                  group="crank_zero_offset"),
        Candidate("crank_zero_offset", name_target, c2, ("offset_deg",), (-20.0,), (20.0,), fixed={"axis": 2},
                  group="crank_zero_offset"),
        Candidate("crank_zero_offset", name_target, np.stack([c1, c2], axis=1), ("offset_1_deg", "offset_2_deg"),
                  (-20.0, -20.0), (20.0, 20.0), fixed={"axis": 0}, group="crank_zero_offset"),
    ]


def second_order_angle_effects(lib: list[Candidate], model, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray,
                               reduce: Callable[[np.ndarray], np.ndarray], residual: np.ndarray,
                               step_rad: float = 1e-3, iterations: int = 8) -> list[Candidate]:
    """``lib`` (FSM, fit rows) with its ``crank_zero_offset`` and ``backlash`` candidates built on their own
    estimate (``on_input``; the joint refit iterates them). Both shift the crank angles, by ``d_k`` (an offset:
    constant; play of width ``w``: ``-w/2 sign(tau_k)``), and the wrench changes by
    ``f(phi + d) - f(phi) = sum_k d_k (df/dphi_k + 1/2 sum_l d_l d2f/dphi_k dphi_l) + O(d^3)``: each column is
    the tangent plus half the second derivatives times the current shifts. Tangent columns alone leave the
    second-order remainder, which on one speed the two-crank offset variant takes up (an added 1.5 deg on crank 1
    then reads about +0.2 / -0.2 deg more on the two cranks). Before any estimate (scoring) the columns are taken
    at the values that fit ``residual`` (the nominal residual) with them, without their bounds; the same residual
    gives play on a crank whose torque never reverses a width of twice the offset, so the two stay one choice.
    ``reduce`` maps full-rate stacked (channel-major) columns to fit rows; second derivatives by central
    differences of ``step_rad``, per degree squared."""
    deg = math.pi / 180.0
    h = step_rad
    st = lambda a: a.T.reshape(-1)
    f = lambda q: model.reaction_wrench(q, dphi, ddphi)

    def at(d1: float, d2: float) -> np.ndarray:
        q = phi.copy()
        q[:, 0] += d1
        q[:, 1] += d2
        return f(q)

    f0 = at(0.0, 0.0)
    hess = {(0, 0): (at(h, 0.0) - 2 * f0 + at(-h, 0.0)) / (h * h) * deg * deg,
            (1, 1): (at(0.0, h) - 2 * f0 + at(0.0, -h)) / (h * h) * deg * deg,
            (0, 1): (at(h, h) - at(h, -h) - at(-h, h) + at(-h, -h)) / (4 * h * h) * deg * deg}
    hess[(1, 0)] = hess[(0, 1)]
    sgn = np.sign(model.generalized_forces(phi, dphi, ddphi))
    H = {k: reduce(st(v)[:, None])[:, 0] for k, v in hess.items() if k != (1, 0)}
    H[(1, 0)] = H[(0, 1)]
    cranks = {0: (0, 1), 1: (0,), 2: (1,)}

    def builder(c: Candidate):
        axis = int(c.fixed["axis"])
        ks = cranks[axis]
        if c.name == "crank_zero_offset":
            T = [c.columns[:, j] for j in range(c.k)] if axis == 0 else [c.columns[:, 0]]

            def cols(coef: np.ndarray) -> np.ndarray:
                d = dict(zip(ks, (float(v) for v in coef)))
                return np.stack([T[j] + 0.5 * sum(d[l] * H[(k, l)] for l in ks) for j, k in enumerate(ks)], axis=1)
            return cols
        # backlash: d_k = -w/2 s_k on the variant's cranks
        B = c.columns[:, 0]
        Q = reduce(st(0.25 * sum(sgn[:, k:k + 1] * sgn[:, l:l + 1] * hess[(k, l)] for k in ks for l in ks))[:, None])
        return lambda coef: (B + 0.5 * float(coef[0]) * Q[:, 0])[:, None]

    out = []
    for c in lib:
        if c.name not in ("crank_zero_offset", "backlash"):
            out.append(c)
            continue
        cols = builder(c)
        d = np.zeros(c.k)
        lim = max(max(abs(v) for v in c.lower), max(abs(v) for v in c.upper))
        for _ in range(iterations):
            # the point the columns are taken at, not an estimate: a play fitted as a negative width still has
            # the columns of the offset it matches (its bounds apply in the fit)
            d = np.clip(np.linalg.lstsq(cols(d), residual, rcond=None)[0], -lim, lim)
        n = copy.copy(c)
        n.columns, n.raw, n.on_input = None, None, True
        n.build = lambda pred, coef, cols=cols, d0=d: cols(d0 if coef is None else coef)
        out.append(n)
    return out


DIRECTIONS = ("positive", "negative")


def model_friction(model) -> dict:
    """The model's crank friction, the tracer's starting point: per crank (``crank1``, ``crank2``) the Coulomb
    friction [Nm] and the viscous friction beyond ``damping_nms_rad`` [Nms/rad] per direction of motion with
    their 1-sigma, plus ``damping_nms_rad``, ``smoothing_rad_s`` and ``source`` (``rig identify
    --write-params`` fills them; all zero by default)."""
    fr = model.params.friction
    out: dict = {f"crank{k}": {n: getattr(c, n).model_dump() for n in
                               ("coulomb_nm", "viscous_nms_rad", "coulomb_sigma_nm", "viscous_sigma_nms_rad")}
                 for k, c in enumerate(fr.cranks(), 1)}
    out.update(damping_nms_rad=model.d, smoothing_rad_s=fr.smoothing_rad_s, source=fr.source, any=fr.any)
    return out


def friction_start(model, name: str, axis: int) -> dict[str, dict[str, dict[str, float]]]:
    """What a friction candidate changes, per crank it acts on and direction: the model's Coulomb friction
    (``coulomb_friction``), or its whole viscous coefficient, damping included (``viscous_friction``), as
    ``{"value": {"crank1": {"positive": .., "negative": ..}, ...}, "sigma": {...}}`` (``sigma``: the 1-sigma
    the parameters file gives, 0 for the damping)."""
    fr = model.params.friction.cranks()
    val: dict = {}
    sig: dict = {}
    for k in ((1, 2) if axis == 0 else (axis,)):
        c = fr[k - 1]
        if name == "coulomb_friction":
            val[f"crank{k}"] = {dr: float(getattr(c.coulomb_nm, dr)) for dr in DIRECTIONS}
            sig[f"crank{k}"] = {dr: float(getattr(c.coulomb_sigma_nm, dr)) for dr in DIRECTIONS}
        else:
            val[f"crank{k}"] = {dr: float(model.d + getattr(c.viscous_nms_rad, dr)) for dr in DIRECTIONS}
            sig[f"crank{k}"] = {dr: float(getattr(c.viscous_sigma_nms_rad, dr)) for dr in DIRECTIONS}
    return {"value": val, "sigma": sig}


def _friction_changes(model, name: str, axis: int, coef: str):
    """``model_changes`` of a friction candidate: the model's values plus the change, with its sigma (the
    start is a fixed part of the regression, so the total's sigma on these data is the change's). Viscous
    friction on both cranks goes into ``damping_nms_rad``."""
    start = friction_start(model, name, axis)["value"]

    def changes(p: dict, sigma: dict | None = None) -> dict:
        d, sg = float(p[coef]), float((sigma or {}).get(coef, 0.0))
        if name == "viscous_friction" and axis == 0:
            return {"damping_nms_rad": model.d + d}
        key, skey = (("coulomb_nm", "coulomb_sigma_nm") if name == "coulomb_friction" else
                     ("viscous_nms_rad", "viscous_sigma_nms_rad"))
        base = 0.0 if name == "coulomb_friction" else model.d
        return {"friction": {ck: {key: {dr: v + d - base for dr, v in vals.items()},
                                  skey: {dr: sg for dr in vals}} for ck, vals in start.items()}}
    return changes


def current_library(model, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray) -> list[Candidate]:
    """Crank-torque candidates in motor-current units (full-rate rows, stacked crank 1 then crank 2).

    The friction candidates fit a *change* to the model's friction (:func:`model_friction`: the identified one
    of a parameters file, else none beyond the damping), bounded below by minus the model's value so that the
    total never goes negative; ``start`` holds what they change."""
    kt = model.torque_per_amp
    cands: list[Candidate] = []
    identified = model.params.friction.any

    def axis_variants(name, per_crank, coef, hi):
        for axis in (0, 1, 2):
            col = per_crank.copy()
            if axis == 1:
                col[:, 1] = 0.0
            elif axis == 2:
                col[:, 0] = 0.0
            start = friction_start(model, name, axis)
            lo = -min(v for vals in start["value"].values() for v in vals.values())
            cands.append(Candidate(name, "crank", stack2(col), (coef,), (lo,), (hi,), fixed={"axis": axis},
                                   group=name, start=start if identified else None,
                                   model_changes=_friction_changes(model, name, axis, coef)))

    axis_variants("coulomb_friction", np.sign(dphi) / kt, "torque_nm", 2.0)
    axis_variants("viscous_friction", dphi / kt, "coefficient_nms_rad", 10.0)
    # aero_quadratic: f = -drag * rate|rate| at L; q_k = L f (-d_k / 2)  ->  dI_k = -q_k / kt
    st, d, rate = _flap_terms(model, phi, dphi)
    L = float(model.params.wing.com_from_root_m)
    aero = -(0.5 * L * d * (rate * np.abs(rate))[:, None]) / kt
    cands.append(Candidate("aero_quadratic", "crank", stack2(aero), ("drag_n_s2",), (0.0,), (1.0,)))
    # cogging: q = A sin(k phi + ph) = a sin(k phi) + b cos(k phi), a ripple at k |phi'| / 2 pi (the fastest
    # 1 % of the samples aside)
    w_top = float(np.percentile(np.abs(dphi), 99.0)) if dphi.size else 0.0
    for per in range(1, 9):
        k = per * float(model.gear_ratio)
        cols = np.stack([stack2(-np.sin(k * phi) / kt), stack2(-np.cos(k * phi) / kt)], axis=1)
        cands.append(Candidate("cogging", "crank", cols, ("a_sin", "b_cos"), (-1.0, -1.0), (1.0, 1.0),
                               to_physical=amp_phase("amplitude_nm", "phase_rad"),
                               fixed={"periods_per_motor_rev": per, "axis": 0}, group="cogging", joint_test=True,
                               content_hz=k * w_top / (2 * math.pi)))
    # inertia_error: J_r grows by fraction * J_axis  ->  dtau = fraction * J_axis * ddphi
    j_axis = model.params.j_axis_kgm2
    cands.append(Candidate("inertia_error", "crank", stack2(j_axis * ddphi / kt), ("fraction",), (-0.5,), (2.0,),
                           model_changes=lambda p, s=None: {"inertia": {"j_axis_kgm2": j_axis * (1 + p["fraction"])}}))
    # stiffness_error: spring torque scaled by (1 + fraction)
    delta = st[0].psi - st[1].psi - model.geometry.pin_offset
    f = model.kt * delta
    spring_tau = np.stack([f * st[0].dpsi, -f * st[1].dpsi], axis=1)       # = -coupling (spring part)
    kt_w = model.kt
    cands.append(Candidate("stiffness_error", "crank", stack2(spring_tau / kt), ("fraction",), (-0.9,), (5.0,),
                           model_changes=lambda p, s=None: {"wing": {"torsional_stiffness_nm_rad": kt_w * (1 + p["fraction"])}}))
    # mount_tilt (linearised around 0 by a central difference of +-0.5 deg)
    hp = tilted(model, 0.5).generalized_forces(phi, dphi, ddphi)
    hm = tilted(model, -0.5).generalized_forces(phi, dphi, ddphi)
    cands.append(Candidate("mount_tilt", "crank", stack2((hp - hm) / kt), ("angle_deg",), (-30.0,), (30.0,)))
    sens = angle_sensitivity(lambda p: model.inverse_dynamics(p, dphi, ddphi)[0], phi)
    cands += zero_offset_candidates("crank", sens, stack2)
    return cands


@dataclass
class Layout:
    """Fit rows of one channel group: ``n_ch`` channels stacked channel-major, each over the runs' rows
    (``lens``, times ``t``); rows weighted per channel (``weights``) and, with ``blocks``, demeaned per
    channel and run (the set-up's weight, a servo error's integration constant)."""

    n_ch: int
    lens: list[int]
    t: list[np.ndarray]
    weights: np.ndarray
    blocks: np.ndarray | None = None

    @property
    def N(self) -> int:
        return int(sum(self.lens))

    def post(self, col: np.ndarray) -> np.ndarray:
        """Project out the per-block means (when demeaned) of stacked columns (rows, k)."""
        if self.blocks is None:
            return col
        return col - block_means(col, self.blocks)

    def samples(self, v: np.ndarray) -> np.ndarray:
        """Stacked weighted rows (n_ch N,) -> (N, n_ch) in channel units."""
        return v.reshape(self.n_ch, self.N).T / self.weights[None, :]

    def stacked(self, W: np.ndarray) -> np.ndarray:
        """(N, n_ch) channel units -> stacked weighted rows (n_ch N,)."""
        return (W * self.weights[None, :]).T.reshape(-1)


def block_means(v: np.ndarray, blk: np.ndarray) -> np.ndarray:
    """Each row replaced by the mean of its block (``v`` (N,) or (N, k); ``blk`` (N,) small ints)."""
    cnt = np.bincount(blk).astype(float)
    cnt[cnt == 0] = 1.0
    if v.ndim == 1:
        return (np.bincount(blk, weights=v) / cnt)[blk]
    return np.stack([(np.bincount(blk, weights=v[:, j]) / cnt)[blk] for j in range(v.shape[1])], axis=1)


def shift_runs(W: np.ndarray, L: Layout, delay_s: float) -> np.ndarray:
    """``W(t - delay)`` per run (``W`` (N, m)): a cubic spline through each run's samples (the grid is coarse
    next to the wrench's harmonics: linear interpolation is 4 % off at a tenth of the sample rate); the first
    ``delay`` of a run holds its first row."""
    from scipy.interpolate import CubicSpline

    out = np.empty_like(W)
    i = 0
    for n, t in zip(L.lens, L.t):
        seg = W[i:i + n]
        tt = np.clip(t - delay_s, t[0], t[-1])
        out[i:i + n] = CubicSpline(t, seg, axis=0)(tt)
        i += n
    return out


def delay_presearch_s(pred_w: np.ndarray, meas_w: np.ndarray, L: Layout) -> float:
    """The delay ``tau`` (0..MAX_DELAY_SEARCH_S) that best matches the model shifted by ``tau`` to the measured
    wrench (both stacked weighted rows, demeaned as the layout says): a 2 ms grid, then a bounded scalar search
    around its best."""
    from scipy.optimize import minimize_scalar

    Wm = L.samples(pred_w)
    y = meas_w

    def cost(tau: float) -> float:
        e = y - L.post(L.stacked(shift_runs(Wm, L, tau))[:, None])[:, 0]
        return float(e @ e)

    grid = np.arange(0.0, MAX_DELAY_SEARCH_S + 1e-9, 2e-3)
    c = [cost(float(t)) for t in grid]
    i = int(np.argmin(c))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi <= lo:
        return float(grid[i])
    r = minimize_scalar(cost, bounds=(float(lo), float(hi)), method="bounded", options={"xatol": 1e-6})
    return float(r.x) if r.fun <= c[i] else float(grid[i])


def output_candidates(L: Layout, calibration, delay0_s: float) -> list[Candidate]:
    """FSM candidates built on the current prediction (stacked weighted rows, in the layout's space):

    * ``sensor_gain`` (``fraction``, load-cell ``channel`` 0..6, 0 = all): the load cell's volts ``V = C^-1 W``
      scaled by ``1 + fraction``, through the calibration ``W = C V``;
    * ``channel_gain`` (``fraction``, wrench ``channel`` fx..mz): one channel of the calibrated wrench scaled
      (a calibration-matrix diagonal error);
    * ``crosstalk`` (``fraction``, ``from`` -> ``to``): a share of one channel in another (an off-diagonal one);
    * ``daq_delay`` (``delay_ms``): the wrench samples lag their time stamps, ``W(t - tau)``: the secant
      ``(W(t - tau) - W(t)) / tau`` at the current estimate (at first the pre-searched ``delay0_s``; the joint
      refit iterates it), or ``-tau dW/dt`` below ``MIN_SECANT_DELAY_S``.
    """
    C = np.asarray(calibration.volts_to_origin)
    out: list[Candidate] = []

    def col(fn):
        return lambda pred, coef: L.post(fn(pred, coef)[:, None])

    def sensor(l):
        def fn(pred, coef):
            W = L.samples(pred)
            V = np.linalg.solve(C, W.T).T
            if l == 0:
                dW = W
            else:
                dW = V[:, l - 1:l] * C[:, l - 1][None, :]
            return L.stacked(dW)
        return fn

    for l in range(7):
        out.append(Candidate("sensor_gain", "fsm", None, ("fraction",), (-0.5,), (0.5,), fixed={"channel": l},
                             group="sensor_gain", build=col(sensor(l))))
    N = L.N

    def chan(i):
        def fn(pred, coef):
            v = np.zeros_like(pred)
            v[i * N:(i + 1) * N] = pred[i * N:(i + 1) * N]
            return v
        return fn

    def xtalk(j, i):
        def fn(pred, coef):
            v = np.zeros_like(pred)
            v[i * N:(i + 1) * N] = pred[j * N:(j + 1) * N] * (L.weights[i] / L.weights[j])
            return v
        return fn

    for i, nm in enumerate(WRENCH_NAMES):
        out.append(Candidate("channel_gain", "fsm", None, ("fraction",), (-0.5,), (0.5,), fixed={"channel": i + 1},
                             group=f"channel_gain_{nm}", build=col(chan(i))))
    for j, a in enumerate(WRENCH_NAMES):
        for i, b in enumerate(WRENCH_NAMES):
            if i != j:
                out.append(Candidate("crosstalk", "fsm", None, ("fraction",), (-0.5,), (0.5,),
                                     fixed={"from": j + 1, "to": i + 1}, group=f"crosstalk_{a}_{b}",
                                     build=col(xtalk(j, i))))

    def delay(pred, coef):
        tau = (float(coef[0]) * 1e-3) if coef is not None else delay0_s
        W = L.samples(pred)
        if tau >= MIN_SECANT_DELAY_S:
            dW = (shift_runs(W, L, tau) - W) / (1e3 * tau)
        else:
            dW = np.empty_like(W)
            i = 0
            for n, t in zip(L.lens, L.t):
                dW[i:i + n] = -1e-3 * np.gradient(W[i:i + n], t, axis=0)
                i += n
        return L.stacked(dW)

    out.append(Candidate("daq_delay", "fsm", None, ("delay_ms",), (0.0,), (100.0,), build=col(delay)))
    return out


def wrench_library(model, phi, dphi, ddphi, t_from_start, t_abs, calibration=None, offsets: bool = True
                   ) -> list[Candidate]:
    """FSM candidates with full-rate columns in wrench units at the origin, stacked channel-major, unweighted:
    ``sensor_offset`` (volts; not when the set-up load is projected out: a constant is that load),
    ``sensor_drift`` (volts_per_s) per load-cell channel 0..6 through the calibration ``W = (A S^-1) V``,
    ``mount_tilt`` (angle_deg), ``backlash`` (width_deg, axis 0/1/2), ``crank_zero_offset``, ``aero_quadratic``
    (drag_n_s2) and ``mains_hum`` (50 and 60 Hz, an amplitude and phase per channel, on the recording's
    time base ``t_abs``)."""
    if calibration is None:
        from drivers.fsm.calibration import default_calibration

        calibration = default_calibration()
    C = np.asarray(calibration.volts_to_origin)
    n = phi.shape[0]
    st = lambda a: a.T.reshape(-1)                              # (N, 6) -> (6N,) channel-major
    cands: list[Candidate] = []
    for ch in range(7):
        sel = np.zeros(6)
        if ch == 0:
            sel[:] = 1.0
        else:
            sel[ch - 1] = 1.0
        off = np.tile(C @ sel, (n, 1))
        if offsets:
            cands.append(Candidate("sensor_offset", "fsm", st(off), ("volts",), (-10.0,), (10.0,),
                                   fixed={"channel": ch}, group="sensor_offset", additive=True))
        cands.append(Candidate("sensor_drift", "fsm", st(off * t_from_start[:, None]), ("volts_per_s",), (-1.0,),
                               (1.0,), fixed={"channel": ch}, group="sensor_drift", additive=True))
    tilt = tilted(model, 0.5).reaction_wrench(phi, dphi, ddphi) - tilted(model, -0.5).reaction_wrench(phi, dphi, ddphi)
    cands.append(Candidate("mount_tilt", "fsm", st(tilt), ("angle_deg",), (-30.0,), (30.0,)))
    sens = angle_sensitivity(lambda p: model.reaction_wrench(p, dphi, ddphi), phi)
    cands += zero_offset_candidates("fsm", sens, st)
    for axis, col in backlash_wrench_columns(model, phi, dphi, ddphi, sens).items():
        cands.append(Candidate("backlash", "fsm", st(col), ("width_deg",), (0.0,), (10.0,), fixed={"axis": axis},
                               group="backlash"))
    cands.append(Candidate("aero_quadratic", "fsm", st(aero_wrench_per_drag(model, phi, dphi)), ("drag_n_s2",),
                           (0.0,), (1.0,)))
    for f in MAINS_HZ:
        w = 2 * math.pi * f * t_abs
        s, c = np.sin(w), np.cos(w)
        cols = np.zeros((6 * n, 12))
        for j in range(6):
            cols[j * n:(j + 1) * n, 2 * j] = s
            cols[j * n:(j + 1) * n, 2 * j + 1] = c
        names = tuple(f"{p}_{nm}" for nm in WRENCH_NAMES for p in ("a_sin", "b_cos"))
        cands.append(Candidate("mains_hum", "fsm", cols, names, (-np.inf,) * 12, (np.inf,) * 12,
                               to_physical=_hum_physical, fixed={"frequency_hz": f}, group="mains_hum",
                               joint_test=True, additive=True, content_hz=f))
    return cands


def _hum_physical(c: np.ndarray) -> dict[str, float]:
    return {f"amplitude_{nm}": float(math.hypot(c[2 * j], c[2 * j + 1])) for j, nm in enumerate(WRENCH_NAMES)}


def backlash_wrench_columns(model, phi, dphi, ddphi, sens: list[np.ndarray] | None = None,
                            step_rad: float = 1e-4) -> dict[int, np.ndarray]:
    """Load change (n, 6) per degree of gearbox play, per ``axis`` variant (0 both cranks, 1, 2).

    With play the drive's encoder (PX) sits on the motor side, which leads the crank by ``+width/2`` while the
    motor pushes (torque > 0) and lags by ``width/2`` while it brakes, so the true crank angle is
    ``phi_PX - width/2 sign(tau)`` and the wrench ``W(phi_PX) - sum_k width/2 sign(tau_k) dW/dphi_k`` to first
    order. ``tau``: the nominal model's crank torques along the measured motion; ``dW/dphi_k`` by a central
    difference of ``step_rad`` at fixed rates and accelerations (``sens``: already computed, per degree)."""
    sgn = np.sign(model.generalized_forces(phi, dphi, ddphi))
    if sens is None:
        sens = angle_sensitivity(lambda p: model.reaction_wrench(p, dphi, ddphi), phi, step_rad)
    per = [-0.5 * sgn[:, k:k + 1] * sens[k] for k in range(2)]
    return {0: per[0] + per[1], 1: per[0], 2: per[1]}


def aero_wrench_per_drag(model, phi, dphi) -> np.ndarray:
    """Load on the sensor (n, 6) of a tangential drag ``f = -1 * rate|rate|`` at the wing centre (unit drag)."""
    from rig.model.kinematics import wing_kinematics

    wk = wing_kinematics(phi, model.geometry, dphi=dphi)
    th, rate = wk.flap_rad, wk.flap_rate_rad_s
    f = -rate * np.abs(rate)
    F = np.zeros((th.shape[0], 3))
    F[:, 1] = f * np.cos(th)
    F[:, 2] = -f * np.sin(th)
    L = float(model.params.wing.com_from_root_m)
    ry, rz = (float(x) for x in model.params.wing.root_yz_m)
    r = np.zeros_like(F)
    r[:, 1] = ry + L * np.sin(th)
    r[:, 2] = rz + L * np.cos(th)
    return np.concatenate([F, np.cross(r, F)], axis=1)
