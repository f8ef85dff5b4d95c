"""Run recordings (MCAP) -> :class:`~rig.analysis.trace.runs.RunArrays` for the run tracer.

One ``RunArrays`` per campaign step (its analysis span from :mod:`rig.analysis.run_data`), on a uniform grid at
the drive telemetry rate (the slowest stream; the run tracer needs one uniform time base):

* ``phi_rad`` -- the *raw* crank angles from PX, ``rest_phi + direction * px * 2 pi / counts_per_rev`` (rest
  angle from the model, counts per rev and direction from the recorded rig config), linearly interpolated from
  each drive's ``t_host_ns`` onto the grid. The tracer filters and differentiates them itself
  (:mod:`rig.analysis.signals`).
* ``current_a`` -- the measured motor currents IQ, linearly interpolated onto the grid.
* ``wrench`` -- the FSM wrench (N, Nm) as recorded (tared if the rig had a tare), low-passed zero-phase
  (Butterworth order 4, ``sosfiltfilt``, cut-off 0.4 x the grid rate: anti-aliasing) and interpolated onto the
  grid; None when the run has no ``/fsm/wrench``. The cut-off is handed on (``wrench_filter_hz``) so the
  tracer puts the model wrench and its FSM candidates through the same filter.

* ``servo_error_rad``, ``reference_rad``, ``servo_gains`` -- per crank the servo error ``dir (p_ref - PX) 2 pi /
  counts_per_rev`` and the reference angle, with the drive's position reference rebuilt from the jog speeds the
  runner sent (:func:`reference_counts`), and the recorded drive gains as SI cascades (:func:`servo_gains`); None
  (no servo channel) when the gains or the ``/phase`` trims are not recorded.

The step's first and last samples where either drive's telemetry is missing are dropped.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import signal

from rig.analysis.trace.runs import RunArrays, loop_bandwidth_from_gains
from rig.analysis.trace.signals import TraceInputError

#: anti-alias cut-off of the wrench, as a fraction of the grid (telemetry) rate
WRENCH_CUTOFF_FRACTION = 0.4
#: fewer grid samples than this in a step: the step is skipped (with a warning)
MIN_STEP_SAMPLES = 60


def model_for_recording(run):
    """The nominal model of a recording: the rig config's ``model_params`` file when it names one that exists,
    else the default parameters. Returns ``(RigModel, source)``."""
    from rig.analysis.run_data import recorded_model_params
    from rig.model import RigModel, load_params

    path = recorded_model_params(run.rig, run.warnings)
    return (RigModel(load_params(path)), path) if path is not None else (RigModel(), "default")


def _grid(run, t0_ns: int, t1_ns: int) -> np.ndarray:
    fs = run.telemetry_rate_hz
    if not math.isfinite(fs) or fs <= 0:
        raise TraceInputError(f"{run.path}: the drive telemetry has fewer than 2 samples")
    lo = max([t0_ns] + [int(run.drive(k)["t_ns"][0]) for k in (1, 2)])
    hi = min([t1_ns] + [int(run.drive(k)["t_ns"][-1]) for k in (1, 2)])
    if hi <= lo:
        return np.zeros(0, np.int64)
    dt_ns = 1e9 / fs
    m = int((hi - lo) // dt_ns) + 1
    return lo + np.round(np.arange(m) * dt_ns).astype(np.int64)


def _interp(t_ns: np.ndarray, tx_ns: np.ndarray, x: np.ndarray) -> np.ndarray:
    ref = int(tx_ns[0])
    return np.interp((t_ns - ref).astype(np.float64), (tx_ns - ref).astype(np.float64), x)


def _wrench_on(run, grid: np.ndarray, fs_grid_hz: float) -> tuple[np.ndarray | None, float | None]:
    """The wrench on the grid (n, 6) and the cut-off of the anti-alias filter it went through (None: none)."""
    if run.wrench is None:
        return None, None
    tw, w = run.wrench
    # only the span (+ a margin for the filter transients) is filtered
    margin = int(1e9)
    sel = (tw >= grid[0] - margin) & (tw <= grid[-1] + margin)
    tw, w = tw[sel], w[:, sel]
    if tw.size < 16 or tw[0] > grid[0] or tw[-1] < grid[-1]:
        return None, None
    fs_w = float(1e9 / np.median(np.diff(tw)))
    fc = WRENCH_CUTOFF_FRACTION * fs_grid_hz
    applied = None
    if fc < 0.45 * fs_w and tw.size > 60:
        sos = signal.butter(4, fc, btype="lowpass", fs=fs_w, output="sos")
        w = signal.sosfiltfilt(sos, w, axis=1)
        applied = fc
    return np.stack([_interp(grid, tw, w[i]) for i in range(6)], axis=1), applied


def servo_gains(run) -> list | None:
    """Per drive, the SI cascade (:class:`rig.control.cascade.CascadeGains`) of the recorded gains KP[2], KI[2],
    KP[3] (+ FF[1], FF[2]); None when a drive's config lacks one of them (then there is no servo channel)."""
    from rig.control.cascade import from_drive_units

    drives = run.rig.get("drives") or []
    out = []
    for k in range(2):
        g = (drives[k] if k < len(drives) else {}).get("gains") or {}
        try:
            du = {"KP2": float(g["KP"]["2"]), "KI2": float(g["KI"]["2"]), "KP3": float(g["KP"]["3"]),
                  "FF1": float((g.get("FF") or {}).get("1", 0.0)), "FF2": float((g.get("FF") or {}).get("2", 1.0))}
        except (KeyError, TypeError, ValueError):
            return None
        if du["KP2"] <= 0 or du["KP3"] <= 0:
            return None
        out.append(from_drive_units(du, run.cpr[k]))
    return out


