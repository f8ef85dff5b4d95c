"""The ``rig`` command line (typer + rich).

Each command group lives in its own module and is registered here, so the file that implements a
command is found from its name: ``rig sim ...`` in ``sim_cmds.py``, ``rig fsm ...`` in ``fsm_cmds.py``.
"""

from __future__ import annotations

import typer

from rig.cli import (
    analyze_cmds,
    control_cmds,
    drive_cmds,
    fsm_cmds,
    model_cmds,
    recorder_cmds,
    run_cmds,
    sim_cmds,
    tare_cmds,
    trace_cmds,
    tune_cmds,
)

app = typer.Typer(
    name="rig",
    help="Robird wind-tunnel rig: ELMO drives, force sensor, simulated rig, campaigns and analysis.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

run_cmds.register(app)
recorder_cmds.register(app)
tare_cmds.register(app)
tune_cmds.register(app)
analyze_cmds.register(app)
trace_cmds.register(app)
control_cmds.register(app)
drive_cmds.register(app)
app.add_typer(sim_cmds.app, name="sim")
app.add_typer(fsm_cmds.app, name="fsm")
app.add_typer(model_cmds.app, name="model")


def main() -> None:  # console-script entry point
    app()
