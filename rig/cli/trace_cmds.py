"""``rig trace``: residual tracing -- find the effect the model lacks (issue 6; docs/residual_tracing.md)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rig.cli.common import console, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("trace")(trace)


def trace(
    runs: Optional[List[Path]] = typer.Argument(None, help="Run recordings (.mcap) to trace together."),
    axis_csv: Optional[Path] = typer.Option(None, "--axis-csv", help="One-axis CSV with columns t, position, input."),
    input_gain: Optional[float] = typer.Option(None, "--input-gain", help="G: force (or torque) per unit input."),
    out: Optional[Path] = typer.Option(None, "--out", help="Directory for plots and the model file."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Trace residuals to candidate effects; report the chosen effects, the error before/after, a model file."""
    from rig.analysis.trace.signals import TraceInputError

    if axis_csv is None:
        if not runs:
            fail("give run recordings (RUN.mcap ...) or --axis-csv FILE.csv --input-gain G")
        _trace_recordings(list(runs), out, as_json)
        return
    if runs:
        fail("give either run recordings or --axis-csv, not both")
    if input_gain is None:
        fail("--input-gain is required with --axis-csv (a finite non-zero number)")
    from rig.analysis.trace.axis import load_axis_csv, plot_residuals, trace_axis, write_axis_model

    try:
        d = load_axis_csv(axis_csv)
        rep, _res, sig = trace_axis(d["t"], d["position"], d["input"], float(input_gain))
    except TraceInputError as exc:
        fail(str(exc))
    odir = out if out is not None else axis_csv.parent
    try:
        odir.mkdir(parents=True, exist_ok=True)
        mf = write_axis_model(rep, odir / f"{axis_csv.stem}_traced_model.yaml", str(axis_csv))
        if out is not None:
            rep["plots"] = [str(plot_residuals(sig, out / f"{axis_csv.stem}_residuals.png"))]
    except OSError as exc:
        fail(f"--out: cannot write into {odir}: {exc.strerror}")
    rep["model_file"] = str(mf)
    if as_json:
        print_json(rep)
        return
    console.print(f"inertia = {rep['nominal']['inertia']:.6g} ± {rep['nominal_ci95']['inertia']:.2g}")
    for e in rep["effects"]:
        ps = ", ".join(f"{k} = {v:.6g}" + (f" ± {e['ci95'][k]:.2g}" if k in e["ci95"] else "")
                       for k, v in e["parameters"].items())
        console.print(f"effect {e['name']}: {ps}")
    if not rep["effects"]:
        console.print("no effect found beyond the nominal model")
    ch = rep["channels"]["force"]
    console.print(f"force: fit {ch['before']['nrmse_fit_pct']:.2f} % -> {ch['after']['nrmse_fit_pct']:.2f} %, "
                  f"rms {ch['before']['rms']:.4g} -> {ch['after']['rms']:.4g}")
    console.print(f"model file: {mf}")


def _trace_recordings(runs: list[Path], out: Optional[Path], as_json: bool) -> None:
    from rig.analysis.trace.recordings import finish_report, trace_recordings
    from rig.analysis.trace.signals import TraceInputError

    for p in runs:
        if p.suffix.lower() != ".mcap":
            fail(f"{p}: not a run recording; give RUN.mcap files (or --axis-csv FILE.csv for a one-axis CSV)")
    if out is not None and out.exists() and not out.is_dir():
        fail(f"--out: {out} exists and is not a directory; give a directory")
    try:
        rep, model = trace_recordings(runs)
    except TraceInputError as exc:
        fail(str(exc))
    try:
        rep = finish_report(rep, model, runs, out)
    except OSError as exc:
        fail(f"--out: cannot write into {out if out is not None else runs[0].parent}: {exc.strerror}")
    if as_json:
        print_json(rep)
        return
    for w in rep.get("warnings", []):
        console.print(f"[yellow]warning:[/] {w}", highlight=False)
    console.print(f"traced {len(rep['runs'])} step(s) of {len(runs)} recording(s)")
    for e in rep["effects"]:
        ps = ", ".join(f"{k} = {v:.6g}" + (f" ± {e['ci95'][k]:.2g}" if k in e["ci95"] else "")
                       for k, v in e["parameters"].items())
        console.print(f"effect {e['name']} ({e['target']}): {ps}", highlight=False)
    if not rep["effects"]:
        console.print("no effect found beyond the nominal model")
    for nm, ch in rep["channels"].items():
        console.print(f"{nm}: fit {ch['before']['nrmse_fit_pct']:.2f} % -> {ch['after']['nrmse_fit_pct']:.2f} %, "
                      f"rms {ch['before']['rms']:.4g} -> {ch['after']['rms']:.4g}", highlight=False)
    console.print(f"model file: {rep['model_file']}", highlight=False)
    for p in rep.get("plots", []):
        console.print(f"plot: {p}", highlight=False)