def reference_counts(run, step, k: int, t_ns: np.ndarray) -> np.ndarray | None:
    """The drive's position reference (its own counts, from ``step.t0_ns``) at ``t_ns``: the integral of the jog
    speed the runner sent, ``JV_1 = round(f counts_per_rev dir_1)``, ``JV_2 = round(f counts_per_rev dir_2 +
    trim dir_2)`` with the phase-lock trim of each ``/phase`` tick applied from the next tick on (it rides on the
    next tick's telemetry line). The integrand is piecewise constant, so the integral is exact between ticks.
    None without ``/phase`` trims (drive 2) -- then there is no servo channel."""
    from drivers.units import hz_to_counts_per_s

    v_nom = hz_to_counts_per_s(step.f_hz, run.cpr[k - 1]) * run.dirs[k - 1]
    t0 = int(step.t0_ns)
    if k == 1:
        return float(round(v_nom)) * (t_ns - t0).astype(np.float64) * 1e-9
    ph = run.phase
    if ph is None or "trim_counts_s" not in ph:
        return None
    tp = ph["t_ns"]
    i0 = max(int(np.searchsorted(tp, min(t0, int(t_ns.min())), side="right")) - 2, 0)
    i1 = min(int(np.searchsorted(tp, int(t_ns.max()), side="right")) + 1, tp.size - 1)
    if i1 <= i0 + 1:
        return None
    jv = np.round(v_nom + ph["trim_counts_s"][i0:i1] * run.dirs[1])     # sent at the tick after tp[i]
    tb = tp[i0 + 1:i1 + 1]                                              # ... in force from there on
    x = (tb - t0).astype(np.float64) * 1e-9
    xt = (t_ns - t0).astype(np.float64) * 1e-9
    if xt.min() < x[0]:
        return None
    x = np.append(x, max(float(xt.max()), float(x[-1])) + 1.0)         # the last JV holds on
    cum = np.concatenate(([0.0], np.cumsum(jv * np.diff(x))))           # integral at the breakpoints from tb[0]
    cum -= np.interp(0.0, x, cum)                                       # ... re-based at t0
    return np.interp(xt, x, cum)


def runs_from_recording(run, model, *, use_wrench: bool = True, use_servo: bool = True) -> list[RunArrays]:
    """One :class:`RunArrays` per step of a loaded recording (``rig.analysis.run_data.RunData``)."""
    fs = run.telemetry_rate_hz
    gains = servo_gains(run) if use_servo else None
    out: list[RunArrays] = []
    for st in run.steps:
        grid = _grid(run, st.t0_ns, st.t1_ns)
        if grid.size < MIN_STEP_SAMPLES:
            run.warnings.append(f"step {st.index} ({st.f_hz:g} Hz): only {grid.size} telemetry samples in its "
                                f"analysis span (need {MIN_STEP_SAMPLES}): skipped")
            continue
        phi = np.empty((grid.size, 2))
        cur = np.empty((grid.size, 2))
        for k in (1, 2):
            t, a = run.crank_angles(model.rest_phi, k)
            phi[:, k - 1] = _interp(grid, t, a)
            cur[:, k - 1] = _interp(grid, run.drive(k)["t_iq_ns"], run.drive(k)["iq_a"])
        wr, wr_fc = _wrench_on(run, grid, fs) if use_wrench else (None, None)
        t_s = (grid - grid[0]).astype(np.float64) * 1e-9
        servo, ref = _servo_on(run, st, grid) if gains is not None else (None, None)
        out.append(RunArrays(t_s, phi, cur, wr, name=f"{Path(run.path).stem} step {st.index} ({st.f_hz:g} Hz, "
                                                      f"{st.phs_deg:g} deg)",
                             servo_error_rad=servo, reference_rad=ref,
                             servo_gains=None if servo is None else tuple(gains),
                             t0_s=float(grid[0]) * 1e-9, wrench_filter_hz=wr_fc,
                             loop_bandwidth_hz=None if gains is None else min(
                                 loop_bandwidth_from_gains(g, model) for g in gains)))
    return out


