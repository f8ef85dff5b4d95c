"""Soak: a long campaign in virtual time on the simulated rig with line noise and latency jitter.

Prints: corrupted bytes, the driver's retries, ticks skipped for garbled replies (the only telemetry not
recorded), the true phase error (simulator ground truth) over the constant-speed part, and the process's
memory at intervals (flat = no leak). Issue 8 §3 asks for one hour; the default here is 10 minutes.

    python bench/soak.py [--minutes 10] [--corrupt 1e-4]
"""

from __future__ import annotations

import argparse
import math
import platform
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.campaign import expand
from rig.cli.run_cmds import experiment_file
from rig.config import load_rig, parse_campaign
from rig.runner.runner import Runner
from rig.runner.session import open_session


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--corrupt", type=float, default=1e-4)
    args = ap.parse_args()
    rig = load_rig(experiment_file("sim_rig.yaml"))
    rig.fsm.source = "none"  # the drives and the phase lock are what a soak of the serial path is about
    dwell = args.minutes * 60.0
    camp = parse_campaign({"name": "soak", "steps": [{"f_hz": 3, "phs_deg": 7, "dwell_s": dwell}],
                           "ramp_hz_per_s": 8, "settle_s": 1.0})
    session = open_session(rig)
    for link in session.sim.links:
        link.set_faults(corrupt_prob=args.corrupt)
    rt = session.sim.runtime
    errs: list[float] = []
    mem: list[tuple[float, float]] = []
    t0 = rt.t_ns

    def hook(r):
        if r.steps % 40 == 0:  # 100 Hz
            t = (r.t_ns - t0) * 1e-9
            if t > 5.0:
                errs.append(math.degrees(r.plant.crank_angle_rad(0) - r.plant.crank_angle_rad(1)) - 7.0)
            if r.steps % 240000 == 0:  # every simulated minute
                mem.append((t, rss_mb()))

    rt.add_step_hook(hook)
    wall0 = time.monotonic()
    runner = Runner(session, camp, expand(camp), Path(tempfile.mkdtemp()) / "soak.mcap")
    result = runner.run()
    wall = time.monotonic() - wall0
    retries = sum(d.stats.retries for d in session.drives)
    corrupted = sum(link.stats.corrupted for link in session.sim.links)
    session.close()
    e = np.abs(np.array(errs)) if errs else np.array([np.nan])
    print(f"# soak, {time.strftime('%Y-%m-%d')}, {platform.node()} {platform.machine()}, "
          f"python {platform.python_version()}")
    print(f"{args.minutes:g} min at 3 Hz, phs 7°, {args.corrupt:g} of the bytes corrupted: {result.exit_reason}; "
          f"{wall:.0f} s wall")
    print(f"corrupted bytes {corrupted}; driver retries {retries}; ticks skipped for garbled replies "
          f"{result.noisy_ticks} of {runner.n_ticks + result.noisy_ticks}")
    print(f"true phase error after the first 5 s: max {e.max():.4f}°, rms {np.sqrt(np.mean(e**2)):.4f}°")
    print("memory (max RSS, MB) per simulated minute: " + " ".join(f"{m:.0f}" for _, m in mem))


if __name__ == "__main__":
    main()
