"""Aerodynamic loads from a run recording (report §7, eqs. 59–63), per campaign step.

Per step: the measured wrench at the FSM origin (as recorded, tared when the rig had a tare), the nominal model
driven by the *measured* crank motion (inverse dynamics, eq. 60: ``f_sim``), ``f_aero = f_meas − f_sim``
(eq. 61), moved to the body centre (eq. 62, fixed point) and to the wing centre (eq. 63, a point per sample
from the crank angles through the model's kinematics). Filtering: the mean-keeping low-pass at 8f for means
and cycle averages, the report's band-pass 0.1f–8f and 1 s sections for the report's figures. Means and 95 %
intervals from the cycle-to-cycle spread of crank-angle-locked revolutions (crank 1).

Public API::

    result = analyze_run("RUN.mcap", options=AnalysisOptions(), model=None)   # -> RunLoads
    result = analyze_run("runs/sweep-20261212-191500")    # a resumed run: its parts together (or a list of files)
    result.steps[i]  # StepLoads: f_hz, phs_deg, ..., wrench_mean, sim_mean, aero_mean, aero_ci95 (6,) ...
    analyze_step(run, step, model, options, filtered=None)                     # one step (StepLoads)

Tare decision: a tare is measured with the wing at rest, so it removes the weight of the moving parts at the
rest pose too; when the recording was tared, ``f_sim`` is the model wrench of the motion *minus* the model
wrench at rest (``rest_phi``, no motion). Without a tare the means include the weight of the set-up (a
warning says so); the oscillating parts are unaffected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.interpolate import CubicSpline

from drivers.fsm.processing import ProcessingError, bandpass, cycle_average, lowpass, section_average
from drivers.fsm.transforms import AXES, BODY_CENTRE_M
from rig.analysis.run_data import (DamagedRunError, RunData, RunDataError, StepInfo, load_run, recorded_model_params,
                                   recording_parts)


class AnalysisError(ValueError):
    """The recording cannot be analysed as asked; the message says why and what to do."""


@dataclass(frozen=True)
class AnalysisOptions:
    """``skip_s`` after the phase move; ``n_bins`` per crank revolution; ``confidence`` of the intervals;
    ``model_rate_hz`` grid on which the model is evaluated (then spline-interpolated to the FSM samples);
    ``motion_cutoff_factor`` × f = cut-off of the zero-phase crank-angle smoothing; ``tare``: ``auto`` (from
    the recording), ``applied`` or ``none``; ``margin_s`` of data on each side filtered with a step."""

    skip_s: float = 0.5
    n_bins: int = 72
    confidence: float = 0.95
    model_rate_hz: float = 1000.0
    motion_cutoff_factor: float = 8.0
    tare: str = "auto"
    margin_s: float = 2.0
    body_centre_m: tuple[float, float, float] = BODY_CENTRE_M

    def check(self) -> None:
        if not 0 <= self.skip_s <= 60:
            raise AnalysisError(f"skip_s must be within 0..60 s, got {self.skip_s}")
        if not (isinstance(self.n_bins, int) and 8 <= self.n_bins <= 3600):
            raise AnalysisError(f"n_bins must be an integer within 8..3600, got {self.n_bins}")
        if not 0.5 <= self.confidence < 1:
            raise AnalysisError(f"confidence must be within 0.5..0.999, got {self.confidence}")
        if not 100 <= self.model_rate_hz <= 20000:
            raise AnalysisError(f"model_rate_hz must be within 100..20000, got {self.model_rate_hz}")
        if self.tare not in ("auto", "applied", "none"):
            raise AnalysisError(f"tare must be one of auto, applied, none; got {self.tare!r}")


@dataclass
class CycleStats:
    """Mean over complete revolutions of one signal (6 axes): ``mean``, ``ci95`` half widths (6,),
    the cycle-averaged waveform ``cycle`` (6, n_bins) with its half widths ``cycle_ci`` (6, n_bins)."""

    mean: np.ndarray
    ci95: np.ndarray
    cycle: np.ndarray
    cycle_ci: np.ndarray


@dataclass
class StepLoads:
    """Everything ``rig analyze`` reports for one step (wrench arrays ordered fx fy fz mx my mz)."""

    step: StepInfo
    f_measured_hz: float
    n_cycles: int
    phase_bins_rad: np.ndarray
    meas: CycleStats
    sim: CycleStats
    aero: CycleStats
    aero_body: CycleStats
    aero_wing: CycleStats
    sections: dict[str, np.ndarray]   # report's procedure: band-passed 1 s sections averaged (6, fs) per signal
    n_sections: int
    phase_error_deg: dict[str, float]
    speed_error_deg: list[dict[str, float]]   # per drive: deviation of the crank angle from constant speed
    currents_a: list[dict[str, float]]        # per drive: measured mean/rms and the model's mean/rms
    warnings: list[str] = field(default_factory=list)
    file: Path | None = None                  # the recording (part) the step is in
    t_ref_ns: int = 0                         # the start of that recording's first step (for relative times)


@dataclass
class RunLoads:
    """The analysis of one recording, or of the parts of a resumed run together (``parts``: each part's own
    RunLoads; ``run`` is then the last part's data, ``path`` the run directory or the first file)."""

    path: Path
    tare_applied: bool
    fsm_rate_hz: float
    telemetry_rate_hz: float
    steps: list[StepLoads]
    skipped: list[dict]
    warnings: list[str]
    run: RunData
    parts: list["RunLoads"] = field(default_factory=list)
    model: dict = field(default_factory=dict)  # the nominal model: {"source", "friction"} (model_summary)


# ---------------------------------------------------------------------------------------------- helpers


def cycle_stats(x: np.ndarray, angle_rad: np.ndarray, n_bins: int, confidence: float) -> tuple[CycleStats, int]:
    """Crank-locked average of ``x`` (6, n); the mean is the mean of per-revolution means, its interval the
    Student-t interval of their spread (n_cycles − 1 dof)."""
    ca = cycle_average(x, angle_rad, n_bins=n_bins, confidence=confidence)
    per = np.nanmean(ca.per_cycle, axis=-1)        # (n_cycles, 6)
    n = per.shape[0]
    mean = per.mean(axis=0)
    if n > 1:
        half = stats.t.ppf(0.5 + confidence / 2, n - 1) * per.std(axis=0, ddof=1) / math.sqrt(n)
    else:
        half = np.full(mean.shape, np.nan)
    return CycleStats(mean, half, ca.mean, ca.ci_half), n


def _locking_angle(phi1: np.ndarray, rest_phi: float) -> np.ndarray:
    a = phi1 - rest_phi
    return a if a[-1] >= a[0] else -a


def _group_steps(steps: list[StepInfo]) -> list[list[StepInfo]]:
    """Consecutive steps at the same frequency (filtered together, like the report's 25 s records)."""
    groups: list[list[StepInfo]] = []
    for s in steps:
        if groups and groups[-1][-1].f_hz == s.f_hz:
            groups[-1].append(s)
        else:
            groups.append([s])
    return groups


@dataclass
class _Filtered:
    """One group window on the FSM time base: raw and filtered signals, (6, n) each, and the crank motion."""

    t_ns: np.ndarray
    phi: np.ndarray
    meas_lp: np.ndarray
    sim_lp: np.ndarray
    aero_lp: np.ndarray
    meas_bp: np.ndarray
    sim_bp: np.ndarray
    aero_body_lp: np.ndarray
    aero_wing_lp: np.ndarray
    current_model: np.ndarray


def simulate_wrench(model, run: RunData, t_ns: np.ndarray, f_hz: float, opts: AnalysisOptions,
                    tare_applied: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 60 on the measured motion: (phi (n,2), f_sim (6,n), model currents (n,2)) at ``t_ns``."""
    motion = run.crank_motion(model.rest_phi, int(t_ns[0]), int(t_ns[-1]), opts.motion_cutoff_factor * f_hz,
                              margin_s=1.0)
    lo, hi = max(t_ns[0], motion.t_ns[0]), min(t_ns[-1], motion.t_ns[-1])
    m = max(int((hi - lo) * 1e-9 * opts.model_rate_hz) + 1, 4)
    grid = np.linspace(lo, hi, m).astype(np.int64)
    phi_g, dphi_g, ddphi_g = motion.at(grid)
    cur_g, w_g = model.inverse_dynamics(phi_g, dphi_g, ddphi_g)
    if tare_applied:
        rest = np.full((1, 2), model.rest_phi)
        w_g = w_g - model.reaction_wrench(rest, np.zeros((1, 2)), np.zeros((1, 2)))[0]
    xg = (grid - grid[0]).astype(np.float64)
    x = (t_ns - grid[0]).astype(np.float64)
    w = CubicSpline(xg, w_g, axis=0)(x).T
    cur = CubicSpline(xg, cur_g, axis=0)(x)
    phi = motion.at(t_ns)[0]
    return phi, w, cur


def _filter_group(run: RunData, model, group: list[StepInfo], opts: AnalysisOptions, tare: bool) -> _Filtered:
    from rig.model import transport_wrench, wing_centre_m, wing_kinematics

    f = group[0].f_hz
    tw, w = run.wrench
    margin = int(opts.margin_s * 1e9)
    lo, hi = group[0].t0_ns - margin, group[-1].t1_ns + margin
    # keep inside the telemetry span (the model needs the motion)
    t_tel = run.drive(1)["t_ns"]
    lo, hi = max(lo, int(t_tel[0])), min(hi, int(t_tel[-1]))
    sel = (tw >= lo) & (tw <= hi)
    t = tw[sel]
    meas = w[:, sel]
    if t.size < 64:
        raise AnalysisError(f"steps {[s.index for s in group]}: only {t.size} force samples with drive telemetry")
    fs = run.fsm_rate_hz
    phi, sim, cur = simulate_wrench(model, run, t, f, opts, tare)
    aero = meas - sim
    meas_lp, sim_lp, aero_lp = (lowpass(x, fs, f) for x in (meas, sim, aero))
    meas_bp, sim_bp = bandpass(meas, fs, f), bandpass(sim, fs, f)
    p = model.params.wing
    centre = wing_centre_m(wing_kinematics(phi, model.geometry).flap_rad, p.root_yz_m, p.com_from_root_m)
    aero_wing = transport_wrench(aero_lp.T, centre).T
    aero_body = transport_wrench(aero_lp.T, np.asarray(opts.body_centre_m)).T
    return _Filtered(t, phi, meas_lp, sim_lp, aero_lp, meas_bp, sim_bp, aero_body, aero_wing, cur)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def analyze_step(run: RunData, step: StepInfo, model, opts: AnalysisOptions, filt: _Filtered,
                 tare: bool) -> StepLoads:
    """Loads of one step from its group's filtered signals."""
    warnings: list[str] = []
    sel = (filt.t_ns >= step.t0_ns) & (filt.t_ns <= step.t1_ns)
    if sel.sum() < 64:
        raise AnalysisError(f"step {step.index}: only {int(sel.sum())} force samples in its analysis span")
    t = filt.t_ns[sel]
    phi = filt.phi[sel]
    ang = _locking_angle(phi[:, 0], model.rest_phi)
    span_s = (t[-1] - t[0]) * 1e-9
    f_meas = float(abs(ang[-1] - ang[0]) / (2 * math.pi) / span_s) if span_s > 0 else float("nan")
    if step.f_hz > 0 and abs(f_meas - step.f_hz) > 0.05 * step.f_hz:
        warnings.append(f"step {step.index}: crank 1 turned at {f_meas:.3f} Hz, not the commanded {step.f_hz:g} Hz")
    cs = {}
    n_cyc = 0
    for name, x in (("meas", filt.meas_lp), ("sim", filt.sim_lp), ("aero", filt.aero_lp),
                    ("aero_body", filt.aero_body_lp), ("aero_wing", filt.aero_wing_lp)):
        try:
            cs[name], n_cyc = cycle_stats(x[:, sel], ang, opts.n_bins, opts.confidence)
        except ProcessingError as exc:
            raise AnalysisError(f"step {step.index}: {exc}") from None
    if n_cyc < 2:
        warnings.append(f"step {step.index}: {n_cyc} complete revolution(s): no confidence interval")
    fs = run.fsm_rate_hz
    sections: dict[str, np.ndarray] = {}
    n_sections = 0
    try:
        for name, x in (("meas", filt.meas_bp), ("sim", filt.sim_bp)):
            sa = section_average(x[:, sel], fs, 1.0)
            sections[name] = sa.mean
            n_sections = sa.n_sections
        sections["aero"] = sections["meas"] - sections["sim"]
    except ProcessingError:
        warnings.append(f"step {step.index}: {span_s:.2f} s is too short for the report's 1 s sections "
                        f"(need 3 s); sections left out")
    # phase error, servo (speed) error, currents
    pe = {"max": float("nan"), "rms": float("nan")}
    sd_phase = None
    if run.phase is not None:
        ps = (run.phase["t_ns"] >= step.t0_ns) & (run.phase["t_ns"] <= step.t1_ns)
        e = run.phase["error_deg"][ps]
        if e.size:
            pe = {"max": float(np.max(np.abs(e))), "rms": _rms(e)}
            sd_phase = e
    if sd_phase is None:
        warnings.append(f"step {step.index}: no /phase samples in the span: phase error unknown")
    speed, currents = [], []
    for k in (1, 2):
        d = run.drive(k)
        s = (d["t_ns"] >= step.t0_ns) & (d["t_ns"] <= step.t1_ns)
        tk = (d["t_ns"][s] - step.t0_ns) * 1e-9
        a = run.dirs[k - 1] * d["px_counts"][s] * (360.0 / run.cpr[k - 1])
        if tk.size > 2:
            dev = a - np.polyval(np.polyfit(tk, a, 1), tk)
            speed.append({"max": float(np.max(np.abs(dev))), "rms": _rms(dev)})
        else:
            speed.append({"max": float("nan"), "rms": float("nan")})
        iq = d["iq_a"][s]
        im = filt.current_model[sel][:, k - 1]
        currents.append({"mean": float(np.mean(iq)) if iq.size else float("nan"), "rms": _rms(iq),
                         "model_mean": float(np.mean(im)), "model_rms": _rms(im)})
    return StepLoads(step=step, f_measured_hz=f_meas, n_cycles=n_cyc,
                     phase_bins_rad=(np.arange(opts.n_bins) + 0.5) * 2 * np.pi / opts.n_bins,
                     meas=cs["meas"], sim=cs["sim"], aero=cs["aero"], aero_body=cs["aero_body"],
                     aero_wing=cs["aero_wing"], sections=sections, n_sections=n_sections, phase_error_deg=pe,
                     speed_error_deg=speed, currents_a=currents, warnings=warnings)


def resolve_model(run: RunData, params_path: str | Path | None, warnings: list[str]):
    """The nominal model and where it comes from: ``(RigModel, source)``, the ``--params`` file, else the rig's
    ``model_params`` when it is on this machine, else the defaults (source None)."""
    from rig.model import ModelParamsError, RigModel, load_params

    path = params_path if params_path is not None else recorded_model_params(run.rig, warnings)
    try:
        return (RigModel(load_params(path)) if path is not None else RigModel()), path
    except (ModelParamsError, OSError) as exc:
        raise AnalysisError(f"model parameters {path}: {exc}") from None


def model_summary(model, source: str | Path | None) -> dict:
    """``{"source": the parameters file or "default", "friction": the model's crank friction (per crank and
    direction, with the 1-sigma of ``rig identify --write-params``) or None}``: what the model currents and
    wrench of the analysis include."""
    fr = model.params.friction
    return {"source": str(source) if source is not None else "default",
            "friction": fr.model_dump() if fr.any else None}


def analyze_run(path: str | Path | list[str | Path], options: AnalysisOptions | None = None,
                params_path: str | Path | None = None, model=None) -> RunLoads:
    """Analyse every step of a run recording (see the module docstring); ``path`` may also be a run directory or
    a list of recordings (the parts of a resumed run, analysed together). Raises RunDataError/AnalysisError."""
    opts = options or AnalysisOptions()
    opts.check()
    parts = recording_parts(path)
    if len(parts) == 1:
        return _analyze_one(parts[0], opts, params_path, model)
    done: list[RunLoads] = []
    notes: list[str] = []
    for p in parts:
        try:
            done.append(_analyze_one(p, opts, params_path, model))
        except DamagedRunError:
            raise  # salvage it first: leaving it out would hide steps
        except (RunDataError, AnalysisError) as exc:
            notes.append(f"part {p.name} left out: {exc}")
    if not done:
        raise AnalysisError(f"no part could be analysed: {'; '.join(notes)}")
    return merge_parts(path if isinstance(path, (str, Path)) else parts[0], done, notes)


def merge_parts(path: str | Path, parts: list[RunLoads], notes: list[str] | None = None) -> RunLoads:
    """The parts of one run (in order) as one result: every step once — where a step is in several parts (it was
    interrupted and run again after `rig resume`), the complete one from the latest part."""
    by_index: dict[int, StepLoads] = {}
    warnings = list(notes or [])
    for part in parts:
        for s in part.steps:
            old = by_index.get(s.step.index)
            if old is None or s.step.complete or not old.step.complete:
                if old is not None:
                    warnings.append(f"step {s.step.index}: the run of {s.file.name if s.file else '?'} replaces the "
                                    f"{'complete' if old.step.complete else 'interrupted'} one of "
                                    f"{old.file.name if old.file else '?'}")
                by_index[s.step.index] = s
        warnings += [f"{part.path.name}: {w}" for w in part.warnings]
    steps = [by_index[i] for i in sorted(by_index)]
    kept = set(by_index)
    skipped = [dict(sk, file=part.path.name) for part in parts for sk in part.skipped if sk["index"] not in kept]
    return RunLoads(path=Path(path), tare_applied=all(p.tare_applied for p in parts), fsm_rate_hz=parts[-1].fsm_rate_hz,
                    telemetry_rate_hz=parts[-1].telemetry_rate_hz, steps=steps, skipped=skipped, warnings=warnings,
                    run=parts[-1].run, parts=list(parts), model=parts[-1].model)


def _analyze_one(path: Path, opts: AnalysisOptions, params_path, model) -> RunLoads:
    run = load_run(path, skip_s=opts.skip_s, require_fsm=True)
    warnings = list(run.warnings)
    source: str | Path | None = "given"
    if model is None:
        model, source = resolve_model(run, params_path, warnings)
    tare = run.tare_applied if opts.tare == "auto" else opts.tare == "applied"
    if not tare:
        warnings.append("no tare was applied to the recorded wrench: the means include the set-up's weight "
                        "(static frame, motors); the oscillating parts are unaffected")
    fs = run.fsm_rate_hz
    out: list[StepLoads] = []
    skipped: list[dict] = []
    usable = []
    for s in run.steps:
        if s.f_hz <= 0:
            skipped.append({"index": s.index, "reason": "f = 0 Hz (no flapping)"})
        elif s.duration_s < 2.0 / s.f_hz:
            skipped.append({"index": s.index, "reason": f"analysis span {s.duration_s:.2f} s is shorter than two "
                                                       f"revolutions at {s.f_hz:g} Hz"})
        elif 8 * s.f_hz >= fs / 2:
            skipped.append({"index": s.index, "reason": f"8·f = {8 * s.f_hz:g} Hz is above the FSM Nyquist "
                                                       f"frequency {fs / 2:g} Hz"})
        else:
            usable.append(s)
    for group in _group_steps(usable):
        try:
            filt = _filter_group(run, model, group, opts, tare)
        except (AnalysisError, RunDataError, ProcessingError) as exc:
            skipped += [{"index": s.index, "reason": str(exc)} for s in group]
            continue
        for s in group:
            try:
                out.append(analyze_step(run, s, model, opts, filt, tare))
            except AnalysisError as exc:
                skipped.append({"index": s.index, "reason": str(exc)})
    for sk in skipped:
        warnings.append(f"step {sk['index']} not analysed: {sk['reason']}")
    if not out:
        raise AnalysisError(f"{run.path}: no step could be analysed ({'; '.join(w for w in warnings) or 'no steps'})")
    t_ref = run.steps[0].t_start_ns
    for sl in out:
        warnings += sl.warnings
        sl.file, sl.t_ref_ns = run.path, t_ref
    return RunLoads(path=run.path, tare_applied=tare, fsm_rate_hz=fs, telemetry_rate_hz=run.telemetry_rate_hz,
                    steps=out, skipped=skipped, warnings=warnings, run=run, model=model_summary(model, source))


def wrench_dict(w: np.ndarray) -> dict[str, float | None]:
    """(6,) -> {"fx": ..., ..., "mz": ...} (NaN -> None, for JSON)."""
    return {k: (None if not math.isfinite(float(v)) else float(v)) for k, v in zip(AXES, np.asarray(w, float))}
