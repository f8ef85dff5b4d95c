"""``rig fsm ...``: force-sensor commands.

``rig fsm convert V1 V2 V3 V4 V5 V6 [--at X Y Z] [--calibration FILE] [--json]``: one reading of the six
load-cell voltages -> the wrench at the sensor origin (or at the point given), with over-range warnings.
``rig fsm info [--calibration FILE]``: the calibration, its conversion matrix and condition numbers.
Negative voltages work with or without ``--`` (unknown "options" such as ``-0.1`` are taken as values).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from drivers.fsm.calibration import CalibrationError, load_calibration
from drivers.fsm.reader import CHANNELS, over_range_mask, volts_over_range_mask
from drivers.fsm.transforms import AXES, AXIS_UNITS
from rig.cli.common import EXIT_BAD_INPUT

app = typer.Typer(help="Six-axis force sensor: conversions and checks.", no_args_is_help=True)



def _fail(msg: str) -> "typer.Exit":
    # plain echo rather than common.fail: the message may hold user text with [brackets] (rich markup)
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


def _parse_floats(values: list[str], what: str) -> list[float]:
    out = []
    for i, s in enumerate(values):
        try:
            v = float(s)
        except ValueError:
            raise _fail(f"{what} {i + 1} is {s!r}, not a number") from None
        if not math.isfinite(v):
            raise _fail(f"{what} {i + 1} is {s!r}; it must be finite")
        out.append(v)
    return out


def _load(calibration: Optional[Path]):
    try:
        return load_calibration(calibration)
    except CalibrationError as exc:
        raise _fail(str(exc)) from None


def _options_after_dashdash(args: list[str], at, calibration, as_json):
    """Options written after ``--`` (``rig fsm convert -- -0.1 ... --json``) arrive as values: take them out."""
    rest: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--json":
            as_json = True
        elif a == "--at":
            if len(args) - i - 1 < 3:
                raise _fail("--at needs three values X Y Z (m)")
            at = tuple(args[i + 1:i + 4])
            i += 3
        elif a in ("--calibration", "-c"):
            if i + 1 >= len(args):
                raise _fail(f"{a} needs a file name")
            calibration = Path(args[i + 1])
            i += 1
        elif a.startswith("--calibration="):
            calibration = Path(a.split("=", 1)[1])
        else:
            rest.append(a)
        i += 1
    return rest, at, calibration, as_json


@app.command(context_settings={"ignore_unknown_options": True, "allow_interspersed_args": True})
def convert(
    volts: list[str] = typer.Argument(..., metavar="V1 V2 V3 V4 V5 V6",
                                      help="The six load-cell voltages in V (negative values are fine)."),
    at: Optional[tuple[str, str, str]] = typer.Option(None, "--at", metavar="X Y Z",
                                                      help="Give the wrench at this point (m) instead of the origin."),
    calibration: Optional[Path] = typer.Option(None, "--calibration", "-c",
                                               help="Calibration YAML (default: the report's values)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON with keys fx fy fz mx my mz (SI)."),
) -> None:
    """Convert one reading of the six load-cell voltages to the wrench (N, N·m)."""
    volts, at, calibration, as_json = _options_after_dashdash(volts, at, calibration, as_json)
    bad = [v for v in volts if v.startswith("--") and len(v) > 2]
    if bad:
        raise _fail(f"unknown option {bad[0]!r}; allowed: --at X Y Z, --calibration FILE, --json")
    if len(volts) != 6:
        raise _fail(f"expected 6 voltages (V1..V6), got {len(volts)}")
    v = np.array(_parse_floats(volts, "voltage"))
    point = None if at is None else np.array(_parse_floats(list(at), "--at coordinate"))
    if point is not None and np.any(np.abs(point) > 100):
        raise _fail(f"--at point {point.tolist()} m is outside the allowed range ±100 m per coordinate")
    cal = _load(calibration)
    w_origin = cal.volts_to_wrench(v)
    w = w_origin if point is None else cal.volts_to_wrench(v, point)
    warnings = []
    for i in np.flatnonzero(over_range_mask(w_origin, cal.ranges)):
        lim = cal.ranges.wrench_limits()[i]
        warnings.append(f"{AXES[i]} = {w_origin[i]:+.4g} {AXIS_UNITS[i]} at the sensor origin exceeds the "
                        f"range ±{lim:g} {AXIS_UNITS[i]}")
    for i in np.flatnonzero(volts_over_range_mask(v, cal.ranges)):
        warnings.append(f"{CHANNELS[i]} = {v[i]:+g} V is at or beyond the DAQ input range "
                        f"[{cal.ranges.voltage_min_v:g}, {cal.ranges.voltage_max_v:g}] V (saturated)")
    for msg in warnings:
        typer.echo(f"warning: over range: {msg}", err=True)
    if as_json:
        doc = {k: float(x) for k, x in zip(AXES, w)}
        doc["at_m"] = None if point is None else [float(x) for x in point]
        doc["calibration"] = cal.calibration_id
        doc["over_range"] = warnings
        typer.echo(json.dumps(doc))
        return
    where = "sensor origin" if point is None else f"point ({point[0]:g}, {point[1]:g}, {point[2]:g}) m"
    table = Table(title=f"Wrench at the {where}", min_width=44)
    table.add_column("axis")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for k, x, u in zip(AXES, w, AXIS_UNITS):
        table.add_row(k, f"{x:+.5f}", u)
    con = Console()
    con.print(table)
    con.print(f"calibration {cal.calibration_id}")


@app.command()
def info(
    calibration: Optional[Path] = typer.Option(None, "--calibration", "-c",
                                               help="Calibration YAML (default: the report's values)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Show the calibration: S, a, b, ranges, the volts->wrench matrix and condition numbers."""
    cal = _load(calibration)
    conds = cal.condition_numbers()
    if as_json:
        doc = cal.to_dict()
        doc["calibration_id"] = cal.calibration_id
        doc["condition_numbers"] = conds
        doc["volts_to_origin"] = cal.volts_to_origin.tolist()
        typer.echo(json.dumps(doc))
        return
    con = Console()
    con.print(f"[bold]{cal.calibration_id}[/bold]  {cal.description}")
    con.print(f"a = {cal.a_m:g} m, b = {cal.b_m:g} m; ranges ±{cal.ranges.force_n:g} N, ±{cal.ranges.moment_nm:g} N·m, "
              f"inputs [{cal.ranges.voltage_min_v:g}, {cal.ranges.voltage_max_v:g}] V")
    con.print("condition numbers: " + ", ".join(f"{k} {v:.4g}" for k, v in conds.items()))
    table = Table(title="wrench at origin = M · volts  (N/V, N·m/V)")
    table.add_column("")
    for c in CHANNELS:
        table.add_column(c, justify="right")
    for k, row in zip(AXES, cal.volts_to_origin):
        table.add_row(k, *(f"{x:+.4f}" for x in row))
    con.print(table)
