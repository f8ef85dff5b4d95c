"""The simulation's clockwork: one plant, N simulated drives, fixed-step integration at the loop rate.

``advance_to(t)`` runs whole loop periods until the next one would pass ``t``: each step every drive's servo
reads its (quantised) encoder and computes its current, then the plant advances by one period with all
currents, then step hooks run (DAQ sampling, ground truth). Thread-safe: one re-entrant lock guards the
runtime and every drive's interpreter.
"""

from __future__ import annotations

import random
import threading
from typing import Callable

from sim_backends.plant import Plant
from sim_backends.whistle.config import WhistleConfig
from sim_backends.whistle.interpreter import WhistleDrive


class SimRuntime:
    """Owns the plant and the drives; ``t_ns`` is the last loop instant reached (true time, ns)."""

    def __init__(self, plant: Plant, configs: list[WhistleConfig], clock, seed: int = 0) -> None:
        if not configs:
            raise ValueError("SimRuntime needs at least one WhistleConfig")
        if len(configs) > plant.n_axes:
            raise ValueError(f"{len(configs)} drives but the plant has only {plant.n_axes} axes")
        rates = {float(c.loop_rate_hz) for c in configs}
        if len(rates) != 1:
            raise ValueError(f"all drives must share one loop_rate_hz (the runtime's step), got {sorted(rates)}")
        names = [c.name for c in configs]
        if len(set(names)) != len(names):
            raise ValueError(f"drive names must be unique, got {names}")
        self.lock = threading.RLock()
        self.plant = plant
        self.clock = clock
        self.seed = int(seed)
        self.rng = random.Random(self.seed)
        self.loop_rate_hz = rates.pop()
        self.period_ns = int(round(1e9 / self.loop_rate_hz))
        self.dt_s = self.period_ns * 1e-9
        self.t0_ns = int(clock.now_ns())
        self.t_ns = self.t0_ns
        self.steps = 0
        self.drives: list[WhistleDrive] = [WhistleDrive(cfg, self, axis=i) for i, cfg in enumerate(configs)]
        for d in self.drives:
            d.servo.set_true_period(self.dt_s)
            d.servo.init_position(plant.crank_angle_rad(d.axis))
        self._currents = [0.0] * plant.n_axes
        self._hooks: list[Callable[["SimRuntime"], None]] = []

    def add_step_hook(self, fn: Callable[["SimRuntime"], None]) -> None:
        """``fn(runtime)`` after every loop step (``runtime.t_ns`` is that step's end)."""
        with self.lock:
            self._hooks.append(fn)

    def remove_step_hook(self, fn: Callable[["SimRuntime"], None]) -> None:
        with self.lock:
            self._hooks.remove(fn)

    def advance_to_now(self) -> None:
        self.advance_to(self.clock.now_ns())

    def advance_to(self, t_ns: int) -> None:
        """Integrate in whole loop periods up to ``t_ns``; no-op if ``t_ns <= t_ns`` reached."""
        with self.lock:
            n = (int(t_ns) - self.t_ns) // self.period_ns
            if n <= 0:
                return
            plant = self.plant
            angle = plant.crank_angle_rad
            pstep = plant.step
            cur = self._currents
            dt = self.dt_s
            period = self.period_ns
            hooks = self._hooks
            pairs = [(d.servo.step, d.axis) for d in self.drives]
            if len(pairs) == 2 and not hooks:
                (s0, a0), (s1, a1) = pairs
                for _ in range(n):
                    cur[a0] = s0(angle(a0))
                    cur[a1] = s1(angle(a1))
                    pstep(dt, cur)
                self.t_ns += n * period
                self.steps += n
                return
            t = self.t_ns
            for _ in range(n):
                for sstep, ax in pairs:
                    cur[ax] = sstep(angle(ax))
                pstep(dt, cur)
                t += period
                self.t_ns = t
                self.steps += 1
                if hooks:
                    for h in hooks:
                        h(self)
            self.t_ns = t
