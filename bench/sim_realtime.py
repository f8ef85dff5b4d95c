"""The in-process simulated rig in real use: two simulated drives running the report's program at 4 Hz on the
coupled plant (rig.model), the simulated DAQ at 5 kHz read in 50 ms blocks, and the ground-truth recorder.

Prints: (1) virtual-clock mode -- how many times faster than real time (target >= 10x) and the cost per loop
step; (2) wall-clock mode -- how far the simulation lags behind real time (target < 1 ms) while the DAQ is
read, sampled every 50 ms.

    python bench/sim_realtime.py [simulated_seconds]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

from drivers.clock import RealClock, VirtualClock
from sim_backends.daq_sim import DaqSimConfig
from sim_backends.simrig import SimRigConfig, SimulatedRig

PROGRAM = (b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;"
           b"ff[1]=10;ff[2]=1;jv=144000;bg;")


def make(clock, truth):
    cfg = SimRigConfig(plant="coupled", effects=["coulomb_friction:torque_nm=0.02"],
                       daq=DaqSimConfig(rate_hz=5000, noise_v=0.0005), truth_path=truth)
    rig = SimulatedRig.in_process(cfg, clock=clock)
    for d in rig.runtime.drives:
        d.receive(PROGRAM, rig.runtime.t_ns)
    return rig


def virtual(sim_s: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        rig = make(VirtualClock(), os.path.join(tmp, "t.npz"))
        src = rig.daq_source()
        src.start()
        n = 250  # 50 ms
        t0 = time.perf_counter()
        steps0 = rig.runtime.steps
        for _ in range(int(sim_s / 0.05)):
            src.read_block(n)
        wall = time.perf_counter() - t0
        steps = rig.runtime.steps - steps0
        rig.close()
    print(f"virtual clock: {sim_s:g} s simulated in {wall:.2f} s wall = {sim_s / wall:5.1f} x real time "
          f"({wall / steps * 1e6:.1f} us per loop step incl. DAQ 5 kHz + truth 1 kHz)   target >= 10x")


def wall(sim_s: float) -> None:
    rig = make(RealClock(), None)
    src = rig.daq_source()
    src.start()
    lags = []
    t_end = time.monotonic() + sim_s
    while time.monotonic() < t_end:
        src.read_block(250, timeout_s=1.0)
        # after the read, the runtime has caught up; how far behind the wall clock is it?
        lags.append((time.monotonic_ns() - rig.runtime.t_ns) * 1e-6)
        time.sleep(0.0)
    rig.close()
    lag = np.array(lags)
    print(f"wall clock:    lag of the simulation behind real time after each 50 ms DAQ block: "
          f"median {np.median(lag):.3f} ms, max {lag.max():.3f} ms over {lag.size} blocks   target < 1 ms")


def main() -> None:
    sim_s = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(f"simulated rig: 2 drives (report program, 4 Hz) + coupled plant at 4 kHz + DAQ 5 kHz, "
          f"Python {sys.version.split()[0]}")
    virtual(sim_s)
    wall(min(sim_s, 5.0))


if __name__ == "__main__":
    main()
