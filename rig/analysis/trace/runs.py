"""The run tracer (issue 6 §2): rig runs traced against the nominal model driven by the *measured* motion.

Channels:

* ``current_1``, ``current_2`` -- measured motor currents vs ``RigModel.inverse_dynamics`` of the measured crank
  motion (angles -> Savitzky-Golay velocity and acceleration). Both cranks are fitted together (shared
  parameters; ``axis`` variants 1/2 for one crank only). Candidates are crank torques ``q`` (Nm at the crank,
  the simulator's sign: ``q`` acts on the crank), so the motor needs ``dI = -q / (km i eta)``:
  ``coulomb_friction`` (torque_nm), ``viscous_friction`` (coefficient_nms_rad), ``aero_quadratic`` (drag_n_s2),
  ``cogging`` (amplitude_nm, phase_rad; periods_per_motor_rev tried 1..8), ``inertia_error`` (fraction),
  ``stiffness_error`` (fraction), ``mount_tilt`` (angle_deg, linearised).
* ``fx fy fz mx my mz`` -- measured FSM wrench vs the model's reaction wrench, each channel weighted by
  1/RMS of its measurement: ``sensor_offset`` (volts), ``sensor_drift`` (volts_per_s), ``sensor_gain``
  (fraction) per load-cell channel 0..6 through the calibration ``W = (A S^-1) V``; ``daq_delay`` (delay_ms,
  first order ``-tau dW/dt``), ``mount_tilt`` (angle_deg), ``aero_quadratic`` (drag_n_s2).

* ``servo_error_1``, ``servo_error_2`` (+ the derived ``phase_error`` = e_1 - e_2 in degrees) -- the measured
  servo error ``p_ref - p`` per crank vs the drive law inverted (``e = i / C(s)``, the cascade with the recorded
  gains) on the current the nominal model needs along the *reference* motion: the current candidates through
  ``1 / C(s)`` (target ``servo``) and ``clock_skew`` (ppm, per drive; target ``drive``). See :func:`_trace_servo`.

Several runs (frequencies, phases) are traced together: look-alikes (Coulomb ~ const, viscous ~ omega,
quadratic ~ omega^2) separate only across a campaign. ``backlash`` (width_deg, axis 0/1/2) is an FSM candidate:
the crank lags/leads the encoder by width/2 with the sign of the torque (:func:`backlash_wrench_columns`).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.analysis.trace.decide import fit_metrics
from rig.analysis.trace.engine import TraceResult, trace_residual
from rig.analysis.trace.library import Candidate, zero_velocity_mask_cols
from rig.analysis.trace.select import fold_ids
from rig.analysis.trace.signals import (
    TraceInputError,
    derivatives,
    sample_rate_hz,
    sg_window,
)

WRENCH_NAMES = ("fx", "fy", "fz", "mx", "my", "mz")
#: FSM channel weights are 1/max(RMS, this x the largest channel RMS)
WEIGHT_FLOOR_FRACTION = 1e-3


@dataclass
class RunArrays:
    """One run: ``t_s`` (n,), measured crank angles ``phi_rad`` (n, 2), optionally ``current_a`` (n, 2) and the
    FSM wrench ``wrench`` (n, 6) at the FSM origin (N, Nm), on one time base."""

    t_s: np.ndarray
    phi_rad: np.ndarray
    current_a: np.ndarray | None = None
    wrench: np.ndarray | None = None
    name: str = "run"
    #: per crank, the servo error ``p_ref - p`` [rad] (n, 2), the reference angle ``p_ref`` [rad] (n, 2), and the
    #: drive cascades (two :class:`rig.control.cascade.CascadeGains`): the servo-error channel needs all three
    servo_error_rad: np.ndarray | None = None
    reference_rad: np.ndarray | None = None
    servo_gains: tuple | None = None


@dataclass
class _Prepared:
    t: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    cur: np.ndarray | None
    wrench: np.ndarray | None
    t_from_start: np.ndarray
    servo: np.ndarray | None = None
    ref: np.ndarray | None = None
    gains: tuple | None = None
    fs: float = 0.0
    ref_motion: tuple | None = None      # (phi, dphi, ddphi) of the reference, (n, 2) each


def _prepare(run: RunArrays, polyorder: int = 4) -> _Prepared:
    t = np.asarray(run.t_s, float)
    phi = np.asarray(run.phi_rad, float)
    if phi.shape != (t.size, 2):
        raise TraceInputError(f"run {run.name!r}: phi_rad must have shape (n, 2) with n = len(t_s) = {t.size}, "
                              f"got {phi.shape}")
    fs = sample_rate_hz(t, f"run {run.name!r} t_s")
    f0 = max(dominant_hz(phi[:, 0], fs), dominant_hz(phi[:, 1], fs))
    w = sg_window(fs, HARMONICS * f0, polyorder, cutoff_factor=2.0, n=t.size)
    ph, dphi, ddphi = derivatives(phi, fs, w, polyorder)
    keep = slice(w // 2, t.size - w // 2)
    cur = None if run.current_a is None else np.asarray(run.current_a, float)[keep]
    wr = None if run.wrench is None else np.asarray(run.wrench, float)[keep]
    sv = None if run.servo_error_rad is None else np.asarray(run.servo_error_rad, float)[keep]
    rf = None if run.reference_rad is None else np.asarray(run.reference_rad, float)[keep]
    for nm, arr, k in (("current_a", cur, 2), ("wrench", wr, 6), ("servo_error_rad", sv, 2),
                       ("reference_rad", rf, 2)):
        if arr is not None and arr.shape[1:] != (k,):
            raise TraceInputError(f"run {run.name!r}: {nm} must have shape (n, {k}), got {arr.shape}")
    if sv is not None and (rf is None or run.servo_gains is None or len(run.servo_gains) != 2):
        raise TraceInputError(f"run {run.name!r}: servo_error_rad needs reference_rad and servo_gains "
                              f"(two drive cascades) as well")
    out = _Prepared(t[keep], ph[keep], dphi[keep], ddphi[keep], cur, wr, t[keep] - t[0], sv, rf,
                    run.servo_gains, fs)
    if rf is not None:
        # the reference motion (noise-free: no time-stamp jitter), on the measured angle's level
        r_all = np.asarray(run.reference_rad, float)
        r_all = r_all + np.mean(phi - r_all, axis=0)[None, :]
        rp, rdp, rddp = derivatives(r_all, fs, w, polyorder)
        out.ref_motion = (rp[keep], rdp[keep], rddp[keep])
    return out


HARMONICS = 8          # the SG cut-off is 2 x HARMONICS x the flap (crank) frequency


def dominant_hz(phi: np.ndarray, fs_hz: float) -> float:
    """The crank's rotation frequency (mean speed / 2 pi) if it turns, else the spectral peak of the angle.

    (The velocity's power bandwidth is no guide at constant speed: the encoder quantisation dominates it.)"""
    phi = np.asarray(phi, float)
    T = phi.size / fs_hz
    f_rot = abs(phi[-1] - phi[0]) / (2 * math.pi * T)
    if f_rot * T >= 1.0:
        return f_rot
    x = phi - np.polyval(np.polyfit(np.arange(phi.size), phi, 1), np.arange(phi.size))
    P = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    f = np.fft.rfftfreq(x.size, 1.0 / fs_hz)
    return float(max(f[1 + int(np.argmax(P[1:]))], 1.0 / T))


def _stack2(a: np.ndarray) -> np.ndarray:
    """(n, 2) -> (2n,) crank 1 then crank 2."""
    return np.concatenate([a[:, 0], a[:, 1]])


def _tilted(model, angle_deg: float):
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


def current_library(model, P: list[_Prepared]) -> list[Candidate]:
    """Crank-torque candidates in motor-current units, stacked over runs and cranks."""
    kt = model.torque_per_amp
    phi = np.concatenate([p.phi for p in P])
    dphi = np.concatenate([p.dphi for p in P])
    ddphi = np.concatenate([p.ddphi for p in P])
    cands: list[Candidate] = []

    def axis_variants(name, per_crank, coef, lo, hi):
        for axis in (0, 1, 2):
            col = per_crank.copy()
            if axis == 1:
                col[:, 1] = 0.0
            elif axis == 2:
                col[:, 0] = 0.0
            cands.append(Candidate(name, "crank", _stack2(col), (coef,), (lo,), (hi,), fixed={"axis": axis},
                                   group=name))

    axis_variants("coulomb_friction", np.sign(dphi) / kt, "torque_nm", 0.0, 2.0)
    axis_variants("viscous_friction", dphi / kt, "coefficient_nms_rad", -model.d, 10.0)
    # aero_quadratic: f = -drag * rate|rate| at L; q_k = L f (-d_k / 2)  ->  dI_k = -q_k / kt
    st, d, rate = _flap_terms(model, phi, dphi)
    L = float(model.params.wing.com_from_root_m)
    aero = -(0.5 * L * d * (rate * np.abs(rate))[:, None]) / kt
    cands.append(Candidate("aero_quadratic", "crank", _stack2(aero), ("drag_n_s2",), (0.0,), (1.0,)))
    # cogging: q = A sin(k phi + ph) = a sin(k phi) + b cos(k phi)
    for per in range(1, 9):
        k = per * float(model.gear_ratio)
        cols = np.stack([_stack2(-np.sin(k * phi) / kt), _stack2(-np.cos(k * phi) / kt)], axis=1)
        cands.append(Candidate(
            "cogging", "crank", cols, ("a_sin", "b_cos"), (-1.0, -1.0), (1.0, 1.0),
            to_physical=lambda c: {"amplitude_nm": math.hypot(c[0], c[1]), "phase_rad": math.atan2(c[1], c[0])},
            fixed={"periods_per_motor_rev": per, "axis": 0}, group="cogging"))
    # inertia_error: J_r grows by fraction * J_axis  ->  dtau = fraction * J_axis * ddphi
    j_axis = model.params.j_axis_kgm2
    cands.append(Candidate("inertia_error", "crank", _stack2(j_axis * ddphi / kt), ("fraction",), (-0.5,), (2.0,),
                           model_changes=lambda p: {"inertia": {"j_axis_kgm2": j_axis * (1 + p["fraction"])}}))
    # stiffness_error: spring torque scaled by (1 + fraction)
    delta = st[0].psi - st[1].psi - model.geometry.pin_offset
    f = model.kt * delta
    spring_tau = np.stack([f * st[0].dpsi, -f * st[1].dpsi], axis=1)       # = -coupling (spring part)
    kt_w = model.kt
    cands.append(Candidate("stiffness_error", "crank", _stack2(spring_tau / kt), ("fraction",), (-0.9,), (5.0,),
                           model_changes=lambda p: {"wing": {"torsional_stiffness_nm_rad": kt_w * (1 + p["fraction"])}}))
    # mount_tilt (linearised around 0 by a central difference of +-0.5 deg)
    hp = _tilted(model, 0.5).generalized_forces(phi, dphi, ddphi)
    hm = _tilted(model, -0.5).generalized_forces(phi, dphi, ddphi)
    cands.append(Candidate("mount_tilt", "crank", _stack2((hp - hm) / kt), ("angle_deg",), (-30.0,), (30.0,)))
    return cands


#: below this pre-estimated delay the daq_delay candidate is the first-order term -tau dW/dt
MIN_SECANT_DELAY_S = 2.5e-4
#: the delay pre-search covers 0..this
MAX_DELAY_SEARCH_S = 0.1


def shifted_model(wm: list[np.ndarray], P: list[_Prepared], delay_s: float) -> list[np.ndarray]:
    """The model wrench of each run delayed by ``delay_s``: ``W(t - delay)`` (linear interpolation; the first
    ``delay`` of a run repeats its first sample)."""
    return [np.stack([np.interp(p.t - delay_s, p.t, w[:, j]) for j in range(w.shape[1])], axis=1)
            for w, p in zip(wm, P)]


def delay_presearch_s(wm: list[np.ndarray], P: list[_Prepared], Wmeas: np.ndarray, wcol: np.ndarray,
                      demean) -> float:
    """The delay ``tau`` (0..MAX_DELAY_SEARCH_S) that best matches ``W(t - tau)`` to the measured wrench (weighted,
    demeaned per channel and run by ``demean``): a 2 ms grid, then a bounded scalar search around its best."""
    from scipy.optimize import minimize_scalar

    st = lambda a: a.T.reshape(-1)
    y = demean(st(Wmeas) * wcol)

    def cost(tau: float) -> float:
        e = y - demean(st(np.concatenate(shifted_model(wm, P, tau))) * wcol)
        return float(e @ e)

    grid = np.arange(0.0, MAX_DELAY_SEARCH_S + 1e-9, 2e-3)
    c = [cost(float(t)) for t in grid]
    i = int(np.argmin(c))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi <= lo:
        return float(grid[i])
    r = minimize_scalar(cost, bounds=(float(lo), float(hi)), method="bounded", options={"xatol": 1e-6})
    return float(r.x) if r.fun <= c[i] else float(grid[i])


def wrench_library(model, P: list[_Prepared], wm: list[np.ndarray], calibration=None,
                   delay0_s: float | None = None) -> list[Candidate]:
    """FSM candidates in wrench units (N, Nm) at the origin, stacked channel-major over runs, unweighted.
    ``delay0_s``: the pre-estimated DAQ delay (:func:`delay_presearch_s`) the daq_delay secant goes through."""
    if calibration is None:
        from drivers.fsm.calibration import default_calibration

        calibration = default_calibration()
    C = np.asarray(calibration.volts_to_origin)
    W = np.concatenate(wm)                                      # model wrench (N, 6)
    tt = np.concatenate([p.t_from_start for p in P])
    n = W.shape[0]
    V = np.linalg.solve(C, W.T).T                               # model volts (N, 6)
    st = lambda a: a.T.reshape(-1)                              # (N, 6) -> (6N,) channel-major
    cands: list[Candidate] = []
    for ch in range(7):
        sel = np.zeros(6)
        if ch == 0:
            sel[:] = 1.0
        else:
            sel[ch - 1] = 1.0
        off = np.tile(C @ sel, (n, 1))
        cands.append(Candidate("sensor_offset", "fsm", st(off), ("volts",), (-10.0,), (10.0,),
                               fixed={"channel": ch}, group="sensor_offset"))
        cands.append(Candidate("sensor_drift", "fsm", st(off * tt[:, None]), ("volts_per_s",), (-1.0,), (1.0,),
                               fixed={"channel": ch}, group="sensor_drift"))
        gain = (V * sel[None, :]) @ C.T
        cands.append(Candidate("sensor_gain", "fsm", st(gain), ("fraction",), (-0.5,), (0.5,),
                               fixed={"channel": ch}, group="sensor_gain"))
    if delay0_s is not None and delay0_s >= MIN_SECANT_DELAY_S:
        # secant through the exact shift at the pre-estimated delay: exact there, so the estimate is not biased
        # by the first-order expansion at the higher harmonics (-tau dW/dt is 10 % low at 5 ms, 3.5 Hz)
        dW = (np.concatenate(shifted_model(wm, P, delay0_s)) - W) / (1e3 * delay0_s)
        cands.append(Candidate("daq_delay", "fsm", st(dW), ("delay_ms",), (0.0,), (100.0,)))
    else:
        dW = np.concatenate([np.gradient(w, p.t, axis=0) for w, p in zip(wm, P)])
        cands.append(Candidate("daq_delay", "fsm", st(-1e-3 * dW), ("delay_ms",), (0.0,), (100.0,)))
    phi = np.concatenate([p.phi for p in P])
    dphi = np.concatenate([p.dphi for p in P])
    ddphi = np.concatenate([p.ddphi for p in P])
    tilt = (_tilted(model, 0.5).reaction_wrench(phi, dphi, ddphi) - _tilted(model, -0.5).reaction_wrench(phi, dphi, ddphi))
    cands.append(Candidate("mount_tilt", "fsm", st(tilt), ("angle_deg",), (-30.0,), (30.0,)))
    for axis, col in backlash_wrench_columns(model, phi, dphi, ddphi).items():
        cands.append(Candidate("backlash", "fsm", st(col), ("width_deg",), (0.0,), (10.0,), fixed={"axis": axis},
                               group="backlash"))
    cands.append(Candidate("aero_quadratic", "fsm", st(aero_wrench_per_drag(model, phi, dphi)), ("drag_n_s2",),
                           (0.0,), (1.0,)))
    return cands


def backlash_wrench_columns(model, phi, dphi, ddphi, step_rad: float = 1e-4) -> dict[int, np.ndarray]:
    """Load change (n, 6) per degree of gearbox play, per ``axis`` variant (0 both cranks, 1, 2).

    With play the drive's encoder (PX) sits on the motor side, which leads the crank by ``+width/2`` while the
    motor pushes (torque > 0) and lags by ``width/2`` while it brakes, so the true crank angle is
    ``phi_PX - width/2 sign(tau)`` and the wrench ``W(phi_PX) - sum_k width/2 sign(tau_k) dW/dphi_k`` to first
    order. ``tau``: the nominal model's crank torques along the measured motion; ``dW/dphi_k`` by a central
    difference of ``step_rad`` at fixed rates and accelerations."""
    sgn = np.sign(model.generalized_forces(phi, dphi, ddphi))
    half_per_deg = 0.5 * math.pi / 180.0
    per = []
    for k in range(2):
        hp, hm = phi.copy(), phi.copy()
        hp[:, k] += step_rad
        hm[:, k] -= step_rad
        dW = (model.reaction_wrench(hp, dphi, ddphi) - model.reaction_wrench(hm, dphi, ddphi)) / (2 * step_rad)
        per.append(-half_per_deg * sgn[:, k:k + 1] * dW)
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


def trace_runs(runs: list[RunArrays], model=None, *, n_blocks: int = 5, min_cv_gain: float = 0.02,
               mask_fraction: float = 0.05, calibration=None, wrench_offsets: bool = False) -> dict:
    """Trace one or several runs. Returns the issue-§2 JSON (without ``model_file``) plus ``ranking`` and
    ``diagnostics`` per channel group, and ``_signals`` (arrays for the plots; drop before printing).

    ``wrench_offsets``: the nominal wrench gets an unknown constant per channel and run (refitted; reported as
    ``nominal.setup_wrench``, the mean over runs), as recordings need (the set-up's weight on an untared sensor);
    ``sensor_offset`` is then not a candidate (a constant is indistinguishable from the set-up's weight)."""
    from rig.model import RigModel

    if not runs:
        raise TraceInputError("no runs to trace: give at least one run")
    model = model or RigModel()
    P = [_prepare(r) for r in runs]
    report: dict = {"nominal": {"j_axis_kgm2": model.params.j_axis_kgm2, "damping_nms_rad": model.d,
                                "torsional_stiffness_nm_rad": model.kt},
                    "effects": [], "channels": {}, "ranking": {}, "diagnostics": {}, "_signals": {}}
    ids = model.inverse_dynamics
    lens = [p.t.size for p in P]
    if all(p.cur is not None for p in P):
        cur_model = np.concatenate([ids(p.phi, p.dphi, p.ddphi)[0] for p in P])
        cur_meas = np.concatenate([p.cur for p in P])
        dphi = np.concatenate([p.dphi for p in P])
        mask = _stack2(zero_velocity_mask_cols(dphi, mask_fraction).astype(float)) > 0
        folds = np.concatenate([fold_ids(lens, n_blocks)] * 2)
        res = trace_residual(_stack2(cur_meas), _stack2(cur_model), [], current_library(model, P), mask, folds,
                             min_cv_gain=min_cv_gain)
        _collect(report, res, _stack2(cur_meas), "currents", ("current_1", "current_2"))
    elif any(p.cur is not None for p in P):
        raise TraceInputError("current_a is given for some runs but not all: give it for every run or none")
    if all(p.wrench is not None for p in P):
        wm = [ids(p.phi, p.dphi, p.ddphi)[1] for p in P]
        Wm, Wmeas = np.concatenate(wm), np.concatenate([p.wrench for p in P])
        scale = Wmeas.std(axis=0)
        # a channel the rig does not load (fx of a planar wing: numerically zero) must not get a huge weight
        scale = np.maximum(scale, max(WEIGHT_FLOOR_FRACTION * float(scale.max()), 1e-12))
        st = lambda a: a.T.reshape(-1)
        wcol = np.repeat(1.0 / scale, Wm.shape[0])
        blk = np.repeat(np.arange(6), Wm.shape[0]) * len(lens) + np.tile(np.repeat(np.arange(len(lens)), lens), 6)
        demean = (lambda v: v - _block_means(v, blk)) if wrench_offsets else (lambda v: v)
        delay0 = delay_presearch_s(wm, P, Wmeas, wcol, demean)
        lib = wrench_library(model, P, wm, calibration, delay0_s=delay0)
        for c in lib:
            c.columns = c.columns * wcol[:, None]
        folds = np.concatenate([fold_ids(lens, n_blocks)] * 6)
        mask = np.ones(wcol.size, bool)
        yw, yfix = st(Wmeas) * wcol, st(Wm) * wcol
        if wrench_offsets:
            # an unknown constant per channel and run: projected out (Frisch-Waugh-Lovell; the constants are
            # unbounded, so the bounded fit of the other terms on demeaned data is the same least-squares problem)
            lib = [c for c in lib if c.name != "sensor_offset"]
            mean_of = lambda v: _block_means(v, blk)
            for c in lib:
                c.columns = c.columns - mean_of(c.columns)
            my = mean_of(yw)
            nr = len(lens)
            bm = np.bincount(blk, weights=yw - yfix, minlength=6 * nr) / np.maximum(np.bincount(blk, minlength=6 * nr), 1)
            report["nominal"]["setup_wrench"] = {nm: float(np.mean(bm[i * nr:(i + 1) * nr]) * scale[i])
                                                 for i, nm in enumerate(WRENCH_NAMES)}
            res = trace_residual(yw - my, yfix - mean_of(yfix), [], lib, mask, folds, min_cv_gain=min_cv_gain)
            res.before_pred = res.before_pred + my
            res.after_pred = res.after_pred + my
        else:
            res = trace_residual(yw, yfix, [], lib, mask, folds, min_cv_gain=min_cv_gain)
        _collect(report, res, st(Wmeas) * wcol, "fsm", WRENCH_NAMES, unscale=np.repeat(scale, Wm.shape[0]))
        report["diagnostics"]["fsm"]["delay_presearch_ms"] = 1e3 * delay0
    if all(p.servo is not None for p in P):
        _trace_servo(report, model, P, lens, n_blocks, min_cv_gain)
    elif any(p.servo is not None for p in P):
        raise TraceInputError("servo_error_rad is given for some runs but not all: give it for every run or none")
    if not report["channels"]:
        raise TraceInputError("the runs hold neither motor currents nor an FSM wrench: nothing to trace")
    return report


SERVO_NAMES = ("servo_error_1", "servo_error_2")


def servo_filter(gains, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (first-order hold, exact for linearly interpolated input) filter of the inverted drive law
    ``e = i / C(s)``, ``C(s) = kvp (s + wi)(s + kpp) / s`` (the cascade of :mod:`rig.control.cascade` from the
    servo error to the current): the servo error [rad] the drive needs to produce a current [A]."""
    return _servo_filter(float(gains.kvp), float(gains.wi), float(gains.kpp), float(fs_hz))


@functools.lru_cache(maxsize=64)
def _servo_filter(kvp: float, wi: float, kpp: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy import signal

    den = kvp * np.array([1.0, wi + kpp, wi * kpp])
    b, a, _ = signal.cont2discrete(([1.0, 0.0], den), 1.0 / fs_hz, method="foh")
    return np.ravel(b), np.ravel(a)


def _apply_servo(x: np.ndarray, P: list[_Prepared], lens: list[int]) -> np.ndarray:
    """``x`` stacked (2N,) or (2N, k) current-like columns (crank 1 then 2, runs in order) -> servo error [rad]
    through each run's drive law (each run from its own steady state)."""
    from scipy import signal

    x2 = x if x.ndim == 2 else x[:, None]
    out = np.empty_like(x2)
    N = sum(lens)
    for k in range(2):
        i0 = k * N
        for p, n in zip(P, lens):
            b, a = servo_filter(p.gains[k], p.fs)
            seg = x2[i0:i0 + n]
            zi = signal.lfilter_zi(b, a)[:, None] * seg[0][None, :]
            out[i0:i0 + n] = signal.lfilter(b, a, seg, axis=0, zi=zi)[0]
            i0 += n
    return out if x.ndim == 2 else out[:, 0]


def servo_library(model, P: list[_Prepared], lens: list[int]) -> list[Candidate]:
    """Servo-error candidates [rad]: every crank-torque candidate of :func:`current_library` through the drive
    law (:func:`servo_filter`), plus ``clock_skew`` per drive: a drive whose crystal runs fast by ``ppm`` turns
    its reference ``(1 + ppm 1e-6)`` times faster than the host-time integral of the jog speed, so the servo
    error computed on host time gains ``-ppm 1e-6 p_ref``."""
    cands = []
    for c in current_library(model, P):
        c2 = copy.copy(c)
        c2.target = "servo"
        c2.columns = _apply_servo(c.columns, P, lens)
        cands.append(c2)
    ref = np.concatenate([p.ref for p in P])
    for d in (1, 2):
        col = np.zeros_like(ref)
        col[:, d - 1] = -1e-6 * ref[:, d - 1]
        cands.append(Candidate("clock_skew", "drive", _stack2(col), ("ppm",), (-500.0,), (500.0,),
                               fixed={"drive": d}, group="clock_skew"))
    return cands


def _trace_servo(report: dict, model, P: list[_Prepared], lens: list[int], n_blocks: int,
                 min_cv_gain: float) -> None:
    """The servo-error channel: measured ``p_ref - p`` per crank vs the drive law inverted on the current the
    nominal model needs along the measured motion; an unknown constant per crank and run (the reference's
    integration constant, the integrator's state) is projected out as for the FSM set-up load."""
    ids = model.inverse_dynamics
    # the closed loop is stiff (servo errors ~1e-3 rad): the load along the *reference* motion predicts the
    # current, hence the servo error; the measured angles carry the PX time-stamp jitter (~omega x 60 us), which
    # would sit in both the servo error and the regressors (errors in variables)
    PR = [copy.copy(p) for p in P]
    for q in PR:
        q.phi, q.dphi, q.ddphi = q.ref_motion
    y = _stack2(np.concatenate([p.servo for p in P]))
    yfix = _apply_servo(_stack2(np.concatenate([ids(q.phi, q.dphi, q.ddphi)[0] for q in PR])), P, lens)
    nr = len(lens)
    blk = np.repeat(np.arange(2), sum(lens)) * nr + np.tile(np.repeat(np.arange(nr), lens), 2)
    lib = servo_library(model, PR, lens)
    for c in lib:
        c.columns = c.columns - _block_means(c.columns, blk)
    y = y - _block_means(y, blk)
    yfix = yfix - _block_means(yfix, blk)
    folds = np.concatenate([fold_ids(lens, n_blocks)] * 2)
    res = trace_residual(y, yfix, [], lib, np.ones(y.size, bool), folds, min_cv_gain=min_cv_gain)
    _collect(report, res, y, "servo", SERVO_NAMES)
    # the phase error's servo part: phi_1 - phi_2 = (p_ref1 - p_ref2) - (e_1 - e_2), so the two cranks' servo
    # errors move the measured phase off the reference difference by e_2 - e_1; reported as e_1 - e_2 [deg]
    N = sum(lens)
    d = lambda v: np.degrees(v[:N] - v[N:])
    report["channels"]["phase_error"] = {"before": fit_metrics(d(y), d(res.before_pred)),
                                         "after": fit_metrics(d(y), d(res.after_pred))}


def _block_means(v: np.ndarray, blk: np.ndarray) -> np.ndarray:
    """Each sample replaced by the mean of its block (``v`` (N,) or (N, k); ``blk`` (N,) small ints)."""
    cnt = np.bincount(blk).astype(float)
    cnt[cnt == 0] = 1.0
    if v.ndim == 1:
        return (np.bincount(blk, weights=v) / cnt)[blk]
    return np.stack([(np.bincount(blk, weights=v[:, j]) / cnt)[blk] for j in range(v.shape[1])], axis=1)


def _collect(report: dict, res: TraceResult, y: np.ndarray, group: str, names: tuple[str, ...],
             unscale: np.ndarray | None = None) -> None:
    report["effects"].extend(res.effects)
    report.setdefault("_chosen", []).extend(res.chosen)
    report["ranking"][group] = res.ranking[:10]
    report["diagnostics"][group] = res.diagnostics
    report["channels"].update(channel_metrics(y, res.before_pred, res.after_pred, names, unscale))
    u = 1.0 if unscale is None else unscale
    report["_signals"][group] = {"y": y * u, "before": res.before_pred * u, "after": res.after_pred * u,
                                 "names": names}


def channel_metrics(y: np.ndarray, before: np.ndarray, after: np.ndarray, names: tuple[str, ...],
                    unscale: np.ndarray | None) -> dict:
    k = len(names)
    if unscale is not None:
        y, before, after = y * unscale, before * unscale, after * unscale
    n = y.size // k
    return {nm: {"before": fit_metrics(y[i * n:(i + 1) * n], before[i * n:(i + 1) * n]),
                 "after": fit_metrics(y[i * n:(i + 1) * n], after[i * n:(i + 1) * n])} for i, nm in enumerate(names)}


def updated_model_doc(model, effects: list[dict], chosen: list[Candidate]) -> dict:
    """``{"model": nested parameter changes, "effects": [...]}``: loadable by ``rig.model.load_params`` (which
    reads the ``model:`` key) with the effects that are not model parameters listed beside it."""
    changes: dict = {}
    for e, c in zip(effects, chosen):
        if c.model_changes is not None:
            _merge(changes, c.model_changes(e["parameters"]))
        elif e["name"] == "viscous_friction" and e["parameters"].get("axis", 0) == 0:
            changes["damping_nms_rad"] = model.d + e["parameters"]["coefficient_nms_rad"]
    return {"model": changes, "effects": [{"name": e["name"], "target": e["target"], "parameters": e["parameters"]}
                                          for e in effects]}


def _merge(a: dict, b: dict) -> None:
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            _merge(a[k], v)
        else:
            a[k] = v


def write_model_file(doc: dict, path: str | Path) -> Path:
    import json

    import yaml

    p = Path(path)
    p.write_text(yaml.safe_dump(json.loads(json.dumps(doc)), sort_keys=False), encoding="utf-8")
    return p
