"""``rig tune``: the report's PIP tuning procedure (App. 7.1), automated and bounded."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
import yaml
from rich.table import Table

from rig.cli.common import EXIT_FAILED, console, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("tune")(tune)


def tune(
    rig_file: Optional[Path] = typer.Option(None, "--rig", help="Rig YAML; default: the built-in simulated rig."),
    axis: str = typer.Option("both", "--axis", help="1, 2 or both."),
    out: Path = typer.Option(Path("tuning"), "--out", help="Folder for the gains file and the step-response PNGs."),
    max_current_a: float = typer.Option(8.0, "--max-current", help="Bound on the current of every trial (A)."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Speed mode: raise KP[2] (KI[2] = 0) until just before overshoot, then KI[2] to 15 % overshoot; position
    mode: raise KP[3] as far as possible without overshoot. Writes gains.yaml (use it as `gains_file:` in the
    rig file) and one PNG per axis. Each axis is tuned alone with the other motor off; the cranks turn."""
    from drivers.elmo import ElmoException
    from rig.cli.run_cmds import experiment_file
    from rig.config import ConfigError, load_rig
    from rig.model import load_params
    from rig.runner.session import SessionError, open_session
    from rig.tuning.autotune import TuneBounds, TuneError, plot_trials, tune_axis

    axes = {"1": [0], "2": [1], "both": [0, 1]}.get(axis)
    if axes is None:
        fail(f"--axis must be 1, 2 or both, got {axis!r}")
    if not 0 < max_current_a <= 10:
        fail(f"--max-current must be within (0, 10] A (the Whistle's peak), got {max_current_a}")
    try:
        rig = load_rig(rig_file or experiment_file("sim_rig.yaml"))
    except ConfigError as exc:
        fail("\n  ".join([f"{exc.source}: invalid"] + exc.problems))
    gear = load_params(rig.model_params).motor.gear_ratio  # encoder counts per motor rev = counts_per_rev / i
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"cannot create {out}: {exc.strerror}")
    try:
        session = open_session(rig)
    except SessionError as exc:
        fail(str(exc), EXIT_FAILED)
    results = []
    try:
        for d in session.drives:
            d.motor_off()
        for i in axes:
            dc = rig.drives[i]
            res = tune_axis(session.drives[i], session.clock, name=dc.name,
                            counts_per_motor_rev=dc.counts_per_rev / gear,
                            bounds=TuneBounds(max_current_a=max_current_a),
                            progress=None if as_json else (lambda m: console.print(m, highlight=False)))
            plot_trials(res, out / f"{dc.name}_steps.png")
            results.append(res)
    except (TuneError, ElmoException) as exc:
        fail(f"tuning stopped: {exc}", EXIT_FAILED)
    finally:
        for d in session.drives:
            d.safe_off()
        session.close()
    gains = {"drives": {r.axis: {"KP": {2: r.KP2, 3: r.KP3}, "KI": {2: r.KI2}} for r in results}}
    (out / "gains.yaml").write_text(yaml.safe_dump(gains, sort_keys=False))
    summary = {"gains_file": str(out / "gains.yaml"),
               "axes": [{"name": r.axis, "KP2": r.KP2, "KI2": r.KI2, "KP3": r.KP3, "trials": len(r.trials),
                         "plot": str(out / f"{r.axis}_steps.png")} for r in results]}
    if as_json:
        print_json(summary)
        return
    table = Table(title="tuned gains (drive units)")
    for col in ("drive", "KP[2]", "KI[2]", "KP[3]", "trials"):
        table.add_column(col)
    for r in results:
        table.add_row(r.axis, f"{r.KP2:g}", f"{r.KI2:g}", f"{r.KP3:g}", str(len(r.trials)))
    console.print(table)
    console.print(f"gains file: {out / 'gains.yaml'} (set gains_file: in the rig file to use it)", highlight=False)
