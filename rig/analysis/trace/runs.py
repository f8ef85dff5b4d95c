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

Several runs (frequencies, phases) are traced together: look-alikes (Coulomb ~ const, viscous ~ omega,
quadratic ~ omega^2) separate only across a campaign. ``backlash`` is NOT in the library yet.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.analysis.trace.decide import fit_metrics
from rig.analysis.trace.engine import TraceResult, trace_residual
from rig.analysis.trace.library import INF, Candidate, zero_velocity_mask_cols
from rig.analysis.trace.select import fold_ids
from rig.analysis.trace.signals import TraceInputError, derivatives, sample_rate_hz, sg_window, signal_bandwidth_hz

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


@dataclass
class _Prepared:
    t: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    cur: np.ndarray | None
    wrench: np.ndarray | None
    t_from_start: np.ndarray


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
    for nm, arr, k in (("current_a", cur, 2), ("wrench", wr, 6)):
        if arr is not None and arr.shape[1:] != (k,):
            raise TraceInputError(f"run {run.name!r}: {nm} must have shape (n, {k}), got {arr.shape}")
    return _Prepared(t[keep], ph[keep], dphi[keep], ddphi[keep], cur, wr, t[keep] - t[0])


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


def wrench_library(model, P: list[_Prepared], wm: list[np.ndarray], calibration=None) -> list[Candidate]:
    """FSM candidates in wrench units (N, Nm) at the origin, stacked channel-major over runs, unweighted."""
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
    dW = np.concatenate([np.gradient(w, p.t, axis=0) for w, p in zip(wm, P)])
    cands.append(Candidate("daq_delay", "fsm", st(-1e-3 * dW), ("delay_ms",), (0.0,), (100.0,)))
    phi = np.concatenate([p.phi for p in P])
    dphi = np.concatenate([p.dphi for p in P])
    ddphi = np.concatenate([p.ddphi for p in P])
    tilt = (_tilted(model, 0.5).reaction_wrench(phi, dphi, ddphi) - _tilted(model, -0.5).reaction_wrench(phi, dphi, ddphi))
    cands.append(Candidate("mount_tilt", "fsm", st(tilt), ("angle_deg",), (-30.0,), (30.0,)))
    cands.append(Candidate("aero_quadratic", "fsm", st(aero_wrench_per_drag(model, phi, dphi)), ("drag_n_s2",),
                           (0.0,), (1.0,)))
    return cands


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
        lib = wrench_library(model, P, wm, calibration)
        for c in lib:
            c.columns = c.columns * wcol[:, None]
        folds = np.concatenate([fold_ids(lens, n_blocks)] * 6)
        mask = np.ones(wcol.size, bool)
        yw, yfix = st(Wmeas) * wcol, st(Wm) * wcol
        if wrench_offsets:
            # an unknown constant per channel and run: projected out (Frisch-Waugh-Lovell; the constants are
            # unbounded, so the bounded fit of the other terms on demeaned data is the same least-squares problem)
            lib = [c for c in lib if c.name != "sensor_offset"]
            blk = np.repeat(np.arange(6), Wm.shape[0]) * len(lens) + np.tile(
                np.repeat(np.arange(len(lens)), lens), 6)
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
    if not report["channels"]:
        raise TraceInputError("the runs hold neither motor currents nor an FSM wrench: nothing to trace")
    return report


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
