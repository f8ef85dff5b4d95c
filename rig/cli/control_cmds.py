"""``rig design pid`` (the report's one-parameter PID, eqs. 47–56) and ``rig identify RUN.mcap`` (App. 6)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from rig.cli.common import console, fail, print_json

design_app = typer.Typer(help="Controller design from the model parameters.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """Add ``design`` (sub-app with ``pid``) and ``identify`` to the top-level app."""
    app.add_typer(design_app, name="design")
    app.command("identify")(identify_cmd)


def _params(path: Optional[Path]):
    from rig.model.params import ModelParamsError, load_params

    try:
        return load_params(path)
    except ModelParamsError as exc:
        fail(str(exc))


def _png(plot: Optional[Path], option: str) -> None:
    if plot is not None and plot.suffix.lower() != ".png":
        fail(f"{option} must name a .png file, got {str(plot)!r}")


@design_app.command("pid")
def pid_cmd(
    wc: Optional[float] = typer.Option(None, "--wc", help="Crossover [rad/s], (0, 1e6]; default: from eq. 52."),
    alpha: float = typer.Option(0.2, "--alpha", help="Phase-lead parameter alpha, (0, 1) (report 0.1..0.3)."),
    beta: float = typer.Option(2.0, "--beta", help="tau_i / tau_z, (1, 1000]."),
    error_rad: float = typer.Option(8.7e-4, "--error-rad", help="Allowed servo error e [rad], (0, 1]."),
    mounting: str = typer.Option("wing_up", "--mounting", help="Plant for the margins: wing_up or upside_down."),
    params: Optional[Path] = typer.Option(None, "--params", help="Model parameter YAML (partial; defaults fill in)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write the loop Bode plot to this PNG."),
) -> None:
    """Series PID (eq. 47) by the rules of eq. 48, crossover from the servo error (eqs. 51–54) or --wc,
    parallel form (eqs. 55–56), the equivalent drive P–PI gains and margins on the linearised model."""
    from rig.control.design import bode_plot, design_pid
    from rig.control.pid_design import DesignError

    _png(plot, "--plot")
    if wc is not None and not (math.isfinite(wc) and 0 < wc <= 1e6):
        fail(f"--wc must be within (0, 1e6] rad/s, got {wc}")
    if not (math.isfinite(alpha) and 0 < alpha < 1):
        fail(f"--alpha must be within (0, 1), got {alpha}")
    if not (math.isfinite(beta) and 1 < beta <= 1000):
        fail(f"--beta must be within (1, 1000], got {beta}")
    if not (math.isfinite(error_rad) and 0 < error_rad <= 1):
        fail(f"--error-rad must be within (0, 1] rad, got {error_rad}")
    if mounting not in ("wing_up", "upside_down"):
        fail(f"--mounting must be one of wing_up, upside_down, got {mounting!r}")
    p = _params(params)
    try:
        res = design_pid(p, wc_rad_s=wc, alpha=alpha, beta=beta, e_rad=error_rad, mounting=mounting)
    except (DesignError, ValueError) as exc:
        fail(str(exc))
    if plot is not None:
        try:
            bode_plot(res, p, str(plot))
        except OSError as exc:
            fail(f"--plot: cannot write {plot}: {exc.strerror}")
        res["plot"] = str(plot)
    if as_json:
        print_json(res)
        return
    pid, s, d, m = res["pid"], res["series"], res["drive"], res["margins"]["pid"]
    console.print(f"wc = {res['wc_rad_s']:.1f} rad/s ({res['wc_rad_s'] / 2 / math.pi:.1f} Hz, {res['wc_source']}; "
                  f"eq. 52 gives {res['wc_eq52_rad_s']:.1f})")
    console.print(f"series : kp = {s['kp']:.4g} A/rad, tau_z = {s['tau_z']:.4g} s, tau_i = {s['tau_i']:.4g} s, "
                  f"tau_p = {s['tau_p']:.4g} s")
    console.print(f"parallel: Kp = {pid['kp']:.5g} A/rad, Ki = {pid['ki']:.5g} A/(rad s), Kd = {pid['kd']:.5g} A s/rad, "
                  f"tau = {pid['tau']:.4g} s")
    console.print(f"drive  : KP[3] = {d['KP3']:.1f}, KP[2] = {d['KP2']:.1f}, KI[2] = {d['KI2']:.1f}, "
                  f"FF[1] = {d['FF1']:.2f}, FF[2] = {d['FF2']:.2f}")
    console.print(f"margins ({res['margins']['mounting']}): crossover {m['crossover_rad_s']:.0f} rad/s, PM "
                  f"{m['phase_margin_deg']:.1f} deg, Ms {m['sensitivity_peak']:.2f}, closed loop "
                  f"{'stable' if m['closed_loop_stable'] else 'UNSTABLE'}; 4 kHz sampling costs "
                  f"{m['sampled_phase_loss_at_crossover_deg']:.1f} deg at crossover")
    if plot is not None:
        console.print(f"Bode plot: {plot}")


def identify_cmd(
    run: Path = typer.Argument(..., help="Recording (MCAP) of a current-mode identification run."),
    ts: float = typer.Option(0.01, "--ts", help="Resampling period [s], [1e-4, 0.1]."),
    order: int = typer.Option(4, "--order", help="State-space order, 1..12."),
    params: Optional[Path] = typer.Option(None, "--params", help="Model parameters for the side-by-side frequencies."),
    mounting: str = typer.Option("upside_down", "--mounting", help="Mounting of the model frequencies."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    out: Optional[Path] = typer.Option(None, "--out", help="Directory for plots and result.json."),
) -> None:
    """Non-parametric FRF (H1) with coherence, subspace state-space fit, resonance / anti-resonance
    frequencies and dampings, residual tests, eq. 137 damping, next to the model's frequencies."""
    from rig.control.identify import IdentificationError, identify_recording, write_outputs

    if not (math.isfinite(ts) and 1e-4 <= ts <= 0.1):
        fail(f"--ts must be within [1e-4, 0.1] s, got {ts}")
    if not 1 <= order <= 12:
        fail(f"--order must be within 1..12, got {order}")
    if mounting not in ("wing_up", "upside_down"):
        fail(f"--mounting must be one of wing_up, upside_down, got {mounting!r}")
    if not run.is_file():
        fail(f"RUN: {run} is not a file; give the .mcap recording of an identification run")
    if out is not None and out.exists() and not out.is_dir():
        fail(f"--out: {out} exists and is not a directory")
    p = _params(params)
    try:
        res = identify_recording(run, ts_s=ts, order=order, params=p, mounting=mounting)
    except IdentificationError as exc:
        fail(str(exc))
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            res["files"] = write_outputs(res, out)
        except OSError as exc:
            fail(f"--out: cannot write to {out}: {exc.strerror}")
    summary = {k: v for k, v in res.items() if not k.startswith("_")}
    if as_json:
        print_json(summary)
        return
    f, mf, z = summary["frequencies_rad_s"], summary["model_frequencies_rad_s"], summary["damping"]
    console.print(f"order {summary['order']}, fit {', '.join(f'{x:.1f}' for x in summary['fit_pct'])} %")
    for key, name in (("w_r_low", "w_R,low"), ("w_ar", "w_AR   "), ("w_r", "w_R    ")):
        val, mv, zeta = f.get(key), mf.get(key), z.get(f"zeta_{key[2:]}")
        vs = "-" if val is None else f"{val:7.2f}"
        ms = "-" if mv is None else f"{mv:7.2f}"
        zs = "-" if zeta is None else f"{zeta:.3f}"
        console.print(f"{name} identified {vs} rad/s (zeta {zs})   model {ms} rad/s")
    r = summary["residuals"]
    console.print(f"residual whiteness inside 99 % band: {r['whiteness_fraction_inside']:.2f}; "
                  f"input cross-correlation inside: {r['cross_fraction_inside']:.2f}")
    d = z.get("d_eq137_nms_rad")
    console.print("eq. 137 damping: " + ("no quasi-static segment in the recording" if d is None else f"{d:.4f} Nms/rad"))
