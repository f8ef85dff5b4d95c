"""``rig model ...``: the nominal physics model."""

import typer

app = typer.Typer(help="The nominal physics model of the mechanism.", no_args_is_help=True)
