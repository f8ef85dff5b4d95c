"""``rig demo``: the main job on the built-in simulated rig."""

from __future__ import annotations

import typer
from rich.table import Table

from rig.cli.common import console, print_json


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    seconds: float = typer.Option(2.0, "--seconds", help="Simulated seconds at constant speed."),
    f_hz: float = typer.Option(4.0, "--f-hz", help="Crank frequency (the report tested up to 4 Hz)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
) -> None:
    """Run a short session on the in-process simulated rig: both drives on in UM=5 with the report's gains,
    jog both cranks at f, read telemetry of both drives in one round trip each tick, stop and turn off."""
    import sim_backends  # noqa: F401
    from drivers.elmo import ElmoDrive
    from drivers.elmo.drive import transact_concurrently
    from drivers.units import counts_to_deg, hz_to_counts_per_s
    from sim_backends.simrig import SimulatedRig

    if not 0 < f_hz <= 4.0:
        from rig.cli.common import fail

        fail(f"--f-hz must be within (0, 4] Hz (the wing breaks above 4 Hz), got {f_hz}")
    rig = SimulatedRig.in_process()
    drives = [ElmoDrive(p) for p in rig.ports]
    rows = []
    try:
        for d in drives:
            d.motor_off()
            d.set_unit_mode(5)
            d.set_gains(kp={2: 150, 3: 500}, ki={2: 100}, ff={1: 10, 2: 1}, gs={2: 2})
            d.set_profile(accel_counts_s2=1e7, decel_counts_s2=1e7, smoothing_ms=50)
            d.motor_on()
        v = int(round(hz_to_counts_per_s(f_hz)))
        for d in drives:
            d.jog(v)
        rig.clock.sleep(0.5)
        t_end = rig.clock.now_ns() + int(seconds * 1e9)
        while rig.clock.now_ns() < t_end:
            s1, s2 = transact_concurrently([(d, ("PX", "VX", "IQ", "TM")) for d in drives])
            rows.append((rig.clock.now_ns(), s1, s2))
    finally:
        for d in drives:
            d.safe_off()
            d.close()
        off = [not drv.motor_on for drv in rig.runtime.drives]
        rig.close()
    n = len(rows)
    last = rows[-1]
    summary = {
        "f_hz": f_hz,
        "telemetry_reads_per_drive": n,
        "telemetry_hz": n / seconds,
        "drive1": dict(last[1].values),
        "drive2": dict(last[2].values),
        "motors_off": off,
    }
    if as_json:
        print_json(summary)
        return
    table = Table(title=f"simulated rig, {f_hz:g} Hz, {seconds:g} s")
    for col in ("", "PX [counts]", "VX [counts/s]", "IQ [A]", "TM [µs]"):
        table.add_column(col)
    for name, s in (("drive1", last[1]), ("drive2", last[2])):
        table.add_row(name, str(s["PX"]), str(s["VX"]), f"{s['IQ']:.3f}", str(s["TM"]))
    console.print(table)
    console.print(
        f"{n} batched reads per drive ({n / seconds:.0f} Hz each); crank angle drive1 "
        f"{counts_to_deg(last[1]['PX']) % 360:.2f}°; both drives stopped and off: {all(off)}"
    )
