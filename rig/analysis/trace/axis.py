"""The one-axis tracer: ``G * input = inertia * acceleration + what the axis adds`` (friction, offset, ...).

Processing (:mod:`rig.analysis.signals`): the position is low-passed zero-phase (Butterworth order 4) at 5 x the
position loop's closed-loop bandwidth and differentiated by central differences; the measured force
``Y = G * input`` and every regressor column (the inertia's acceleration and each candidate) are decimated in
parallel and the filters' edges dropped. Fit rows are the decimated samples where the axis moves (``|v|`` above
``MOVING_FRACTION`` of its 95th percentile) or stands still (``|v| <= v_rest``); the samples in between (starting
and stopping, where Coulomb friction switches) and those whose anti-alias filter reaches into them are left out.
Standstill samples carry the offset: friction at rest is taken as zero on average (the holding force of a
position loop at a standstill is the load); ``standstill=False`` leaves them out, and then an offset and
unequal Coulomb levels are one choice (reported as equivalent).

The bandwidth: ``bandwidth_hz`` if given, else estimated from a reference-position column, else from where the
position's spectrum meets its noise floor (:func:`axis_bandwidth`). The figures (``relative_error_pct``,
``nrmse_fit_pct``, ``rms``) are on the decimated fit rows; ``raw`` beside them on the unfiltered signals.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.analysis.signals import (SignalError, SignalPath, bandwidth_from_noise_floor, bandwidth_from_reference,
                                  sample_rate_hz)
from rig.analysis.trace.decide import fit_metrics, whiteness_p
from rig.analysis.trace.engine import TraceResult, trace_residual
from rig.analysis.trace.library import AxisScales, Candidate, axis_library
from rig.analysis.trace.select import fold_ids

#: fit rows where the axis moves: |v| above this fraction of the 95th percentile of |v|
MOVING_FRACTION = 0.05
#: standstill below this fraction of that percentile (or the velocity one encoder step makes at the cut-off)
REST_FRACTION = 3e-4
#: rows either side of a held-out block left out of its training set
CV_GAP_ROWS = 2
#: contiguous held-out blocks per fold, spread over the record
BLOCKS_PER_FOLD = 4
#: raw samples per unit decimation factor that a decimated row reaches (the anti-alias filter's main lobe)
REACH_PER_FACTOR = 4


def axis_bandwidth(position: np.ndarray, fs_hz: float, bandwidth_hz: float | None = None,
                   reference: np.ndarray | None = None) -> tuple[float, str]:
    """The position loop's closed-loop bandwidth [Hz] and where it came from."""
    if bandwidth_hz is not None:
        if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
            raise SignalError(f"--bandwidth-hz must be a positive number, got {bandwidth_hz!r}")
        return float(bandwidth_hz), "given (--bandwidth-hz)"
    if reference is not None:
        bw = bandwidth_from_reference(reference, position, fs_hz)
        if bw is not None:
            return bw, "reference column (first -3 dB point of position/reference)"
    bw = bandwidth_from_noise_floor(position, fs_hz)
    return bw, ("position spectrum meets its noise floor at the cut-off (no usable reference)"
                if reference is not None else "position spectrum meets its noise floor at the cut-off")


def encoder_step(position: np.ndarray) -> float:
    """The smallest position change the data resolve (robust: the 1st percentile of the non-zero steps)."""
    d = np.abs(np.diff(np.asarray(position, float)))
    d = d[d > 0]
    return float(np.percentile(d, 1.0)) if d.size else 0.0


@dataclass
class AxisData:
    """One dataset on the processing path: full-rate signals, fit rows, candidates reduced to the fit rows."""

    path: SignalPath
    scales: AxisScales
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    y_raw: np.ndarray
    rows: np.ndarray                  # indices into the decimated, edge-trimmed samples
    raw_rows: np.ndarray              # raw sample index of each fit row
    raw_mask: np.ndarray              # raw samples used for the raw figures
    nominal: Candidate
    library: list[Candidate]
    y: np.ndarray                     # fit rows of Y

    def reduce(self, X: np.ndarray) -> np.ndarray:
        return self.path.reduce(X)[self.rows]


