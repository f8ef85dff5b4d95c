"""Cost of the simulator's hot loop: two simulated Whistle drives + a RigidPlant (last lines: the CoupledPlant)
at the 4 kHz loop rate.

Prints CPU microseconds per loop step (``time.process_time``; both drives + plant) and the speed-up over real
time, for: both motors off, both running the report's program at 4 Hz (one far-ahead PA, one jog, SF=50), the
same with the recorder running, and with one step hook (what DAQ sampling adds); on the CoupledPlant with its
fused batch runner (both servos + plant in one loop, ``CoupledPlant.batch_runner``: the numba-compiled one where
numba is installed, else the Python one), on the Python batch runner and without a batch runner; then the batch
runners' fixed cost per call and cost per step: on the bare CoupledPlant and as the sweep runs it (Coulomb friction in
the gearboxes, a history reader open: the simulated DAQ's); with ``RIG_SIM_JIT_VERIFY=1`` the numba runner checks
every skipped re-read (slow; for debugging). ``--compile``: the first call's CPU in a fresh process with a cold
and with a warm numba cache.
Target: >= 10x real time (< 25 us/step).

    python bench/sim_step.py [simulated_seconds] [--compile]
"""

from __future__ import annotations

import sys
import time

from drivers.clock import VirtualClock
from sim_backends.coupled import CoupledPlant
from sim_backends.plant import RigidPlant
from sim_backends.runtime import SimRuntime
from sim_backends.whistle.config import WhistleConfig

PROGRAM = (b"mo=0;px=0;um=5;ac=10000000;dc=10000000;sf=50;mo=1;gs[2]=2;kp[2]=150;ki[2]=100;kp[3]=500;"
           b"ff[1]=10;ff[2]=1;sp=144000;")


def build(running: bool, recorder: bool = False, hook: bool = False, coupled: bool = False,
          effects: list[str] | None = None, jog_counts_s: int | None = None) -> SimRuntime:
    if effects:
        from sim_backends.effects import EffectSet, parse_effect

        plant = CoupledPlant(effects=EffectSet([parse_effect(e) for e in effects]))
    else:
        plant = CoupledPlant() if coupled else RigidPlant(n_axes=2)
    rt = SimRuntime(plant, [WhistleConfig(name="drive1"), WhistleConfig(name="drive2")], VirtualClock())
    if running:
        d1, d2 = rt.drives
        if jog_counts_s is None:
            d1.receive(PROGRAM + b"pa=-2000000000;bg;", 0)
            d2.receive(PROGRAM + b"jv=144000;bg;", 0)
        else:  # both jogging at a speed whose current stays below CL[1] (as in the sweep)
            d1.receive(PROGRAM + b"jv=%d;bg;" % jog_counts_s, 0)
            d2.receive(PROGRAM + b"jv=%d;bg;" % jog_counts_s, 0)
        if recorder:
            for d in rt.drives:
                d.receive(b"RC=255;RG=1;RL=16384;RR=2;", 0)
    if hook:
        samples = []
        rt.add_step_hook(lambda r: samples.append(r.plant.crank_angle_rad(0)) if len(samples) < 10 else None)
    return rt


def measure(label: str, rt: SimRuntime, sim_s: float) -> None:
    rt.advance_to(int(0.1e9))  # warm up
    t_sim0 = rt.t_ns
    steps0 = rt.steps
    t0 = time.process_time()
    rt.advance_to(t_sim0 + int(sim_s * 1e9))
    cpu = time.process_time() - t0
    steps = rt.steps - steps0
    print(f"{label:44s} {cpu / steps * 1e6:7.2f} us/step   {sim_s / cpu:6.1f} x real time   ({steps} steps)")


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    sim_s = float(args[0]) if args else 10.0
    print(f"2 drives + RigidPlant at 4 kHz, {sim_s:g} s simulated, Python {sys.version.split()[0]}")
    measure("motors off", build(False), sim_s)
    measure("report program at 4 Hz (PA + jog, SF=50)", build(True), sim_s)
    measure("  + recorder running on both drives", build(True, recorder=True), min(sim_s, 4.0))
    measure("  + one step hook", build(True, hook=True), sim_s)
    rt = build(True, coupled=True)
    kind = "numba" if getattr(rt._batch(), "jit", False) else "Python"
    measure(f"report program on the CoupledPlant ({kind} runner)", rt, sim_s)
    rt = build(True, coupled=True)
    run = rt._batch()
    if getattr(run, "jit", False):
        rt._batch_runner = run.python_runner
        measure("  the same on the Python batch runner", rt, sim_s)
    rt = build(True, coupled=True)
    rt._batch_tried = True  # no fused batch runner: Servo.step x 2 + CoupledPlant.step per step
    measure("  the same on the general per-step path", rt, sim_s)
    per_call()
    if "--compile" in sys.argv:
        compile_times()


SWEEP_EFFECTS = ["coulomb_friction:torque_nm=0.02"]  # what rig/runner/session.py adds for a realistic sim rig
SWEEP_JOG_COUNTS_S = 40000


def per_call() -> None:
    """Fixed CPU per batch-runner call and per step: ``run(1)`` minus a step of ``run(200)`` (a sweep calls the
    runner once per runtime event, ~5 steps at a time), for the numba runner and the Python one; on the bare
    CoupledPlant (the report program: above CL[1], the peak-current budget counting), then as in the sweep (both
    jogging below CL[1], Coulomb friction, a history reader open and read every 100 calls)."""
    for case in ("bare", "sweep-like"):
        sweep = case == "sweep-like"
        rt = build(True, coupled=True, effects=SWEEP_EFFECTS if sweep else None,
                   jog_counts_s=SWEEP_JOG_COUNTS_S if sweep else None)
        reader = rt.plant.open_history() if sweep else None
        rt.advance_to(int(0.1e9))
        run = rt._batch()
        runners = [("numba", run), ("Python", run.python_runner)] if getattr(run, "jit", False) else [("Python", run)]
        for label, r in runners:
            def per(steps: int, calls: int, r=r) -> float:
                c0 = time.process_time()
                for j in range(calls):
                    r(steps, rt.dt_s)
                    if reader is not None and j % 100 == 99:
                        reader.take()
                return (time.process_time() - c0) / calls

            one, many = per(1, 20000), per(200, 300)
            step = (many - one) / 199
            print(f"{label + ' runner, ' + case + ':':28s} {step * 1e6:6.2f} us CPU per step, "
                  f"{(one - step) * 1e6:6.2f} us fixed per call; 5 steps per call: {(one + 4 * step) * 1e6:6.2f} us")


_FIRST_CALL = """
import time
c0 = time.process_time()
from drivers.clock import VirtualClock
from sim_backends.coupled import CoupledPlant
from sim_backends.runtime import SimRuntime
from sim_backends.whistle.config import WhistleConfig
rt = SimRuntime(CoupledPlant(), [WhistleConfig(name="a"), WhistleConfig(name="b")], VirtualClock())
c1 = time.process_time()
run = rt._batch()
c2 = time.process_time()
run(2, rt.dt_s)
c3 = time.process_time()
print(f"{c1 - c0:.2f} s imports + plant, {c2 - c1:.2f} s runner build (numba import), {c3 - c2:.2f} s first call")
"""


def compile_times() -> None:
    """CPU of a fresh process's first batch-runner call: with an empty numba cache (compiles the kernel) and
    with the cache it left (loads it)."""
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold cache", "warm cache"):
            out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True,
                                 check=True).stdout.strip()
            print(f"first call, {label}: {out}")


if __name__ == "__main__":
    main()
