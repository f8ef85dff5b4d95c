"""The whole chain at the DAQ's maximum: both drives' telemetry + the force sensor at 6 × 41.67 kS/s, converted,
range-checked and recorded to MCAP by the runner — CPU time of this process as a percentage of the run time,
and dropped force-sensor samples (must be 0).

The simulated rig runs in a child process (`rig sim serve`: two drive ptys + the DAQ socket, wall clock), so
the CPU figure is the runner's alone (telemetry, phase lock, FSM pipeline, recording), as on the real rig.

    python bench/recording_chain.py [--seconds 60] [--rate 41667]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.campaign import expand
from rig.config import parse_campaign, parse_rig
from rig.recorder import read_topics
from rig.runner.runner import Runner
from rig.runner.session import open_session


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=41667.0)
    ap.add_argument("--sim-tree", metavar="DIR", help="run the simulated rig from this source tree (e.g. an exported "
                    "commit), so that the runner is measured against a fixed simulator")
    ap.add_argument("--profile", metavar="FILE", help="cProfile every thread of the runner into FILE (pstats)")
    args = ap.parse_args()
    profiles = _profile_threads() if args.profile else None
    proc = subprocess.Popen([sys.executable, "-m", "rig", "sim", "serve", "--drives", "2", "--baud", "57600",
                             "--daq-rate", str(args.rate)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **_sim_tree(args.sim_tree))
    try:
        info = json.loads(proc.stdout.readline())
        rig = parse_rig({
            "backend": "hardware",
            "drives": [{"name": d["name"], "port": d["port"], "baud": d["baud"], "timeout_s": 0.5}
                       for d in info["drives"]],
            "fsm": {"source": "socket", "socket": info["daq"], "rate_hz": args.rate, "block_s": 0.05},
        })
        camp = parse_campaign({"name": "chain", "steps": [{"f_hz": 2, "phs_deg": 5, "dwell_s": args.seconds}],
                               "ramp_hz_per_s": 8, "settle_s": 0.3})
        session = open_session(rig)
        out = Path(tempfile.mkdtemp()) / "chain.mcap"
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        cpu0, wall0 = time.process_time(), time.monotonic()
        if profiles is not None:
            profiles[0].enable()
        result = Runner(session, camp, expand(camp), out).run()
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        if profiles is not None:
            profiles[0].disable()
        session.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    if not out.exists():
        sys.exit(f"the run recorded nothing: {result.exit_reason}\nsimulator's stderr:\n{proc.stderr.read()[-3000:]}")
    topics = read_topics(out)
    t = topics["/fsm/volts"]["t_ns"].astype(np.int64)
    dt = np.diff(t)
    period = 1e9 / args.rate
    gaps = dt[dt > 1.5 * period]
    lost = int(np.sum(np.round(gaps / period) - 1)) if len(gaps) else 0
    span = (t[-1] - t[0]) * 1e-9
    print(f"# recording chain, {time.strftime('%Y-%m-%d')}, {platform.node()} {platform.machine()}, "
          f"python {platform.python_version()}")
    print(f"run: {result.exit_reason}; {wall:.1f} s wall, telemetry {result.telemetry_hz:.0f} Hz per drive")
    print(f"FSM: {len(t)} samples over {span:.1f} s at {args.rate:g} S/s x 6 channels; "
          f"dropped samples: {lost} (target 0)")
    print(f"CPU of the runner process: {cpu:.2f} s = {100 * cpu / wall:.1f} % of the run time (target <= 10 %)")
    print(f"  user {ru1.ru_utime - ru0.ru_utime:.2f} s, system {ru1.ru_stime - ru0.ru_stime:.2f} s; context "
          f"switches {(ru1.ru_nvcsw - ru0.ru_nvcsw) / wall:.0f}/s voluntary, "
          f"{(ru1.ru_nivcsw - ru0.ru_nivcsw) / wall:.0f}/s involuntary; load average {os.getloadavg()[0]:.2f}")
    ticks = result.telemetry_hz * result.duration_s
    print(f"ticks: {ticks:.0f} (both drives each), {1e6 * cpu / max(ticks, 1):.0f} us CPU per tick incl. FSM + "
          f"recording; noisy ticks {result.noisy_ticks}, JVs re-sent {result.jv_reasserts}")
    print(f"file: {out.stat().st_size / 1e6:.1f} MB")
    if profiles is not None:
        import pstats
        st = pstats.Stats(profiles[0])
        for p in profiles[1:]:
            st.add(p)
        st.dump_stats(args.profile)
        print(f"profile of {len(profiles)} threads: {args.profile}")


def _sim_tree(tree: str | None) -> dict:
    """Popen arguments that run the simulator from ``tree`` instead of this checkout."""
    if not tree:
        return {}
    return {"cwd": tree, "env": {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}}


def _profile_threads() -> list:
    """A cProfile.Profile for the main thread (first) and one per thread started from now on."""
    import cProfile
    import threading

    profiles = [cProfile.Profile(time.thread_time)]
    run = threading.Thread.run

    def profiled_run(self):
        p = cProfile.Profile(time.thread_time)
        profiles.append(p)
        p.enable()
        try:
            run(self)
        finally:
            p.disable()

    threading.Thread.run = profiled_run
    return profiles


if __name__ == "__main__":
    main()