def prepare_axis(t_s, position, u, input_gain: float, path: SignalPath, scales: AxisScales | None = None,
                 standstill: bool = True) -> AxisData:
    t = np.asarray(t_s, float)
    x, v, a = path.derivatives(np.asarray(position, float))
    y_raw = float(input_gain) * np.asarray(u, float)
    if scales is None:
        v_scale = float(np.percentile(np.abs(v), 95.0))
        if v_scale <= 0:
            raise SignalError("position: the axis does not move (velocity is zero) -- nothing to trace")
        fc = path.cutoff_hz or 0.5 * path.fs_hz
        v_rest = max(REST_FRACTION * v_scale, 2 * math.pi * fc * encoder_step(position))
        lo, hi = np.percentile(x, [0.5, 99.5])
        scales = AxisScales(v_scale, v_rest, float(lo), float(max(hi - lo, 1e-300)))
    n = t.size
    moving = np.abs(v) > MOVING_FRACTION * scales.v_scale
    rest = (np.abs(v) <= scales.v_rest) if standstill else np.zeros(n, bool)
    excluded = ~(moving | rest)
    # a decimated row sees the raw samples within its anti-alias filter's reach: rows that reach into a start or
    # stop (where the model of Coulomb friction is not the axis's) are left out
    reach = (REACH_PER_FACTOR * path.factor if path.factor > 1 else 1) + (
        int(math.ceil(path.fs_hz / path.cutoff_hz)) if path.cutoff_hz else 1)
    if excluded.any():
        excluded = np.convolve(excluded.astype(float), np.ones(2 * reach + 1), mode="same") > 0.5
    raw_idx = path.raw_index(n)
    rows = np.nonzero(~excluded[raw_idx])[0]
    if rows.size < 20:
        raise SignalError(f"only {rows.size} usable samples after filtering and decimating by {path.factor} "
                          f"(the axis must move or stand still long enough): record longer or give a higher "
                          f"--bandwidth-hz")
    raw_mask = ~excluded
    raw_mask[: raw_idx[0]] = False
    raw_mask[raw_idx[-1] + 1:] = False
    lib_full = axis_library(x, v, scales)
    nominal_full = Candidate("inertia", "force", a, ("inertia",), (0.0,), (np.inf,))
    red = lambda X: path.reduce(X)[rows]
    lib = [c.reduced(red) for c in lib_full]
    nominal = nominal_full.reduced(red)
    return AxisData(path, scales, t, x, v, a, y_raw, rows, raw_idx[rows], raw_mask, nominal, lib, red(y_raw))


def noise_floor(y_raw: np.ndarray, factor: int) -> float:
    """RMS of the white part of the measured force (from sample-to-sample differences), as it is left after
    the anti-alias filter of a decimation by ``factor`` (passband 0.8 / factor of the band)."""
    s = float(np.std(np.diff(y_raw)) / math.sqrt(2.0))
    return s * math.sqrt(min(1.0, 0.8 / factor)) if factor > 1 else s


