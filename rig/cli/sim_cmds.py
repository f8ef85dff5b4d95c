"""``rig sim ...``: the simulated rig."""

from __future__ import annotations

import gc
import json
import signal
import sys
import threading

from typing import List, Optional

import typer

from rig.cli.common import fail

app = typer.Typer(help="The simulated rig: serve simulated drives on virtual serial ports.", no_args_is_help=True)


@app.command("serve")
def serve(
    drives: int = typer.Option(2, "--drives", help="Number of simulated drives (1..8): 1 = one bench axis (rigid "
                               "plant), 2 = the coupled two-crank rig, more = rigid axes."),
    baud: int = typer.Option(57600, "--baud", help="The simulated drives' baud rate."),
    latency_us: float = typer.Option(0.0, "--latency-us", help="Fixed line latency towards the host."),
    jitter_us: float = typer.Option(0.0, "--jitter-us", help="Mean random extra latency of each answer."),
    error_order: str = typer.Option("qsemi", "--error-order", help="Error reply byte order: qsemi (<err>?;) or semiq (<err>;?)."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the simulator."),
    effect: Optional[List[str]] = typer.Option(None, "--effect", help="NAME:param=value,... (repeatable; see 'rig sim effects')."),
    event: Optional[List[str]] = typer.Option(None, "--event", help="A switch or input event, NAME:param=value,... "
                                              "(limit_switch, home_switch, index_pulse, input_event, inhibit; "
                                              "repeatable)."),
    truth: Optional[str] = typer.Option(None, "--truth", help="Write the ground truth to this .npz."),
    daq_rate_hz: float = typer.Option(5000.0, "--daq-rate", help="Simulated DAQ rate per channel (1..41667 S/s)."),
    daq_port: int = typer.Option(0, "--daq-port", help="TCP port of the DAQ socket on 127.0.0.1 (0: any free)."),
    rigid: bool = typer.Option(False, "--rigid", help="Two independent rigid axes instead of the coupled rig (no DAQ)."),
    ready_timeout_s: float = typer.Option(180.0, "--ready-timeout", help="Seconds to wait for every drive to answer."),
) -> None:
    """Serve the simulated rig on the wall clock: one pty per drive and (coupled plant) the DAQ on a loopback
    socket. Prints JSON on the first line ({"drives": [...], "daq": "127.0.0.1:PORT"}) once every drive answers
    on its port, then runs until Ctrl-C or SIGTERM."""
    import sim_backends  # noqa: F401  (registers the URL scheme)
    from sim_backends.daq_sim import DaqSimConfig
    from sim_backends.effects import EffectError, parse_effect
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
    try:
        effects = [parse_effect(e) for e in (effect or [])]
        events = [parse_effect(e) for e in (event or [])]
        not_events = [e.name for e in events if e.kind != "switch"]
        if not_events:
            raise EffectError(f"--event takes switch and input events (see 'rig sim effects', kind switch); "
                              f"{', '.join(not_events)} is an --effect")
        effects += events
        daq = DaqSimConfig(rate_hz=daq_rate_hz, seed=seed).validate()
    except (EffectError, ValueError) as exc:
        fail(str(exc))
    if not 0 <= daq_port < 65536:
        fail(f"--daq-port must be within 0..65535, got {daq_port}")
    coupled = drives == 2 and not rigid
    cfgs = [WhistleConfig(name=f"drive{i + 1}", error_order=error_order) for i in range(drives)]
    try:
        model = None
        if coupled:
            from rig.model import RigModel

            model = RigModel()
        rig = SimulatedRig.on_ptys(SimRigConfig(n_drives=drives, baud=baud, wire=wire, drives=cfgs, seed=seed,
                                                plant="coupled" if coupled else "rigid", model=model, effects=effects,
                                                daq=daq, truth_path=truth), daq_port=daq_port)
    except (EffectError, ValueError, OSError) as exc:
        fail(f"cannot start the simulated rig: {exc}")
    try:
        rig.wait_ready(ready_timeout_s)
    except (TimeoutError, OSError) as exc:
        rig.close()
        fail(f"the simulated rig did not come up: {exc}")
    # what start-up built (the modules, the compiled kernels, the model: ~140k objects) lives as long as the
    # process: out of the collector's reach, a full collection takes well under a millisecond instead of ~80 ms,
    # which would hold every drive's answer that long (the simulation's threads wait for the interpreter)
    gc.freeze()
    stop = threading.Event()

    def _on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    info = {
        "drives": [
            {"name": c.name, "port": p, "baud": baud} for c, p in zip(cfgs, rig.ports)
        ],
        "daq": rig.daq_address,
        "truth": truth,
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


@app.command("effects")
def effects_cmd(as_json: bool = typer.Option(False, "--json", help="Print the catalogue as JSON.")) -> None:
    """List the simulator's injectable effects: parameters (unit, default, range) and where each shows."""
    from sim_backends.effects import catalogue

    cat = catalogue()
    if as_json:
        sys.stdout.write(json.dumps(cat, indent=2) + "\n")
        return
    for e in cat:
        sys.stdout.write(f"{e['name']}  [{e['kind']}]  shows in: {e['shows_in']}\n")
        for p in e["params"]:
            sys.stdout.write(f"    {p['name']:<22} {p['default']:>10g} {p['unit']:<12} "
                             f"({p['min']:g}..{p['max']:g})  {p['doc']}\n")
