"""Identification data from the simulator's own plant, in-process and fast (no serial link, no runner).

``sim_backends.coupled.CoupledPlant`` (the nonlinear rig.model + the simulator's effects, Heun at ``loop_hz``)
driven by the currents held over each Ts (zero-order hold, as the drive holds TC in UM=1), the crank angle read
at the start of each period and quantised like the Whistle's encoder (floor to 36000 counts per revolution).
40 s at 100 Hz with a 2 kHz plant step cost ~2 s of CPU (the same record through ``rig run`` costs ~9 s).
"""

from __future__ import annotations

import numpy as np

from drivers.units import DEFAULT_COUNTS_PER_REV, counts_to_rad, rad_to_counts
from rig.control.signals import ChirpSignal, chirp_a
from rig.model import RigModel, default_params, linearise
from sim_backends.coupled import CoupledPlant
from sim_backends.effects import parse_effect

TS = 0.01


def shaped_chirps(duration_s: float, ts_s: float = TS) -> tuple[np.ndarray, np.ndarray]:
    """experiments/identification_chirp.yaml's signals: up-chirp on drive 1, down-chirp on drive 2, 0-10 Hz,
    0.2 A capped at 0.05 A per Hz."""
    t = np.arange(int(round(duration_s / ts_s))) * ts_s
    up = ChirpSignal(f0_hz=0.0, f1_hz=10.0, amplitude_a=0.2, amplitude_per_hz_a=0.05)
    down = ChirpSignal(f0_hz=10.0, f1_hz=0.0, amplitude_a=0.2, amplitude_per_hz_a=0.05)
    return t, np.column_stack([chirp_a(t, up, duration_s), chirp_a(t, down, duration_s)])


def simulate_plant(u_a: np.ndarray, effects: list[str] = (), mounting: str = "upside_down", ts_s: float = TS,
                   loop_hz: float = 2000.0) -> tuple[np.ndarray, RigModel]:
    """Quantised crank angles (n, 2) [rad] for currents ``u_a`` (n, 2) held over each ``ts_s``; and the nominal
    model (what the identification is compared with: the effects are not in it)."""
    model = RigModel(default_params().with_changes({"mounting": mounting}))
    plant = CoupledPlant(model, effects=[parse_effect(e) for e in effects])
    sub = int(round(loop_hz * ts_s))
    dt = ts_s / sub
    y = np.empty((u_a.shape[0], 2))
    for k in range(u_a.shape[0]):
        y[k, 0] = plant.crank_angle_rad(0)
        y[k, 1] = plant.crank_angle_rad(1)
        cur = (float(u_a[k, 0]), float(u_a[k, 1]))
        for _ in range(sub):
            plant.step(dt, cur)
    counts = np.floor(rad_to_counts(y, DEFAULT_COUNTS_PER_REV))
    return counts_to_rad(counts, DEFAULT_COUNTS_PER_REV), model


def model_truth(model: RigModel) -> dict:
    f = linearise(model).frequencies()
    return {"w_r_low": f.w_r_low_rad_s, "w_ar": f.w_ar_rad_s, "w_r": f.w_r_rad_s}