def trace_axis(t_s, position, u, input_gain: float, *, reference=None, bandwidth_hz: float | None = None,
               decimation: int | None = None, standstill: bool = True, n_blocks: int = 5,
               **settings) -> tuple[dict, TraceResult, dict]:
    """Trace a one-axis dataset. Returns ``(report, result, extras)``; ``extras`` holds the arrays for the plots
    (``signals``) and the traced model (``model``, for :func:`evaluate_axis`)."""
    if not (math.isfinite(input_gain) and input_gain != 0.0):
        raise SignalError(f"--input-gain must be a finite non-zero number, got {input_gain!r}")
    t_s, position, u = (np.asarray(z, float) for z in (t_s, position, u))
    if not (t_s.shape == position.shape == u.shape):
        raise SignalError("t, position and input must have the same length")
    if float(np.ptp(position)) == 0.0:
        raise SignalError("position is constant: the axis never moved, there is nothing to trace")
    fs = sample_rate_hz(t_s)
    bw, src = axis_bandwidth(position, fs, bandwidth_hz, reference)
    path = SignalPath.for_bandwidth(fs, bw, decimation=decimation, source=src, n=t_s.size)
    d = prepare_axis(t_s, position, u, input_gain, path, standstill=standstill)
    floor = noise_floor(d.y_raw, path.factor)
    n = d.y.size
    folds = fold_ids([n], n_blocks, BLOCKS_PER_FOLD)
    res = trace_residual(d.y, None, [d.nominal], d.library, folds, gap=CV_GAP_ROWS,
                         channels={"force": np.ones(n, bool)}, noise_floor={"force": floor}, **settings)
    # the raw (unfiltered, undecimated) figures of the same models
    raw_before = d.a * res.fit_before.coef[0][0]
    raw_after = np.zeros_like(d.y_raw)
    for c, cf in zip([d.nominal] + res.chosen, res.fit_after.coef):
        raw_after += c.raw @ cf
    m = d.raw_mask
    ch = {"before": {**fit_metrics(d.y, res.before_pred), "raw": fit_metrics(d.y_raw[m], raw_before[m])},
          "after": {**fit_metrics(d.y, res.after_pred), "raw": fit_metrics(d.y_raw[m], raw_after[m])}}
    e_after = d.y - res.after_pred
    rms_after = float(np.sqrt(np.mean(e_after ** 2)))
    unexplained = []
    if floor > 0 and rms_after > UNEXPLAINED_RATIO * floor:
        unexplained.append({"channel": "force", "ratio": rms_after / floor,
                            "message": f"unexplained residual on force: {rms_after / floor:.1f}x the noise floor, "
                                       f"not in the library"})
    params = _parameter_table(res)
    model = AxisModel(path, d.scales, float(input_gain), [d.nominal.label] + [c.label for c in res.chosen],
                      [np.asarray(c) for c in res.fit_after.coef], float(res.fit_before.coef[0][0]), standstill)
    report = {
        "nominal": res.nominal,
        "nominal_sigma": res.nominal_sigma,
        "nominal_ci95": {k: 1.959963984540054 * v for k, v in res.nominal_sigma.items()},
        "effects": res.effects,
        "structure": model.labels,
        "parameters": params,
        "channels": {"force": ch},
        "ranking": res.ranking,
        "why": selection_story(res),
        "unexplained": unexplained,
        "diagnostics": {
            **res.diagnostics, **path.as_dict(), "sample_rate_hz": fs, "scales": d.scales.as_dict(),
            "standstill_rows": int(np.sum(np.abs(d.v[d.raw_rows]) <= d.scales.v_rest)),
            "noise_floor": {"force": floor},
            "whiteness_p_before": whiteness_p(d.y - res.before_pred),
            "whiteness_p_after": whiteness_p(e_after)},
    }
    sig = {"t": d.t[d.raw_rows], "y": d.y, "before": res.before_pred, "after": res.after_pred,
           "v": d.v[d.raw_rows]}
    return report, res, {"signals": sig, "model": model}


#: an after-residual above this many noise floors is flagged as unexplained
UNEXPLAINED_RATIO = 2.0


@dataclass
class AxisModel:
    """A traced axis model, enough to evaluate it on another dataset through the same processing."""

    path: SignalPath
    scales: AxisScales
    gain: float
    labels: list[str]
    coef: list[np.ndarray]
    inertia_before: float
    standstill: bool


def evaluate_axis(model: AxisModel, t_s, position, u, input_gain: float | None = None) -> dict:
    """The traced model on a second dataset, not refitted: the same bandwidth (hence cut-off), the same
    decimation when the sample rate is the same, the identification data's scales. Returns the channel
    figures ``{"force": {"before": ..., "after": ...}}``."""
    t_s, position, u = (np.asarray(z, float) for z in (t_s, position, u))
    fs = sample_rate_hz(t_s, "test t")
    same = abs(fs - model.path.fs_hz) <= 1e-6 * fs
    path = SignalPath.for_bandwidth(fs, model.path.bandwidth_hz, decimation=model.path.factor if same else None,
                                    source=model.path.bandwidth_source, n=t_s.size)
    d = prepare_axis(t_s, position, u, model.gain if input_gain is None else input_gain, path, model.scales,
                     model.standstill)
    by_label = {c.label: c for c in [d.nominal] + d.library}
    after = np.zeros_like(d.y)
    raw_after = np.zeros_like(d.y_raw)
    for lab, cf in zip(model.labels, model.coef):
        c = by_label[lab]
        after += c.columns @ cf
        raw_after += c.raw @ cf
    before = d.nominal.columns[:, 0] * model.inertia_before
    raw_before = d.a * model.inertia_before
    m = d.raw_mask
    return {"force": {"before": {**fit_metrics(d.y, before), "raw": fit_metrics(d.y_raw[m], raw_before[m])},
                      "after": {**fit_metrics(d.y, after), "raw": fit_metrics(d.y_raw[m], raw_after[m])}}}


def _parameter_table(res: TraceResult) -> list[dict]:
    rows = []
    for k, v in res.nominal.items():
        s = res.nominal_sigma.get(k)
        rows.append({"name": k, "value": v, "sigma": s, "relative_sigma_pct": 100 * s / abs(v) if v else None})
    for e in res.effects:
        for k, s in e["sigma"].items():
            v = e["parameters"][k]
            rows.append({"name": f"{e['name']}.{k}", "value": v, "sigma": s,
                         "relative_sigma_pct": e["relative_sigma_pct"][k]})
    return rows


