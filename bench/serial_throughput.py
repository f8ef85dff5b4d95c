"""Batched telemetry reads (``PX;VX;IQ;TM;``) per second per drive, against the simulated Whistle with
wire-time emulation, as a percentage of what the baud rate allows.

What the line allows: every reply byte travels drive->host at 10 bit times, and the drive cannot start its
answer before the bytes it answers have reached it. With echo on it echoes each command byte as it arrives,
so its transmitter can start one byte after the command does; with echo off (``EO=0``, what the runner uses
while moving) its first value can only follow the whole first command, ``PX;``: 3 bytes. One read therefore
takes at least ``(lead + rx_bytes) x 10 / baud`` seconds (lead 1 with echo on, 3 with echo off), and that is
the "allowed" rate; target >= 90 % of it (docs/design.md). The line's raw use, ``rx_bytes x 10 / baud`` per
read against the time taken, is printed beside it: with echo off it cannot pass 37.5/40.5 = 93 %.

    python bench/serial_throughput.py [--seconds 3] [--mode inprocess|pty|both] [--echo on|off|both]
"""

from __future__ import annotations

import argparse
import json
import platform
import threading
import time

import sim_backends  # noqa: F401
from drivers.clock import RealClock
from drivers.elmo import ElmoDrive
from drivers.elmo.drive import transact_concurrently
from sim_backends.simrig import SimRigConfig, SimulatedRig

NAMES = ("PX", "VX", "IQ", "TM")


def lead_bytes(echo: bool) -> int:
    """Bytes of the command that must reach the drive before its reply can start (module docstring)."""
    return 1 if echo else len(NAMES[0]) + 1


def shares(reads: int, rx_bytes: int, seconds: float, baud: int, echo: bool) -> dict:
    """Reads per second over ``seconds`` (the time they took), the allowed rate, and the percentages of it and of
    the raw line."""
    per = rx_bytes / reads
    allowed = baud / 10.0 / (per + lead_bytes(echo))
    rate = reads / seconds
    return {"reads_per_s": rate, "allowed_per_s": allowed, "pct": 100 * rate / allowed,
            "line_pct": 100 * rate * per * 10.0 / baud, "rx_bytes_per_read": per}


def make_rig(mode: str, baud: int) -> SimulatedRig:
    cfg = SimRigConfig(n_drives=2, baud=baud)
    if mode == "pty":
        return SimulatedRig.on_ptys(cfg)
    return SimulatedRig.in_process(cfg, clock=RealClock())


def spin_up(drives: list[ElmoDrive]) -> None:
    # a moving motor gives realistic value lengths (PX and TM grow, VX has 6 digits)
    for d in drives:
        d.set_unit_mode(5)
        d.motor_on()
        d.jog(144000)


def measure_one(drive: ElmoDrive, seconds: float) -> tuple[int, int, float]:
    """(reads, bytes received, seconds taken): the last read ends after ``seconds``, so the time is measured."""
    n = 0
    rx0 = drive.stats.bytes_read
    t0 = time.monotonic()
    t_end = t0 + seconds
    while time.monotonic() < t_end:
        drive.read(*NAMES)
        n += 1
    return n, drive.stats.bytes_read - rx0, time.monotonic() - t0


def run(mode: str, baud: int, seconds: float, echo: bool = True) -> dict:
    rig = make_rig(mode, baud)
    drives = [ElmoDrive(p, baudrate=baud, timeout_s=0.5) for p in rig.ports]
    try:
        spin_up(drives)
        for d in drives:
            d.set_echo(echo)
        time.sleep(0.2)
        # one drive alone
        n, rx, took = measure_one(drives[0], seconds)
        single = shares(n, rx, took, baud, echo)
        # both at once, one thread each
        results = [None, None]

        def work(i):
            results[i] = measure_one(drives[i], seconds)

        ts = [threading.Thread(target=work, args=(i,)) for i in range(2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        both_threads = []
        for (n_i, rx_i, took_i) in results:
            both_threads.append(shares(n_i, rx_i, took_i, baud, echo))
        # both at once from one thread (transact_concurrently: lines written back to back)
        n2 = 0
        rx0 = [d.stats.bytes_read for d in drives]
        t0 = time.monotonic()
        t_end = t0 + seconds
        while time.monotonic() < t_end:
            transact_concurrently([(d, NAMES) for d in drives])
            n2 += 1
        took = time.monotonic() - t0
        rx_both = [d.stats.bytes_read - r for d, r in zip(drives, rx0)]
        both_single_thread = []
        for rx_i in rx_both:
            both_single_thread.append(shares(n2, rx_i, took, baud, echo))
        for d in drives:
            d.set_echo(True)
        return {"mode": mode, "baud": baud, "echo": echo, "single": single, "both_threads": both_threads,
                "both_one_thread": both_single_thread}
    finally:
        for d in drives:
            d.safe_off()
            d.close()
        rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--mode", choices=("inprocess", "pty", "both"), default="both")
    ap.add_argument("--echo", choices=("on", "off", "both"), default="both")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    modes = ("inprocess", "pty") if args.mode == "both" else (args.mode,)
    echoes = (True, False) if args.echo == "both" else (args.echo == "on",)
    rows = [run(m, b, args.seconds, e) for e in echoes for m in modes for b in (19200, 57600, 115200)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"# serial throughput, {time.strftime('%Y-%m-%d')}, {platform.node()} {platform.machine()}, "
          f"python {platform.python_version()}")
    print(f"{'echo':4} {'mode':10} {'baud':>7} {'B/read':>7} {'allowed/s':>9} {'one drive':>16} "
          f"{'two, threads':>22} {'two, one thread':>22} {'line use':>14}")
    for r in rows:
        s = r["single"]
        bt = " ".join(f"{x['reads_per_s']:.0f}/s {x['pct']:.0f}%" for x in r["both_threads"])
        b1 = " ".join(f"{x['reads_per_s']:.0f}/s {x['pct']:.0f}%" for x in r["both_one_thread"])
        line = " ".join(f"{x['line_pct']:.0f}%" for x in [s, *r["both_one_thread"]])
        print(f"{'on' if r['echo'] else 'off':4} {r['mode']:10} {r['baud']:>7} {s['rx_bytes_per_read']:>7.1f} {s['allowed_per_s']:>9.1f} "
              f"{s['reads_per_s']:>7.1f}/s {s['pct']:>5.1f}% {bt:>22} {b1:>22} {line:>14}")


if __name__ == "__main__":
    main()
