"""``rig home``: find each crank's zero with the rig file's homing settings (or the options), then stop."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rig.cli.common import EXIT_FAILED, console, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("home")(home)


def home(
    rig_file: Optional[Path] = typer.Option(None, "--rig", help="Rig YAML; default: the built-in simulated rig."),
    drive: Optional[List[str]] = typer.Option(
        None, "--drive", help="Home only this drive (its name in the rig file). Repeatable; default: every drive "
                              "with homing settings (all of them when --method is given)."),
    method: Optional[str] = typer.Option(
        None, "--method", help="index (encoder index pulse), home_switch (home input's edge), home_then_index "
                               "(the index inside the home input) or hard_stop (a mechanical stop at --current); "
                               "default: the rig file's homing.method."),
    speed: Optional[float] = typer.Option(
        None, "--speed", help="Search speed at the crank, deg/s (-90..90, not 0); its sign is the direction. "
                              "Default: the rig file's homing.speed_deg_s (else -10)."),
    current: Optional[float] = typer.Option(
        None, "--current", help="hard_stop only: the current the crank presses the stop with, A (0..5]."),
    position: Optional[float] = typer.Option(
        None, "--position", help="Crank angle of the event, deg (-360..360): PX is set to it there. "
                                 "Default: the rig file's homing.position_deg (else 0)."),
    timeout: Optional[float] = typer.Option(
        None, "--timeout", help="The search fails after this long, s (0..600]. Default: homing.timeout_s (30)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON: each drive homed (method, PX at the event, where "
                                                       "it stopped, at the end, duration s) and how each ended."),
) -> None:
    """Home the drives as `rig run` does before a campaign, report the position captured per drive, and leave
    every drive stopped and off (ST, MO=0, read back). The homed PX stays in the drive while it is powered.

    Exit code 0 when every drive asked for was homed; 1 when homing failed or the rig could not be opened (the
    drives stopped and off); 2 for a bad option or rig file.
    """
    from pydantic import ValidationError

    from rig.api.compose import load_rig_file
    from rig.config import HOMING_METHODS, ConfigError
    from rig.runner.homing import home_rig, override
    from rig.runner.results import StartupError
    from rig.runner.session import SessionError, open_session

    methods = [m for m in HOMING_METHODS if m != "none"]  # what --method may ask for
    if method is not None and method not in methods:
        fail(f"--method must be one of {', '.join(methods)}, got {method!r}")
    try:
        rig = load_rig_file(rig_file)
    except ConfigError as exc:
        fail("\n  ".join([f"{exc.source}: invalid"] + exc.problems))
    names = [d.name for d in rig.drives]
    for n in drive or []:
        if n not in names:
            fail(f"--drive {n!r}: no drive of that name in the rig file (drives: {', '.join(names)})")
    overrides = {"method": method, "speed_deg_s": speed, "current_a": current, "position_deg": position,
                 "timeout_s": timeout}
    try:
        todo = {dc.name: override(rig.homing_of(dc), **overrides) for dc in rig.drives
                if not drive or dc.name in drive}
    except ValidationError as exc:
        fail("homing options: " + "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'homing'}: {e['msg']}"
                                            for e in exc.errors()))
    if not any(h is not None and h.method != "none" for h in todo.values()):
        fail("nothing to home: the rig file has no homing section for "
             f"{', '.join(todo)}; add one (docs/homing.md) or give --method")
    try:
        session = open_session(rig)
    except SessionError as exc:
        fail(str(exc), EXIT_FAILED)
    try:
        homed, report = home_rig(session, list(drive or []) or None, overrides)
        error = None
    except StartupError as exc:
        homed, report, error = [], getattr(exc, "stop", None), str(exc)
    finally:
        problems = session.close()
    ends = [d.as_dict() for d in report.drives] if report is not None else []
    if as_json:
        print_json({"ok": error is None, "error": error, "homed": [h.as_dict() for h in homed], "drives": ends,
                    "motors": report.line() if report is not None else None,
                    "problems": (report.problems if report is not None else []) + problems})
    else:
        for h in homed:
            console.print(h.line(), highlight=False, soft_wrap=True)
        if report is not None:
            console.print(f"motors: {report.line()}", highlight=False, soft_wrap=True)
    if error is not None:
        fail(error, EXIT_FAILED)
    if report is not None and not report.motors_off:
        fail(f"homed, but not every drive was confirmed off: {report.line()}", EXIT_FAILED)
