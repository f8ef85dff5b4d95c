"""``rig salvage RUN.mcap``: rewrite a crashed recording into a valid indexed MCAP file."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rig.cli.common import console, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("salvage")(salvage_cmd)


def salvage_cmd(
    src: Path = typer.Argument(..., help="The MCAP file to recover (e.g. after a crash)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output file (default: RUN.salvaged.mcap)."),
    force: bool = typer.Option(False, "--force", help="Overwrite the output file if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the salvage report as JSON."),
) -> None:
    """Copy every complete record of SRC into a new valid, indexed MCAP file."""
    from rig.recorder import RecorderError, salvage

    try:
        report = salvage(src, out, force=force)
    except RecorderError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{src}: {exc.strerror or exc}")
    if as_json:
        print_json(report.as_dict())
        return
    span = (
        f"{(report.t_last_ns - report.t_first_ns) * 1e-9:.3f} s"
        if report.t_first_ns is not None and report.t_last_ns is not None
        else "no messages"
    )
    state = "complete file" if report.complete else f"lost tail {report.lost_tail} bytes ({report.stop_reason})"
    console.print(
        f"salvaged {report.messages} messages on {report.channels} channels ({span}) -> {report.dst}; "
        f"{state}; {report.bad_chunks} damaged chunk(s) skipped",
        highlight=False,
    )
