"""``rig fsm ...``: force-sensor commands."""

import typer

app = typer.Typer(help="Six-axis force sensor: conversions and checks.", no_args_is_help=True)
