"""FSM pipeline throughput: 6 channels at 41,667 S/s for 60 s through conversion, tare and range checks.

Prints CPU time (time.process_time) as a percentage of the 60 s acquisition time (target <= 5 %) and the
samples/s the pipeline sustains. Run: python bench/fsm_pipeline.py [--seconds 60] [--block 4167]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.fsm import ArrayDaqSource, FsmReader, Tare, default_calibration


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=41667.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--block", type=int, default=4167)
    args = ap.parse_args()

    cal = default_calibration()
    n = int(args.rate * args.seconds)
    rng = np.random.default_rng(0)
    t = np.arange(n) / args.rate
    wrench = np.zeros((6, n))
    wrench[0] = 2.0 * np.sin(2 * np.pi * 4 * t)
    wrench[2] = -6.0 + 3.0 * np.sin(2 * np.pi * 4 * t + 0.3)
    wrench[4] = 0.5 * np.sin(2 * np.pi * 8 * t)
    volts = cal.wrench_to_volts(wrench) + rng.normal(0, 1e-3, (6, n))
    tare = Tare(mean=[0, 0, -6.0, 0, 0, 0], std=np.zeros(6), n_samples=1, t_ns=0, calibration_id=cal.calibration_id)
    events = []

    src = ArrayDaqSource(volts, args.rate)
    reader = FsmReader(src, cal, tare=tare, on_over_range=lambda b, s: events.append(s), block_size=args.block)
    checksum = 0.0
    blocks = 0
    c0, w0 = time.process_time(), time.perf_counter()
    for wb in reader:
        checksum += float(wb.wrench[2, -1])
        blocks += 1
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    acq_s = n / args.rate
    print(f"FSM pipeline: {n:,} samples x 6 channels ({acq_s:.1f} s at {args.rate:,.0f} S/s), "
          f"{blocks} blocks of {args.block}")
    print(f"  CPU time   {cpu:.3f} s = {100 * cpu / acq_s:.2f} % of the acquisition time (target <= 5 %)")
    print(f"  wall time  {wall:.3f} s; throughput {n / wall:,.0f} samples/s per channel "
          f"({6 * n / wall:,.0f} values/s)")
    print(f"  per block  {1e6 * cpu / blocks:.1f} us CPU; over-range blocks: {len(events)}; checksum {checksum:.3f}")


if __name__ == "__main__":
    main()
