"""``rig sim ...``: the simulated rig."""

from __future__ import annotations

import json
import signal
import sys
import threading

import typer

from rig.cli.common import fail

app = typer.Typer(help="The simulated rig: serve simulated drives on virtual serial ports.", no_args_is_help=True)


@app.command("serve")
def serve(
    drives: int = typer.Option(2, "--drives", help="Number of simulated drives (1..8)."),
    baud: int = typer.Option(57600, "--baud", help="The simulated drives' baud rate."),
    latency_us: float = typer.Option(0.0, "--latency-us", help="Fixed line latency towards the host."),
    jitter_us: float = typer.Option(0.0, "--jitter-us", help="Mean random extra latency of each answer."),
    error_order: str = typer.Option("qsemi", "--error-order", help="Error reply byte order: qsemi (<err>?;) or semiq (<err>;?)."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the simulator."),
) -> None:
    """Serve simulated Whistle drives on ptys (wall clock). Prints the ports as JSON on the first line,
    then runs until Ctrl-C or SIGTERM."""
    import sim_backends  # noqa: F401  (registers the URL scheme)
    from sim_backends.simrig import MAX_DRIVES, SimRigConfig, SimulatedRig
    from sim_backends.whistle.config import WhistleConfig
    from sim_backends.wire import WireConfig

    if not 1 <= drives <= MAX_DRIVES:
        fail(f"--drives must be within 1..{MAX_DRIVES}, got {drives}")
    if baud <= 0:
        fail(f"--baud must be positive, got {baud}")
    if error_order not in ("qsemi", "semiq"):
        fail(f"--error-order must be 'qsemi' or 'semiq', got {error_order!r}")
    try:
        wire = WireConfig(baud=baud, latency_us=latency_us, jitter_us=jitter_us).validate()
    except ValueError as exc:
        fail(str(exc))
    cfgs = [WhistleConfig(name=f"drive{i + 1}", error_order=error_order) for i in range(drives)]
    rig = SimulatedRig.on_ptys(SimRigConfig(n_drives=drives, baud=baud, wire=wire, drives=cfgs, seed=seed))
    stop = threading.Event()

    def _on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    info = {
        "drives": [
            {"name": c.name, "port": p, "baud": baud} for c, p in zip(cfgs, rig.ports)
        ],
    }
    sys.stdout.write(json.dumps(info) + "\n")
    sys.stdout.flush()
    try:
        while not stop.wait(0.2):
            for s in rig.servers:
                if s.error is not None:
                    fail(f"simulator server for {s.path} failed: {s.error}", 1)
    finally:
        rig.close()
    sys.stderr.write("simulated rig stopped\n")
