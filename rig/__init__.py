"""``rig``: the composition root — config, physics model, runner, recorder, analysis and the CLI."""

__version__ = "0.1.0"
