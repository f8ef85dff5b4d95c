"""The one-axis tracer (issue 6 §3): ``inertia * acceleration = G * input`` plus whatever the axis adds.

CSV columns ``t`` (s), ``position`` (m or rad), ``input`` (a current, voltage or torque; ``G * input`` is the
force or torque). Velocity and acceleration come from the position by one zero-phase Savitzky-Golay fit
(polynomial order 4, window chosen from the signal's bandwidth, see :mod:`signals`). The input is not
filtered by default (the SG passband is flat far beyond the signal band, and smoothing it would smear a
Coulomb step over the window); ``smooth_input=True`` applies the same filter to it. Half a window at each end is
dropped. Samples near zero velocity are masked from the fit (Coulomb terms).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from rig.analysis.trace.decide import fit_metrics
from rig.analysis.trace.engine import TraceResult, trace_residual
from rig.analysis.trace.library import Candidate, axis_library, zero_velocity_mask
from rig.analysis.trace.select import fold_ids
from rig.analysis.trace.signals import (TraceInputError, derivatives, sample_rate_hz, sg_window,
                                        signal_bandwidth_hz, smooth)

REQUIRED_COLUMNS = ("t", "position", "input")


def load_axis_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read the CSV (header row with at least ``t``, ``position``, ``input``; extra columns ignored)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise TraceInputError(f"--axis-csv: cannot read {p}: {exc.strerror}") from None
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#")))
    if not rows:
        raise TraceInputError(f"--axis-csv: {p} is empty; expected a header t,position,input and data rows")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise TraceInputError(f"--axis-csv: {p} lacks column(s) {', '.join(missing)}; header is "
                              f"{', '.join(header)} (need t [s], position [m or rad], input)")
    idx = {c: header.index(c) for c in REQUIRED_COLUMNS}
    out = {c: np.empty(len(rows) - 1) for c in REQUIRED_COLUMNS}
    for r, row in enumerate(rows[1:], start=2):
        for c, i in idx.items():
            try:
                out[c][r - 2] = float(row[i])
            except (ValueError, IndexError):
                raise TraceInputError(f"--axis-csv: {p} line {r}: column {c!r} is not a number "
                                      f"({row[i] if i < len(row) else 'missing'!r})") from None
    for c, arr in out.items():
        if not np.all(np.isfinite(arr)):
            raise TraceInputError(f"--axis-csv: {p}: column {c!r} contains NaN or inf")
    return out


def trace_axis(t_s: np.ndarray, position: np.ndarray, u: np.ndarray, input_gain: float, *,
               window: int | None = None, polyorder: int = 4, n_blocks: int = 5, mask_fraction: float = 0.05,
               min_cv_gain: float = 0.02, smooth_input: bool = False) -> tuple[dict, TraceResult, dict[str, np.ndarray]]:
    """Trace a one-axis dataset. Returns (JSON-ready report without ``model_file``, raw result, signals)."""
    if not np.isfinite(input_gain) or input_gain == 0.0:
        raise TraceInputError(f"--input-gain must be a finite non-zero number, got {input_gain!r}")
    t_s, position, u = (np.asarray(a, float) for a in (t_s, position, u))
    if not (t_s.shape == position.shape == u.shape):
        raise TraceInputError("t, position and input must have the same length")
    fs = sample_rate_hz(t_s)
    bw = signal_bandwidth_hz(position, fs)
    w = window if window is not None else sg_window(fs, bw, polyorder, n=t_s.size)
    if w % 2 == 0 or w <= polyorder or w > t_s.size:
        raise TraceInputError(f"window must be odd, > polyorder ({polyorder}) and <= the number of samples "
                              f"({t_s.size}); got {w}")
    x, v, a = derivatives(position, fs, w, polyorder)
    y = input_gain * (smooth(u, w, polyorder) if smooth_input else u)
    keep = slice(w // 2, t_s.size - w // 2)
    x, v, a, y, t = x[keep], v[keep], a[keep], y[keep], t_s[keep]
    n = y.size
    nominal = [Candidate("inertia", "force", a, ("inertia",), (0.0,), (np.inf,))]
    lib = axis_library(x, v, "force")
    mask = zero_velocity_mask(v, mask_fraction)
    folds = fold_ids([n], n_blocks)
    res = trace_residual(y, None, nominal, lib, mask, folds, min_cv_gain=min_cv_gain, cv_gap=w)
    report = {
        "nominal": res.nominal,
        "nominal_ci95": res.nominal_ci95,
        "effects": res.effects,
        "channels": {"force": {"before": fit_metrics(y, res.before_pred), "after": fit_metrics(y, res.after_pred)}},
        "ranking": res.ranking,
        "diagnostics": {**res.diagnostics, "sample_rate_hz": fs, "bandwidth_hz": bw, "sg_window": w,
                        "sg_polyorder": polyorder, "masked_near_zero_velocity": int(n - mask.sum())},
    }
    sig = {"t": t, "y": y, "before": res.before_pred, "after": res.after_pred, "v": v}
    return report, res, sig


def write_axis_model(report: dict, path: str | Path, source: str) -> Path:
    """The traced axis model (nominal + effects) as YAML."""
    import yaml

    p = Path(path)
    doc = {"axis_model": {"source": source, "equation": "G*input = inertia*a + sum(effects)",
                          "nominal": report["nominal"],
                          "effects": [{"name": e["name"], "parameters": e["parameters"], "ci95": e["ci95"]}
                                      for e in report["effects"]]}}
    p.write_text(yaml.safe_dump(json.loads(json.dumps(doc)), sort_keys=False), encoding="utf-8")
    return p


def plot_residuals(sig: dict[str, np.ndarray], out_png: str | Path, title: str = "force") -> Path:
    """Residual before and after vs time and vs velocity (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eb, ea = sig["y"] - sig["before"], sig["y"] - sig["after"]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6))
    ax[0].plot(sig["t"], eb, lw=0.6, label="before")
    ax[0].plot(sig["t"], ea, lw=0.6, label="after")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel(f"{title} residual")
    ax[0].legend()
    ax[1].plot(sig["v"], eb, ".", ms=1, label="before")
    ax[1].plot(sig["v"], ea, ".", ms=1, label="after")
    ax[1].set_xlabel("velocity")
    ax[1].set_ylabel(f"{title} residual")
    ax[1].legend()
    fig.tight_layout()
    p = Path(out_png)
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p