def _servo_on(run, st, grid: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per crank, the servo error ``dir (p_ref - PX) 2 pi / counts_per_rev`` [rad] (at each PX sample time, then
    linearly interpolated onto the grid) and the reference angle ``dir p_ref 2 pi / counts_per_rev`` [rad]."""
    e = np.empty((grid.size, 2))
    r = np.empty((grid.size, 2))
    for k in (1, 2):
        d = run.drive(k)
        # on the TM-mapped query time, the time base the servo model was validated on (docs/residual_tracing.md)
        sel = (d["t_ns"] >= grid[0] - int(2e8)) & (d["t_ns"] <= grid[-1] + int(2e8))
        t = d["t_ns"][sel]
        pr = reference_counts(run, st, k, t)
        if pr is None or t.size < 4 or not np.all(np.isfinite(pr)):
            return None, None
        c = run.dirs[k - 1] * 2.0 * math.pi / run.cpr[k - 1]
        e[:, k - 1] = _interp(grid, t, c * (pr - d["px_counts"][sel]))
        r[:, k - 1] = _interp(grid, t, c * pr)
    return e, r


def load_recording_runs(paths: list[str | Path], *, skip_s: float = 0.5, use_wrench: bool | None = None,
                        model=None, what: str = "recordings") -> tuple[list[RunArrays], object, str, list[str]]:
    """Load recordings into :class:`RunArrays` (one per step). Returns ``(runs, model, model_source, warnings)``;
    ``model``: use this nominal model (else the first recording's). ``use_wrench``: None = only when every
    recording has an FSM wrench (else currents only, with a warning)."""
    from rig.analysis.run_data import RunDataError, load_run

    if not paths:
        raise TraceInputError(f"no {what} given: give at least one RUN.mcap")
    loaded = []
    for p in paths:
        try:
            loaded.append(load_run(p, skip_s=skip_s))
        except RunDataError as exc:
            raise TraceInputError(str(exc)) from None
    if model is None:
        model, source = model_for_recording(loaded[0])
    else:
        source = "given"
    warnings: list[str] = []
    have_fsm = [r.wrench is not None for r in loaded]
    if use_wrench is None:
        use_wrench = all(have_fsm)
        if any(have_fsm) and not use_wrench:
            warnings.append("not every recording has an FSM wrench (/fsm/wrench): tracing the motor currents only")
    elif use_wrench and not all(have_fsm):
        missing = [str(r.path) for r, h in zip(loaded, have_fsm) if not h]
        raise TraceInputError(f"no FSM wrench (/fsm/wrench) in {', '.join(missing)}")
    runs: list[RunArrays] = []
    for r in loaded:
        rr = runs_from_recording(r, model, use_wrench=use_wrench)
        if use_wrench and any(x.wrench is None for x in rr):
            raise TraceInputError(f"{r.path}: the FSM wrench does not cover every step's analysis span")
        runs += rr
        warnings += [f"{r.path.name}: {w}" for w in r.warnings]
    if not runs:
        raise TraceInputError(f"no step of the {what} has enough telemetry to trace "
                              f"(need {MIN_STEP_SAMPLES} samples per step)")
    if any(x.servo_error_rad is None for x in runs) and any(x.servo_error_rad is not None for x in runs):
        warnings.append("the drive references (gains, /phase trims) are not recorded for every step: no servo-error "
                        "channel")
        for x in runs:
            x.servo_error_rad = x.reference_rad = x.servo_gains = None
    return runs, model, source, warnings


def model_from_params(path: str | Path):
    """``(RigModel, source)`` of a model-parameters file (``rig identify --write-params``, a traced model file);
    :class:`TraceInputError` naming the file when it cannot be read or is invalid."""
    from rig.model import ModelParamsError, RigModel, load_params

    p = Path(path)
    if not p.is_file():
        raise TraceInputError(f"--params {p}: no such file; give a model-parameters YAML (rig identify "
                              f"--write-params writes one)")
    try:
        return RigModel(load_params(p)), str(p)
    except (ModelParamsError, ValueError) as exc:
        raise TraceInputError(f"--params {p}: {exc}") from None


def trace_recordings(paths: list[str | Path], *, skip_s: float = 0.5, use_wrench: bool | None = None,
                     params: str | Path | None = None, **kw) -> tuple[dict, object]:
    """Load the recordings, trace all their steps together. Returns ``(report, model)``; the report is
    :func:`~rig.analysis.trace.runs.trace_runs`'s plus ``runs`` (names), ``model_source`` and ``warnings``.
    ``params``: the nominal model's parameters file (default: the recorded rig config's ``model_params``, else
    the built-in model); with identified friction in it the tracer fits changes to that friction."""
    from rig.analysis.trace.runs import trace_runs

    model, source = model_from_params(params) if params is not None else (None, None)
    runs, model, src, warnings = load_recording_runs(paths, skip_s=skip_s, use_wrench=use_wrench, model=model)
    source = source or src
    kw.setdefault("wrench_offsets", True)
    rep = trace_runs(runs, model, **kw)
    rep["runs"] = [r.name for r in runs]
    rep["model_source"] = source
    rep["warnings"] = warnings
    rep["_use_wrench"] = any(r.wrench is not None for r in runs)
    rep["_kw"] = kw
    return rep, model


def evaluate_recordings(rep: dict, model, paths: list[str | Path], *, skip_s: float = 0.5) -> dict:
    """The model traced in ``rep`` on other recordings (``--test``), through the same processing, not refitted:
    per channel ``{"before", "after"}``."""
    from rig.analysis.trace.runs import evaluate_runs

    runs, _, _, warnings = load_recording_runs(paths, skip_s=skip_s, use_wrench=rep.get("_use_wrench"),
                                               model=model, what="test recordings")
    rep.setdefault("warnings", []).extend(f"test: {w}" for w in warnings)
    kw = {k: v for k, v in rep.get("_kw", {}).items() if k in ("n_blocks", "mask_fraction", "wrench_offsets")}
    kw.setdefault("wrench_offsets", True)
    return evaluate_runs(runs, model, rep["_model"], **kw)


def plot_run_residuals(signals: dict, out_png: str | Path) -> Path:
    """Per channel: measured and estimated (after), and the residual before and after, over the stacked fit rows
    (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for group in ("currents", "fsm", "servo"):
        s = signals.get(group)
        if s is None:
            continue
        for nm in s["names"]:
            m = s["channels"][nm]
            rows.append((nm, s["y"][m], s["before"][m], s["after"][m]))
    fig, ax = plt.subplots(len(rows), 2, figsize=(13, 1.7 * len(rows) + 0.6), squeeze=False)
    for a, (nm, y, b, f) in zip(ax, rows):
        unit = " [A]" if nm.startswith("current") else " [rad]" if nm.startswith("servo") else ""
        a[0].plot(y, lw=0.5, label="measured")
        a[0].plot(f, lw=0.5, label="estimated")
        a[0].set_ylabel(nm + unit)
        a[1].plot(y - b, lw=0.5, label="residual before")
        a[1].plot(y - f, lw=0.5, label="residual after")
    ax[0, 0].legend(loc="upper right")
    ax[0, 1].legend(loc="upper right")
    ax[-1, 0].set_xlabel("fit row (steps stacked)")
    ax[-1, 1].set_xlabel("fit row (steps stacked)")
    fig.tight_layout()
    p = Path(out_png)
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def finish_report(rep: dict, model, paths: list[Path], out: Path | None) -> dict:
    """Write the updated model file (``<stem>_traced_model.yaml`` in ``out``, else next to the first recording)
    and, with ``out``, the residual plot; return the JSON-ready report (internal keys dropped)."""
    from rig.analysis.trace.runs import updated_model_doc, write_model_file

    first = Path(paths[0])
    odir = out if out is not None else first.parent
    odir.mkdir(parents=True, exist_ok=True)
    doc = updated_model_doc(model, rep["effects"], rep.get("_chosen", []))
    doc["traced_from"] = [str(p) for p in paths]
    doc["model_source"] = rep.get("model_source", "default")
    rep["model_file"] = str(write_model_file(doc, odir / f"{first.stem}_traced_model.yaml"))
    if out is not None:
        rep["plots"] = [str(plot_run_residuals(rep["_signals"], out / f"{first.stem}_residuals.png"))]
    for k in [k for k in rep if k.startswith("_")]:
        rep.pop(k)
    return rep
