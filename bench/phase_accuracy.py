"""Phase accuracy of the runner on the simulated rig with its realistic defaults (drive clocks 20 ppm apart,
serial latency jitter, independent drive loop grids), measured against the simulator's ground truth.

For 4 Hz and 7 Hz with phs = 7°: 25 s at constant speed; max and RMS |true phase − target| over the
constant-speed part (after ramp, settling and the phase move), for `lock` and `timed_start` side by side.
Then the online step 7° -> 9.5° at 4 Hz: time until the true phase stays within ±0.05°. The same for
`lock` with the repetitive trim (campaign `phase_lock: {repetitive: true}`), at 7 Hz with SF = 10 ms.
Targets (DESIGN §4): lock max <= 0.05° at both frequencies; the 2.5° step settles within 0.5 s.

    python bench/phase_accuracy.py [--seconds 25] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.campaign import expand
from rig.cli.run_cmds import experiment_file
from rig.config import load_rig, parse_campaign
from rig.runner.runner import Runner
from rig.runner.session import open_session


REPETITIVE = {"repetitive": True}  # campaign `phase_lock:` of the variant (defaults otherwise)


def run_case(f_hz: float, strategy: str, steps: list[dict], seed: int = 0, damping: float | None = None,
             phase_lock: dict | None = None, sf_ms: int | None = None):
    rig = load_rig(experiment_file("sim_rig.yaml"))
    if sf_ms is not None:  # the drives' SF smoothing (the rig file's profile)
        for dc in rig.drives:
            dc.profile.SF = sf_ms
    # the phase lock does not need the force sensor, whose ±8 N·m range the wing's inertial moments reach
    # at 7 Hz (the report stopped at 4 Hz): leave it out so the over-range interlock does not end the run
    rig.fsm.source = "none"
    if damping is not None:  # a model-parameter file with another crank damping
        p = Path(tempfile.mkdtemp()) / "params.yaml"
        p.write_text(f"damping_nms_rad: {damping}\n")
        rig.model_params = p
    rig.safety.max_frequency_hz = max(rig.safety.max_frequency_hz, f_hz)
    rig.sim.seed = seed
    camp = parse_campaign({"name": "bench", "steps": steps, "ramp_hz_per_s": 8.0, "settle_s": 1.0,
                           "phase_strategy": strategy, "phase_lock": phase_lock or {}})
    session = open_session(rig)
    rt = session.sim.runtime
    truth: list[tuple[int, float]] = []

    def hook(r):
        if r.steps % 4 == 0:  # 1 kHz
            truth.append((r.t_ns, math.degrees(r.plant.crank_angle_rad(0) - r.plant.crank_angle_rad(1))))

    rt.add_step_hook(hook)
    t0 = rt.t_ns
    wall0 = time.perf_counter()
    result = Runner(session, camp, expand(camp), Path(tempfile.mkdtemp()) / "bench.mcap").run()
    wall = time.perf_counter() - wall0
    session.close()
    t = (np.array([x[0] for x in truth]) - t0) * 1e-9
    ph = np.array([x[1] for x in truth])
    step_starts = [(s.t_start_ns - t0) * 1e-9 for s in result.steps]
    return result, t, ph, wall, step_starts


def constant_speed(f_hz: float, strategy: str, seconds: float, damping: float | None = None,
                   phase_lock: dict | None = None, sf_ms: int | None = None) -> dict:
    steps = [{"f_hz": f_hz, "phs_deg": 7.0, "dwell_s": seconds + 2.0}]
    result, t, ph, wall, _ = run_case(f_hz, strategy, steps, damping=damping, phase_lock=phase_lock, sf_ms=sf_ms)
    ramp = f_hz / 8.0
    t_start = ramp + 1.0 + 2.0  # ramp, settle, phase move and its settling
    m = (t >= t_start) & (t <= t_start + seconds)
    if phase_lock and phase_lock.get("repetitive"):
        strategy += "+rep"
    row = {"f_hz": f_hz, "strategy": strategy, "damping": damping, "sf_ms": sf_ms, "exit": result.exit_reason,
           "telemetry_hz": result.telemetry_hz, "wall_s": wall, "seconds": 0.0,
           "max_deg": float("nan"), "rms_deg": float("nan"), "mean_deg": float("nan")}
    if m.sum() > 1:
        e = ph[m] - 7.0
        row.update(seconds=float(t[m][-1] - t[m][0]), max_deg=float(np.abs(e).max()),
                   rms_deg=float(np.sqrt(np.mean(e**2))), mean_deg=float(e.mean()))
    return row


def phase_step(f_hz: float = 4.0, phase_lock: dict | None = None) -> dict:
    steps = [{"f_hz": f_hz, "phs_deg": 7.0, "dwell_s": 4.0}, {"f_hz": f_hz, "phs_deg": 9.5, "dwell_s": 3.0}]
    result, t, ph, wall, starts = run_case(f_hz, "lock", steps, phase_lock=phase_lock)
    t_s = starts[1]  # the phase target changes when step 1 starts
    after = t >= t_s
    end = after & (t <= t_s + 2.5)  # the step's dwell (3 s) before the campaign ramps down
    err = np.abs(ph - 9.5)
    outside = np.where(end & (err > 0.05))[0]
    settle = float(t[outside[-1]] - t_s) if len(outside) else 0.0
    return {"f_hz": f_hz, "strategy": "lock+rep" if phase_lock else "lock", "step_deg": 2.5,
            "settle_s_to_0.05deg": settle,
            "max_after_0.5s_deg": float(err[after & (t >= t_s + 0.5) & end].max()), "exit": result.exit_reason}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=25.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [constant_speed(f, s, args.seconds) for f in (4.0, 7.0) for s in ("lock", "timed_start")]
    # with the report's d = 0.04 Nms/rad, 7 Hz needs 6.4 A per motor, above the Whistle's 5 A continuous:
    # measure the phase lock itself at 7 Hz on a rig with half that damping too
    rows += [constant_speed(7.0, s, args.seconds, damping=0.02) for s in ("lock", "timed_start")]
    # the repetitive (crank-angle-locked) trim: at 4 Hz on the rig file as it is; at 7 Hz the 3rd-6th
    # harmonics (21-42 Hz) lie at and between the nulls of SF = 50 ms (a 50-ms moving average: 20, 40 Hz),
    # where no jog-speed command reaches the position: SF = 10 ms there, and `lock` alone with it for reference
    rows += [constant_speed(4.0, "lock", args.seconds, phase_lock=REPETITIVE)]
    rows += [constant_speed(7.0, "lock", args.seconds, damping=0.02, sf_ms=10, phase_lock=pl)
             for pl in (None, REPETITIVE)]
    steps = [phase_step(4.0), phase_step(4.0, REPETITIVE)]
    if args.json:
        print(json.dumps({"constant_speed": rows, "phase_step": steps}, indent=2))
        return
    print(f"# phase accuracy, {time.strftime('%Y-%m-%d')}, {platform.node()} {platform.machine()}, "
          f"python {platform.python_version()}")
    print(f"{'f':>4} {'d':>5} {'SF':>4} {'strategy':12} {'max |err|':>10} {'rms':>8} {'mean':>8} {'over':>6} {'telemetry':>10} "
          f"{'wall':>7}")
    for r in rows:
        d = "0.04" if r["damping"] is None else f"{r['damping']:g}"
        sf = "50" if r["sf_ms"] is None else str(r["sf_ms"])
        print(f"{r['f_hz']:>4g} {d:>5} {sf:>4} {r['strategy']:12} {r['max_deg']:>9.4f}° {r['rms_deg']:>7.4f}° "
              f"{r['mean_deg']:>+7.4f}° {r['seconds']:>5.1f}s {r['telemetry_hz']:>7.0f} Hz {r['wall_s']:>6.1f}s   "
              f"{r['exit'][:90]}")
    for step in steps:
        print(f"online step 7° -> 9.5° at {step['f_hz']:g} Hz, {step['strategy']:8}: within ±0.05° after "
              f"{step['settle_s_to_0.05deg']:.3f} s; max |err| from 0.5 s on: {step['max_after_0.5s_deg']:.4f}°   "
              f"({step['exit']})")


if __name__ == "__main__":
    main()
