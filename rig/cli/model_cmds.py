"""``rig model ...``: the nominal physics model."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from rig.cli.common import console, fail, print_json

app = typer.Typer(help="The nominal physics model of the mechanism.", no_args_is_help=True)

_MOUNTINGS = ("upside_down", "wing_up")


def _load(params_file: Optional[Path], mounting: Optional[str]):
    from rig.model.dynamics import RigModel
    from rig.model.params import ModelParamsError, load_params

    if mounting is not None and mounting not in _MOUNTINGS:
        fail(f"--mounting must be one of {', '.join(_MOUNTINGS)}, got {mounting!r}")
    try:
        p = load_params(params_file)
        if mounting is not None:
            p = p.with_changes({"mounting": mounting})
        return RigModel(p)
    except (ModelParamsError, ValueError) as exc:
        fail(str(exc))


def _fmt(x: Optional[float]) -> str:
    return "-" if x is None else f"{x:.2f}"


@app.command("frequencies")
def frequencies_cmd(
    mounting: str = typer.Option("upside_down", "--mounting", help="upside_down (identification) or wing_up."),
    params: Optional[Path] = typer.Option(None, "--params", help="Model parameter YAML (partial; defaults fill in)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write the Bode plot of G11, G12 to this PNG."),
) -> None:
    """Resonance / anti-resonance frequencies of the linearised model at rest (report App. 6.1: 6, 42.8, 60.2
    rad/s upside down)."""
    from rig.model.linear import bode_plot, linearise

    if plot is not None and plot.suffix.lower() != ".png":
        fail(f"--plot must name a .png file, got {str(plot)!r}")
    model = _load(params, mounting)
    lin = linearise(model)
    f = lin.frequencies()
    if plot is not None:
        try:
            bode_plot(lin, str(plot), title=f"G11, G12 ({mounting})")
        except OSError as exc:
            fail(f"--plot: cannot write {plot}: {exc.strerror}")
    if as_json:
        out = {"mounting": mounting, **f.as_dict()}
        if plot is not None:
            out["plot"] = str(plot)
        print_json(out)
        return
    console.print(f"mounting: {mounting}  (rest crank angle {f.phi0_rad:.4f} rad)")
    if f.w_r_low_rad_s is not None:
        console.print(f"w_R,low = {_fmt(f.w_r_low_rad_s)} rad/s ({f.w_r_low_rad_s / (2 * math.pi):.2f} Hz)  pendulum mode")
    else:
        console.print(
            f"w_R,low : UNSTABLE (inverted pendulum), growth rate {f.low_mode_growth_rate_1_s:.2f} 1/s"
        )
    for name, val in (("w_AR   ", f.w_ar_rad_s), ("w_R    ", f.w_r_rad_s)):
        hz = "" if val is None else f" ({val / (2 * math.pi):.2f} Hz)"
        console.print(f"{name} = {_fmt(val)} rad/s{hz}")
    if plot is not None:
        console.print(f"Bode plot: {plot}")


@app.command("kinematics")
def kinematics_cmd(
    phs_deg: float = typer.Option(7.0, "--phs-deg", help="Phase between the cranks [deg], within -90..90."),
    params: Optional[Path] = typer.Option(None, "--params", help="Model parameter YAML (partial; defaults fill in)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Flap range and maximum pin difference over one crank turn at the given phase (report: +0.6 / -0.65 rad,
    4.73 deg at 7 deg)."""
    from rig.model.kinematics import phase_sweep

    if not math.isfinite(phs_deg) or not -90.0 <= phs_deg <= 90.0:
        fail(f"--phs-deg must be within -90..90 deg, got {phs_deg}")
    model = _load(params, None)
    s = phase_sweep(model.geometry, math.radians(phs_deg))
    out = {
        "phs_deg": phs_deg,
        "flap_max_rad": s["flap_max_rad"],
        "flap_min_rad": s["flap_min_rad"],
        "pin_diff_max_deg": math.degrees(s["pin_diff_max_rad"]),
        "rocker_swing_rad": s["rocker_swing_rad"],
        "max_transmission": s["max_transmission"],
    }
    if as_json:
        print_json(out)
        return
    console.print(f"phs = {phs_deg:g} deg")
    console.print(f"flap range: {out['flap_max_rad']:+.3f} / {out['flap_min_rad']:+.3f} rad")
    console.print(f"max pin difference: {out['pin_diff_max_deg']:.3f} deg")
    console.print(f"rocker swing {out['rocker_swing_rad']:.3f} rad, max dpsi/dphi {out['max_transmission']:.3f}")