def selection_story(res: TraceResult) -> list[str]:
    """One line per selection step, rejection, drop and equivalence: why the structure is what it is."""
    out = []
    dropped = list(res.diagnostics["dropped"])
    for st in res.diagnostics["selection_steps"]:
        a = st["accepted"]
        if a is None:
            tried = st["tried"][0] if st["tried"] else None
            out.append("stopped: " + (f"best remaining {tried['name']} (held-out error {-tried['cv_gain_pct']:+.2f} %): "
                                      f"{tried['reason']}" if tried else "no candidate left"))
            continue
        line = f"added {a['name']}: held-out error {-a['cv_gain_pct']:+.2f} %"
        if "replaces" in a:
            line = f"{a['replaces']} -> {a['name']}: held-out error {-a['cv_gain_pct']:+.2f} %"
        if "preferred_over" in a:
            p = a["preferred_over"]
            line += f" (preferred over {p['name']} at {-p['cv_gain_pct']:+.2f} %: {p['why']})"
        out.append(line)
        if "look_alike" in a:
            la = a["look_alike"]
            out.append(f"  a look-alike of {la['name']} ({-la['cv_gain_pct']:+.2f} %, estimates correlated "
                       f"{la['correlation']:.2f}): these data hardly tell them apart"
                       + ("" if la["separable"] else "; fitted together, neither is significant") +
                       " -- data over more speeds (or an identification run) separate them")
        for r in st["tried"]:
            out.append(f"  not {r['name']} ({-r['cv_gain_pct']:+.2f} %): {r['reason']}")
        while dropped and dropped[0]["after"] == a["name"]:
            d = dropped.pop(0)
            out.append(f"  then {d['name']} " + (f"gave way to {d['replaced_by']}" if "replaced_by" in d else
                                                  "was dropped") + f": {d['reason']}")
    for d in dropped:
        out.append(f"dropped {d['name']} after {d['after']}: {d['reason']}")
    for e in res.diagnostics["equivalent"]:
        out.append(f"one choice: {' ~ '.join(e['candidates'])} -- {e['reason']}")
    return out


def write_axis_model(report: dict, path: str | Path, source: str) -> Path:
    """The traced axis model (nominal + effects, with standard deviations and the processing settings), YAML."""
    import yaml

    p = Path(path)
    dg = report["diagnostics"]
    doc = {"axis_model": {
        "source": source,
        "equation": "G*input = inertia*a + sum(effects)",
        "nominal": report["nominal"], "nominal_sigma": report["nominal_sigma"],
        "effects": [{"name": e["name"], "parameters": e["parameters"], "sigma": e["sigma"],
                     "relative_sigma_pct": e["relative_sigma_pct"]} for e in report["effects"]],
        "processing": {"cutoff_hz": dg["cutoff_hz"], "bandwidth_hz": dg["bandwidth_hz"],
                       "bandwidth_source": dg["bandwidth_source"], "decimation": dg["decimation"]["factor"],
                       "scales": dg["scales"]},
        "relative_error_pct": {k: report["channels"]["force"][k]["relative_error_pct"] for k in ("before", "after")},
    }}
    p.write_text(yaml.safe_dump(json.loads(json.dumps(doc)), sort_keys=False), encoding="utf-8")
    return p


def plot_axis(sig: dict[str, np.ndarray], out_png: str | Path, title: str = "force") -> Path:
    """Measured against estimated force, and the residual before and after against time and velocity (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eb, ea = sig["y"] - sig["before"], sig["y"] - sig["after"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 9))
    ax[0].plot(sig["t"], sig["y"], ".", ms=1.5, label="measured")
    ax[0].plot(sig["t"], sig["after"], ".", ms=1.5, label="estimated (after)")
    ax[0].set_ylabel(title)
    ax[0].legend(loc="upper right")
    ax[1].plot(sig["t"], eb, ".", ms=1.5, label="before")
    ax[1].plot(sig["t"], ea, ".", ms=1.5, label="after")
    ax[1].set_xlabel("t")
    ax[1].set_ylabel(f"{title} residual")
    ax[1].legend(loc="upper right")
    ax[2].plot(sig["v"], eb, ".", ms=1.5, label="before")
    ax[2].plot(sig["v"], ea, ".", ms=1.5, label="after")
    ax[2].set_xlabel("velocity")
    ax[2].set_ylabel(f"{title} residual")
    ax[2].legend(loc="upper right")
    fig.tight_layout()
    p = Path(out_png)
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p
