"""The rig tracer: rig runs traced against the nominal model driven by the *measured* motion, through the same
processing path as any measured axis (:mod:`rig.analysis.signals`).

Per run: the crank angles go through the position filter (zero-phase Butterworth order 4 at 5 x the closed-loop
bandwidth of the drives' position loops, computed from the recorded gains, :func:`run_bandwidth_hz`) and central
differences; the measured channels and every regressor are decimated in parallel and the edges dropped. (At the
drive telemetry rate the cut-off lies above 0.8 x Nyquist, so recordings are used unfiltered and undecimated;
faster data are filtered and decimated.) Three channel groups are traced, each with its own candidates:

* ``current_1``, ``current_2`` -- measured motor currents vs ``RigModel.inverse_dynamics``; both cranks fitted
  together (shared parameters; ``axis`` variants 1/2 for one crank only).
* ``fx fy fz mx my mz`` -- measured FSM wrench vs the model's reaction wrench, each channel weighted by 1/RMS of
  its measurement; with ``wrench_offsets`` an unknown constant per channel and run (the set-up's weight) is
  projected out. The wrench of a recording was low-passed before it was put on the telemetry grid; the model
  wrench and every FSM column pass through the same filter (parallel filtering).
* ``servo_error_1``, ``servo_error_2`` (+ ``phase_error`` = e_1 - e_2 in degrees) -- the measured servo error vs
  the drive law inverted (``e = i / C(s)``) on the current the nominal model needs along the reference motion.

The candidates are in :mod:`rig.analysis.trace.rig_library`; selection in :mod:`rig.analysis.trace.engine`. Each
channel's residual is compared with its noise floor, the cycle-to-cycle repeatability of the measurement
(:func:`repeatability_floor`); a residual well above it is reported as unexplained.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.analysis.signals import SignalPath, loop_bandwidth_hz, sample_rate_hz
from rig.analysis.trace.decide import effective_n, fit_metrics
from rig.analysis.trace.engine import Z95, TraceResult, predict, trace_residual
from rig.analysis.trace.library import Candidate, in_reach, zero_velocity_mask_cols
from rig.analysis.trace.rig_library import (WRENCH_NAMES, Layout, aero_wrench_per_drag, backlash_wrench_columns,
                                            block_means, current_library, delay_presearch_s, model_friction,
                                            output_candidates, second_order_angle_effects, stack2,
                                            wrench_library)
from rig.analysis.trace.select import fold_ids
from rig.analysis.trace.servo import apply_servo, servo_filter, servo_library
from rig.analysis.trace.signals import TraceInputError

__all__ = ["RunArrays", "trace_runs", "evaluate_runs", "servo_filter", "backlash_wrench_columns",
           "aero_wrench_per_drag", "updated_model_doc", "write_model_file", "WRENCH_NAMES"]

#: FSM channel weights are 1/max(noise floor, this x the largest channel RMS); a channel below it is unloaded
WEIGHT_FLOOR_FRACTION = 1e-3
#: an after-residual above this many noise floors is flagged as unexplained (clean simulated recordings sit at
#: 1.0-1.5)
UNEXPLAINED_RATIO = 2.0
#: the report's App. 7.2 drive gains, used for the loop bandwidth when a run has none recorded
DEFAULT_GAINS = {"KP2": 150.0, "KI2": 100.0, "KP3": 500.0}
SERVO_NAMES = ("servo_error_1", "servo_error_2")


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
    #: start of ``t_s`` on the recording's time base [s] (the phase of mains hum)
    t0_s: float = 0.0
    #: the position loops' closed-loop bandwidth [Hz] when known otherwise (else from ``servo_gains``, else
    #: from the report's drive gains)
    loop_bandwidth_hz: float | None = None
    #: cut-off [Hz] of the zero-phase Butterworth (order 4) the wrench went through before it was sampled onto
    #: ``t_s`` (the model wrench and the FSM columns get the same filter)
    wrench_filter_hz: float | None = None


def loop_bandwidth_from_gains(gains, model) -> float:
    """Closed-loop bandwidth [Hz] of a drive's position loop ``T = L / (1 + L)``, ``L = C(s) P(s)``, the cascade
    ``C(s) = kvp (s + wi)(s + kpp) / s`` (current per position error) on the rigid crank ``P(s) = 1 / (m_eq s^2 +
    (d / km') s)`` (``m_eq = J_axis / km'``, ``km'`` the torque per amp at the crank)."""
    kt = model.torque_per_amp
    m_eq = model.params.j_axis_kgm2 / kt
    w = np.logspace(-1, 5, 6000)
    s = 1j * w
    L = gains.kvp * (s + gains.wi) * (s + gains.kpp) / s / (m_eq * s * s + (model.d / kt) * s)
    bw = loop_bandwidth_hz(w, L / (1 + L))
    return float(bw if bw is not None else w[-1] / (2 * math.pi))


def run_bandwidth_hz(run: RunArrays, model) -> tuple[float, str]:
    if run.loop_bandwidth_hz is not None:
        return float(run.loop_bandwidth_hz), "given with the run"
    if run.servo_gains is not None:
        return (min(loop_bandwidth_from_gains(g, model) for g in run.servo_gains),
                "the recorded drive gains (position loop on the rigid crank)")
    from rig.control.cascade import from_drive_units

    return (loop_bandwidth_from_gains(from_drive_units(DEFAULT_GAINS), model),
            "the report's drive gains KP[2]/KI[2]/KP[3] = 150/100/500 (none recorded)")


@dataclass
class _Prepared:
    path: SignalPath
    t: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    cur: np.ndarray | None
    wrench: np.ndarray | None
    servo: np.ndarray | None = None
    ref: np.ndarray | None = None
    gains: tuple | None = None
    ref_motion: tuple | None = None      # (phi, dphi, ddphi) of the reference, (n, 2) each
    t0: float = 0.0
    wrench_filter_hz: float | None = None

    @property
    def n(self) -> int:
        return self.t.size

    @property
    def fs(self) -> float:
        return self.path.fs_hz

    def rows(self) -> np.ndarray:
        """Raw index of each fit row of this run."""
        return self.path.raw_index(self.n)


def _prepare(run: RunArrays, model, n_total: int | None = None) -> _Prepared:
    t = np.asarray(run.t_s, float)
    phi = np.asarray(run.phi_rad, float)
    if phi.shape != (t.size, 2):
        raise TraceInputError(f"run {run.name!r}: phi_rad must have shape (n, 2) with n = len(t_s) = {t.size}, "
                              f"got {phi.shape}")
    fs = sample_rate_hz(t, f"run {run.name!r} t_s")
    arrs = {}
    for nm, k in (("current_a", 2), ("wrench", 6), ("servo_error_rad", 2), ("reference_rad", 2)):
        a = getattr(run, nm)
        if a is not None:
            a = np.asarray(a, float)
            if a.shape != (t.size, k):
                raise TraceInputError(f"run {run.name!r}: {nm} must have shape ({t.size}, {k}), got {a.shape}")
        arrs[nm] = a
    if arrs["servo_error_rad"] is not None and (arrs["reference_rad"] is None or run.servo_gains is None
                                                or len(run.servo_gains) != 2):
        raise TraceInputError(f"run {run.name!r}: servo_error_rad needs reference_rad and servo_gains "
                              f"(two drive cascades) as well")
    bw, src = run_bandwidth_hz(run, model)
    path = SignalPath.for_bandwidth(fs, bw, source=src, n=n_total or t.size)
    path.kept(t.size)                                       # enough samples?
    ph, dphi, ddphi = path.derivatives(phi)
    out = _Prepared(path, t - t[0], ph, dphi, ddphi, arrs["current_a"], arrs["wrench"], arrs["servo_error_rad"],
                    arrs["reference_rad"], run.servo_gains, t0=float(run.t0_s) + float(t[0]),
                    wrench_filter_hz=run.wrench_filter_hz)
    if out.ref is not None:
        # the reference motion (noise-free: no time-stamp jitter), on the measured angle's level
        r_all = out.ref + np.mean(phi - out.ref, axis=0)[None, :]
        out.ref_motion = path.derivatives(r_all)
    return out


def zero_phase_butterworth(x: np.ndarray, cutoff_hz: float, fs_hz: float, order: int = 4) -> np.ndarray:
    """``x`` (n, k) through the magnitude response of a zero-phase (forward-backward) Butterworth low-pass of
    ``order`` at ``cutoff_hz``, ``1 / (1 + (f / fc)^(2 order))``, applied in the frequency domain: the filter a
    recording's wrench went through at the DAQ rate, reproduced on the (coarser) grid where a digital
    Butterworth near Nyquist would be warped. The segment is extended by odd reflection to damp the ends."""
    n = x.shape[0]
    m = min(n - 1, max(16, n // 4))
    ext = np.concatenate([2 * x[:1] - x[m:0:-1], x, 2 * x[-1:] - x[-2:-m - 2:-1]], axis=0)
    f = np.fft.rfftfreq(ext.shape[0], 1.0 / fs_hz)
    H = 1.0 / (1.0 + (f / cutoff_hz) ** (2 * order))
    y = np.fft.irfft(np.fft.rfft(ext, axis=0) * H[:, None], n=ext.shape[0], axis=0)
    return y[m:m + n]


class _Stack:
    """Full-rate stacked columns (channels x runs) -> fit rows: each (channel, run) segment through its run's
    processing path (decimation, edges), optionally first through the zero-phase Butterworth the measurement
    went through (``prefilter``: cut-off per run, :func:`zero_phase_butterworth`)."""

    def __init__(self, P: list[_Prepared], n_ch: int, prefilter: list | None = None):
        self.P, self.n_ch, self.pre = P, n_ch, prefilter
        self.full = [p.n for p in P]
        self.lens = [p.rows().size for p in P]

    def raw_index(self) -> np.ndarray:
        """Stacked full-rate row of each reduced row (the raw sample at the same instant)."""
        out, i = [], 0
        for _ in range(self.n_ch):
            for p in self.P:
                out.append(i + p.rows())
                i += p.n
        return np.concatenate(out)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X2 = np.asarray(X, float)
        one = X2.ndim == 1
        if one:
            X2 = X2[:, None]
        out, i = [], 0
        for _ in range(self.n_ch):
            for j, p in enumerate(self.P):
                seg = X2[i:i + p.n]
                if self.pre is not None and self.pre[j] is not None:
                    seg = zero_phase_butterworth(seg, self.pre[j], p.fs)
                out.append(p.path.reduce(seg))
                i += p.n
        r = np.concatenate(out)
        return r[:, 0] if one else r


def repeatability_floor(y: np.ndarray, phase: np.ndarray, run_id: np.ndarray) -> tuple[float, float]:
    """Noise floor of a channel: its cycle-to-cycle repeatability, ``RMS(y(phi) - y(phi - 2 pi)) / sqrt 2`` with
    the previous cycle's value interpolated at the same crank angle (unwrapped, within each run; a run whose
    crank does not turn a whole revolution does not count), and ``n / n_eff`` of that difference (its
    correlation: the variance inflation of the parameters). ``(0, 1)`` when no run has two cycles."""
    num, cnt, infl = 0.0, 0, []
    for r in np.unique(run_id):
        sel = run_id == r
        ph, v = phase[sel], y[sel]
        if ph.size < 8:
            continue
        if ph[-1] < ph[0]:
            ph, v = -ph, v
        if np.any(np.diff(ph) <= 0) or ph[-1] - ph[0] < 2 * math.pi:
            continue
        ok = ph - 2 * math.pi >= ph[0]
        d = v[ok] - np.interp(ph[ok] - 2 * math.pi, ph, v)
        if d.size < 4:
            continue
        num += float(d @ d)
        cnt += d.size
        infl.append(d.size / effective_n(d))
    if cnt == 0:
        return 0.0, 1.0
    return float(math.sqrt(num / cnt / 2.0)), float(np.median(infl))


@dataclass
class Group:
    """One channel group's tracing problem on its fit rows."""

    name: str
    target: str
    names: tuple[str, ...]
    y: np.ndarray
    y0: np.ndarray
    lib: list[Candidate]
    folds: np.ndarray
    channels: dict[str, np.ndarray]
    floors: dict[str, float]
    inflation: float
    unscale: np.ndarray | None = None       # per row: fit-row units -> channel units
    raw: tuple | None = None                # (y_raw, y0_raw, raw row of each fit row): unfiltered, full rate
    extra: dict = field(default_factory=dict)
    phase: np.ndarray | None = None         # crank angle per row (unwrapped)
    rid: np.ndarray | None = None           # run index per row

    def floors_of(self, e: np.ndarray) -> tuple[dict[str, float], float]:
        """Noise floor per channel of the residual ``e`` (its cycle-to-cycle repeatability) and the median
        variance inflation."""
        out, infl = {}, []
        for nm, m in self.channels.items():
            f, a = repeatability_floor(e[m], self.phase[m], self.rid[m])
            out[nm] = f
            infl.append(a)
        return out, float(np.median(infl)) if infl else 1.0


def _group(name, target, names, y, y0, lib, folds, chan_of, phase, rid, **kw) -> Group:
    """A group with per-channel row masks (``chan_of``: channel index per row) and the noise floors of its
    nominal residual."""
    chans = {nm: chan_of == i for i, nm in enumerate(names)}
    g = Group(name, target, names, y, y0, lib, folds, chans, {}, 1.0, phase=phase, rid=rid, **kw)
    g.floors, g.inflation = g.floors_of(y - y0)
    return g


def current_group(model, P: list[_Prepared], n_blocks: int, mask_fraction: float) -> Group | None:
    if not all(p.cur is not None for p in P):
        if any(p.cur is not None for p in P):
            raise TraceInputError("current_a is given for some runs but not all: give it for every run or none")
        return None
    red = _Stack(P, 2)
    phi, dphi, ddphi = (np.concatenate([getattr(p, a) for p in P]) for a in ("phi", "dphi", "ddphi"))
    y_full = stack2(np.concatenate([p.cur for p in P]))
    y0_full = stack2(model.inverse_dynamics(phi, dphi, ddphi)[0])
    dphi_r = np.concatenate([p.dphi[p.rows()] for p in P])
    m = stack2(zero_velocity_mask_cols(dphi_r, mask_fraction).astype(float)) > 0
    lib = [c.reduced(lambda X: red(X)[m]) for c in current_library(model, phi, dphi, ddphi)]
    y, y0 = red(y_full)[m], red(y0_full)[m]
    folds = np.concatenate([fold_ids(red.lens, n_blocks)] * 2)[m]
    phase = stack2(np.concatenate([p.phi[p.rows()] for p in P]))[m]
    rid = np.tile(np.repeat(np.arange(len(P)), red.lens), 2)[m]
    chan_of = np.repeat(np.arange(2), m.size // 2)[m]
    return _group("currents", "crank", ("current_1", "current_2"), y, y0, lib, folds, chan_of, phase, rid,
                  raw=(y_full, y0_full, red.raw_index()[m]))


def wrench_group(model, P: list[_Prepared], n_blocks: int, calibration, wrench_offsets: bool) -> Group | None:
    if not all(p.wrench is not None for p in P):
        return None
    pre = [None if p.wrench_filter_hz is None else p.wrench_filter_hz for p in P]
    red = _Stack(P, 6, pre)
    # the measured wrench went through that filter before it was put on the grid (``wrench_filter_hz``): its rows
    # are only reduced; the model wrench and the candidates go through the filter here (filtering the measurement
    # twice would scale what lies near the cut-off, such as 50 Hz mains hum, by the filter's gain once more)
    red_meas = _Stack(P, 6)
    phi, dphi, ddphi = (np.concatenate([getattr(p, a) for p in P]) for a in ("phi", "dphi", "ddphi"))
    st = lambda a: a.T.reshape(-1)
    Wm_full = model.reaction_wrench(phi, dphi, ddphi)
    Wmeas_full = np.concatenate([p.wrench for p in P])
    Wmeas = red_meas(st(Wmeas_full)).reshape(6, -1).T
    N = Wmeas.shape[0]
    nr = len(P)
    blk = np.repeat(np.arange(6), N) * nr + np.tile(np.repeat(np.arange(nr), red.lens), 6)
    phase = np.tile(np.concatenate([p.phi[p.rows(), 0] for p in P]), 6)
    rid = np.tile(np.repeat(np.arange(nr), red.lens), 6)
    # weights: 1 / the noise floor of each channel's nominal residual (weighted least squares on the noise),
    # at least 1 / RMS of the measurement; a channel the rig does not load (fx of a planar wing: numerically
    # zero) must not get a huge weight
    e0 = red_meas(st(Wmeas_full)) - red(st(Wm_full))
    e0 = e0 - block_means(e0, blk)
    rms = Wmeas.std(axis=0)
    scale = np.array([min(repeatability_floor(e0[i * N:(i + 1) * N], phase[i * N:(i + 1) * N],
                                              rid[i * N:(i + 1) * N])[0] or rms[i], rms[i]) for i in range(6)])
    scale = np.maximum(scale, max(WEIGHT_FLOOR_FRACTION * float(rms.max()), 1e-12))
    wcol = np.repeat(1.0 / scale, N)
    t_r = [p.t[p.rows()] for p in P]
    L = Layout(6, red.lens, t_r, 1.0 / scale, blk if wrench_offsets else None)
    post = lambda X: L.post(X * wcol[:, None])
    tfs = np.concatenate([p.t for p in P])
    tabs = np.concatenate([p.t + p.t0 for p in P])
    lib = [c.reduced(lambda X: post(red(X))) for c in
           wrench_library(model, phi, dphi, ddphi, tfs, tabs, calibration, offsets=not wrench_offsets)]
    fs_min = min(p.fs / p.path.factor for p in P)
    lib = [c for c in lib if c.name != "mains_hum" or c.fixed["frequency_hz"] < 0.45 * fs_min]
    y_pd = red_meas(st(Wmeas_full)) * wcol
    y0_pd = red(st(Wm_full)) * wcol
    y, y0 = L.post(y_pd[:, None])[:, 0], L.post(y0_pd[:, None])[:, 0]
    lib = second_order_angle_effects(lib, model, phi, dphi, ddphi, lambda X: post(red(X)), y - y0)
    delay0 = delay_presearch_s(y0, y, L)
    if calibration is None:
        from drivers.fsm.calibration import default_calibration

        calibration = default_calibration()
    lib += output_candidates(L, calibration, delay0)
    folds = np.concatenate([fold_ids(red.lens, n_blocks)] * 6)
    g = _group("fsm", "fsm", WRENCH_NAMES, y, y0, lib, folds, np.repeat(np.arange(6), N), phase, rid,
               unscale=np.repeat(scale, N), raw=(st(Wmeas_full), st(Wm_full), red.raw_index()))
    g.extra = {"delay_presearch_ms": 1e3 * delay0, "scale": scale, "blk": blk, "wrench_offsets": wrench_offsets,
               "undemeaned": (y_pd, y0_pd), "unloaded": [nm for nm, r in zip(WRENCH_NAMES, rms)
                                                         if r < WEIGHT_FLOOR_FRACTION * float(rms.max())]}
    return g


def servo_group(model, P: list[_Prepared], n_blocks: int) -> Group | None:
    if not all(p.servo is not None for p in P):
        if any(p.servo is not None for p in P):
            raise TraceInputError("servo_error_rad is given for some runs but not all: give it for every run or none")
        return None
    # the closed loop is stiff (servo errors ~1e-3 rad): the load along the *reference* motion predicts the
    # current, hence the servo error; the measured angles carry the PX time-stamp jitter (~omega x 60 us), which
    # would sit in both the servo error and the regressors (errors in variables)
    PR = [copy.copy(p) for p in P]
    for q in PR:
        q.phi, q.dphi, q.ddphi = q.ref_motion
    red = _Stack(P, 2)
    nr = len(P)
    # the drive law is a filter too: its start transient (5 time constants of its slowest pole) is an edge
    keep = []
    for p in P:
        t_r = p.t[p.rows()]
        tau = 5.0 / min(min(g.wi, g.kpp) for g in p.gains)
        keep.append(t_r >= t_r[0] + tau)
    m = np.concatenate(keep * 2)
    lens = [int(k.sum()) for k in keep]
    blk = np.repeat(np.arange(2), sum(lens)) * nr + np.tile(np.repeat(np.arange(nr), lens), 2)
    post = lambda X: X - block_means(X, blk)
    y = post(red(stack2(np.concatenate([p.servo for p in P])))[m])
    phi, dphi, ddphi = (np.concatenate([getattr(q, a) for q in PR]) for a in ("phi", "dphi", "ddphi"))
    y0 = post(red(apply_servo(stack2(model.inverse_dynamics(phi, dphi, ddphi)[0]), P))[m])
    lib = [c.reduced(lambda X: post(red(X)[m])) for c in servo_library(model, PR, phi, dphi, ddphi)]
    folds = np.concatenate([fold_ids(lens, n_blocks)] * 2)
    phase = stack2(np.concatenate([p.phi[p.rows()] for p in P]))[m]
    rid = np.tile(np.repeat(np.arange(nr), lens), 2)
    y_full = stack2(np.concatenate([p.servo for p in P]))
    y0_full = apply_servo(stack2(model.inverse_dynamics(phi, dphi, ddphi)[0]), P)
    g = _group("servo", "servo", SERVO_NAMES, y, y0, lib, folds, np.repeat(np.arange(2), y.size // 2), phase,
               rid, raw=(y_full, y0_full, red.raw_index()[m]))
    g.extra = {"blk": blk}
    return g


def _groups(runs: list[RunArrays], model, n_blocks: int, mask_fraction: float, calibration,
            wrench_offsets: bool, reach: bool = True) -> tuple[list[_Prepared], list[Group]]:
    """The prepared runs and their channel groups with their candidates; ``reach``: leave out the candidates
    the fit rows cannot resolve (:func:`~rig.analysis.trace.library.in_reach`; not when a traced model is
    evaluated on other runs: what it holds is fixed)."""
    if not runs:
        raise TraceInputError("no runs to trace: give at least one run")
    n_total = sum(np.asarray(r.t_s).size for r in runs)
    P = [_prepare(r, model, n_total) for r in runs]
    groups = [g for g in (current_group(model, P, n_blocks, mask_fraction),
                          wrench_group(model, P, n_blocks, calibration, wrench_offsets),
                          servo_group(model, P, n_blocks)) if g is not None]
    if not any(g.name in ("currents", "fsm") for g in groups):
        raise TraceInputError("the runs hold neither motor currents nor an FSM wrench: nothing to trace")
    nyq = min(p.fs / p.path.factor for p in P) / 2.0
    for g in groups if reach else ():
        g.lib, g.extra["out_of_reach"] = in_reach(g.lib, nyq)
    return P, groups


#: minimum size of an effect (% of the RMS of the channel it touches most): below it the position derivative's
#: artefacts (time-stamp jitter, quantisation) at the telemetry rate can explain it
RIG_MIN_EFFECT_PCT = 2.0


def trace_runs(runs: list[RunArrays], model=None, *, n_blocks: int = 5, min_cv_gain: float = 0.02,
               mask_fraction: float = 0.05, calibration=None, wrench_offsets: bool = False,
               exclude: tuple[str, ...] = ()) -> dict:
    """Trace one or several runs. Returns the JSON report (without ``model_file``) plus ``ranking`` and
    ``diagnostics`` per channel group, and ``_signals`` / ``_chosen`` / ``_model`` (arrays, candidates and the
    traced model for plots, the model file and :func:`evaluate_runs`; drop before printing).

    ``wrench_offsets``: the nominal wrench gets an unknown constant per channel and run (refitted; reported as
    ``nominal.setup_wrench``, the mean over runs), as recordings need (the set-up's weight on an untared sensor);
    ``sensor_offset`` is then not a candidate (a constant is indistinguishable from the set-up's weight).
    ``exclude``: candidate names left out of the library."""
    from rig.model import RigModel

    model = model or RigModel()
    P, groups = _groups(runs, model, n_blocks, mask_fraction, calibration, wrench_offsets)
    report: dict = {"nominal": {"j_axis_kgm2": model.params.j_axis_kgm2, "damping_nms_rad": model.d,
                                "torsional_stiffness_nm_rad": model.kt, "friction": model_friction(model)},
                    "effects": [], "channels": {}, "ranking": {}, "diagnostics": {}, "why": [], "unexplained": [],
                    "parameters": [], "_signals": {}, "_chosen": [], "_model": {}}
    p0 = P[0].path
    report["diagnostics"].update(p0.as_dict())
    report["diagnostics"]["sample_rate_hz"] = p0.fs_hz
    for g in groups:
        g.lib = [c for c in g.lib if c.name not in exclude]
        res = trace_residual(g.y, g.y0, [], g.lib, g.folds, channels=g.channels, noise_floor=g.floors,
                             min_cv_gain=min_cv_gain, min_effect_pct=RIG_MIN_EFFECT_PCT,
                             sigma_inflation=g.inflation)
        _collect(report, g, res)
    if any(g.name == "fsm" for g in groups) and wrench_offsets:
        g = next(g for g in groups if g.name == "fsm")
        report["nominal"]["setup_wrench"] = _setup_wrench(g, len(P))
    return report


def _setup_wrench(g: Group, n_runs: int) -> dict[str, float]:
    """The projected-out constant per channel (mean over runs) in N / Nm: the block means of the measurement
    less those of the nominal model."""
    scale = g.extra["scale"]
    y_pd, y0_pd = g.extra["undemeaned"]
    blk = g.extra["blk"]
    nb = 6 * n_runs
    bm = np.bincount(blk, weights=y_pd - y0_pd, minlength=nb) / np.maximum(np.bincount(blk, minlength=nb), 1)
    return {nm: float(np.mean(bm[i * n_runs:(i + 1) * n_runs]) * scale[i]) for i, nm in enumerate(WRENCH_NAMES)}


def _collect(report: dict, g: Group, res: TraceResult) -> None:
    from rig.analysis.trace.axis import selection_story

    for e, c in zip(res.effects, res.chosen):
        if c.start is not None:
            e.update(start_and_total(c.start, e, c.coef_names[0]))
    report["effects"].extend(res.effects)
    report["_chosen"].extend(res.chosen)
    report["_model"][g.name] = {"labels": [c.label for c in res.chosen], "coef": list(res.fit_after.coef)}
    report["ranking"][g.name] = res.ranking[:10]
    report["diagnostics"][g.name] = {**res.diagnostics, "noise_floor": _unscaled_floors(g),
                                     "noise_floor_after": _unscaled(g, g.floors_of(g.y - res.after_pred)[0]),
                                     **{k: v for k, v in g.extra.items() if k == "delay_presearch_ms"},
                                     "out_of_reach": g.extra.get("out_of_reach", [])}
    report["channels"].update(channel_metrics(g, res.before_pred, res.after_pred, res))
    for e in res.effects:
        for k, s in e["sigma"].items():
            report["parameters"].append({"name": f"{e['name']}[{e['target']}].{k}", "value": e["parameters"][k],
                                         "sigma": s, "relative_sigma_pct": e["relative_sigma_pct"][k]})
    report["why"] += [f"{g.name}: {line}" for line in selection_story(res)]
    report["why"] += [f"{g.name}: {line}" for line in out_of_reach_story(g.extra.get("out_of_reach", []))]
    report["unexplained"] += unexplained(g, res.after_pred)
    u = 1.0 if g.unscale is None else g.unscale
    report["_signals"][g.name] = {"y": g.y * u, "before": res.before_pred * u, "after": res.after_pred * u,
                                  "names": g.names, "channels": g.channels}
    if g.name == "servo":
        report["channels"]["phase_error"] = _phase_error(g.y, res.before_pred, res.after_pred)


_START_KEYS = ("start", "start_ci95", "total", "total_ci95", "change_ci95", "within_start_interval")


def start_and_total(start: dict, effect: dict, coef: str) -> dict:
    """The keys a change to a value the model already has adds to its effect: ``start`` (the model's value per
    part and direction) and ``start_ci95``, ``total`` (start + change) and ``total_ci95`` (the change's
    interval: the start is a fixed part of the regression, the total is what these data estimate),
    ``change_ci95`` (the change's interval with the start's uncertainty added: sqrt(sigma_change^2 +
    sigma_start^2)), and ``within_start_interval`` (True when the change lies inside ``change_ci95`` in every
    part and direction: the data agree with the start)."""
    d = float(effect["parameters"][coef])
    sd = float(effect["sigma"].get(coef, 0.0))
    val, sig = start["value"], start["sigma"]
    zc = {part: {dr: Z95 * math.hypot(sd, s) for dr, s in vals.items()} for part, vals in sig.items()}
    return {"start": copy.deepcopy(val),
            "start_ci95": {part: {dr: Z95 * s for dr, s in vals.items()} for part, vals in sig.items()},
            "total": {part: {dr: v + d for dr, v in vals.items()} for part, vals in val.items()},
            "total_ci95": {part: {dr: Z95 * sd for dr in vals} for part, vals in val.items()},
            "change_ci95": zc,
            "within_start_interval": all(abs(d) <= z for vals in zc.values() for z in vals.values())}


def out_of_reach_story(items: list[dict]) -> list[str]:
    """One line per candidate name left out because its content lies above the fit rows' reach."""
    by: dict[str, list[float]] = {}
    for it in items:
        by.setdefault(it["name"].split("[")[0], []).append(it["content_hz"])
    if not items:
        return []
    lim = items[0]["limit_hz"]
    return [f"not a candidate: {nm} ({len(f)} variant{'s' if len(f) > 1 else ''}, content at {min(f):.4g}"
            + (f"-{max(f):.4g}" if len(f) > 1 else "") + f" Hz, above {lim:.4g} Hz = 0.8 x the Nyquist frequency "
            f"of the fit rows: sampled, it would be an alias at an arbitrary frequency)" for nm, f in by.items()]


def _phase_error(y, before, after) -> dict:
    # the phase error's servo part: phi_1 - phi_2 = (p_ref1 - p_ref2) - (e_1 - e_2), so the two cranks' servo
    # errors move the measured phase off the reference difference by e_2 - e_1; reported as e_1 - e_2 [deg]
    N = y.size // 2
    d = lambda v: np.degrees(v[:N] - v[N:])
    return {"before": fit_metrics(d(y), d(before)), "after": fit_metrics(d(y), d(after))}


def _unscaled_floors(g: Group) -> dict[str, float]:
    return _unscaled(g, g.floors)


def _unscaled(g: Group, floors: dict[str, float]) -> dict[str, float]:
    if g.unscale is None:
        return dict(floors)
    return {nm: floors[nm] * float(g.unscale[g.channels[nm]][0]) for nm in g.names}


def channel_metrics(g: Group, before: np.ndarray, after: np.ndarray, res: TraceResult | None = None) -> dict:
    """Per channel: the fit-row figures, and with ``res`` the same on the raw (unfiltered, undecimated) samples
    at the fit rows' instants (``raw``)."""
    u = 1.0 if g.unscale is None else g.unscale
    y, b, a = g.y * u, before * u, after * u
    out = {nm: {"before": fit_metrics(y[m], b[m]), "after": fit_metrics(y[m], a[m])} for nm, m in g.channels.items()}
    if res is not None and g.raw is not None:
        yr, br, ar = _raw_rows(g, res)
        for nm, m in g.channels.items():
            out[nm]["before"]["raw"] = fit_metrics(yr[m], br[m])
            out[nm]["after"]["raw"] = fit_metrics(yr[m], ar[m])
    return out


def _raw_rows(g: Group, res: TraceResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured, nominal and traced model on the raw samples at the fit rows' instants, in channel units (the
    per-block constants projected out where the group does): static effects from their full-rate columns,
    effects that act on the model's output from their fit-row contributions."""
    y_full, y0_full, idx = g.raw
    yr, br = y_full[idx].astype(float), y0_full[idx].astype(float)
    add = np.zeros_like(br)
    u = 1.0 if g.unscale is None else g.unscale
    j = 0
    for c, cf in zip(res.chosen, res.fit_after.coef):
        if c.build is None and c.raw is not None:
            add += c.raw[idx] @ cf
        else:
            add += (res.fit_after.X[:, j:j + c.k] @ cf) * u
        j += c.k
    ar = br + add
    blk = g.extra.get("blk") if (g.name == "servo" or g.extra.get("wrench_offsets")) else None
    if blk is not None:
        yr, br, ar = (v - block_means(v, blk) for v in (yr, br, ar))
    return yr, br, ar


def unexplained(g: Group, after: np.ndarray) -> list[dict]:
    """Channels whose residual after tracing exceeds ``UNEXPLAINED_RATIO`` x its noise floor (the residual's
    own cycle-to-cycle repeatability: what repeats from cycle to cycle is model error, the rest noise)."""
    e = g.y - after
    floors, _ = g.floors_of(e)
    u = np.ones_like(e) if g.unscale is None else g.unscale
    size = {nm: float(np.sqrt(np.mean((g.y[m] * u[m]) ** 2))) for nm, m in g.channels.items() if m.any()}
    out = []
    for nm, m in g.channels.items():
        floor = floors.get(nm, 0.0)
        if not m.any() or floor <= 0 or nm in g.extra.get("unloaded", ()):
            continue
        rms = float(np.sqrt(np.mean(e[m] ** 2)))
        if rms * float(u[m][0]) < WEIGHT_FLOOR_FRACTION * max(size.values()):
            continue                        # explained to far below what the group's channels carry
        r = rms / floor
        if r > UNEXPLAINED_RATIO:
            out.append({"channel": nm, "ratio": r, "message": f"unexplained residual on {nm}: {r:.1f}x the noise "
                                                              f"floor, not in the library"})
    return out


def evaluate_runs(runs: list[RunArrays], model, traced: dict, *, n_blocks: int = 5, mask_fraction: float = 0.05,
                  calibration=None, wrench_offsets: bool = False) -> dict:
    """The traced model (``traced = report["_model"]``: chosen candidates and coefficients per group) on other
    runs through the same processing, not refitted; per channel ``{"before", "after"}``."""
    _, groups = _groups(runs, model, n_blocks, mask_fraction, calibration, wrench_offsets, reach=False)
    out: dict = {}
    for g in groups:
        t = traced.get(g.name)
        if t is None:
            continue
        by = {c.label: c for c in g.lib}
        missing = [lab for lab in t["labels"] if lab not in by]
        if missing:
            raise TraceInputError(f"the test data lack what the traced {g.name} model uses: {', '.join(missing)}")
        after = predict(g.y0, [by[lab] for lab in t["labels"]], t["coef"])
        out.update(channel_metrics(g, g.y0, after))
        if g.name == "servo":
            out["phase_error"] = _phase_error(g.y, g.y0, after)
    return out


def updated_model_doc(model, effects: list[dict], chosen: list[Candidate]) -> dict:
    """``{"model": nested parameter changes, "effects": [...]}``: loadable by ``rig.model.load_params`` (which
    reads the ``model:`` key) with the effects that are not model parameters listed beside it, each with its
    standard deviations."""
    changes: dict = {}
    for e, c in zip(effects, chosen):
        if c.model_changes is not None:
            _merge(changes, c.model_changes(e["parameters"], e.get("sigma", {})))
    from rig.model import default_params

    if model.params != default_params():
        # the tracer started from a parameters file: the whole of it, changed, so that the file stands alone
        full = json.loads(model.params.model_dump_json())
        _merge(full, changes)
        changes = full
    return {"model": changes, "effects": [{"name": e["name"], "target": e["target"], "parameters": e["parameters"],
                                           "sigma": e.get("sigma", {}),
                                           **{k: e[k] for k in _START_KEYS if k in e}}
                                          for e in effects]}


def _merge(a: dict, b: dict) -> None:
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            _merge(a[k], v)
        else:
            a[k] = v


def write_model_file(doc: dict, path: str | Path) -> Path:
    import yaml

    p = Path(path)
    p.write_text(yaml.safe_dump(json.loads(json.dumps(doc)), sort_keys=False), encoding="utf-8")
    return p
